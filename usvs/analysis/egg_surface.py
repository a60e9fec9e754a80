"""The analytic egg surface of `usvs.imaging.organs.egg_mesh` (no facets): its implicit function and its
exact sections, the reference shape of the sixth-feature study.

Frames: {o} the organ, {s} the probe (image plane z = 0). Lengths in metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from usvs.geometry import inverse
from usvs.imaging.organs import PAPER_EGG_AXES

EGG_ASYMMETRY = 0.1  # the default of `egg_mesh`
EXACT_EGG_POINTS = 1500


def egg_implicit(oP: np.ndarray, axes: Sequence[float], asymmetry: float) -> tuple[np.ndarray, np.ndarray]:
    """F (N,) < 0 inside and ∇F (N, 3) of the egg (x/a1)² + (y/a2)² − ρ²(z/a3) in {o} (`usvs.imaging.organs`)."""
    a1, a2, a3 = axes
    w = 2.0 * asymmetry
    x, y, z = oP.T
    zeta = z / a3
    D = 1.0 + 2.0 * w * zeta + w * w
    rho2 = (1.0 - zeta**2) / D
    F = (x / a1) ** 2 + (y / a2) ** 2 - rho2
    F = np.where(np.abs(zeta) < 1.0, F, 1.0)
    drho2 = (-2.0 * zeta * D - (1.0 - zeta**2) * 2.0 * w) / D**2
    return F, np.stack([2.0 * x / a1**2, 2.0 * y / a2**2, -drho2 / a3], axis=1)


def exact_egg_section(sMo: np.ndarray, inside_point: np.ndarray, axes: Sequence[float] = PAPER_EGG_AXES,
                      asymmetry: float = EGG_ASYMMETRY, n: int = EXACT_EGG_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(contour (n, 2) ccw, normals (n, 3) in {s}) of the analytic (convex) egg: ray bisection from an
    inside point (2,) of the image plane; normals are ∇F at the edge midpoints pushed onto the surface."""
    oMs = inverse(sMo)
    R2, t = oMs[:3, :2], oMs[:3, 3]

    def on_surface(directions: np.ndarray) -> np.ndarray:
        lo, hi = np.zeros(len(directions)), np.full(len(directions), 2.0 * max(axes))
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            inside = egg_implicit((inside_point + mid[:, None] * directions) @ R2.T + t, axes, asymmetry)[0] < 0
            lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
        return inside_point + 0.5 * (lo + hi)[:, None] * directions

    theta = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    P = on_surface(np.stack([np.cos(theta), np.sin(theta)], axis=1))
    mid = 0.5 * (P + np.roll(P, -1, axis=0)) - inside_point
    Q = on_surface(mid / np.linalg.norm(mid, axis=1, keepdims=True))
    g = egg_implicit(Q @ R2.T + t, axes, asymmetry)[1] @ sMo[:3, :3].T
    return P, g / np.linalg.norm(g, axis=1, keepdims=True)


