"""Image moments of a polygonal section (paper eq 1), exact by Green's theorem.

m_ij = ∬_S x^i y^j dx dy = ∮_∂S x^(i+1) y^j / (i+1) dy. Along each polygon edge x and y are linear
in the edge parameter, so the integrand is a polynomial of degree i + j + 1 and Gauss–Legendre
quadrature with ceil((order + 2) / 2) nodes per edge integrates it exactly. All moments up to the
requested order come out of one small matrix product: M = X @ (Y * w)ᵀ, with X the rows x^(i+1) and Y
the rows y^j at the quadrature points (written by `usvs.vision.compiled_moments.quadrature_rows`, compiled by
numba in the loop), then each row i divided by i + 1.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from usvs.errors import NumericalFault
from usvs.vision.compiled_moments import frame_kernel, quadrature_rows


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
    if order < 0:
        raise ValueError(f"order must be ≥ 0, got {order}")

    # The quadrature points' rows (`usvs.vision.compiled_moments.quadrature_rows`, column l·N + k for node l of
    # edge k), then M[i, j] = Σ x^(i+1)/(i+1) · y^j · w·dy (Green: m_ij = ∮ x^(i+1)/(i+1) y^j dy) as one product.
    nodes, weights = gauss_legendre_unit((order + 3) // 2)  # exact for degree order + 1
    X, Yw = np.empty((order + 1, len(nodes) * N)), np.empty((order + 1, len(nodes) * N))
    extent = frame_kernel(quadrature_rows)(np.ascontiguousarray(P), nodes, weights, X, Yw)
    if extent < 0.0:
        raise NumericalFault("contour has NaN or infinite coordinates")
    M = X @ Yw.T
    if not abs(M[0, 0]) > 1e-12 * extent:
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

