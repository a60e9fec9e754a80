"""Output integrity: run folders, the folder lock, atomic writes that never follow a planted symlink, signals,
unwritable output paths and a full disk (usvs.output.files and `python -m usvs.run`, real files and processes)."""

import contextlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest
import rerun as rr

from usvs.output.files import (
    ARTEFACTS,
    LATEST,
    LOCK_NAME,
    FolderBusy,
    OutputError,
    RunFolder,
    new_run_folder,
    read_latest,
    temp_name,
    write_latest,
)
from usvs.resources import SCENES_DIR

ROOT = Path(__file__).resolve().parent.parent
TINY = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"
FAST = ("--no-record", "--duration", "0.2", "--quiet")
LONG = ("--duration", "300", "--set", "convergence.frames=100000", "--quiet")  # never converges: runs until stopped
IS_ROOT = os.geteuid() == 0


def usvs_run(*args, cwd: Path = ROOT, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "usvs.run", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, **kwargs)


def one_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@contextlib.contextmanager
def tmpfs(path: Path, size: str, *options: str):
    """A small tmpfs at `path` (root only); skips the test where mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    opts = ",".join((f"size={size}", *options))
    if not IS_ROOT or subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                                     capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


# ------------------------------------------------------------------------------------------ run folders


def test_run_folders_are_new_per_run_even_when_made_at_once(tmp_path):
    now = time.time()
    made: list[Path] = []

    def make():
        folder = new_run_folder(tmp_path, "scene", now)
        made.append(folder.path)
        folder.release()

    threads = [threading.Thread(target=make) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(made)) == 8
    assert sorted(p.name.rsplit("-", 1)[1] for p in made) == sorted(str(n) for n in range(1, 9))
    assert all(p.parent == tmp_path / "scene" and not any(p.iterdir()) for p in made)  # lock file gone


def test_latest_is_a_small_file_naming_the_newest(tmp_path):
    first = new_run_folder(tmp_path, "s", 1.0e9)
    second = new_run_folder(tmp_path, "s", 1.0e9 + 60)
    write_latest(first)
    write_latest(second)
    pointer = tmp_path / "s" / LATEST
    assert pointer.is_file() and not pointer.is_symlink()
    assert pointer.read_text() == second.path.name + "\n"
    assert read_latest(tmp_path / "s") == second.path
    assert read_latest(tmp_path / "nothing") is None
    first.release()
    second.release()


def test_claim_removes_the_previous_artefacts_and_temp_files_never_their_targets(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside.txt"
    out.mkdir()
    outside.write_text("keep me")
    for name in ARTEFACTS:
        (out / name).write_text("old")
        (out / temp_name(name)).symlink_to(outside)
        (out / (name + ".tmp")).symlink_to(outside)
    (out / "notes.txt").write_text("the user's")
    with RunFolder.claim(out):
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME, "notes.txt"]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert outside.read_text() == "keep me"


def test_second_claim_of_a_folder_is_refused_while_the_first_holds_it(tmp_path):
    with RunFolder.claim(tmp_path / "out"):
        with pytest.raises(FolderBusy, match=f"pid {os.getpid()}"):
            RunFolder.claim(tmp_path / "out")
    RunFolder.claim(tmp_path / "out").release()  # free again once released


def test_atomic_writes_replace_planted_symlinks_and_refuse_a_swapped_temp_file(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me")
    with RunFolder.claim(tmp_path / "out") as folder:
        for name in ("summary.json", temp_name("summary.json")):
            (folder.path / name).symlink_to(outside)
        written = folder.write_json("summary.json", {"status": "converged"})
        assert not written.is_symlink() and json.loads(written.read_text()) == {"status": "converged"}
        assert not (folder.path / temp_name("summary.json")).exists()

        tmp = folder.temp_path("figure.png")  # a writer got this path; someone swaps in a symlink meanwhile
        tmp.unlink()
        tmp.symlink_to(outside)
        with pytest.raises(OutputError, match="gone or replaced"):
            folder.commit("figure.png")
        assert not (folder.path / "figure.png").exists()
    assert outside.read_text() == "keep me"


UNUSABLE = ["file in the way", "under a file", "/proc", "name too long", "read-only"]


@contextlib.contextmanager
def unusable_folder(tmp_path: Path, case: str):
    """An output folder path that cannot be used, of kind `case` (`UNUSABLE`)."""
    (tmp_path / "file").write_text("x")
    with contextlib.ExitStack() as stack:
        if case == "read-only" and IS_ROOT:  # root writes through permissions: a read-only file system
            yield stack.enter_context(tmpfs(tmp_path / "ro", "64k", "ro")) / "out"
        elif case == "read-only":
            (tmp_path / "ro").mkdir()
            (tmp_path / "ro").chmod(0o555)
            yield tmp_path / "ro" / "out"
        else:
            yield {"file in the way": tmp_path / "file", "under a file": tmp_path / "file" / "out",
                   "/proc": Path("/proc/usvs_out"), "name too long": tmp_path / ("x" * 300)}[case]


@pytest.mark.parametrize("case", UNUSABLE)
def test_unusable_output_folders_are_output_errors(tmp_path, case):
    with unusable_folder(tmp_path, case) as path, pytest.raises(OutputError) as err:
        RunFolder.claim(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------------------------------ the command line


def test_default_runs_get_their_own_folders_and_latest(tmp_path):
    for _ in range(2):
        proc = usvs_run(TINY, *FAST, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    scene_dir = tmp_path / "runs" / "ellipsoid_short"
    runs = sorted(p for p in scene_dir.iterdir() if p.is_dir())
    assert len(runs) == 2
    latest = (scene_dir / LATEST).read_text().strip()
    assert latest in {p.name for p in runs}
    assert proc.stdout.strip().endswith(f"outputs in {Path('runs') / 'ellipsoid_short' / latest}/")
    for run in runs:
        assert sorted(p.name for p in run.iterdir()) == ["summary.json"]


def test_no_record_rerun_into_out_leaves_no_earlier_outputs_and_follows_no_symlink(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside.bin"
    out.mkdir()
    outside.write_bytes(b"precious")
    (out / "figure.png").write_bytes(b"old figure")
    (out / "recording.rrd").symlink_to(outside)
    (out / "summary.json.tmp").symlink_to(outside)
    (out / "summary.json").write_text('{"status": "converged"}')
    proc = usvs_run(TINY, "--out", out, *FAST)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert json.loads((out / "summary.json").read_text())["duration_s"] == 0.2
    assert outside.read_bytes() == b"precious"


def test_recording_and_figure_replace_planted_symlinks(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside.bin"
    out.mkdir()
    outside.write_bytes(b"precious")
    for name in ("recording.rrd", "figure.png", temp_name("recording.rrd"), temp_name("figure.png")):
        (out / name).symlink_to(outside)
    proc = usvs_run(TINY, "--out", out, "--duration", "0.4", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert outside.read_bytes() == b"precious"
    assert sorted(p.name for p in out.iterdir()) == ["figure.png", "recording.rrd", "summary.json"]
    assert not any(p.is_symlink() for p in out.iterdir())
    assert rr.chunk.RrdReader(out / "recording.rrd").recordings()


def test_a_second_run_into_a_locked_folder_exits_2_and_touches_nothing(tmp_path):
    out = tmp_path / "out"
    with RunFolder.claim(out) as held:  # the first run, holding the folder
        held.write_json("summary.json", {"status": "running"})
        proc = usvs_run(TINY, "--out", out, *FAST)
        assert proc.returncode == 2
        assert "another usvs run" in one_line(proc) and str(out) in proc.stderr
        assert json.loads((out / "summary.json").read_text()) == {"status": "running"}


@pytest.mark.parametrize("case", UNUSABLE)
def test_unwritable_output_path_exits_2_with_one_line(tmp_path, case):
    with unusable_folder(tmp_path, case) as path:
        proc = usvs_run(TINY, "--out", path, *FAST)
    assert proc.returncode == 2, proc.stderr
    assert str(path) in one_line(proc)
    assert not os.path.exists(Path(path, "summary.json"))


def _wait_for(path: Path, proc: subprocess.Popen, bound_s: float = 120) -> None:
    """Until `path` exists and is not empty (the recording has begun), or the process ends (a failure)."""
    deadline = time.monotonic() + bound_s
    while not (path.exists() and path.stat().st_size > 0):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run never started recording"
        time.sleep(0.1)


def _error_rows(path: Path) -> int:
    """Frames logged so far to the recording at `path` (rows of /errors/norm on the simulated-time timeline); the
    file may be partial, without its footer, or still too small to hold one message."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a recording still being written has no footer yet
            chunks = list(rr.chunk.RrdReader(path).stream())
    except RuntimeError:
        return 0
    batches = [chunk.to_record_batch() for chunk in chunks if str(chunk.entity_path) == "/errors/norm"]
    return sum(batch.num_rows for batch in batches if "sim_time" in batch.schema.names)


def _wait_for_frames(path: Path, proc: subprocess.Popen, frames: int, bound_s: float = 120) -> None:
    """Until the recording at `path` holds `frames` logged frames (the loop is running, past any compile of its
    kernels), or the process ends (a failure)."""
    deadline = time.monotonic() + bound_s
    while _error_rows(path) < frames:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run never logged frames"
        time.sleep(0.2)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_signal_mid_run_closes_the_recording_and_claims_no_success(tmp_path, signum):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "usvs.run", str(TINY), "--out", str(out), *LONG], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / temp_name("recording.rrd"), proc)
    if signum == signal.SIGTERM:  # meanwhile, a second run into the same folder is refused and touches nothing
        second = usvs_run(TINY, "--out", out, *FAST)
        assert second.returncode == 2 and "another usvs run" in one_line(second)
        assert (out / temp_name("recording.rrd")).exists() and proc.poll() is None
    _wait_for_frames(out / temp_name("recording.rrd"), proc, 3)  # so the second frame, past t = 0, was counted
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and signal.Signals(signum).name in summary["message"]
    assert stdout.strip().startswith("interrupted:")
    assert not (out / "figure.png").exists()
    rows = _error_rows(out / "recording.rrd")
    # Stopped mid-loop with every frame kept (the signal may land between a frame's logging and its count).
    assert 0 < summary["frames"] <= rows <= summary["frames"] + 1 and summary["sim_time_s"] > 0
    if shutil.which("rerun"):
        verify = subprocess.run(["rerun", "rrd", "verify", str(out / "recording.rrd")], capture_output=True,
                                text=True, timeout=120)
        assert verify.returncode == 0, verify.stderr


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_during_the_final_close_keeps_the_whole_recording(tmp_path, monkeypatch, signum):
    """A signal arriving in the middle of the recorder's last send (on close, after the loop) used to be raised
    there, skipping the flush, and the whole recording was discarded: now it is raised once the recording is
    committed, with every frame, and the run says `interrupted`."""
    from usvs import run as cli
    from usvs.output import record

    closing, send = [], record.ColumnBuffer.send
    close = record.Recorder.close

    def closing_close(recorder) -> None:
        closing.append("closing")
        close(recorder)

    def signalled_send(buffer, rec) -> None:
        if closing == ["closing"]:  # once, in the middle of the close's send (the frames sent, not the rows)
            closing.append("signalled")
            os.kill(os.getpid(), signum)
        send(buffer, rec)

    monkeypatch.setattr(record.Recorder, "close", closing_close)
    monkeypatch.setattr(record.ColumnBuffer, "send", signalled_send)
    out = tmp_path / "out"
    code = cli.run([str(TINY), "--out", str(out), "--duration", "0.3", "--quiet"])
    assert closing == ["closing", "signalled"] and code == 128 + signum
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and "after the loop" in summary["message"]
    assert not (out / temp_name("recording.rrd")).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a recording without its footer warns when read
        assert list(rr.chunk.RrdReader(out / "recording.rrd").stream())
    assert _error_rows(out / "recording.rrd") == summary["frames"] > 0  # every frame
    if shutil.which("rerun"):
        verify = subprocess.run(["rerun", "rrd", "verify", str(out / "recording.rrd")], capture_output=True,
                                text=True, timeout=120)
        assert verify.returncode == 0, verify.stderr


def _file_size_limit(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.parametrize("how", ["tmpfs", "RLIMIT_FSIZE"])
def test_full_disk_ends_the_run_with_exit_1_and_a_clear_line(tmp_path, how):
    with contextlib.ExitStack() as stack:
        if how == "tmpfs":
            out = stack.enter_context(tmpfs(tmp_path / "small", "900k")) / "out"  # fills during the loop
            kwargs = {}
        else:
            out, kwargs = tmp_path / "out", {"preexec_fn": _file_size_limit(300_000)}
        # Bounded by the subprocess timeout: a run that hangs on the full disk fails here.
        proc = usvs_run(TINY, "--out", out, *LONG, timeout=180, **kwargs)
        assert proc.returncode == 1, proc.stderr
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith("usvs.run: cannot write the outputs") and "recording" in last, proc.stderr
        assert "Traceback" not in proc.stderr
        assert not (out / "recording.rrd").exists() and not (out / temp_name("recording.rrd")).exists()
        if (out / "summary.json").exists():
            assert json.loads((out / "summary.json").read_text())["status"] == "error"


def test_a_run_refused_at_build_leaves_no_run_folder_and_no_latest(tmp_path):
    bad = tmp_path / "miss.yaml"
    text = TINY.read_text().replace("position_m: [-0.0063, -0.0075, 0.0414]", "position_m: [0.3, 0.3, 0.3]")
    assert text != TINY.read_text()
    bad.write_text(text)
    proc = usvs_run(bad, *FAST, cwd=tmp_path)
    assert proc.returncode == 2 and "desired.pose" in one_line(proc)
    assert not (tmp_path / "runs" / "ellipsoid_short").exists()
