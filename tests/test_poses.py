"""Poses a person can write (usvs.imaging.poses): look-at, principal frame, poses from it, suggested poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose, pose_error, pose_from_rotvec
from usvs.imaging.organs import ellipsoid_mesh
from usvs.imaging.poses import (
    PoseError,
    look_at,
    pose_from_principal,
    principal_axis,
    principal_frame,
    six_feature_condition,
    suggest_poses,
)
from usvs.imaging.section import leaves_field_of_view, section_loops
from usvs.resources import MODELS_DIR
from usvs.vision.feature_set import make_feature_set


def load(name: str) -> trimesh.Trimesh:
    return trimesh.load(MODELS_DIR / f"{name}.ply", force="mesh")


def to_probe(oMs: np.ndarray, point_o) -> np.ndarray:
    """A point (3,) of {o} in {s}."""
    return (inverse(oMs) @ np.append(point_o, 1.0))[:3]


def test_look_at_frame_and_image_coordinates(rng):
    for _ in range(20):
        face, view, side = rng.normal(size=3) * 0.05, rng.normal(size=3), rng.normal(size=3)
        oMs = look_at(face, view, side)
        R = oMs[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(oMs[:3, 3], face)
        depth = 0.04
        # a point straight ahead is imaged at (0, depth) in the image plane z = 0
        np.testing.assert_allclose(to_probe(oMs, face + depth * view / np.linalg.norm(view)), [0, depth, 0], atol=1e-12)
        # the image x direction points to +x and lies in the image plane
        p = to_probe(oMs, face + side)
        assert p[0] > 0 and abs(p[2]) < 1e-12


def test_look_at_refuses_degenerate_directions():
    with pytest.raises(PoseError, match="parallel"):
        look_at((0, 0, 0), (0, 1, 0), (0, 2, 0))
    with pytest.raises(PoseError, match="view_direction"):
        look_at((0, 0, 0), (0, 0, 0), (1, 0, 0))
    with pytest.raises(PoseError, match="unknown principal axis"):
        principal_axis(np.eye(3), "+longest")


def test_principal_frame_of_a_rotated_ellipsoid():
    R = Rotation.from_euler("xyz", [30, -20, 50], degrees=True).as_matrix()
    mesh = ellipsoid_mesh((0.01, 0.025, 0.04), 12).copy()  # a trimesh.Trimesh (an OrganMesh cannot change)
    mesh.apply_transform(make_pose(R, (0.1, -0.2, 0.05)))
    centre, axes = principal_frame(mesh)
    np.testing.assert_allclose(centre, (0.1, -0.2, 0.05), atol=1e-9)
    # largest first: the ellipsoid's z (4 cm), y (2.5 cm), x (1 cm) axes, up to sign
    np.testing.assert_allclose(np.abs(axes.T @ R[:, [2, 1, 0]]), np.eye(3), atol=1e-6)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    for k in range(2):  # symmetric: the sign rule falls back to "largest component positive"
        assert axes[np.argmax(np.abs(axes[:, k])), k] > 0


def slice_moments(mesh: trimesh.Trimesh, centre: np.ndarray, axis: np.ndarray) -> tuple[float, float, float]:
    """∫ t^j A(t) dt (j = 1, 2, 3) over planes normal to `axis` at t from `centre` (A: the section area by
    section_loops, holes negative): the solid's moments along the axis, by slicing instead of by its faces."""
    x = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(axis, x), axis])  # a rotation with z = axis
    span = np.ptp(np.asarray(mesh.vertices) @ axis)
    t = np.linspace(-span, span, 801)
    area = np.array([sum(s.area for s in section_loops(mesh, inverse(make_pose(R, centre + ti * axis)))) for ti in t])
    return tuple(float(np.trapezoid(t**j * area, t)) for j in (1, 2, 3))


def test_principal_frame_signs_follow_the_organ_and_move_with_it(rng):
    kidney = load("kidney_tiny")
    centre, axes = principal_frame(kidney)
    moments = np.array([slice_moments(kidney, centre, axes[:, k]) for k in range(3)])  # (axis, order)
    np.testing.assert_allclose(moments[:, 0], 0.0, atol=1e-4 * kidney.volume)  # centre of volume (0.1 mm)
    assert moments[0, 1] > moments[1, 1] > moments[2, 1]  # largest spread first
    assert moments[0, 2] > 0 and moments[1, 2] > 0  # towards the longer tail
    for _ in range(3):  # the frame is attached to the organ: a rigid motion moves it along, signs included
        T = pose_from_rotvec(rng.normal(size=3) * 0.1, Rotation.random(random_state=rng).as_rotvec())
        moved = kidney.copy()
        moved.apply_transform(T)
        c2, a2 = principal_frame(moved)
        np.testing.assert_allclose(c2, T[:3, :3] @ centre + T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(a2, T[:3, :3] @ axes, atol=1e-6)


def test_pose_from_principal_images_the_centre_at_the_given_depth():
    liver = load("liver_tiny")
    centre, axes = principal_frame(liver)
    oMs = pose_from_principal(liver, view="+middle", image_x="+major", depth_m=0.05)
    np.testing.assert_allclose(to_probe(oMs, centre), [0.0, 0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(oMs[:3, :3], axes[:, [0, 1, 2]], atol=1e-12)  # x major, y middle, z = minor
    flipped = pose_from_principal(liver, view="-minor", image_x="middle", depth_m=0.05)
    np.testing.assert_allclose(flipped[:3, 1], -axes[:, 2], atol=1e-12)
    # turned about the centre: it stays imaged at (0, depth), whatever the rotation
    for rotation in ((20, 0, 0), (0, 30, 0), (5, -10, 15)):
        turned = pose_from_principal(liver, depth_m=0.05, rotation_deg=rotation)
        np.testing.assert_allclose(to_probe(turned, centre), [0.0, 0.05, 0.0], atol=1e-12)
        R = Rotation.from_rotvec(rotation, degrees=True).as_matrix()
        np.testing.assert_allclose(turned[:3, :3], oMs[:3, :3] @ R, atol=1e-12)
    # then moved in the turned probe frame: the offset is where the centre is no longer
    moved = pose_from_principal(liver, depth_m=0.05, offset_m=(0.01, 0, 0.003), rotation_deg=(0, 0, 10))
    np.testing.assert_allclose(to_probe(moved, centre), [-0.01, 0.05, -0.003], atol=1e-12)
    with pytest.raises(PoseError, match="along the view axis"):
        pose_from_principal(liver, view="+major", image_x="-major")


@pytest.mark.parametrize("name", ["kidney_tiny", "liver_tiny"])
def test_suggest_poses_fit_the_image_and_are_well_conditioned(name, rng):
    mesh, fov = load(name), (0.12, 0.12)
    poses = suggest_poses(mesh, *fov)
    for oMs, sec in ((poses.desired, poses.desired_section), (poses.initial, poses.initial_section)):
        loops = section_loops(mesh, inverse(oMs))
        assert len(loops) == 1 and not leaves_field_of_view(loops[0], *fov)
        np.testing.assert_allclose(loops[0].contour, sec.contour)
    distance, angle = pose_error(poses.desired, poses.initial)
    delta = inverse(poses.desired) @ poses.initial  # Δ in {s*}: 15 mm and 15° (the angle is that of Δ)
    assert np.linalg.norm(delta[:3, 3]) == pytest.approx(0.015) and math.degrees(angle) == pytest.approx(15.0)
    assert distance > 0.0
    # the condition is that of the registered paper_chi rows, scaled to 1 mm and 1°
    chi = make_feature_set("paper_chi")
    L = chi.boundary_interaction(poses.desired_section.contour, poses.desired_section.normals)
    scaled = L / chi.scale[:, None] * np.array([1e-3] * 3 + [math.radians(1.0)] * 3)
    assert poses.condition == pytest.approx(np.linalg.cond(scaled))
    # better conditioned than typical cuts that fit the image as one loop
    others = []
    while len(others) < 15:
        oMs = poses.desired @ pose_from_rotvec(rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.4)
        loops = section_loops(mesh, inverse(oMs))
        if len(loops) == 1 and loops[0].area > 2e-4:
            others.append(six_feature_condition(loops[0]))
    assert poses.condition < np.median(others) and poses.condition < 100


def test_suggest_poses_refuses_an_organ_larger_than_the_image():
    big = load("kidney_tiny")
    big.apply_scale(3.0)
    with pytest.raises(PoseError, match="fits"):
        suggest_poses(big, 0.12, 0.12)


def test_suggest_poses_with_a_down_direction_look_within_50_degrees_of_it():
    mesh, fov = load("kidney_tiny"), (0.12, 0.12)
    for down in ((0.0, 0.0, -1.0), (0.0, 0.0, 2.0), (1.0, 0.0, 0.0)):
        unit = np.asarray(down) / np.linalg.norm(down)
        poses = suggest_poses(mesh, *fov, down=down)
        assert poses.desired[:3, 1] @ unit >= math.cos(math.radians(50.0))
        loops = section_loops(mesh, inverse(poses.desired))
        assert len(loops) == 1 and not leaves_field_of_view(loops[0], *fov)
    with pytest.raises(PoseError, match="down"):
        suggest_poses(mesh, *fov, down=(0.0, 0.0, 0.0))
