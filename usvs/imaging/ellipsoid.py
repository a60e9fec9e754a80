"""Exact geometry of an ellipsoid cut by the image plane: the ground truth for features and tests.

The ellipsoid has semi-axes (a1, a2, a3) along the x, y, z axes of the organ frame {o}, centred at
its origin (paper eq 15). The image plane is z = 0 of the probe frame {s}. Its section is an exact
ellipse, so exact features exist (docs/design.md) and their central finite differences give the true
interaction matrix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from usvs.geometry import inverse, twist_exp
from usvs.vision.features import wrap_half_pi  # also re-exported from here (tests, loop)


class EllipseSection(NamedTuple):
    """An elliptic section in the image plane, in {s}.

    center: (2,) centre (x, y) in metres; semi_axes: (2,) (A, B) with A ≥ B, metres;
    angle: direction of the major axis from the x axis, radians in (−π/2, π/2]; area: πAB in m².
    """

    center: np.ndarray
    semi_axes: np.ndarray
    angle: float
    area: float


def exact_section(axes, sMo: np.ndarray) -> EllipseSection | None:
    """The exact section of the ellipsoid by the plane z = 0 of {s}; None when the plane misses it.

    Args:
        axes: (3,) semi-axes (a1, a2, a3) in metres.
        sMo: (4, 4) pose of {o} in {s}.
    """
    D = np.diag(1.0 / np.asarray(axes, float) ** 2)
    oMs = inverse(sMo)
    R2, t = oMs[:3, :2], oMs[:3, 3]  # oP = R2 @ (x, y) + t
    Q = R2.T @ D @ R2
    b = R2.T @ D @ t
    c = t @ D @ t - 1.0
    center = -np.linalg.solve(Q, b)
    k = float(-b @ center - c)  # (u - u0)^T Q (u - u0) = k
    if k <= 0.0:
        return None
    eigval, eigvec = np.linalg.eigh(Q / k)  # ascending: the smallest eigenvalue is the major axis
    A, B = 1.0 / np.sqrt(eigval)
    major = eigvec[:, 0]
    angle = float(wrap_half_pi(np.arctan2(major[1], major[0])))
    return EllipseSection(center, np.array([A, B]), angle, float(np.pi * A * B))


def exact_features(ell: EllipseSection) -> np.ndarray:
    """Features s = (xg, yg, α, l1, a) of an elliptic section (docs/design.md): l1 = A, a = πAB."""
    return np.array([ell.center[0], ell.center[1], ell.angle, ell.semi_axes[0], ell.area])


def ellipse_polygon(ell: EllipseSection, n: int) -> np.ndarray:
    """(n, 2) points on the ellipse boundary in {s}, counter-clockwise, equally spaced in parameter."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(ell.angle), np.sin(ell.angle)
    local = np.stack([ell.semi_axes[0] * np.cos(t), ell.semi_axes[1] * np.sin(t)], axis=1)
    return ell.center + local @ np.array([[c, s], [-s, c]])


def surface_normal(axes, oP: np.ndarray) -> np.ndarray:
    """Unit outward normals (N, 3) in {o} of the ellipsoid at points oP (N, 3) (paper eq 16, normalised)."""
    g = np.atleast_2d(oP) / np.asarray(axes, float) ** 2
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def section_normals(axes, sMo: np.ndarray, contour: np.ndarray) -> np.ndarray:
    """Unit outward surface normals (N, 3) in {s} at the midpoints of segments contour[k] → contour[k+1].

    The midpoint is pushed radially onto the surface before the gradient is taken, so the normal is
    the analytic one of eq 16 at a true surface point near the segment.
    """
    mid = 0.5 * (contour + np.roll(contour, -1, axis=0))
    oMs = inverse(sMo)
    oP = np.c_[mid, np.zeros(len(mid))] @ oMs[:3, :3].T + oMs[:3, 3]
    D = 1.0 / np.asarray(axes, float) ** 2
    oP = oP / np.sqrt((oP**2 * D).sum(axis=1, keepdims=True))
    return surface_normal(axes, oP) @ sMo[:3, :3].T


def finite_difference_interaction(feature_fn, sMo: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central finite differences (5, 6) of features under the probe twist (docs/design.md convention).

    feature_fn(sMo) -> (5,) features; the pose moves as ``sMo ← exp(−v dt)·sMo``, so column k is
    (s(exp(−e_k h)·sMo) − s(exp(e_k h)·sMo)) / 2h, with the α difference wrapped.
    """
    L = np.empty((5, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = step
        ds = feature_fn(twist_exp(-e) @ sMo) - feature_fn(twist_exp(e) @ sMo)
        ds[2] = wrap_half_pi(ds[2])
        L[:, k] = ds / (2.0 * step)
    return L
