import numpy as np
from scipy.spatial.transform import Rotation

from usvs.geometry import (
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
