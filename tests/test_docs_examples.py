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
from usvs.geometry import inverse, pose_error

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
    np.testing.assert_allclose(committed.volume, made.volume, rtol=1e-5)  # float32 coordinates 0.8 m out


def test_example_scene_builds_with_the_desired_section_in_view(experiment):
    scene = experiment.scene
    organ = scene.organ
    assert (organ.type, organ.units, organ.origin, scene.servo.interaction) == ("mesh", "mm", "centroid", "boundary")
    np.testing.assert_allclose(experiment.mesh.extents, [0.0297, 0.024, 0.060], atol=2e-4)  # metres
    # the STL is in scanner coordinates, 0.8 m from its origin; {o} is at the centre of volume
    made = _module("make_kidney_phantom")
    assert np.linalg.norm(made.SCANNER_CENTRE_MM) > 700
    np.testing.assert_allclose(experiment.mesh.center_mass, 0.0, atol=1e-9)
    width_m, depth_m = scene.field_of_view_m
    contour = experiment.desired.contour
    assert np.all(np.abs(contour[:, 0]) < width_m / 2) and np.all((contour[:, 1] > 0) & (contour[:, 1] < depth_m))
    assert experiment.feature_set.names == ("xg", "yg", "alpha", "l1", "a")
    assert np.all(np.isfinite(experiment.s_star))
    # The figures docs/your_own_scene.md quotes for check_section.py.
    lines = _module("check_section").describe(SCENE)
    assert lines[1] == "desired section: x -14.0 .. 13.4 mm, depth 18.3 .. 65.7 mm; field of view 120 x 120 mm"


def test_scene_poses_are_what_the_walk_through_says(experiment):
    """Relative to the principal axes: looking down the long axis (−z of the organ, vertical in the world) with the
    image x axis towards the hilum (+x), the centre of volume imaged at (−offset_x, depth, −offset_z)."""
    scene = experiment.scene
    for pose, depth, offset in ((scene.desired.pose, 0.045, (0.0, 0.0, 0.004)),
                                (scene.initial.pose, 0.047, (0.005, 0.0, 0.001))):
        assert (pose.principal.view, pose.principal.image_x, pose.principal.depth_m) == ("+major", "-middle", depth)
        oMs = pose.matrix()
        centre_in_s = inverse(oMs)[:3, 3]  # the origin of {o}, the centre of volume, seen from the probe
        np.testing.assert_allclose(centre_in_s, [-offset[0], depth, -offset[2]], atol=1e-9)
        assert oMs[2, 1] < -0.75 and oMs[0, 0] > 0.75  # looking down, the image x axis towards the hilum (+x)
    position, angle = pose_error(scene.initial.pose.matrix(), scene.desired.pose.matrix())
    assert position == pytest.approx(0.0041, abs=1e-4) and np.degrees(angle) == pytest.approx(11.1, abs=0.1)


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
        np.testing.assert_allclose(mesh.volume, made.volume * 1e-9, rtol=1e-5)


def test_the_walk_through_quotes_the_example_scene_as_committed():
    doc = (EXAMPLES.parent / "your_own_scene.md").read_text()
    intro = "(examples/kidney_phantom.yaml), without its header comment:\n\n```yaml\n"
    quoted = doc.split(intro, 1)[1].split("```", 1)[0]
    lines = SCENE.read_text().splitlines()
    assert quoted.splitlines() == [line for i, line in enumerate(lines) if i == 0 or not line.startswith("#")]
