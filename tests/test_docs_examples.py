"""The walk-through of docs/your_own_scene.md: its files in docs/examples/ load, build and agree with each other,
and the user-mesh claims it makes (non-UTF-8 text meshes, inconsistent winding) hold with the installed
dependencies."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import trimesh

import usvs
from usvs.geometry import pose_from_rotvec

EXAMPLES = Path(__file__).resolve().parent.parent / "docs" / "examples"
SCENE = EXAMPLES / "kidney_phantom.yaml"


def _module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"docs_examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def experiment():
    scene = usvs.load_scene(SCENE)
    return usvs.build_experiment(scene, SCENE)


def test_committed_mesh_is_what_the_generator_makes():
    made = _module("make_kidney_phantom").kidney_phantom()
    committed = trimesh.load(EXAMPLES / "kidney_phantom.stl", force="mesh")
    assert len(committed.faces) == len(made.faces) == 5120
    assert committed.is_watertight and committed.is_winding_consistent and committed.volume > 0
    # STL stores float32: compare the vertex sets at that precision.
    a = np.unique(np.round(committed.vertices, 4), axis=0)
    b = np.unique(np.round(made.vertices.astype(np.float32).astype(float), 4), axis=0)
    np.testing.assert_allclose(a, b, atol=2e-4)
    np.testing.assert_allclose(committed.volume, made.volume, rtol=1e-5)


def test_example_scene_builds_with_the_desired_section_in_view(experiment):
    scene = experiment.scene
    assert (scene.organ.type, scene.organ.scale, scene.servo.interaction) == ("mesh", 0.001, "boundary")
    np.testing.assert_allclose(experiment.mesh.extents, [0.0297, 0.024, 0.060], atol=2e-4)  # metres
    width_m, depth_m = scene.field_of_view_m
    contour = experiment.desired.contour
    assert np.all(np.abs(contour[:, 0]) < width_m / 2) and np.all((contour[:, 1] > 0) & (contour[:, 1] < depth_m))
    assert experiment.feature_set.names == ("xg", "yg", "alpha", "l1", "a")
    assert np.all(np.isfinite(experiment.s_star))
    # The figures docs/your_own_scene.md quotes for check_section.py.
    lines = _module("check_section").describe(SCENE)
    assert lines[1] == "desired section: x -15.1 .. 13.4 mm, depth 17.4 .. 64.5 mm; field of view 120 x 120 mm"


def test_scene_poses_are_the_ones_probe_pose_describes():
    helper = _module("probe_pose")
    scene = usvs.load_scene(SCENE)
    for pose, described in ((scene.desired.pose, helper.DESIRED), (scene.initial.pose, helper.INITIAL)):
        position, rotation_deg = helper.probe_pose(**described)
        assert list(pose.position_m) == position and list(pose.rotation_deg) == rotation_deg
    # The description itself: the face standoff_m from the centre, the plane offset_m from it.
    position, rotation_deg = helper.probe_pose(**helper.DESIRED)
    oMs = pose_from_rotvec(position, np.radians(rotation_deg))
    assert abs(oMs[:3, 2] @ oMs[:3, 3] - helper.DESIRED["offset_m"]) < 2e-4
    assert abs(-oMs[:3, 1] @ oMs[:3, 3] - helper.DESIRED["standoff_m"]) < 2e-4


def _mesh_obj(tmp_path: Path, name: str, mesh: trimesh.Trimesh, header: str) -> Path:
    text = header + trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False)
    path = tmp_path / name
    path.write_bytes(text.encode("latin-1"))
    return path


def test_a_latin1_obj_and_an_inconsistently_wound_mesh_load_through_the_scene(tmp_path):
    made = _module("make_kidney_phantom").kidney_phantom(subdivisions=2)
    latin1 = _mesh_obj(tmp_path, "latin1.obj", made, "# Niere, Größe in mm, © Labor\n")
    with pytest.raises(UnicodeDecodeError):
        latin1.read_bytes().decode("utf-8")
    faces = made.faces.copy()
    faces[::7] = faces[::7, ::-1]
    flipped = _mesh_obj(tmp_path, "flipped.obj", trimesh.Trimesh(made.vertices, faces, process=False), "")
    for path in (latin1, flipped):
        scene = usvs.load_scene(SCENE, {"organ.file": str(path)})
        mesh = usvs.build_experiment(scene, SCENE).mesh
        assert len(mesh.faces) == len(made.faces)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        np.testing.assert_allclose(mesh.volume, made.volume * 1e-9, rtol=1e-6)


def test_the_walk_through_quotes_the_example_scene_as_committed():
    doc = (EXAMPLES.parent / "your_own_scene.md").read_text()
    intro = "(examples/kidney_phantom.yaml), without its header comment:\n\n```yaml\n"
    quoted = doc.split(intro, 1)[1].split("```", 1)[0]
    lines = SCENE.read_text().splitlines()
    assert quoted.splitlines() == [line for i, line in enumerate(lines) if i == 0 or not line.startswith("#")]
