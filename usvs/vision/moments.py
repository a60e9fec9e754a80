"""Image moments of a polygonal section (paper eq 1), exact by Green's theorem.

m_ij = ∬_S x^i y^j dx dy = ∮_∂S x^(i+1) y^j / (i+1) dy. Along each polygon edge x and y are linear
in the edge parameter, so the integrand is a polynomial of degree i + j + 1 and Gauss–Legendre
quadrature with ceil((order + 2) / 2) nodes per edge integrates it exactly. All moments up to the
requested order come out of one small matrix product: M = X @ (Y * w)ᵀ, with X the rows x^(i+1) and Y
the rows y^j at the quadrature points (then each row i divided by i + 1).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from usvs.errors import NumericalFault


@lru_cache(maxsize=16)
def gauss_legendre_unit(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes t (n,) and weights w (n,) of n-point Gauss–Legendre quadrature on [0, 1] (Σ w = 1).

    Exact for polynomials of degree ≤ 2n − 1. The one quadrature rule of the package: the edge integrals
    of `polygon_moments` and of the boundary form in `usvs.vision.interaction`. Cached: the arrays are
    shared, do not modify them.
    """
    nodes, weights = np.polynomial.legendre.leggauss(n)
    return 0.5 * (nodes + 1.0), 0.5 * weights


@lru_cache(maxsize=16)
def _vertex_operator(order: int) -> np.ndarray:
    """(2 + 6n, 2) matrix K for H = K·Qᵀ, Q the (N + 1, 2) closed vertex list, n = ceil((order + 2) / 2).

    Rows of H: x_k and y_k (for the extent), then the start-vertex parts and the end-vertex parts of the
    per-edge quantities (x(t_1..n), y(t_1..n), w_1..n·dy), so that with S = H[2 : 2 + 3n], E = H[2 + 3n :]
    the quantities of edge k → k+1 are S[:, k] + E[:, k + 1]: x(t) = (1 − t)·x_k + t·x_k+1, same for y,
    and w·dy = w·(y_k+1 − y_k), for the Gauss–Legendre nodes t and weights w on [0, 1].
    """
    t, w = gauss_legendre_unit((order + 3) // 2)  # exact for degree order + 1
    n = len(t)
    K = np.zeros((2 + 6 * n, 2))
    K[0, 0] = K[1, 1] = 1.0
    start, end = K[2 : 2 + 3 * n], K[2 + 3 * n :]
    start[:n, 0], end[:n, 0] = 1.0 - t, t  # x(t)
    start[n : 2 * n, 1], end[n : 2 * n, 1] = 1.0 - t, t  # y(t)
    start[2 * n :, 1], end[2 * n :, 1] = -w, w  # w·dy
    return K


@lru_cache(maxsize=16)
def _finishing_factors(order: int) -> tuple[np.ndarray, np.ndarray]:
    """(order + 1, order + 1) factors 1/(i + 1) where i + j ≤ order and 0 elsewhere, and their negatives
    (applied to the raw sums Σ x^(i+1)·y^j·w·dy; the negatives for a clockwise contour)."""
    i, j = np.indices((order + 1, order + 1))
    factors = np.where(i + j <= order, 1.0 / (i + 1.0), 0.0)
    return factors, -factors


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
    N = len(P)
    if N < 3:
        raise NumericalFault(f"a polygon needs at least 3 vertices, got {N}")
    # A finite sum proves every coordinate finite (NaN and inf propagate); the full test only when it is not.
    if not math.isfinite(P.sum()) and not np.all(np.isfinite(P)):
        raise NumericalFault("contour has NaN or infinite coordinates")
    if order < 0:
        raise ValueError(f"order must be ≥ 0, got {order}")

    # One product gives the vertices and, per edge k, the quadrature points and the weights w·dy.
    K = _vertex_operator(order)
    n = (len(K) - 2) // 6
    H = K @ np.concatenate((P, P[:1])).T  # (2 + 6n, N + 1)
    extent_x, extent_y = (H[:2].max(axis=1) - H[:2].min(axis=1)).tolist()
    G = H[2 : 2 + 3 * n, :-1] + H[2 + 3 * n :, 1:]  # (3n, N): rows x(t_l), y(t_l), w_l·dy per edge

    # M[i, j] = Σ x^(i+1)/(i+1) · y^j · w·dy over the quadrature points (Green: m_ij = ∮ x^(i+1)/(i+1) y^j dy).
    X = np.empty((order + 1, n * N))  # rows x^1 … x^(order+1)
    Yw = np.empty((order + 1, n * N))  # rows w·dy·y^0 … w·dy·y^order
    x, y = G[:n].ravel(), G[n : 2 * n].ravel()
    X[0] = x
    Yw[0] = G[2 * n :].ravel()
    for k in range(1, order + 1):
        np.multiply(X[k - 1], x, out=X[k])
        np.multiply(Yw[k - 1], y, out=Yw[k])
    M = X @ Yw.T

    if not abs(M[0, 0]) > 1e-12 * (extent_x * extent_y):
        raise NumericalFault("polygon has zero enclosed area")
    positive, negative = _finishing_factors(order)
    M *= positive if M[0, 0] > 0.0 else negative
    return M


def signed_area(contour: np.ndarray) -> float:
    """Signed area m00 (m²) of the polygon (N, 2), closed implicitly: > 0 when counter-clockwise
    (the shoelace formula, i.e. Green's theorem for m00)."""
    x, y = contour[:, 0], contour[:, 1]
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]) + x[-1] * y[0] - x[0] * y[-1])


def centroid(contour: np.ndarray) -> np.ndarray:
    """Area centroid (xg, yg) (2,) of the polygon (N, 2), either winding: (m10, m01) / m00."""
    M = polygon_moments(contour, order=1)
    return np.array([M[1, 0], M[0, 1]]) / M[0, 0]

