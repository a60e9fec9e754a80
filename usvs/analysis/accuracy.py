"""Accuracy of an interaction matrix L̂ (5, 6) against a reference L (exact, or finite differences), and
the local stability condition of IBVS.

Rows are scaled by `usvs.vision.features.SCALE` (xg, yg in m, α in rad, l1 in m, a in m²) so that all
features weigh alike; columns are the probe twist (vx, vy, vz in m/s, ωx, ωy, ωz in rad/s).
"""

from __future__ import annotations

import numpy as np

from usvs.vision.features import SCALE
from usvs.vision.servo import pseudo_inverse

COLUMNS = ("vx", "vy", "vz", "wx", "wy", "wz")
OUT_OF_PLANE = (2, 3, 4)  # vz, ωx, ωy: the columns that depend on the surface normals


def column_errors(L: np.ndarray, L_ref: np.ndarray) -> np.ndarray:
    """Relative error (6,) per column: ‖(L − L_ref)/SCALE‖_col / ‖L_ref/SCALE‖_col (L, L_ref: (5, 6))."""
    D, R = (L - L_ref) / SCALE[:, None], L_ref / SCALE[:, None]
    return np.linalg.norm(D, axis=0) / np.linalg.norm(R, axis=0)


def angles_deg(n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N,) angles in degrees between the unit vectors of the rows of n and m (N, 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(n * m, axis=1), -1.0, 1.0)))


def summarize(errors: np.ndarray) -> dict[str, dict[str, float]]:
    """{column: {median, p90, max}} of per-cut column errors (n, 6)."""
    return {
        c: {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)), "max": float(np.max(e))}
        for c, e in zip(COLUMNS, errors.T, strict=True)
    }


def binned(errors: np.ndarray, values: np.ndarray, edges: np.ndarray) -> list[dict]:
    """Median error per out-of-plane column of the cuts whose `values` (n,) fall in each bin of `edges`
    (the last bin closed); errors (n, 6). One {"lo", "hi", "count", "vz", "wx", "wy"} per bin."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (values >= lo) & (values < hi if hi < edges[-1] else values <= hi)
        row = {"lo": float(lo), "hi": float(hi), "count": int(sel.sum())}
        for k in OUT_OF_PLANE:
            row[COLUMNS[k]] = float(np.median(errors[sel, k])) if sel.any() else None
        out.append(row)
    return out


def stability(L: np.ndarray, L_hat: np.ndarray) -> tuple[float, float]:
    """(min Re eig(L·L̂⁺), min eig of the symmetric part of S⁻¹·L·L̂⁺·S): the local IBVS conditions.

    ė = −λ·L·L̂⁺·e near the goal: the error converges locally iff every eigenvalue of L·L̂⁺ (5, 5) has a
    positive real part (the first value, invariant to the row scaling). The second value is the smallest
    eigenvalue of the symmetric part of S⁻¹·L·L̂⁺·S (S = diag(SCALE)): when positive, the scaled error norm
    ‖e/SCALE‖ decreases monotonically (a sufficient, stricter condition). L̂⁺ is the servo's eq-29 inverse.
    """
    Ls, Lhs = L / SCALE[:, None], L_hat / SCALE[:, None]
    pinv, _ = pseudo_inverse(Lhs, "pinv")
    G = Ls @ pinv
    return float(np.min(np.linalg.eigvals(G).real)), float(np.min(np.linalg.eigvalsh(0.5 * (G + G.T))))


def stability_summary(values: np.ndarray) -> dict[str, float]:
    """Fractions and medians of `stability` values (n, 2) over the cuts."""
    return {
        "stable_fraction": float(np.mean(values[:, 0] > 0.0)),
        "monotone_fraction": float(np.mean(values[:, 1] > 0.0)),
        "median_min_real_eig": float(np.median(values[:, 0])),
        "p10_min_real_eig": float(np.percentile(values[:, 0], 10)),
    }
