"""Rigid transforms: 4x4 homogeneous poses, twists and rotation conversions.

Notation follows docs/design.md: ``aMb`` is the 4x4 pose of frame b expressed in frame a. A twist
``v = (vx, vy, vz, wx, wy, wz)`` is a body twist (metres/s, rad/s). Quaternions are wxyz
(MuJoCo, mink) unless a name says ``xyzw`` (Rerun).

Speed: these helpers run up to once per physics step (2 ms) on single 3x3/4x4 matrices, where the
per-call overhead of numpy and scipy dominates. They therefore work on plain Python floats (one
``tolist()`` in, one ``np.array`` out) with closed forms: Rodrigues for the exponential, Shepperd's
method (scipy's algorithm) for matrix → quaternion, and the rotation vector from the quaternion
(scipy's formula), which is accurate near 0 and near π alike. A matrix that is not a proper rotation
to within ``_ORTHONORMAL_TOL`` goes to scipy as before (scipy orthonormalises it by SVD, or raises on
a non-positive determinant), so results equal scipy's up to rounding for every input.
"""

from __future__ import annotations

import math

import numpy as np

#: Largest |(R·Rᵀ − I)_ij| for which a matrix is taken as a rotation as is (scipy's own test is as
#: strict off the diagonal and looser on it); beyond it the conversions defer to scipy.
_ORTHONORMAL_TOL = 1e-12
#: Below this rotation angle (rad) the closed-form coefficients are replaced by their Taylor series.
_SMALL_ANGLE = 1e-3


def make_pose(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 pose from a (3, 3) rotation matrix (default identity) and a (3,) translation in metres."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def pose_from_rotvec(position, rotvec) -> np.ndarray:
    """4x4 pose from a position (3,) in metres and a rotation vector θu (3,) in radians."""
    x, y, z, w = _quat_xyzw_from_rotvec(*np.asarray(rotvec, dtype=float).tolist())
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _matrix_rows_from_quat(x, y, z, w)
    t0, t1, t2 = np.asarray(position, dtype=float).tolist()
    return np.array([[r00, r01, r02, t0], [r10, r11, r12, t1], [r20, r21, r22, t2], [0.0, 0.0, 0.0, 1.0]])


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid pose: (aMb)⁻¹ = bMa = [Rᵀ, −Rᵀt; 0, 1]."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"inverse: a (4, 4) pose expected, got shape {T.shape}")
    r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2, _, _, _, _ = T.ravel().tolist()
    return np.array(
        [
            r00, r10, r20, -(r00 * t0 + r10 * t1 + r20 * t2),
            r01, r11, r21, -(r01 * t0 + r11 * t1 + r21 * t2),
            r02, r12, r22, -(r02 * t0 + r12 * t1 + r22 * t2),
            0.0, 0.0, 0.0, 1.0,
        ]
    ).reshape(4, 4)


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric (3, 3) matrix [w]× with hat(w) @ u = w × u."""
    x, y, z = np.asarray(w, dtype=float).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def twist_adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of the rigid transform T = aMb (4, 4) on twists (v, ω): a body twist of frame {b},
    expressed in {b}, is Ad(T) @ V_b = (R v + p × (R ω), R ω) expressed in {a}, for the rigidly attached {a}."""
    R, p = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3], Ad[3:, 3:], Ad[:3, 3:] = R, R, hat(p) @ R
    return Ad


def twist_exp(twist: np.ndarray) -> np.ndarray:
    """SE(3) exponential of a twist (6,) = (v, ω), already multiplied by its duration.

    Returns the 4x4 displacement ``exp([v, ω]^)``: for a body twist of frame s held for dt,
    ``oMs(t + dt) = oMs(t) @ twist_exp(v * dt)`` (docs/design.md).

    With θ = ‖ω‖, W = [ω]× and W² = ωωᵀ − θ²I:
    R = I + A·W + B·W², t = V·v with V = I + B·W + C·W², A = sin θ/θ, B = (1 − cos θ)/θ²,
    C = (1 − A)/θ²; B is evaluated as 2·sin²(θ/2)/θ² (no cancellation), and all three by their
    Taylor series below ``_SMALL_ANGLE``.
    """
    vx, vy, vz, wx, wy, wz = np.asarray(twist, dtype=float).tolist()
    theta2 = wx * wx + wy * wy + wz * wz
    if theta2 < _SMALL_ANGLE * _SMALL_ANGLE:
        A = 1.0 - theta2 / 6.0 * (1.0 - theta2 / 20.0)
        B = 0.5 - theta2 / 24.0 * (1.0 - theta2 / 30.0)
        C = 1.0 / 6.0 - theta2 / 120.0 * (1.0 - theta2 / 42.0)
    else:
        theta = math.sqrt(theta2)
        A = math.sin(theta) / theta
        s = math.sin(0.5 * theta)
        B = 2.0 * s * s / theta2
        C = (1.0 - A) / theta2
    cos = 1.0 - B * theta2  # the diagonal of I + B·W² is cos θ + B·ω_i²
    bxy, bxz, byz = B * wx * wy, B * wx * wz, B * wy * wz
    # t = v + B·(ω × v) + C·(ω(ω·v) − θ²v)
    cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    wv = wx * vx + wy * vy + wz * vz
    return np.array(
        [
            [cos + B * wx * wx, bxy - A * wz, bxz + A * wy, vx + B * cx + C * (wx * wv - theta2 * vx)],
            [bxy + A * wz, cos + B * wy * wy, byz - A * wx, vy + B * cy + C * (wy * wv - theta2 * vy)],
            [bxz - A * wy, byz + A * wx, cos + B * wz * wz, vz + B * cz + C * (wz * wv - theta2 * vz)],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def twist_log(T: np.ndarray, duration: float = 1.0) -> np.ndarray:
    """SE(3) logarithm: the twist (6,) = (v, ω) with ``twist_exp(twist_log(T)) == T``, divided by ``duration``
    (each component, as ``twist_log(T) / duration``: the constant twist that makes T in that time).

    ω = θu is the rotation vector of R (θ ∈ [0, π]); v = V⁻¹·t with
    V⁻¹ = I − ½W + D·W², D = (1 − (θ/2)/tan(θ/2))/θ² (Taylor series below ``_SMALL_ANGLE``).
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"twist_log: a (4, 4) pose expected, got shape {T.shape}")
    r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2, _, _, _, _ = T.ravel().tolist()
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
    # v = t − ½ ω × t + D·(ω(ω·t) − θ²t)
    cx, cy, cz = wy * t2 - wz * t1, wz * t0 - wx * t2, wx * t1 - wy * t0
    wt = wx * t0 + wy * t1 + wz * t2
    return np.array(
        [
            (t0 - 0.5 * cx + D * (wx * wt - theta2 * t0)) / duration,
            (t1 - 0.5 * cy + D * (wy * wt - theta2 * t1)) / duration,
            (t2 - 0.5 * cz + D * (wz * wt - theta2 * t2)) / duration,
            wx / duration,
            wy / duration,
            wz / duration,
        ]
    )


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Distance between two poses: (translation distance in metres, rotation angle in radians).

    The angle is that of R_aᵀ·R_b, in [0, π].
    """
    T_a, T_b = np.asarray(T_a, dtype=float), np.asarray(T_b, dtype=float)
    dR = np.dot(T_a[:3, :3].T, T_b[:3, :3])
    rows = tuple(dR.ravel().tolist())
    if _is_rotation(rows):
        x, y, z, w = _quat_xyzw_from_rows(rows)
        angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))
    else:
        angle = float(np.linalg.norm(_scipy_rotation().from_matrix(dR).as_rotvec()))
    return math.dist(T_a[:3, 3].tolist(), T_b[:3, 3].tolist()), angle


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) in wxyz order (MuJoCo, mink) from a (3, 3) rotation matrix."""
    x, y, z, w = _unit_quat_xyzw(R)
    return np.array([w, x, y, z])


def matrix_from_quat_wxyz(q) -> np.ndarray:
    """(3, 3) rotation matrix from a wxyz quaternion (MuJoCo, mink); q need not be normalised."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        return _scipy_rotation().from_quat(q, scalar_first=True).as_matrix()
    w, x, y, z = q.tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not norm > 0.0:  # also NaN: let scipy raise its error
        return _scipy_rotation().from_quat(q, scalar_first=True).as_matrix()
    return np.array(_matrix_rows_from_quat(x / norm, y / norm, z / norm, w / norm))


def quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) in xyzw order (Rerun) from a (3, 3) rotation matrix."""
    return np.array(_unit_quat_xyzw(R))


def _scipy_rotation():
    """scipy's ``Rotation`` class, imported on first use: the general fallback of the kernels below (a
    non-rotation matrix, a batch, a zero quaternion), so that ``import usvs.geometry`` (and the scene
    schema that uses it) does not pay scipy.spatial's import, a large share of the time to the first frame."""
    from scipy.spatial.transform import Rotation

    return Rotation


# ---------------------------------------------------------------------- scalar kernels (plain floats)
def _is_rotation(r: tuple[float, ...]) -> bool:
    """True when the row-major 3x3 matrix r (9 floats) is orthonormal to ``_ORTHONORMAL_TOL``
    with det > 0 (False for NaN)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    tol = _ORTHONORMAL_TOL
    det = r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20) + r02 * (r10 * r21 - r11 * r20)
    return (
        det > 0.0
        and abs(r00 * r00 + r01 * r01 + r02 * r02 - 1.0) <= tol
        and abs(r10 * r10 + r11 * r11 + r12 * r12 - 1.0) <= tol
        and abs(r20 * r20 + r21 * r21 + r22 * r22 - 1.0) <= tol
        and abs(r00 * r10 + r01 * r11 + r02 * r12) <= tol
        and abs(r00 * r20 + r01 * r21 + r02 * r22) <= tol
        and abs(r10 * r20 + r11 * r21 + r12 * r22) <= tol
    )


def _quat_xyzw_from_rows(r: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Unnormalised quaternion (x, y, z, w) of a rotation matrix r (9 floats, row-major).

    Shepperd's method, as scipy: the largest of (R00, R11, R22, trace) picks the component computed
    from the diagonal (positive, far from zero), the others come from the off-diagonal sums and
    differences. Accurate for every angle, including π.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    trace = r00 + r11 + r22
    # The first largest of (R00, R11, R22, trace), as numpy's argmax: ties pick the same sign as scipy.
    if r00 >= r11 and r00 >= r22 and r00 >= trace:
        return 1.0 - trace + 2.0 * r00, r10 + r01, r20 + r02, r21 - r12
    if r11 >= r22 and r11 >= trace:
        return r10 + r01, 1.0 - trace + 2.0 * r11, r21 + r12, r02 - r20
    if r22 >= trace:
        return r20 + r02, r21 + r12, 1.0 - trace + 2.0 * r22, r10 - r01
    return r21 - r12, r02 - r20, r10 - r01, 1.0 + trace


def _unit_quat_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a (3, 3) rotation matrix, scipy's sign convention."""
    R = np.asarray(R, dtype=float)
    rows = tuple(R.ravel().tolist()) if R.shape == (3, 3) else ()
    if len(rows) != 9 or not _is_rotation(rows):
        return tuple(_scipy_rotation().from_matrix(R).as_quat().tolist())
    x, y, z, w = _quat_xyzw_from_rows(rows)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return x / norm, y / norm, z / norm, w / norm


def _rotvec_from_quat(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Rotation vector θu (θ ∈ [0, π]) of a quaternion (x, y, z, w) of any positive norm.

    scipy's formula: canonical sign (w ≥ 0, then the first non-zero of x, y, z positive),
    θ = 2·atan2(‖(x, y, z)‖, w), θu = θ/sin(θ/2)·(x, y, z)/‖q‖ (its Taylor series below
    ``_SMALL_ANGLE``: 2 + θ²/12 + 7θ⁴/2880).
    """
    if w < 0.0 or (w == 0.0 and (x < 0.0 or (x == 0.0 and (y < 0.0 or (y == 0.0 and z < 0.0))))):
        x, y, z, w = -x, -y, -z, -w
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= _SMALL_ANGLE:
        a2 = angle * angle
        scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        scale = angle / math.sin(0.5 * angle)
    return scale * x, scale * y, scale * z


def _quat_xyzw_from_rotvec(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of the rotation vector θu: (sin(θ/2)·u, cos(θ/2)), as scipy."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle <= _SMALL_ANGLE:
        a2 = angle * angle
        scale = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    else:
        scale = math.sin(0.5 * angle) / angle
    return scale * rx, scale * ry, scale * rz, math.cos(0.5 * angle)


def _matrix_rows_from_quat(x: float, y: float, z: float, w: float) -> list[list[float]]:
    """Rows of the rotation matrix of a unit quaternion (x, y, z, w) (scipy's expression)."""
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return [
        [x2 - y2 - z2 + w2, 2.0 * (xy - zw), 2.0 * (xz + yw)],
        [2.0 * (xy + zw), -x2 + y2 - z2 + w2, 2.0 * (yz - xw)],
        [2.0 * (xz - yw), 2.0 * (yz + xw), -x2 - y2 + z2 + w2],
    ]
