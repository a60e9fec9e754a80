import itertools

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from usvs.geometry import (
    hat,
    inverse,
    make_pose,
    matrix_from_quat_wxyz,
    pose_error,
    pose_from_rotvec,
    quat_wxyz_from_matrix,
    quat_xyzw_from_matrix,
    twist_exp,
    twist_log,
)


def test_exp_log_roundtrip_and_small_angle(rng):
    for scale in (1e-12, 1e-4, 0.5, 3.0):  # rotation angles up to 3 rad (< π: the log is unique)
        v = rng.normal(size=6)
        v[3:] *= scale / np.linalg.norm(v[3:])
        np.testing.assert_allclose(twist_log(twist_exp(v)), v, atol=1e-12 + 1e-9 * scale)


def test_exp_matches_integrated_body_twist(rng):
    """oMs(t+dt) = oMs(t)·exp(v dt): integrating a constant body twist in many small steps agrees."""
    v = rng.normal(size=6)
    T = np.eye(4)
    for _ in range(10000):
        dT = np.eye(4)
        dT[:3, :3] += np.array([[0, -v[5], v[4]], [v[5], 0, -v[3]], [-v[4], v[3], 0]]) * 1e-4
        dT[:3, 3] = v[:3] * 1e-4
        U, _, Vt = np.linalg.svd(dT[:3, :3])
        dT[:3, :3] = U @ Vt
        T = T @ dT
    np.testing.assert_allclose(T, twist_exp(v), atol=1e-3)


def test_inverse_and_pose_error(rng):
    T = pose_from_rotvec(rng.normal(size=3), rng.normal(size=3))
    np.testing.assert_allclose(T @ inverse(T), np.eye(4), atol=1e-12)
    d, a = pose_error(T, T @ make_pose(Rotation.from_rotvec([0, 0, 0.3]).as_matrix(), [0.1, 0, 0]))
    assert abs(d - 0.1) < 1e-12 and abs(a - 0.3) < 1e-12


def test_quaternion_orders():
    R = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    wxyz = quat_wxyz_from_matrix(R)
    xyzw = quat_xyzw_from_matrix(R)
    np.testing.assert_allclose(wxyz, np.r_[xyzw[3], xyzw[:3]])
    np.testing.assert_allclose(matrix_from_quat_wxyz(wxyz), R, atol=1e-12)


# ---------------------------------------------------------------------- closed forms against scipy / expm
def _twist_matrix(v):
    X = np.zeros((4, 4))
    X[:3, :3] = hat(v[3:])
    X[:3, 3] = v[:3]
    return X


ANGLES = (0.0, 1e-12, 1e-9, 3e-8, 1e-6, 1e-4, 9.99e-4, 1.001e-3, 0.1, 1.0, 2.5, np.pi - 1e-6, np.pi, 4.0, 10.0)


def test_exp_matches_matrix_exponential_at_every_scale(rng):
    """Including 1e-9…1e-6 rad, where (1 − cos θ)/θ² cancels catastrophically unless written as a half angle."""
    for theta in ANGLES:
        for _ in range(20):
            v = rng.normal(size=6)
            w = rng.normal(size=3)
            v[3:] = theta * w / np.linalg.norm(w)
            np.testing.assert_allclose(twist_exp(v), expm(_twist_matrix(v)), rtol=0, atol=2e-14 * (1 + theta))


def test_hat_is_the_cross_product(rng):
    w, u = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(hat(w) @ u, np.cross(w, u), atol=1e-15)
    np.testing.assert_allclose(hat(list(w)), -hat(w).T)


def _rotations(rng):
    """Random rotations, and the hard cases: tiny angles, angles at and near π, axis-aligned quarter and half
    turns and signed permutation matrices (ties in Shepperd's choice of the largest diagonal term)."""
    out = [Rotation.random(random_state=rng).as_matrix() for _ in range(200)]
    for _ in range(30):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        out += [Rotation.from_rotvec(u * a).as_matrix() for a in (1e-10, 1e-5, np.pi - 1e-7, np.pi)]
    for axis in np.eye(3):
        out += [Rotation.from_rotvec(axis * a).as_matrix() for a in (np.pi / 2, -np.pi / 2, np.pi)]
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[range(3), perm] = signs
            if np.linalg.det(P) > 0:
                out.append(P)
    return out


def test_quaternions_equal_scipys_including_the_sign(rng):
    for R in _rotations(rng):
        xyzw = Rotation.from_matrix(R).as_quat()
        np.testing.assert_allclose(quat_xyzw_from_matrix(R), xyzw, atol=1e-15)
        np.testing.assert_allclose(quat_wxyz_from_matrix(R), np.r_[xyzw[3], xyzw[:3]], atol=1e-15)
        q = 2.5 * np.r_[xyzw[3], xyzw[:3]]  # not normalised: the matrix is that of q/‖q‖
        np.testing.assert_allclose(matrix_from_quat_wxyz(q), R, atol=1e-15)


def test_non_rotations_behave_as_scipy():
    with pytest.raises(ValueError):
        quat_wxyz_from_matrix(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError):
        matrix_from_quat_wxyz([0.0, 0.0, 0.0, 0.0])
    skewed = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix() + 1e-6 * np.arange(9.0).reshape(3, 3)
    np.testing.assert_allclose(quat_xyzw_from_matrix(skewed), Rotation.from_matrix(skewed).as_quat(), atol=1e-15)
    T = make_pose(skewed, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(twist_log(T)[3:], Rotation.from_matrix(skewed).as_rotvec(), atol=1e-15)


def test_pose_from_rotvec_matches_scipy(rng):
    for theta in ANGLES:
        u = rng.normal(size=3)
        rotvec = theta * u / np.linalg.norm(u)
        T = pose_from_rotvec([0.1, -0.2, 0.3], rotvec)
        np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-15)
        np.testing.assert_array_equal(T[:3, 3], [0.1, -0.2, 0.3])
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_log_rotation_is_scipys_rotation_vector(rng):
    for R in _rotations(rng):
        T = make_pose(R, rng.normal(size=3))
        log = twist_log(T)
        ref = Rotation.from_matrix(R).as_rotvec()
        theta = np.linalg.norm(ref)
        if theta < np.pi - 1e-6:
            np.testing.assert_allclose(log[3:], ref, atol=1e-15 * (1 + theta))
        else:  # at π the rotation vector is ±πu: both are logarithms
            assert abs(np.linalg.norm(log[3:]) - theta) < 1e-14
        np.testing.assert_allclose(twist_exp(log), T, atol=1e-14)


def test_log_inverts_exp_near_pi_and_near_zero(rng):
    for theta in (1e-12, 1e-9, 1e-6, 1e-3, np.pi - 1e-4, np.pi - 1e-8):
        for _ in range(10):
            v = rng.normal(size=6)
            v[3:] *= theta / np.linalg.norm(v[3:])
            np.testing.assert_allclose(twist_log(twist_exp(v)), v, atol=1e-12 * np.linalg.norm(v) / (np.pi - theta))


def test_pose_error_is_the_relative_rotation_angle(rng):
    for theta in (0.0, 1e-9, 1e-4, 0.7, np.pi - 1e-6, np.pi):
        T_a = pose_from_rotvec(rng.normal(size=3), rng.normal(size=3))
        u = rng.normal(size=3)
        offset = rng.normal(size=3)
        T_b = T_a @ make_pose(Rotation.from_rotvec(theta * u / np.linalg.norm(u)).as_matrix(), offset)
        d, a = pose_error(T_a, T_b)
        assert d == pytest.approx(np.linalg.norm(T_a[:3, :3] @ offset), rel=1e-14)
        assert abs(a - theta) < 1e-13
        assert pose_error(T_b, T_a)[1] == pytest.approx(a, abs=1e-13)
