"""`python -m usvs.run` end to end on a tiny scene: exit codes, summary contract, recording, figure."""

import json
import subprocess
import sys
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
