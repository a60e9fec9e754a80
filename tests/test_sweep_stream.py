"""The sweep's records on disk as they finish (`usvs.analysis.sweep_dask.ResultStream`): a crash of the sweep, a
killed Dask worker or an interruption loses none of the trials done, ``--resume`` runs only the others, and the
sweep's own Dask cluster listens on the loopback interface only."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from usvs.analysis.sweep import SweepConfig, make_specs
from usvs.analysis.sweep_dask import LOOPBACK, ResultStream, StreamMismatch, read_stream, trial_key

#: A tiny sweep: one organ, one model, short runs at low rates (each trial well under a second).
TINY_SWEEP = ["--organs", "ellipsoid", "--models", "boundary", "--duration", "0.4", "--rates", "25,100,0.005",
              "--batch", "1"]


def _config(**changes) -> SweepConfig:
    base = {"duration_s": 0.4, "gain": 1.5, "tolerance": 0.1, "convergence_frames": 5, "rates": (25.0, 100.0, 0.005),
            "max_position_m": 0.015, "max_angle_rad": 0.35, "axes_error": 0.5, "orientation_error_rad": 0.5,
            "position_error_m": 0.01, "seed": 0}
    return SweepConfig(**(base | changes))


def _default_sigint() -> None:
    """In the child before exec: SIGINT at its default (a shell's background job, e.g. a CI step, starts with SIGINT
    ignored, which the child would inherit and Python would then keep: Ctrl-C could not reach the sweep)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sweep(tmp_path: Path, *options: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "usvs.cli", "sweep", *TINY_SWEEP, "--results", str(tmp_path), *options]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def _wait_for_records(path: Path, count: int, process: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Until the stream file holds `count` records (the process must still be running)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and len(read_stream(path)[1]) >= count:
            return
        assert process.poll() is None, process.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{path}: fewer than {count} records after {timeout_s} s")


def test_stream_reads_back_whole_lines_and_refuses_another_configuration(tmp_path):
    path = tmp_path / "s.jsonl"
    config = _config()
    records = [{"organ": "ellipsoid", "model": "boundary", "trial": k, "status": "timeout"} for k in range(3)]
    with ResultStream(path, config) as stream:
        stream.write(records[:2])
    with path.open("a") as f:  # a crash in the middle of a write: half a line
        f.write(json.dumps(records[2])[:17])
    header, back = read_stream(path)
    assert header == {"sweep_config": json.loads(json.dumps(config.__dict__))} and back == records[:2]
    with ResultStream(path, config, resume=True) as stream:  # the cut line is dropped, the rest appended
        assert stream.done == records[:2]
        stream.write(records[2:] + records[:1])  # a task re-run after its worker died: its trial again
    assert read_stream(path)[1] == records
    with pytest.raises(StreamMismatch, match="another configuration"):
        ResultStream(path, _config(seed=1), resume=True)


def test_a_killed_sweep_keeps_its_finished_trials_and_resumes_the_rest(tmp_path):
    """SIGKILL (no clean-up at all) in the middle of a serial sweep: the finished trials are in the file, whole;
    ``--resume`` runs only the missing ones; the trials then equal a sweep's that ran through."""
    stream, trials = tmp_path / "sweep.jsonl", 12  # trials left to run when the kill lands (each a few tens of ms)
    first = _sweep(tmp_path, "--trials", str(trials), "--workers", "0")
    _wait_for_records(stream, 2, first)
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=30)
    _, done = read_stream(stream)
    assert 2 <= len(done) < trials, len(done)
    resumed = _sweep(tmp_path, "--trials", str(trials), "--workers", "0", "--resume")
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert f"{len(done)} trials already in" in out and f"{trials - len(done)} to run" in out
    _, records = read_stream(stream)
    assert [r["trial"] for r in records[: len(done)]] == [r["trial"] for r in done]  # kept, not re-run
    assert sorted(trial_key(r) for r in records) == sorted(trial_key(s) for s in
                                                           make_specs(_config(), ["ellipsoid"], ["boundary"], trials))
    summary = json.loads((tmp_path / "sweep.json").read_text())
    assert summary["timing"]["resumed_runs"] == len(done) and len(summary["trials"]) == trials


def test_an_interrupted_sweep_says_where_its_trials_are(tmp_path):
    stream = tmp_path / "sweep.jsonl"
    run = _sweep(tmp_path, "--trials", "40", "--workers", "0")  # enough trials still to run when the signal lands
    _wait_for_records(stream, 1, run)
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130 and "--resume runs the rest" in err, (run.returncode, err[-3000:])
    assert len(read_stream(stream)[1]) >= 1


def _children(pid: int) -> list:
    import psutil

    return psutil.Process(pid).children(recursive=True)


def test_a_killed_dask_worker_loses_no_trial(tmp_path):
    """A Dask worker process killed during the sweep: its nanny restarts it, Dask re-runs its task, and every
    trial ends up in the stream once, the ones finished before the kill included."""
    pytest.importorskip("distributed")
    stream = tmp_path / "sweep.jsonl"
    run = _sweep(tmp_path, "--trials", "8", "--workers", "2")
    _wait_for_records(stream, 1, run, timeout_s=240.0)
    before = read_stream(stream)[1]
    assert len(before) < 8  # killed in the middle of the sweep
    workers = [p for p in _children(run.pid) if "spawn_main" in " ".join(p.cmdline()) or "forkserver" in
               " ".join(p.cmdline())]
    assert workers, [p.cmdline() for p in _children(run.pid)]
    os.kill(workers[-1].pid, signal.SIGKILL)
    out, err = run.communicate(timeout=300)
    assert run.returncode == 0, err
    _, records = read_stream(stream)
    assert len(records) == 8 and len({trial_key(r) for r in records}) == 8
    assert all(r in records for r in before)


def test_the_sweeps_cluster_listens_on_loopback_only():
    pytest.importorskip("distributed")
    from usvs.analysis.sweep_dask import start_client

    client, cluster = start_client(None, 1, dashboard_port=0)
    try:
        client.wait_for_workers(1, timeout=120)
        assert cluster.scheduler_address.startswith(f"tcp://{LOOPBACK}:")
        workers = client.scheduler_info(n_workers=-1)["workers"]
        assert workers and all(address.startswith(f"tcp://{LOOPBACK}:") for address in workers)
        assert all(w["nanny"].startswith(f"tcp://{LOOPBACK}:") for w in workers.values())
        assert client.dashboard_link.startswith(f"http://{LOOPBACK}:")
        listening = {c.laddr.ip for c in _process_connections(cluster)}
        assert listening <= {LOOPBACK}, listening
    finally:
        client.close()
        cluster.close()


def _process_connections(cluster) -> list:
    """The listening TCP sockets of this process (scheduler, dashboard) and of the cluster's worker processes."""
    import psutil

    processes = [psutil.Process(), *psutil.Process().children(recursive=True)]
    return [c for p in processes for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]


def test_the_same_trial_with_five_and_six_features_is_two_records(tmp_path):
    """A trial is (organ, model, feature set, index): the six-feature run of trial 0 is not a re-run of its
    five-feature twin; a record without a feature set is a five-feature one."""
    path = tmp_path / "mixed.jsonl"
    rows = [{"sweep_config": {}},
            {"organ": "kidney", "model": "estimated", "trial": 0},
            {"organ": "kidney", "model": "estimated", "features": "paper_chi", "trial": 0},
            {"organ": "kidney", "model": "estimated", "features": "paper", "trial": 0}]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    _, records = read_stream(path)
    assert [r.get("features") for r in records] == [None, "paper_chi"]


def test_a_sweep_of_two_feature_sets_pairs_their_trials_and_keeps_both_cells(tmp_path):
    """``--features paper paper_chi``: each start runs with both feature sets (same offsets), the table and the
    aggregates keep one cell per set; the paper's model with the sixth feature is refused before any run."""
    from usvs.analysis.sweep_cli import main

    assert main([*TINY_SWEEP, "--workers", "0", "--trials", "2", "--features", "paper", "paper_chi",
                 "--results", str(tmp_path)]) == 0
    payload = json.loads((tmp_path / "sweep.json").read_text())
    assert set(payload["aggregates"]["cells"]) == {"ellipsoid/boundary/paper", "ellipsoid/boundary/paper_chi"}
    by_set = {f: [r for r in payload["trials"] if r["features"] == f] for f in ("paper", "paper_chi")}
    assert [r["offset_position_mm"] for r in by_set["paper"]] == [r["offset_position_mm"] for r in by_set["paper_chi"]]
    with pytest.raises(SystemExit) as refused:
        main(["--models", "paper_exact", "--features", "paper_chi", "--results", str(tmp_path)])
    assert refused.value.code == 2


def test_dask_tasks_take_the_organs_in_turn_and_end_with_single_trials():
    from usvs.analysis.sweep_dask import dask_tasks

    specs = make_specs(_config(), ["ellipsoid", "kidney", "liver"], ["paper_exact", "boundary"], 7)  # 14 per organ
    tasks = dask_tasks(specs, 4, workers=2)  # batches of 4, 4, 4, 2 per organ
    assert sorted((s.organ, s.model, s.index) for t in tasks for s in t) == sorted(
        (s.organ, s.model, s.index) for s in specs)
    assert all(len({s.organ for s in t}) == 1 for t in tasks)
    assert [t[0].organ for t in tasks[:6]] == ["ellipsoid", "kidney", "liver"] * 2
    assert len(tasks) == 8 + 10 and all(len(t) == 1 for t in tasks[-10:])  # the last 4 batches: 4 + 2 + 2 + 2
    assert [len(t) for t in tasks[:8]] == [4] * 8 and tasks[-10][0].organ == "liver"
