"""A sixth feature that makes the probe pose locally unique: s = (xg, yg, α, l1, a, χ).

The five features of the paper (eqs 8, 24, 25) leave one direction of out-of-plane motion free: a
one-parameter family of probe poses cuts sections with the same (a, l1) (docs/design.md). For a non-symmetric
organ a feature of the section's shape beyond its second moments removes it. The one used here is the
principal-axes skew χ, built from the centred complex moments c_pq = ∬ (x̃ + iỹ)^p (x̃ − iỹ)^q dx dy
(x̃ = x − xg, ỹ = y − yg):

    c20 = (μ20 − μ02) + 2iμ11 = Δ·e^{2iα},   c21 = (μ30 + μ12) + i(μ21 + μ03),
    χ = Im(c21²·c̄20) / (Δ·(a·l1³)²) = Im(c'21²)/(a·l1³)² = 2·b1·b2/(a·l1³)²,

where c'21 = c21·e^{−iα} = b1 + i·b2 is c21 in the principal frame: b = ∬ r̃²·(x̃', ỹ') is the r²-weighted
shift of the section (where its outer part lies) along the major (b1) and minor (b2) axes. χ is
dimensionless, −Im(c12²·c20) of Flusser's basis of rotation invariants normalised by |c20|·(a·l1³)². Under
an in-plane rotation θ, c21 turns by e^{iθ} and c20 by e^{2iθ}, so χ is invariant to in-plane motion
(vx, vy, ωz): like a and l1 it is driven by (vz, ωx, ωy) only, and the in-plane block of eq 9 stays
decoupled. It uses c20 rather than α, so the α → α + π ambiguity cannot reach it (b → −b leaves b1·b2
unchanged). It is chiral: a mirror image of the section has −χ, so unlike |c30|, Hu's invariants or a, l1
it tells a section from its mirror image, and it has a non-zero gradient on the poses whose sections are
mirror-symmetric (a reflection-invariant feature folds there, which is where the servo stalls on organs
with a symmetry plane, like the egg). Chosen by `benchmarks/features6.py` among 25 in-plane-invariant
candidates of order 3 and 4 on the conditioning of the 6×6 L̂ and on the convergence domain of the
kinematic servo. On the CT-like kidney and liver (no mirror plane; `benchmarks/features6.py --organs kidney
liver`), with units refitted there, a few candidates condition the 6×6 L better (median cond with rows and
columns scaled: Im c'40 87 / 96, Im c'21²/|c21| 107 / 87, χ 152 / 118), yet in the closed loop with the
estimated L̂ at the current image from 20 paired 5 mm / 10° starts per organ (`usvs.analysis.pose_trials`, the
alternatives with rows by central differences; the same image planes, the probe placed elsewhere in them) χ reaches the
pose most often (χ 20 / 19, Im c'21²/|c21| 20 / 16, Im c'40 15 / 11), so χ stays (with the shipped kidney_six and
liver_six: 20 / 18, `benchmarks/six_features.py`).

Degenerate cases: α undefined (circular section, Δ = 0): the χ row is zero, as the α row of
`usvs.vision.features.feature_jacobian`. A section symmetric about one of its principal axes has χ = 0 with a
generally non-zero row (χ changes sign there); a centrally symmetric one (every ellipse, hence every
section of an ellipsoid) has c21 = 0, χ ≡ 0 and a zero row (rank 5, as with 5 features).
"""

from __future__ import annotations

import math

import numpy as np

from usvs.vision.features import SCALE, central_moments, feature_jacobian, features
from usvs.vision.interaction import boundary_moment_rows
from usvs.vision.moments import polygon_moments

FEATURE6_NAMES = ("xg", "yg", "alpha", "l1", "a", "chi")
FEATURE6_UNITS = ("m", "m", "rad", "m", "m^2", "1")

#: Error scale (1 mm, 1 mm, 1°, 1 mm, 10 mm², 1e-6): the unit of χ is the median norm of its row of L over
#: random cuts of the heart and the egg, per what 1 mm is for the l1 row (benchmarks/features6.py), so that
#: the χ row weighs like the l1 row in error norms, tolerances and condition numbers. (χ is quadratic in
#: the normalised third-order moments: |χ| over random cuts, 10/50/90th percentiles, is 1e-7/4e-6/4e-5 for
#: the heart and 4e-10/3e-7/3e-6 for the near-symmetric egg.)
SCALE6 = np.append(SCALE, 1e-6)

#: The moments of order ≤ 3 the six features depend on, in the column order of `feature6_jacobian`
#: (the first six are `usvs.vision.features.MOMENT_INDICES`).
MOMENT6_INDICES = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3))


def _third_order(M: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """(xg, yg, μ30, μ21, μ12, μ03) from raw moments M (order ≥ 3), as plain floats."""
    a = float(M[0, 0])
    xg, yg = float(M[1, 0]) / a, float(M[0, 1]) / a
    m20, m11, m02 = float(M[2, 0]), float(M[1, 1]), float(M[0, 2])
    m30, m21, m12, m03 = float(M[3, 0]), float(M[2, 1]), float(M[1, 2]), float(M[0, 3])
    mu30 = m30 - 3.0 * xg * m20 + 2.0 * a * xg**3
    mu21 = m21 - 2.0 * xg * m11 - yg * m20 + 2.0 * a * xg * xg * yg
    mu12 = m12 - 2.0 * yg * m11 - xg * m02 + 2.0 * a * xg * yg * yg
    mu03 = m03 - 3.0 * yg * m02 + 2.0 * a * yg**3
    return xg, yg, mu30, mu21, mu12, mu03


def complex_moments(M: np.ndarray) -> tuple[complex, complex]:
    """The centred complex moments (c20 in m⁴, c21 in m⁵) of a section with raw moments M (order ≥ 3)."""
    _, _, mu20, mu02, mu11 = central_moments(M)[1:]
    _, _, mu30, mu21, mu12, mu03 = _third_order(M)
    return complex(mu20 - mu02, 2.0 * mu11), complex(mu30 + mu12, mu21 + mu03)


def _chi(a: float, l1: float, d: float, mu11: float, P: float, Q: float) -> tuple[float, float, float]:
    """(χ, N, Δ) with c20 = d + 2iμ11, c21 = P + iQ: N = Im(c21²·c̄20)/2 = P·Q·d − (P² − Q²)·μ11."""
    N = P * Q * d - (P * P - Q * Q) * mu11
    delta = math.hypot(d, 2.0 * mu11)
    norm = a * l1**3
    return (2.0 * N / (delta * norm * norm) if delta > 0.0 else 0.0), N, delta


def features6(M: np.ndarray) -> np.ndarray:
    """Features s = (xg, yg, α, l1, a, χ) (6,) in m, m, rad, m, m², 1 from moments M (order ≥ 3).

    The first five are `usvs.vision.features.features`; χ = Im(c21²·c̄20)/(|c20|·(a·l1³)²) (module docstring),
    0 for a circular section (α undefined).
    """
    if M.shape[0] < 4:
        raise ValueError(f"the sixth feature needs moments up to order 3, got order {M.shape[0] - 1}")
    s = features(M)
    c20, c21 = complex_moments(M)
    chi = _chi(float(s[4]), float(s[3]), c20.real, 0.5 * c20.imag, c21.real, c21.imag)[0]
    return np.append(s, chi)


def _central_gradient(p: int, q: int, a: float, xg: float, yg: float, mu2: dict) -> np.ndarray:
    """∂μ_pq/∂m (10,) against `MOMENT6_INDICES` for a third-order central moment (p + q = 3).

    μ_pq = Σ C(p,r)·C(q,t)·(−xg)^(p−r)·(−yg)^(q−t)·m_rt (sum over r ≤ p, t ≤ q) at fixed centre, plus the
    centre's own motion: ∂μ_pq/∂xg = −p·μ_(p−1,q), ∂μ_pq/∂yg = −q·μ_(p,q−1) (μ10 = μ01 = 0), with
    dxg = (dm10 − xg·dm00)/a and dyg = (dm01 − yg·dm00)/a. mu2: {(2, 0): μ20, (1, 1): μ11, (0, 2): μ02}.
    """
    g = np.zeros(len(MOMENT6_INDICES))
    for k, (r, t) in enumerate(MOMENT6_INDICES):
        if r <= p and t <= q:
            g[k] = math.comb(p, r) * math.comb(q, t) * (-xg) ** (p - r) * (-yg) ** (q - t)
    d_xg = -p * mu2.get((p - 1, q), 0.0) / a  # (∂μ_pq/∂xg)·(∂xg/∂m10)
    d_yg = -q * mu2.get((p, q - 1), 0.0) / a
    g[0] -= xg * d_xg + yg * d_yg  # ∂xg/∂m00 = −xg/a, ∂yg/∂m00 = −yg/a
    g[1] += d_xg
    g[2] += d_yg
    return g


def feature6_jacobian(M: np.ndarray) -> np.ndarray:
    """Analytic ∂s/∂m (6, 10) of s = (xg, yg, α, l1, a, χ) against the moments of `MOMENT6_INDICES`.

    Rows 0–4 are `usvs.vision.features.feature_jacobian` (zero against the third-order moments). Row 5, with
    c20 = d + 2iμ11, c21 = P + iQ, N = P·Q·d − (P² − Q²)·μ11 and χ = 2N/(Δ·a²·l1⁶):
      dN = (Q·d − 2P·μ11)·dP + (P·d + 2Q·μ11)·dQ + P·Q·dd − (P² − Q²)·dμ11,
      dΔ = (d·dd + 4μ11·dμ11)/Δ,
      dχ = 2·dN/(Δ·a²·l1⁶) − χ·(dΔ/Δ + 2·da/a + 6·dl1/l1),
    dP = dμ30 + dμ12 and dQ = dμ21 + dμ03 from `_central_gradient`, dd = dμ20 − dμ02. For a circular
    section (Δ² below 1e-12·(μ20 + μ02)², the threshold of the α row) the row is zero.
    """
    if M.shape[0] < 4:
        raise ValueError(f"the sixth feature needs moments up to order 3, got order {M.shape[0] - 1}")
    J = np.zeros((6, len(MOMENT6_INDICES)))
    J[:5, :6] = feature_jacobian(M)
    a, _, _, mu20, mu02, mu11 = central_moments(M)
    xg, yg, mu30, mu21, mu12, mu03 = _third_order(M)
    d = mu20 - mu02
    if not d * d + 4.0 * mu11 * mu11 > 1e-12 * (mu20 + mu02) ** 2:
        return J
    l1 = float(features(M)[3])
    P, Q = mu30 + mu12, mu21 + mu03
    chi, N, delta = _chi(a, l1, d, mu11, P, Q)
    mu2 = {(2, 0): mu20, (1, 1): mu11, (0, 2): mu02}
    d30, d21, d12, d03 = (_central_gradient(p, 3 - p, a, xg, yg, mu2) for p in (3, 2, 1, 0))
    dP, dQ = d30 + d12, d21 + d03
    dd = np.zeros(len(MOMENT6_INDICES))  # d(μ20 − μ02) and dμ11 (as in `feature_jacobian`)
    dd[:6] = (xg * xg - yg * yg, -2.0 * xg, 2.0 * yg, 1.0, 0.0, -1.0)
    dmu11 = np.zeros(len(MOMENT6_INDICES))
    dmu11[:6] = (xg * yg, -yg, -xg, 0.0, 1.0, 0.0)
    dN = (Q * d - 2.0 * P * mu11) * dP + (P * d + 2.0 * Q * mu11) * dQ + P * Q * dd - (P * P - Q * Q) * dmu11
    d_delta = (d * dd + 4.0 * mu11 * dmu11) / delta
    norm = a * l1**3
    J[5] = 2.0 * dN / (delta * norm * norm) - chi * (d_delta / delta + 6.0 / l1 * J[3])
    J[5, 0] -= 2.0 * chi / a
    return J


def boundary_interaction6(contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The exact (with true normals) L_s (6, 6) of s = (xg, yg, α, l1, a, χ) from the boundary form.

    L_s = (∂s/∂m)·L_m with L_m the rows of the moments of order ≤ 3 from ṁ_ij = ∮ x^i y^j (ṗ·ν) ds
    (`usvs.vision.interaction.boundary_moment_rows`, the one implementation of the boundary form; 3-point
    Gauss–Legendre per edge, exact for order 3). Rows 0–4 equal `usvs.vision.interaction.boundary_interaction`
    to rounding (that one integrates with 2 nodes).

    Args:
        contour: (N, 2) section polygon in {s}, metres, either winding.
        normals: (N, 3) unit outward surface normals in {s}; normals[k] for segment contour[k] → contour[k+1].
    """
    M = polygon_moments(contour, order=3)
    return feature6_jacobian(M) @ boundary_moment_rows(contour, normals, MOMENT6_INDICES)
