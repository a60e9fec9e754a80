"""Interaction matrices: ṡ = L_s v for the probe body twist v = (vx, vy, vz, ωx, ωy, ωz) in {s}.

Two models of the out-of-plane columns (vz, ωx, ωy), both with the exact in-plane columns of eq 7:

- "paper" (eqs 10–23): the surface normal from an ellipsoid model with estimated semi-axes and pose,
  scaled as in eq 17 and projected as in eq 11. Approximate even when the model is exact
  (docs/design.md); it is the paper's method and the baseline.
- "boundary": ṁ_ij = ∮ x^i y^j (ṗ·ν) ds with the contour's true normal speed; exact with the true
  surface normals (the mesh faces the plane cuts), model-free with estimated ones.

L_s = (∂s/∂m)·L_m, the moment rows L_m stacked in `features.MOMENT_INDICES` order.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from usvs.vision.compiled_interaction import boundary_node_rows, paper_coefficient_vector, paper_moment_coefficients
from usvs.vision.compiled_moments import frame_kernel
from usvs.vision.features import MOMENT_INDICES, feature_jacobian
from usvs.vision.moments import gauss_legendre_unit, polygon_moments

#: Smallest in-plane norm sqrt(nx² + ny²) of the surface normal used by the boundary form. Where the
#: surface is nearly tangent to the image plane the contour's normal speed −nz·vpz/sqrt(nx² + ny²)
#: diverges; the factor is evaluated with the norm clamped to this value (≈ 3° from tangency), which
#: bounds |nz|/sqrt(nx² + ny²) by about 20.
MIN_INPLANE_NORMAL = 0.05


def inplane_columns(M: np.ndarray, i, j) -> np.ndarray:
    """(m_vx, m_vy, m_ωz) of moment m_ij (eq 7), exact for any section; i, j may be integer arrays
    (then the result is (len, 3))."""
    i, j = np.asarray(i), np.asarray(j)
    order = M.shape[0] - 1
    Mp = np.zeros((order + 3, order + 3))  # Mp[i + 1, j + 1] = m_ij, zero at index −1
    Mp[1 : order + 2, 1 : order + 2] = M
    cols = [-i * Mp[i, j + 1], -j * Mp[i + 1, j], i * Mp[i, j + 2] - j * Mp[i + 2, j]]
    return np.stack(cols, axis=-1)


def paper_coefficients(sMo: np.ndarray, axes) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients A1..A6 and B1..B6 of eq 21 (each (6,)) from eqs 18–20
    (`usvs.vision.compiled_interaction.paper_coefficient_vector`).

    ñ = sRo·C·sRoᵀ·(sP − sto) with C = r·diag(1/a1², 1/a2², 1/a3²), r = (a1 + a2 + a3)/3 and sP = (x, y, 0):
    ñx·ñz = −(A1x² + A2xy + A3y² + A4x + A5y + A6), ñy·ñz = −(B1x² + … + B6).

    Args:
        sMo: (4, 4) estimated pose of the organ frame in {s}.
        axes: (3,) estimated semi-axes (a1, a2, a3) in metres.
    """
    c = _coefficient_vector(sMo, axes)
    return c[1:7].copy(), c[7:].copy()


def _coefficient_vector(sMo: np.ndarray, axes) -> np.ndarray:
    """(1, A1..A6, B1..B6) (13,) of eq 21 (`paper_coefficients`)."""
    c = np.empty(13)
    frame_kernel(paper_coefficient_vector)(np.asarray(sMo, dtype=float), np.asarray(axes, dtype=float), c)
    return c


def paper_f(M: np.ndarray, A: np.ndarray, B: np.ndarray, i, j):
    """f_mij of eq 23 (needs moments up to order i + j + 1); i, j may be integer arrays, and each of the six
    A_k, B_k an array that broadcasts against them (`_paper_operator` evaluates 12 coefficient sets at once)."""
    i, j = np.asarray(i), np.asarray(j)
    order = M.shape[0] - 1
    if np.any(i + j + 1 > order):
        raise ValueError(f"f_mij needs moments up to order {int(np.max(i + j)) + 1}, got order {order}")
    Mp = np.zeros((order + 4, order + 4))  # Mp[i + 1, j + 1] = m_ij, zero at index −1 and beyond
    Mp[1 : order + 2, 1 : order + 2] = M

    def m(di, dj):
        return Mp[i + 1 + di, j + 1 + dj]

    A1, A2, A3, A4, A5, A6 = A
    B1, B2, B3, B4, B5, B6 = B
    return (
        i * (A6 * m(-1, 0) + A5 * m(-1, 1) + A3 * m(-1, 2))
        + j * (B6 * m(0, -1) + B4 * m(1, -1) + B1 * m(2, -1))
        + (B2 * (j + 1) + A1 * (i + 2)) * m(1, 0)
        + (B3 * (j + 2) + A2 * (i + 1)) * m(0, 1)
        + (B5 * (j + 1) + A4 * (i + 1)) * m(0, 0)
    )


_I, _J = np.array(MOMENT_INDICES).T


def _paper_moment_rows(M: np.ndarray, A, B) -> np.ndarray:
    """Rows L_mij (6, 6) of the moments in `MOMENT_INDICES` from eqs 7, 22, 23 term by term (the readable
    reference of `paper_moment_interaction`, which evaluates the same rows as one product)."""
    L = np.empty((len(MOMENT_INDICES), 6))
    L[:, [0, 1, 5]] = inplane_columns(M, _I, _J)
    L[:, 2] = paper_f(M, A, B, _I, _J)  # m_vz = f_mij
    L[:, 3] = paper_f(M, A, B, _I, _J + 1)  # m_ωx = f_m(i, j+1)
    L[:, 4] = -paper_f(M, A, B, _I + 1, _J)  # m_ωy = −f_m(i+1, j)
    return L


@lru_cache(maxsize=1)
def _paper_operator() -> np.ndarray:
    """(36, 25·13) integer matrix W with L_m.ravel() = W @ (m ⊗ c), m = M[:5, :5].ravel() and
    c = (1, A1..A6, B1..B6).

    The rows of eqs 7, 22, 23 are linear in the moments for the in-plane columns and bilinear in the moments
    and the coefficients of eq 21 for the out-of-plane ones (they use moments up to order 4 only), so W is
    read off `_paper_moment_rows` at unit moments (the in-plane part, coefficients zero) and off `paper_f` at
    unit moments and the 12 unit coefficients at once (the f terms, zero at zero coefficients). Every entry is
    a small integer, computed exactly.
    """
    zero = np.zeros(6)
    units = np.eye(12)[:, :, None]  # unit coefficient r along axis 1: A_k = units[k], B_k = units[6 + k]
    A, B = units[:6, :, :], units[6:, :, :]  # (6, 12, 1): each A_k, B_k a (12, 1) column over r
    W = np.zeros((36, 25, 13))
    for p in range(25):
        if sum(divmod(p, 5)) > 4:
            continue  # m_ij with i + j > 4 does not enter
        E = np.zeros((5, 5))
        E.flat[p] = 1.0
        base = _paper_moment_rows(E, zero, zero)  # in-plane columns (eq 7); the f terms vanish
        W[:, p, 0] = base.ravel()
        f_terms = np.zeros((12, 6, 6))  # per unit coefficient r: the rows minus the base (as they would be)
        f_terms[:, :, 2] = paper_f(E, A, B, _I, _J) - base[:, 2]
        f_terms[:, :, 3] = paper_f(E, A, B, _I, _J + 1) - base[:, 3]
        f_terms[:, :, 4] = -paper_f(E, A, B, _I + 1, _J) - base[:, 4]
        W[:, p, 1:] = f_terms.reshape(12, 36).T
    return W.reshape(36, 25 * 13)


def paper_moment_interaction(M: np.ndarray, sMo: np.ndarray, axes) -> np.ndarray:
    """Rows L_mij (6, 6) of the moments in `MOMENT_INDICES` (eqs 7, 22, 23); M needs order ≥ 4."""
    if M.shape[0] < 5:
        raise ValueError(f"the paper's interaction matrix needs moments up to order 4, got order {M.shape[0] - 1}")
    # Eqs 7, 22, 23 for all six moments at once: L_m = W·(m ⊗ c) (see `_paper_operator`; m ⊗ c as np.outer has it,
    # written with c by `usvs.vision.compiled_interaction.paper_moment_coefficients`).
    sMo, axes, mc = np.asarray(sMo, dtype=float), np.asarray(axes, dtype=float), np.empty(325)
    frame_kernel(paper_moment_coefficients)(M, sMo, axes, np.empty(13), mc)
    return (_paper_operator() @ mc).reshape(6, 6)


def paper_interaction(M: np.ndarray, sMo: np.ndarray, axes) -> np.ndarray:
    """The paper's L_s (5, 6) for s = (xg, yg, α, l1, a): eqs 7 and 20–23 with the given estimates.

    Args:
        M: moments (order ≥ 4) of the current (or desired) section, from `polygon_moments`.
        sMo: (4, 4) estimated organ pose in {s} (eq 27).
        axes: (3,) estimated ellipsoid semi-axes in metres.
    """
    return feature_jacobian(M) @ paper_moment_interaction(M, sMo, axes)


_NU_COLUMNS = [0, 1, 5]


def _boundary_rows(P: np.ndarray, n: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Rows L_mij (K, 6) of the moments (i[r], j[r]) from ṁ_ij = ∮ x^i y^j (ṗ·ν) ds: the one implementation
    of the boundary form (`boundary_moment_rows` has the contract; inputs are not checked here).

    P: (N, 2) polygon in {s}, metres, either winding; n: (N, 3) unit outward surface normals in {s}, n[k] on
    edge k → k+1; i, j: (K,) non-negative integer arrays.
    """
    order = int((i + j).max())
    q = (order + 3) // 2  # exact: x^i y^j (degree ≤ order) times a normal speed linear along the edge
    t, w = gauss_legendre_unit(q)
    # Per node of every edge k → k+1 (column l·N + k): the monomials x^i y^j, the normal speed · ds · w per unit
    # twist component (`boundary_moment_rows`), x and w·dy, element-wise in one kernel; the sums are numpy's.
    columns = q * len(P)
    monomials, speed, xw = np.empty((len(i), columns)), np.empty((6, columns)), np.empty((2, columns))
    frame_kernel(boundary_node_rows)(P, n, t, w, MIN_INPLANE_NORMAL, i, j, monomials, speed, xw)
    L = monomials @ speed.T  # ṁ_ij = Σ x^i y^j (ṗ·ν) ds
    # The ν columns (vx, vy, ωz) flip with the winding; the k columns do not. ∮ x dy = the signed area.
    signed_area = float(xw[0] @ xw[1])
    if not signed_area > 0.0:
        L[:, _NU_COLUMNS] *= -1.0 if signed_area < 0.0 else 0.0
    return L


def boundary_moment_interaction(contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Rows L_mij (6, 6) of the moments in `MOMENT_INDICES` from the boundary form (`boundary_moment_rows`;
    2-point Gauss–Legendre per edge, exact for these moments of order ≤ 2).

    Args:
        contour: (N, 2) polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] belongs to edge k → k+1.
    """
    return _boundary_rows(np.asarray(contour, dtype=float), np.asarray(normals, dtype=float), _I, _J)


def boundary_interaction(contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The exact (with true normals) L_s (5, 6) from the boundary form (docs/design.md).

    Args:
        contour: (N, 2) section polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] for segment contour[k] → contour[k+1].
    """
    return feature_jacobian(polygon_moments(contour, order=2)) @ boundary_moment_interaction(contour, normals)


def boundary_moment_rows(contour: np.ndarray, normals: np.ndarray, indices) -> np.ndarray:
    """Rows L_mij (K, 6) of any moments m_ij, (i, j) in `indices`, from ṁ_ij = ∮ x^i y^j (ṗ·ν) ds.

    The normal speed ṗ·ν of the contour is, per unit twist component,
      vx: −νx,  vy: −νy,  ωz: y·νx − x·νy      (the rigid in-plane field (−vx + yωz, −vy − xωz)),
      vz: −k,   ωx: −k·y, ωy: k·x             with k = nz / sqrt(nx² + ny²) (vpz = vz + yωx − xωy, eq 10),
    where ν is the outward normal of the polygon edge and n the unit outward surface normal on it. Near
    tangency (nx² + ny² → 0) k diverges: the in-plane norm sqrt(nx² + ny²) is clamped below at
    `MIN_INPLANE_NORMAL`, so |k| ≤ 1/MIN_INPLANE_NORMAL = 20 (n is not renormalised). The ν columns
    (vx, vy, ωz) take the sign of the winding so that either winding gives the rows of the enclosed region;
    the k columns do not depend on it. Along an edge the normal speed is linear (ν and n are constant on
    it) and x^i y^j has degree i + j, so ceil((p + 2)/2) Gauss–Legendre nodes per edge, p the highest order
    i + j, integrate exactly (2 nodes up to order 2, 3 for order 3).

    Args:
        contour: (N, 2) polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] belongs to edge k → k+1.
        indices: K pairs (i, j) of non-negative integers.

    Returns:
        (K, 6) array, row r = ∂m_ij/∂(vx, vy, vz, ωx, ωy, ωz) for (i, j) = indices[r], in m^(2+i+j) per
        unit twist component (m/s, rad/s).

    Raises:
        ValueError: empty or negative indices, or shapes other than (N, 2) and (N, 3).
    """
    idx = np.asarray(indices, dtype=np.intp).reshape(-1, 2)
    if idx.size == 0 or np.any(idx < 0):
        raise ValueError(f"indices must be a non-empty list of pairs (i, j) ≥ 0, got {indices!r}")
    P = np.asarray(contour, dtype=float)
    n = np.asarray(normals, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or n.shape != (len(P), 3):
        raise ValueError(f"contour must be (N, 2) and normals (N, 3), got {P.shape} and {n.shape}")
    return _boundary_rows(P, n, idx[:, 0], idx[:, 1])
