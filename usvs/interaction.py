"""Interaction matrices: ṡ = L_s v for the probe body twist v = (vx, vy, vz, ωx, ωy, ωz) in {s}.

Two models of the out-of-plane columns (vz, ωx, ωy), both with the exact in-plane columns of eq 7:

- "paper" (eqs 10–23): the surface normal from an ellipsoid model with estimated semi-axes and pose,
  scaled as in eq 17 and projected as in eq 11. Approximate even when the model is exact
  (DESIGN.md); it is the paper's method and the baseline.
- "boundary": ṁ_ij = ∮ x^i y^j (ṗ·ν) ds with the contour's true normal speed; exact with the true
  surface normals (the mesh faces the plane cuts), model-free with estimated ones.

L_s = (∂s/∂m)·L_m, the moment rows L_m stacked in `features.MOMENT_INDICES` order.
"""

from __future__ import annotations

import numpy as np

from usvs.features import MOMENT_INDICES, feature_jacobian
from usvs.moments import polygon_moments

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
    """The coefficients A1..A6 and B1..B6 of eq 21 (each (6,)) from eqs 18–20.

    ñ = sRo·C·sRoᵀ·(sP − sto) with C = r·diag(1/a1², 1/a2², 1/a3²), r = (a1 + a2 + a3)/3 and sP = (x, y, 0):
    ñx·ñz = −(A1x² + A2xy + A3y² + A4x + A5y + A6), ñy·ñz = −(B1x² + … + B6).

    Args:
        sMo: (4, 4) estimated pose of the organ frame in {s}.
        axes: (3,) estimated semi-axes (a1, a2, a3) in metres.
    """
    axes = np.asarray(axes, float)
    r = axes.mean()
    R, t = sMo[:3, :3], sMo[:3, 3]
    Q = R @ np.diag(r / axes**2) @ R.T
    c = -Q @ t  # ñ = Q[:, 0]·x + Q[:, 1]·y + c

    def product(k: int) -> np.ndarray:
        """Coefficients of −ñ_k·ñz in the monomials (x², xy, y², x, y, 1)."""
        p, q = Q[k], Q[2]
        return -np.array(
            [
                p[0] * q[0],
                p[0] * q[1] + p[1] * q[0],
                p[1] * q[1],
                p[0] * c[2] + c[k] * q[0],
                p[1] * c[2] + c[k] * q[1],
                c[k] * c[2],
            ]
        )

    return product(0), product(1)


def paper_f(M: np.ndarray, A: np.ndarray, B: np.ndarray, i, j):
    """f_mij of eq 23 (needs moments up to order i + j + 1); i, j may be integer arrays."""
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


def paper_moment_interaction(M: np.ndarray, sMo: np.ndarray, axes) -> np.ndarray:
    """Rows L_mij (6, 6) of the moments in `MOMENT_INDICES` (eqs 7, 22, 23); M needs order ≥ 4."""
    if M.shape[0] < 5:
        raise ValueError(f"the paper's interaction matrix needs moments up to order 4, got order {M.shape[0] - 1}")
    A, B = paper_coefficients(sMo, axes)
    L = np.empty((len(MOMENT_INDICES), 6))
    L[:, [0, 1, 5]] = inplane_columns(M, _I, _J)
    L[:, 2] = paper_f(M, A, B, _I, _J)  # m_vz = f_mij
    L[:, 3] = paper_f(M, A, B, _I, _J + 1)  # m_ωx = f_m(i, j+1)
    L[:, 4] = -paper_f(M, A, B, _I + 1, _J)  # m_ωy = −f_m(i+1, j)
    return L


def paper_interaction(M: np.ndarray, sMo: np.ndarray, axes) -> np.ndarray:
    """The paper's L_s (5, 6) for s = (xg, yg, α, l1, a): eqs 7 and 20–23 with the given estimates.

    Args:
        M: moments (order ≥ 4) of the current (or desired) section, from `polygon_moments`.
        sMo: (4, 4) estimated organ pose in {s} (eq 27).
        axes: (3,) estimated ellipsoid semi-axes in metres.
    """
    return feature_jacobian(M) @ paper_moment_interaction(M, sMo, axes)


def boundary_moment_interaction(contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Rows L_mij (6, 6) from the contour integral ṁ_ij = ∮ x^i y^j (ṗ·ν) ds.

    The normal speed ṗ·ν of the contour is, per unit twist component,
      vx: −νx,  vy: −νy,  ωz: y·νx − x·νy      (the rigid in-plane field (−vx + yωz, −vy − xωz)),
      vz: −k,   ωx: −k·y, ωy: k·x             with k = nz / sqrt(nx² + ny²) (vpz = vz + yωx − xωy, eq 10),
    where ν is the outward normal of the polygon edge and n the unit outward surface normal on it. The
    in-plane norm sqrt(nx² + ny²) is clamped below at `MIN_INPLANE_NORMAL`. The speed is linear along
    each edge, so 2-point Gauss–Legendre quadrature per edge is exact for moments of order ≤ 2.

    Args:
        contour: (N, 2) polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] belongs to edge k → k+1.
    """
    P = np.asarray(contour, float)
    n = np.asarray(normals, float)
    edge = np.roll(P, -1, axis=0) - P
    signed_area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    # ν·ds = (dy, −dx) for a counter-clockwise contour.
    nu_ds = np.stack([edge[:, 1], -edge[:, 0]], axis=1) * np.sign(signed_area)
    k = n[:, 2] / np.maximum(np.hypot(n[:, 0], n[:, 1]), MIN_INPLANE_NORMAL)
    length = np.hypot(edge[:, 0], edge[:, 1])

    t = 0.5 + np.array([-0.5, 0.5]) / np.sqrt(3.0)  # 2-point Gauss–Legendre on [0, 1], weights ½
    x = (P[:, 0, None] + edge[:, 0, None] * t).ravel()
    y = (P[:, 1, None] + edge[:, 1, None] * t).ravel()
    nux = np.repeat(nu_ds[:, 0], 2) * 0.5
    nuy = np.repeat(nu_ds[:, 1], 2) * 0.5
    kds = np.repeat(k * length, 2) * 0.5
    speed = np.stack([-nux, -nuy, -kds, -kds * y, kds * x, y * nux - x * nuy], axis=1)  # (2N, 6) · ds
    weights = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y])  # x^i y^j, (6, 2N)
    return weights @ speed


def boundary_interaction(contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The exact (with true normals) L_s (5, 6) from the boundary form (DESIGN.md).

    Args:
        contour: (N, 2) section polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] for segment contour[k] → contour[k+1].
    """
    return feature_jacobian(polygon_moments(contour, order=2)) @ boundary_moment_interaction(contour, normals)
