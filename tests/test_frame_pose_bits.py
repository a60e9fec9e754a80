"""The per-frame pose helpers, rewritten for speed (issue #15), against their former versions bit for bit: the
inverse of a rigid pose, the SE(3) logarithm divided by a duration, the measured twist (with and without the
caller's inverse) and the site poses read from MuJoCo. Performance changes no float."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_world import ORGAN_CENTRE, small_organ

from usvs.geometry import (
    _SMALL_ANGLE,
    _is_rotation,
    _quat_xyzw_from_rows,
    _rotvec_from_quat,
    _scipy_rotation,
    inverse,
    pose_from_rotvec,
    twist_log,
)
from usvs.sim.robot import measured_twist
from usvs.sim.world import _site_pose, build_world, probe_and_flange_poses, set_joint_positions


def former_inverse(T: np.ndarray) -> np.ndarray:
    """`usvs.geometry.inverse` before issue #15's rewrite (nested lists in and out)."""
    (r00, r01, r02, t0), (r10, r11, r12, t1), (r20, r21, r22, t2), _ = np.asarray(T, dtype=float).tolist()
    return np.array(
        [
            [r00, r10, r20, -(r00 * t0 + r10 * t1 + r20 * t2)],
            [r01, r11, r21, -(r01 * t0 + r11 * t1 + r21 * t2)],
            [r02, r12, r22, -(r02 * t0 + r12 * t1 + r22 * t2)],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def former_twist_log(T: np.ndarray) -> np.ndarray:
    """`usvs.geometry.twist_log` before issue #15 (nested lists in, no duration)."""
    T = np.asarray(T, dtype=float)
    (r00, r01, r02, t0), (r10, r11, r12, t1), (r20, r21, r22, t2), _ = T.tolist()
    rows = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
    if _is_rotation(rows):
        wx, wy, wz = _rotvec_from_quat(*_quat_xyzw_from_rows(rows))
    else:
        wx, wy, wz = _scipy_rotation().from_matrix(T[:3, :3]).as_rotvec().tolist()
    theta2 = wx * wx + wy * wy + wz * wz
    if theta2 < _SMALL_ANGLE * _SMALL_ANGLE:
        D = 1.0 / 12.0 + theta2 / 720.0
    else:
        half = 0.5 * math.sqrt(theta2)
        D = (1.0 - half / math.tan(half)) / theta2
    cx, cy, cz = wy * t2 - wz * t1, wz * t0 - wx * t2, wx * t1 - wy * t0
    wt = wx * t0 + wy * t1 + wz * t2
    return np.array([t0 - 0.5 * cx + D * (wx * wt - theta2 * t0), t1 - 0.5 * cy + D * (wy * wt - theta2 * t1),
                     t2 - 0.5 * cz + D * (wz * wt - theta2 * t2), wx, wy, wz])


def former_measured_twist(wMs_prev: np.ndarray, wMs: np.ndarray, dt: float) -> np.ndarray:
    """`usvs.sim.robot.measured_twist` before issue #15: numpy's division of the logarithm by dt."""
    return former_twist_log(former_inverse(wMs_prev) @ wMs) / dt


def former_site_pose(data, site_id: int) -> np.ndarray:
    """`usvs.sim.world._site_pose` before issue #15 (nested lists)."""
    (r00, r01, r02, r10, r11, r12, r20, r21, r22), (t0, t1, t2) = \
        data.site_xmat[site_id].tolist(), data.site_xpos[site_id].tolist()
    return np.array([[r00, r01, r02, t0], [r10, r11, r12, t1], [r20, r21, r22, t2], [0.0, 0.0, 0.0, 1.0]])


def assert_same_bits(new: np.ndarray, old: np.ndarray) -> None:
    """Same shape, dtype and bytes (NaN payloads and the sign of zero included)."""
    assert new.shape == old.shape and new.dtype == old.dtype and new.flags.c_contiguous
    assert new.tobytes() == old.tobytes()


def random_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Rigid poses of every angle (a few near 0 and near π, where the logarithm switches form), general 4x4
    matrices (not rotations: the scipy fallback) and poses holding -0.0, inf and NaN."""
    poses = []
    for k in range(n):
        angle = (1e-5, 1e-3, np.pi - 1e-7, np.pi, rng.uniform(0.0, np.pi))[k % 5] * rng.uniform(0.5, 1.0)
        axis = rng.normal(size=3)
        poses.append(pose_from_rotvec(rng.normal(scale=0.3, size=3), angle * axis / np.linalg.norm(axis)))
    poses += [rng.normal(size=(4, 4)) for _ in range(n // 10)]
    odd = np.eye(4)
    odd[:3, 3] = [-0.0, np.inf, np.nan]
    return poses + [odd, -odd]


def test_inverse_equals_its_former_version_bit_for_bit():
    rng = np.random.default_rng(15)
    for T in random_poses(rng, 2000):
        assert_same_bits(inverse(T), former_inverse(T))
    for bad in (np.eye(4)[:3], np.eye(4).ravel(), np.zeros((2, 8))):  # no poses: refused, as before
        with pytest.raises((ValueError, TypeError)):
            former_inverse(bad)
        with pytest.raises(ValueError):
            inverse(bad)


def test_twist_log_over_a_duration_equals_numpy_division_bit_for_bit():
    rng = np.random.default_rng(16)
    for T in random_poses(rng, 2000)[:-2]:  # (the non-finite poses have no logarithm: scipy raises)
        if np.linalg.det(T[:3, :3]) <= 0.0:
            continue
        assert_same_bits(twist_log(T), former_twist_log(T))
        for dt in (1.0, 0.04, 1.0 / 25.0, 0.002, rng.uniform(1e-4, 1.0)):
            assert_same_bits(twist_log(T, dt), former_twist_log(T) / dt)
    for bad in (np.eye(4)[:3], np.eye(4).ravel(), np.zeros((2, 8))):
        with pytest.raises(ValueError):
            twist_log(bad)


def test_measured_twist_equals_its_former_version_bit_for_bit():
    rng = np.random.default_rng(17)
    dt = 1.0 / 25.0
    for _ in range(2000):
        wMs_prev = pose_from_rotvec(rng.normal(scale=0.3, size=3), rng.normal(size=3))
        step = pose_from_rotvec(rng.normal(scale=0.01, size=3), rng.normal(scale=(0.02, 1e-5)[_ % 2], size=3))
        wMs = wMs_prev @ step
        old = former_measured_twist(wMs_prev, wMs, dt)
        assert_same_bits(measured_twist(wMs_prev, wMs, dt), old)
        assert_same_bits(measured_twist(wMs_prev, wMs, dt, sMw_prev=inverse(wMs_prev)), old)


def test_site_poses_equal_their_former_version_bit_for_bit():
    world = build_world(small_organ(), pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3]))
    rng = np.random.default_rng(18)
    lower, upper = world.joint_limits.T
    for _ in range(300):
        set_joint_positions(world, rng.uniform(lower, upper))
        wMs, wMe = probe_and_flange_poses(world)
        assert_same_bits(wMs, former_site_pose(world.data, world.probe_site_id))
        assert_same_bits(wMe, former_site_pose(world.data, world.flange_site_id))
        assert_same_bits(_site_pose(world.data, world.control_site_id),
                         former_site_pose(world.data, world.control_site_id))
