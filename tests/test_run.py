"""`python -m usvs.run` end to end on a tiny scene: exit codes, summary contract, recording, figure."""

import hashlib
import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from test_loop import CONTRACT_KEYS

ROOT = Path(__file__).resolve().parent.parent
from usvs.resources import SCENES_DIR  # noqa: E402

TINY = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"


def usvs_run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "usvs.run", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_tiny_scene_end_to_end(tmp_path):
    out = tmp_path / "run"
    proc = usvs_run(TINY, "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert CONTRACT_KEYS <= summary.keys()
    assert summary["status"] in ("converged", "timeout", "target_lost", "error")
    assert summary["scene"] == "ellipsoid_short"
    assert summary["frames"] >= 2 and summary["error_norm_final"] < summary["error_norm_initial"]

    # The recording reads back with Rerun and holds one probe pose per frame on the sim_time timeline.
    reader = rr.chunk.RrdReader(out / "recording.rrd")
    assert reader.recordings() and reader.blueprints()
    rows = 0
    entities = set()
    for chunk in reader.stream():
        entities.add(str(chunk.entity_path))
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == "/errors/norm" and "sim_time" in batch.schema.names:
            rows += batch.num_rows
    assert {"/world/probe", "/world/organ/mesh", "/image_plane/contour", "/servo/interaction_error"} <= entities
    assert rows == summary["frames"]

    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_record_writes_only_the_summary(tmp_path):
    proc = usvs_run(TINY, "--out", tmp_path, "--no-record", "--quiet", "--duration", "0.2")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert json.loads((tmp_path / "summary.json").read_text())["sim_time_s"] <= 0.2 + 1e-9


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--duration", "-1"], "--duration"),
        (["--duration", "nan"], "--duration"),
        (["--seed", "x"], "--seed"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, expected, tmp_path):
    proc = usvs_run(TINY, "--out", tmp_path, *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert not (tmp_path / "summary.json").exists()


def test_bad_scene_file_exits_2_naming_file_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.read_text().replace("gain: 3.0", "gain: -3.0"))
    proc = usvs_run(bad, "--out", tmp_path / "out")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert str(bad) in proc.stderr and "servo.gain" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_desired_pose_missing_the_organ_is_a_scene_error(tmp_path):
    bad = tmp_path / "miss.yaml"
    text = TINY.read_text().replace("position_m: [-0.0063, -0.0075, 0.0414]", "position_m: [0.3, 0.3, 0.3]")
    assert text != TINY.read_text()
    bad.write_text(text)
    proc = usvs_run(bad, "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert "desired.pose" in proc.stderr and str(bad) in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "summary.json").exists()


def test_non_watertight_mesh_exits_2_naming_the_file(tmp_path):
    import trimesh

    box = trimesh.creation.box((0.02, 0.02, 0.02))
    box.update_faces(np.arange(len(box.faces)) != 0)  # drop one face: the mesh is open
    mesh_file = tmp_path / "open.stl"
    box.export(mesh_file)
    text = TINY.read_text()
    start, end = text.index("organ:"), text.index("initial:")
    organ = "organ:\n  type: mesh\n  file: open.stl\n  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0, 0, 0]}\n"
    bad = tmp_path / "open.yaml"
    bad.write_text(text[:start] + organ + text[end:])
    proc = usvs_run(bad, "--out", tmp_path / "out", "--set", "servo.interaction=boundary")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "organ.file" in lines[0] and "open.stl" in lines[0]
    assert "watertight" in lines[0]
    assert not (tmp_path / "out" / "summary.json").exists()


def test_summary_records_what_produced_the_run(tmp_path):
    out = tmp_path / "run"
    proc = usvs_run(TINY, "--out", out, "--no-record", "--duration", "0.4", "--seed", "3", "--set", "servo.gain=2.5")
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr  # no progress bar when stderr is not a terminal
    s = json.loads((out / "summary.json").read_text())
    assert s["overrides"] == {"servo.gain": 2.5, "seed": 3, "duration_s": 0.4}
    assert s["seed"] == 3 and s["duration_s"] == 0.4 and s["sim_time_s"] <= 0.4 + 1e-9
    resolved = s["scene_resolved"]
    assert resolved["servo"]["gain"] == 2.5 and resolved["seed"] == 3 and resolved["duration_s"] == 0.4
    assert resolved["name"] == "ellipsoid_short"
    assert resolved["organ"]["semi_axes_m"] == [0.01, 0.025, 0.04]  # the file's own values, resolved
    assert s["scene_file"] == str(TINY.resolve())
    assert s["scene_sha256"] == hashlib.sha256(TINY.read_bytes()).hexdigest()
    prov = s["provenance"]
    assert "-m usvs.run" in prov["command"] and "servo.gain=2.5" in prov["command"]
    for name in ("mujoco", "mink", "numpy", "trimesh", "rerun-sdk", "usvs"):
        assert prov["versions"][name] == metadata.version(name)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:  # run from this checkout
        assert prov["git"]["commit"] == head.stdout.strip() and isinstance(prov["git"]["dirty"], bool)
    timings = s["timings"]
    stages = {"startup_s", "scene_s", "imports_s", "build_s", "loop_s", "recording_s", "figure_s", "total_s"}
    assert stages <= timings.keys()
    assert timings["recording_s"] is None and timings["figure_s"] is None  # --no-record
    assert timings["total_s"] == s["wall_time_s"]
    assert sum(v for k, v in timings.items() if k in stages - {"total_s"} and v is not None) <= timings["total_s"]
    before_loop = sum(timings[k] for k in ("startup_s", "scene_s", "imports_s", "build_s"))
    assert before_loop < timings["first_frame_s"] < before_loop + timings["loop_s"]  # a moment inside the loop
    assert 0 < s["loop_wall_time_s"] <= timings["loop_s"] <= s["wall_time_s"]
    assert s["outputs"] == ["summary.json"]


def test_quiet_prints_one_line_with_status_ratio_and_folder(tmp_path):
    out = tmp_path / "run"
    proc = usvs_run(TINY, "--out", out, "--no-record", "--quiet")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    ratio = s["error_norm_final"] / s["error_norm_initial"]
    assert lines[0].startswith(f"{s['status']}: error norm ") and f"(ratio {ratio:.2g})" in lines[0]
    assert lines[0].endswith(f"; outputs in {out}/")
    assert "\r" not in proc.stderr


def test_final_line_names_the_first_warning_worst_first():
    from usvs.run import final_line

    payload = {"status": "converged", "message": "converged at t = 1 s", "error_norm_initial": 10.0,
               "error_norm_final": 0.5, "speed_limit_violations": 0, "joint_limit_violations": 3,
               "twist_tracking_error": {"linear": {"median": 1.09}, "angular": {"median": 0.05}}}
    line = final_line(payload, Path("runs/x/1"))
    assert line == ("converged: error norm 10 → 0.5 (ratio 0.05); warning: 3 joint limit violation(s) (+1 more); "
                    "outputs in runs/x/1/")
    payload.update(joint_limit_violations=0)
    assert "warning: linear twist tracking error 109% (median);" in final_line(payload, Path("o"))
    payload.update(status="error", message="protective stop: probe speed 0.07 m/s > 0.05 m/s at t = 2 s")
    assert "warning: protective stop: probe speed" in final_line(payload, Path("o"))
    payload.update(status="converged", twist_tracking_error={})
    assert "; no warnings;" in final_line(payload, Path("o"))


def test_final_line_gives_the_last_images_and_the_true_error_when_they_differ_from_the_one_stopped_on():
    """A filtered B-mode run converges on its filtered error: the line also says what the last image measured
    and what the true sections give (ground truth), so "converged" is read with them; a geometric run's three
    agree and the line stays short."""
    from usvs.run import final_line

    payload = {"status": "converged", "error_norm_initial": 6.42, "error_norm_final": 0.313,
               "error_norm_final_measured": 1.03, "error_norm_final_true": 2.86}
    assert final_line(payload, Path("o")).startswith(
        "converged: error norm 6.42 → 0.313 (ratio 0.049), last image 1.03, true sections' 2.86; ")
    payload.update(error_norm_final_measured=0.313, error_norm_final_true=0.313)
    assert final_line(payload, Path("o")).startswith("converged: error norm 6.42 → 0.313 (ratio 0.049); ")


BUGGY_RUN = """
import sys
from usvs.vision.feature_set import FEATURE_SETS, PaperFeatures

class Buggy(PaperFeatures):
    calls = 0

    def features(self, M):
        type(self).calls += 1
        if type(self).calls > {calls}:
            raise ZeroDivisionError("a planted bug")
        return PaperFeatures.features(M)

FEATURE_SETS.register("buggy", Buggy)
from usvs.run import run
sys.exit(run(sys.argv[1:]))
"""


@pytest.mark.parametrize("calls, where", [(0, "build"), (1, "frame 0"), (8, "loop")])
def test_a_bug_exits_1_with_the_traceback_and_an_error_summary(tmp_path, calls, where):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", BUGGY_RUN.format(calls=calls), str(TINY), "--out", str(out),
                           "--quiet", "--set", "servo.features=buggy"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" in proc.stderr and "a planted bug" in proc.stderr.strip().splitlines()[-1]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "error" and "ZeroDivisionError" in s["message"]
    assert s["exception"]["type"] == "ZeroDivisionError"
    if where == "build":
        assert s["frames"] == 0 and "build_experiment" in proc.stderr
    elif where == "frame 0":  # s* took the first call; the first frame's features raise before its record exists
        assert s["frames"] == 0 and s["status_frame"] == 0 and "at frame 0" in s["loop_message"]
    else:  # raised inside the loop (captured into the result by the loop, or raised through it)
        assert "usvs/sim/step.py" in proc.stderr
    assert proc.stdout.startswith("error:")
