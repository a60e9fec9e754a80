"""Image moments of a polygonal section (paper eq 1), exact by Green's theorem.

m_ij = ∬_S x^i y^j dx dy = ∮_∂S x^(i+1) y^j / (i+1) dy. Along each polygon edge x and y are linear
in the edge parameter, so the integrand is a polynomial of degree i + j + 1 and Gauss–Legendre
quadrature with ceil((order + 2) / 2) nodes per edge integrates it exactly. All moments up to the
requested order come out of one small matrix product: M = (X * w) @ Yᵀ.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=16)
def _gauss_legendre_unit(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of n-point Gauss–Legendre quadrature on [0, 1]."""
    nodes, weights = np.polynomial.legendre.leggauss(n)
    return 0.5 * (nodes + 1.0), 0.5 * weights


@lru_cache(maxsize=16)
def _total_order_mask(order: int) -> np.ndarray:
    i, j = np.indices((order + 1, order + 1))
    return i + j <= order


def polygon_moments(contour: np.ndarray, order: int = 4) -> np.ndarray:
    """All moments m_ij with i + j ≤ order of the polygon region (paper eq 1).

    Args:
        contour: (N, 2) vertices (x, y) in metres in the image plane of {s}; the polygon is closed
            implicitly (last vertex → first) and may wind either way.
        order: highest total order i + j.

    Returns:
        (order + 1, order + 1) array M with M[i, j] = m_ij (units m^(2+i+j)) for i + j ≤ order and 0
        elsewhere, for the region enclosed (area M[0, 0] > 0 whatever the winding).

    Raises:
        ValueError: fewer than 3 vertices, non-finite coordinates, or zero enclosed area.
    """
    P = np.asarray(contour, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"contour must have shape (N, 2), got {P.shape}")
    if len(P) < 3:
        raise ValueError(f"a polygon needs at least 3 vertices, got {len(P)}")
    if not np.all(np.isfinite(P)):
        raise ValueError("contour has NaN or infinite coordinates")
    if order < 0:
        raise ValueError(f"order must be ≥ 0, got {order}")

    edge = np.roll(P, -1, axis=0) - P
    t, w = _gauss_legendre_unit((order + 3) // 2)  # exact for degree order + 1
    nodes = P[:, None, :] + edge[:, None, :] * t[None, :, None]  # (N, n, 2) quadrature points
    weight = np.outer(edge[:, 1], w).ravel()  # dy per node
    X = _power_rows(nodes[:, :, 0].ravel(), order + 1)[1:] / np.arange(1, order + 2)[:, None]
    Y = _power_rows(nodes[:, :, 1].ravel(), order)
    M = (X * weight) @ Y.T  # M[i, j] = Σ x^(i+1)/(i+1) · y^j · dy

    extent = P.max(axis=0) - P.min(axis=0)
    if not abs(M[0, 0]) > 1e-12 * float(extent[0] * extent[1]):
        raise ValueError("polygon has zero enclosed area")
    if M[0, 0] < 0.0:
        M = -M
    M[~_total_order_mask(order)] = 0.0
    return M


def _power_rows(v: np.ndarray, n: int) -> np.ndarray:
    """(n + 1, len(v)) rows v^0 … v^n by repeated multiplication (libm pow is slow on negative bases)."""
    out = np.empty((n + 1, len(v)))
    out[0] = 1.0
    for k in range(1, n + 1):
        np.multiply(out[k - 1], v, out=out[k])
    return out

