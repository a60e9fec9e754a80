"""Meshes as users have them (usvs.imaging.mesh_repair through the scene's organ options) and probe poses a
person can write (look_at, principal), with `python -m usvs.scene --suggest`. Every mesh is a real file in tmp_path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

import usvs
from usvs.geometry import inverse, pose_from_rotvec
from usvs.imaging.mesh_repair import edge_defects, is_closed, mesh_report, voxel_cells
from usvs.imaging.organs import OrganError, build_organ_mesh
from usvs.imaging.poses import pose_from_principal
from usvs.imaging.section import section_loops
from usvs.limits import BudgetError
from usvs.loop import summary
from usvs.resources import CT_LIKE_MESHES
from usvs.scene import Organ, Pose, SceneError, load_scene
from usvs.scene.cli import main as scene_main

#: A kidney-sized organ in scanner coordinates, mm: far from the file's origin, as a CT export is.
SCANNER_CENTRE_MM = np.array([-120.0, 250.0, -800.0])
HALF_EXTENTS_MM = np.array([15.0, 12.0, 28.0])


def asymmetric_blob(subdivisions: int = 3) -> trimesh.Trimesh:
    """A closed ellipsoid-like mesh (mm) with one end swollen and a dent, so no mirror plane: its centre of volume
    and its bounding-box centre differ."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = sphere.vertices * HALF_EXTENTS_MM
    v[:, :2] *= (1.0 + 0.2 * (v[:, 2] / HALF_EXTENTS_MM[2]))[:, None]
    v[:, 0] -= 4.0 * np.exp(-((v[:, 2] - 5.0) / 8.0) ** 2) * np.clip(v[:, 0] / HALF_EXTENTS_MM[0], 0.0, None)
    return trimesh.Trimesh(v, sphere.faces, process=False)


def organ(**fields) -> Organ:
    return Organ(pose=Pose(position_m=(0.45, 0.0, 0.2)), **fields)


@pytest.fixture
def scanner_mesh(tmp_path) -> tuple[Path, trimesh.Trimesh]:
    mesh = asymmetric_blob()
    mesh.apply_translation(SCANNER_CENTRE_MM)
    path = tmp_path / "kidney_scanner_mm.stl"
    mesh.export(path)
    return path, mesh


def test_a_mm_mesh_in_scanner_coordinates_is_placed_by_its_centre(scanner_mesh):
    path, made = scanner_mesh
    for origin, centre_mm in (("centroid", made.center_mass), ("bbox_centre", made.bounds.mean(axis=0))):
        mesh = build_organ_mesh(organ(type="mesh", file=path, units="mm", origin=origin))
        np.testing.assert_allclose(mesh.extents, made.extents * 1e-3, rtol=1e-6)
        np.testing.assert_allclose(mesh.volume, made.volume * 1e-9, rtol=1e-5)
        report = mesh_report(mesh)
        np.testing.assert_allclose(report.origin_shift_m, -centre_mm * 1e-3, atol=1e-6)
        assert (report.faces_loaded, report.faces_final, report.repair, report.origin) == (1280, 1280, "none", origin)
        now = mesh.center_mass if origin == "centroid" else mesh.bounds.mean(axis=0)
        np.testing.assert_allclose(now, 0.0, atol=1e-7)
    assert np.linalg.norm(made.center_mass - made.bounds.mean(axis=0)) > 0.5  # the two origins differ (mm)
    kept = build_organ_mesh(organ(type="mesh", file=path, scale=0.001))  # origin: file keeps the scanner frame
    np.testing.assert_allclose(kept.bounds.mean(axis=0), made.bounds.mean(axis=0) * 1e-3, atol=1e-6)


def organ_refusal(tmp_path: Path, **fields) -> SceneError:
    """The SceneError of a scene whose organ section has these fields (at the shipped scenes' place)."""
    path = tmp_path / "organ.yaml"
    path.write_text(yaml.safe_dump({
        "organ": {**{k: str(v) if isinstance(v, Path) else v for k, v in fields.items()},
                  "pose": {"position_m": [0.45, 0.0, 0.2]}},
        "desired": {"pose": THETA_U}, "initial": {"pose": THETA_U}, "servo": {"interaction": "boundary"}}))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(info.value).count("\n") == 0
    return info.value


@pytest.mark.parametrize(("fields", "field", "reason"), [
    ({"units": "mm", "scale": 0.01}, "organ.scale", "contradicts organ.units mm (scale 0.001): give units or scale"),
    ({"type": "heart", "units": "mm"}, "organ.units", "only for type 'mesh' (type 'heart' is in metres)"),
    ({"type": "ellipsoid", "semi_axes_m": [0.01, 0.02, 0.03], "origin": "centroid"}, "organ.origin",
     "only for type 'heart' or 'kidney'"),
    ({"repair": "voxel"}, "organ.repair_pitch_m", "required with organ.repair: voxel"),
    ({"repair": "fill", "repair_pitch_m": 0.001}, "organ.repair_pitch_m", "only with organ.repair: voxel"),
    ({"decimate_to": 2}, "organ.decimate_to", "must be >= 4 (got 2)"),
])
def test_mesh_options_that_contradict_or_do_not_belong_are_refused_naming_the_field(scanner_mesh, tmp_path, fields,
                                                                                     field, reason):
    path, _ = scanner_mesh
    section = {"type": "mesh", "file": path, **fields}
    if section["type"] != "mesh":
        del section["file"]
    err = organ_refusal(tmp_path, **section)
    assert err.field == field and reason in err.reason


def test_units_and_scale_say_the_same(scanner_mesh):
    path, _ = scanner_mesh
    assert organ(type="mesh", file=path, units="mm", scale=0.001).metres_per_unit == 0.001
    assert organ(type="mesh", file=path, units="cm").metres_per_unit == 0.01
    assert organ(type="mesh", file=path, scale=0.001).metres_per_unit == 0.001


def test_a_mesh_without_units_is_refused_by_the_scene_naming_units(scanner_mesh, tmp_path):
    path, _ = scanner_mesh
    scene = tmp_path / "scanner.yaml"
    scene.write_text(yaml.safe_dump({
        "organ": {"type": "mesh", "file": path.name, "units": "m", "origin": "centroid",
                  "pose": {"position_m": [0.45, 0.0, 0.2]}},
        "desired": {"pose": {"principal": {"depth_m": 0.05}}}, "initial": {"pose": {"principal": {"depth_m": 0.05}}},
        "servo": {"interaction": "boundary"}}))
    with pytest.raises(SceneError) as info:
        load_scene(scene)  # the principal poses need the mesh: its size is checked when the scene is validated
    assert info.value.field == "organ.units" and "measures 28.6 x 24.4 x 56 m" in info.value.reason


def open_blob(tmp_path: Path) -> tuple[Path, trimesh.Trimesh]:
    closed = asymmetric_blob()
    path = tmp_path / "one_hole.ply"
    trimesh.Trimesh(closed.vertices, closed.faces[1:], process=False).export(path)
    return path, closed


def test_an_open_mesh_with_one_hole_says_fill_and_fill_closes_it(tmp_path):
    path, closed = open_blob(tmp_path)
    with pytest.raises(OrganError, match=r"one_hole\.ply: the mesh is not closed \(3 open and 0 non-manifold edges\)"
                                         r".*organ.repair: fill closes it") as info:
        build_organ_mesh(organ(type="mesh", file=path, units="mm"))
    assert info.value.field == "file"
    mesh = build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="fill"))
    assert is_closed(mesh) and len(mesh.faces) == len(closed.faces) and mesh.volume > 0
    np.testing.assert_allclose(mesh.volume, closed.volume * 1e-9, rtol=1e-6)  # the triangle put back (float32 file)
    report = mesh_report(mesh)
    assert (report.closed_loaded, report.open_edges, report.repair) == (False, 3, "fill")
    assert report.volume_final_m3 > report.volume_loaded_m3  # the open mesh's volume lacks the hole's tetrahedron


def overlapping_spheres_with_a_fin(radius_mm: float, distance_mm: float) -> trimesh.Trimesh:
    """Two closed spheres overlapping (self-intersecting), plus a fin triangle on one edge (three faces on it):
    non-manifold, so that fill_holes cannot close it."""
    a = trimesh.creation.icosphere(subdivisions=3, radius=radius_mm)
    b = a.copy()
    b.apply_translation([distance_mm, 0.0, 0.0])
    both = trimesh.util.concatenate([a, b])
    i, j = a.faces[0][:2]
    tip = len(both.vertices)
    vertices = np.vstack([both.vertices, (a.vertices[i] + a.vertices[j]) / 2 + [0.0, 0.0, -5.0]])
    return trimesh.Trimesh(vertices, np.vstack([both.faces, [[i, j, tip]]]), process=False)


def union_volume(radius: float, distance: float) -> float:
    """Volume of two balls of the radius whose centres are `distance` apart (two balls minus the lens)."""
    lens = math.pi * (4 * radius + distance) * (2 * radius - distance) ** 2 / 12.0
    return 2 * 4.0 / 3.0 * math.pi * radius**3 - lens


def test_a_non_manifold_self_overlapping_mesh_says_voxel_and_voxel_closes_it(tmp_path):
    r, d = 10.0, 8.0  # mm
    path = tmp_path / "overlap.stl"
    overlapping_spheres_with_a_fin(r, d).export(path)
    with pytest.raises(OrganError, match=r"fill cannot close it, organ.repair: voxel with organ.repair_pitch_m: "
                                         r"(\S+) would") as info:
        build_organ_mesh(organ(type="mesh", file=path, units="mm"))
    suggested = float(info.value.args[0].split("repair_pitch_m: ")[1].split()[0])
    assert 0.0003 <= suggested <= 0.001  # about 40 voxels across the 20 mm of the smallest extent
    with pytest.raises(OrganError, match=r"fill cannot close the mesh .* use organ.repair: voxel"):
        build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="fill"))
    pitch = 0.0005
    mesh = build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="voxel", repair_pitch_m=pitch,
                                  origin="centroid"))
    assert is_closed(mesh) and edge_defects(mesh) == (0, 0) and mesh.body_count == 1
    exact = union_volume(r, d) * 1e-9
    # the surface voxels are counted in: the surface moves out by up to a pitch (half of one on average)
    area = 2 * 4 * math.pi * (r * 1e-3) ** 2
    assert exact < mesh.volume < exact + area * pitch
    # one loop through both balls at the centre of volume, as wide as the union (2r + d)
    loops = section_loops(mesh, inverse(pose_from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])))
    assert len(loops) == 1
    np.testing.assert_allclose(np.ptp(loops[0].contour[:, 0]), (2 * r + d) * 1e-3, atol=1.5 * pitch)
    report = mesh_report(mesh)
    assert (report.repair, report.repair_pitch_m, report.nonmanifold_edges > 0) == ("voxel", pitch, True)
    assert report.volume_change_pct == pytest.approx(100 * (mesh.volume / report.volume_loaded_m3 - 1))


def test_a_voxel_pitch_that_would_make_a_huge_grid_is_refused_before_allocating(tmp_path):
    path = tmp_path / "overlap.stl"
    overlapping_spheres_with_a_fin(10.0, 8.0).export(path)
    pitch = 1e-5  # a (2800 × 2000 × 2000)-voxel grid: 11 G cells
    with pytest.raises(BudgetError, match=r"voxels of the repair grid exceed the budget of 6.4e\+07 \(limits.voxels\); "
                                          r"raise it or use a coarser organ.repair_pitch_m") as info:
        build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="voxel", repair_pitch_m=pitch))
    assert info.value.field == "organ.repair_pitch_m" and info.value.needed == voxel_cells((0.028, 0.02, 0.02), pitch)
    with pytest.raises(BudgetError):  # a lowered budget in the call refuses the pitch above
        build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="voxel", repair_pitch_m=0.0005),
                         max_voxels=10_000)
    # the faces the voxel repair makes (about 20 000 here, from a 2561-face file) are blamed on its pitch
    with pytest.raises(BudgetError, match="coarser organ.repair_pitch_m or an organ.decimate_to") as info:
        build_organ_mesh(organ(type="mesh", file=path, units="mm", repair="voxel", repair_pitch_m=0.0005),
                         max_faces=5000)
    assert info.value.field == "organ.repair_pitch_m" and info.value.needed > 5000


def test_decimate_to_reduces_the_faces_and_keeps_the_volume(scanner_mesh):
    path, made = scanner_mesh
    mesh = build_organ_mesh(organ(type="mesh", file=path, units="mm", origin="centroid", decimate_to=400))
    assert 300 <= len(mesh.faces) <= 400 and is_closed(mesh) and mesh.volume > 0
    assert mesh.volume == pytest.approx(made.volume * 1e-9, rel=0.03)
    report = mesh_report(mesh)
    assert (report.faces_loaded, report.faces_final, report.decimate_to) == (1280, len(mesh.faces), 400)
    assert abs(report.volume_change_pct) < 3.0
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-7)  # the origin is taken after the decimation
    assert report.smoothing_iterations == 0  # a smooth mesh decimates as it is
    shipped = build_organ_mesh(organ(type="kidney_tiny", decimate_to=10**6))  # a budget above the faces: as is
    assert len(shipped.faces) == len(trimesh.load(CT_LIKE_MESHES["kidney_tiny"], force="mesh").faces)


def test_a_staircase_segmentation_is_smoothed_lightly_before_it_is_decimated():
    """Plain quadric decimation pinches the terraces of a voxelised segmentation open; 3 Taubin iterations first
    keep it closed (the shipped CT-like kidney, 23 508 faces, 1.2 × 1.2 × 2 mm voxels)."""
    loaded = trimesh.load(CT_LIKE_MESHES["kidney"], force="mesh")
    plain = loaded.simplify_quadric_decimation(face_count=8000)
    plain.merge_vertices()
    assert not is_closed(plain)
    mesh = build_organ_mesh(organ(type="kidney", decimate_to=8000))
    assert is_closed(mesh) and len(mesh.faces) <= 8000 and mesh.body_count == 1
    assert mesh.volume == pytest.approx(loaded.volume, rel=0.005)
    report = mesh_report(mesh)
    assert (report.faces_loaded, report.smoothing_iterations, report.origin) == (23508, 3, "file")


# ---------------------------------------------------------------------------------------------
# Probe poses: look_at and principal forms beside θu


def scene_with(tmp_path: Path, desired: dict, initial: dict, organ_section: dict | None = None,
               name: str = "poses.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({
        "organ": organ_section or {"type": "ellipsoid", "semi_axes_m": [0.01, 0.025, 0.04], "resolution_m": 0.004,
                                   "pose": {"position_m": [0.45, 0.0, 0.2]}},
        "desired": {"pose": desired}, "initial": {"pose": initial}, "servo": {"interaction": "boundary"},
        "duration_s": 0.2}))
    return path


THETA_U = {"position_m": [-0.0063, -0.0075, 0.0414], "rotation_deg": [-67.0, 24.4, -34.8]}


def test_a_look_at_pose_equals_the_theta_u_pose_it_describes(tmp_path):
    oMs = pose_from_rotvec(THETA_U["position_m"], np.radians(THETA_U["rotation_deg"]))
    looking = {"look_at": {"face_position_m": oMs[:3, 3].tolist(), "view_direction": (3.0 * oMs[:3, 1]).tolist(),
                           "image_x_direction": (oMs[:3, 0] + 0.4 * oMs[:3, 1]).tolist()}}  # any length, not ⟂
    scene = load_scene(scene_with(tmp_path, looking, THETA_U))
    np.testing.assert_allclose(scene.desired.pose.matrix(), oMs, atol=1e-12)
    np.testing.assert_allclose(scene.initial.pose.matrix(), oMs, atol=1e-12)
    assert (scene.desired.pose.form, scene.initial.pose.form) == ("look_at", "position_m")


DOWN = {"face_position_m": [0, 0, 0], "view_direction": [0, 1, 0], "image_x_direction": [1, 0, 0]}


@pytest.mark.parametrize(("desired", "field", "reason"), [
    ({**THETA_U, "look_at": DOWN}, "desired.pose.look_at",
     "give one form of the pose, not both position_m and look_at"),
    ({"rotation_deg": [0, 10, 0], "principal": {"depth_m": 0.05}}, "desired.pose.rotation_deg",
     "belongs to the θu form (position_m, rotation_deg), not to principal"),
    ({"look_at": DOWN, "principal": {"depth_m": 0.05}}, "desired.pose.principal", "not both look_at and principal"),
    ({"look_at": {"face_position_m": [0, 0, 0], "view_direction": [0, 1, 0], "image_x_direction": [0, 2, 0]}},
     "desired.pose.look_at.image_x_direction", "parallel to view_direction"),
    ({"look_at": {"face_position_m": [0, 0, 0], "view_direction": [0, 0, 0], "image_x_direction": [1, 0, 0]}},
     "desired.pose.look_at.view_direction", "non-zero"),
    ({"principal": {"view": "+major", "image_x": "-major", "depth_m": 0.05}}, "desired.pose.principal.image_x",
     "another principal axis than view"),
    ({}, "desired.pose.position_m", "required: give position_m (and rotation_deg), look_at or principal"),
])
def test_a_pose_in_two_forms_or_none_is_refused_naming_the_field(tmp_path, desired, field, reason):
    with pytest.raises(SceneError) as info:
        load_scene(scene_with(tmp_path, desired, THETA_U))
    assert info.value.field == field and reason in info.value.reason
    assert str(info.value).count("\n") == 0


def test_a_principal_pose_is_relative_to_the_organ_centre_and_axes(tmp_path, scanner_mesh):
    mesh_path, _ = scanner_mesh
    organ_section = {"type": "mesh", "file": str(mesh_path), "units": "mm", "origin": "bbox_centre",
                     "pose": {"position_m": [0.45, 0.0, 0.2]}}
    principal = {"view": "+middle", "image_x": "+major", "depth_m": 0.045, "offset_m": [0.0, 0.0, 0.003],
                 "rotation_deg": [10.0, 0.0, 0.0]}
    scene = load_scene(scene_with(tmp_path, {"principal": principal}, {"principal": {"depth_m": 0.05}}, organ_section))
    mesh = build_organ_mesh(scene.organ)
    expected = pose_from_principal(mesh, **principal)
    np.testing.assert_allclose(scene.desired.pose.matrix(), expected, atol=1e-12)
    # without the offset, the centre of volume is imaged at (0, depth) in the image plane
    centred = scene.initial.pose.matrix()
    np.testing.assert_allclose((inverse(centred) @ np.append(mesh.center_mass, 1.0))[:3], [0.0, 0.05, 0.0],
                               atol=1e-12)
    exp = usvs.build_experiment(scene, mesh_path.with_suffix(".yaml"))
    assert np.all(np.isfinite(exp.s_star))
    # the resolved scene a summary records (scene_resolved) reads back to the same poses
    again = scene_with(tmp_path, {}, {}, name="again.yaml")
    again.write_text(yaml.safe_dump(scene.model_dump(mode="json")))
    reread = load_scene(again)
    for pose, same in ((scene.desired.pose, reread.desired.pose), (scene.initial.pose, reread.initial.pose)):
        np.testing.assert_array_equal(pose.matrix(), same.matrix())


# ---------------------------------------------------------------------------------------------
# python -m usvs.scene --suggest


def test_suggest_on_a_tiny_ct_like_mesh_gives_poses_whose_scene_builds_and_images(tmp_path, capsys):
    assert scene_main(["--suggest", str(CT_LIKE_MESHES["kidney_tiny"])]) == 0
    text = capsys.readouterr().out
    assert text.startswith("# python -m usvs.scene --suggest")
    pasted = yaml.safe_load(text)
    assert pasted["organ"]["origin"] == "centroid" and set(pasted["desired"]["pose"]) == {"look_at"}
    path = tmp_path / "suggested.yaml"
    path.write_text(yaml.safe_dump({**pasted, "servo": {"interaction": "boundary"}, "duration_s": 0.08,
                                    "record": {"enabled": False, "figure": False}}))
    scene = load_scene(path)
    # the probe above the organ (world-aligned here): the view within 50° of the world's −z
    assert scene.desired.pose.matrix()[2, 1] <= -math.cos(math.radians(50.0))
    exp = usvs.build_experiment(scene, path)
    result = usvs.run_loop(exp)
    assert np.all(np.isfinite(result.frames[0].s))  # the first frame, at the initial pose, has a section
    payload = summary(exp, result)
    block = payload["organ_mesh"]
    assert (block["repair"], block["origin"], block["faces_loaded"]) == ("none", "centroid", len(exp.mesh.faces))
    assert block["volume_change_pct"] == 0.0
    shipped = trimesh.load(CT_LIKE_MESHES["kidney_tiny"], force="mesh")
    np.testing.assert_allclose(block["origin_shift_m"], -shipped.center_mass, atol=1e-9)


def test_suggest_refuses_bad_input_with_one_line(tmp_path, capsys, scanner_mesh):
    mesh_path, _ = scanner_mesh
    assert scene_main(["--suggest", str(mesh_path)]) == 2  # in mm, read as metres: 30 m long
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "organ.units" in err and "--units" in err
    assert scene_main(["--suggest", str(tmp_path / "missing.stl")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "organ.file" in err and "missing.stl" in err


def test_suggest_on_a_scene_keeps_its_organ_and_gives_poses_it_builds_with(capsys):
    assert scene_main(["--suggest", "tiny/ellipsoid_short"]) == 0
    pasted = yaml.safe_load(capsys.readouterr().out)
    assert set(pasted) == {"desired", "initial"}  # the scene's own organ, probe and arm
    overrides = {"desired.pose": pasted["desired"]["pose"], "initial.pose": pasted["initial"]["pose"],
                 "servo.interaction": "boundary"}
    scene = load_scene("tiny/ellipsoid_short", overrides)
    exp = usvs.build_experiment(scene, "tiny/ellipsoid_short")
    width_m, depth_m = scene.field_of_view_m
    contour = exp.desired.contour
    assert np.all(np.abs(contour[:, 0]) < width_m / 2 - 0.004) and np.all(contour[:, 1] > 0.004)
