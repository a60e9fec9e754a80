"""Rigid transforms: 4x4 homogeneous poses, twists and rotation conversions.

Notation follows DESIGN.md: ``aMb`` is the 4x4 pose of frame b expressed in frame a. A twist
``v = (vx, vy, vz, wx, wy, wz)`` is a body twist (metres/s, rad/s). Quaternions are wxyz
(MuJoCo, mink) unless a name says ``xyzw`` (Rerun).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_pose(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 pose from a (3, 3) rotation matrix (default identity) and a (3,) translation in metres."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def pose_from_rotvec(position, rotvec) -> np.ndarray:
    """4x4 pose from a position (3,) in metres and a rotation vector θu (3,) in radians."""
    return make_pose(Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix(), position)


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid pose: (aMb)⁻¹ = bMa."""
    R, t = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric (3, 3) matrix [w]× with hat(w) @ u = w × u."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def twist_exp(twist: np.ndarray) -> np.ndarray:
    """SE(3) exponential of a twist (6,) = (v, ω), already multiplied by its duration.

    Returns the 4x4 displacement ``exp([v, ω]^)``: for a body twist of frame s held for dt,
    ``oMs(t + dt) = oMs(t) @ twist_exp(v * dt)`` (DESIGN.md).
    """
    v = np.asarray(twist[:3], float)
    w = np.asarray(twist[3:], float)
    theta = float(np.linalg.norm(w))
    W = hat(w)
    if theta < 1e-9:
        R = np.eye(3) + W
        V = np.eye(3) + 0.5 * W
    else:
        A = np.sin(theta) / theta
        B = (1.0 - np.cos(theta)) / theta**2
        C = (1.0 - A) / theta**2
        R = np.eye(3) + A * W + B * W @ W
        V = np.eye(3) + B * W + C * W @ W
    return make_pose(R, V @ v)


def twist_log(T: np.ndarray) -> np.ndarray:
    """SE(3) logarithm: the twist (6,) = (v, ω) with ``twist_exp(twist_log(T)) == T``."""
    R = T[:3, :3]
    w = Rotation.from_matrix(R).as_rotvec()
    theta = float(np.linalg.norm(w))
    W = hat(w)
    if theta < 1e-9:
        V_inv = np.eye(3) - 0.5 * W
    else:
        half = 0.5 * theta
        V_inv = np.eye(3) - 0.5 * W + (1.0 - half / np.tan(half)) / theta**2 * W @ W
    return np.concatenate([V_inv @ T[:3, 3], w])


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Distance between two poses: (translation distance in metres, rotation angle in radians)."""
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    angle = float(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec()))
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), angle


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) in wxyz order (MuJoCo, mink) from a (3, 3) rotation matrix."""
    return Rotation.from_matrix(R).as_quat(scalar_first=True)


def matrix_from_quat_wxyz(q) -> np.ndarray:
    """(3, 3) rotation matrix from a wxyz quaternion (MuJoCo, mink)."""
    return Rotation.from_quat(np.asarray(q, float), scalar_first=True).as_matrix()


def quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) in xyzw order (Rerun) from a (3, 3) rotation matrix."""
    return Rotation.from_matrix(R).as_quat()
