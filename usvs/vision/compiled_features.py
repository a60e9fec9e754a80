"""∂s/∂m of the paper's five features (eqs 8, 24, 25), one plain-Python kernel compiled by numba where it pays.

`usvs.vision.features.feature_jacobian` runs every image (in each L̂): as Python float arithmetic it costs ~9 µs,
compiled ~1 µs. The kernel follows `usvs.sim.compiled`'s pattern: a plain function on float64 arrays (``math``
only, no fast-math), the same floats bit for bit interpreted or compiled by `usvs.sim.compiled.jitted`;
`usvs.vision.compiled_moments.frame_kernel` decides which one runs.
"""

from __future__ import annotations

import math

import numpy as np


def jacobian_rows(M: np.ndarray, J: np.ndarray) -> None:
    """J (5, 6) ← ∂s/∂m of s = (xg, yg, α, l1, a) against the moments (m00, m10, m01, m20, m11, m02) (m^2..m^4) of
    M (M[i, j] = m_ij, order ≥ 2).

    With the centred moments μ20 = m20 − m00·xg², μ02, μ11, d = μ20 − μ02, S = μ20 + μ02 and Δ² = d² + 4μ11²:
    dα = (d·dμ11 − μ11·dd)/Δ², dΔ = (d·dd + 4μ11·dμ11)/Δ and, l1² = (2/a)(S + Δ), dl1 = d(l1²)/(2·l1). For a
    circular section (Δ² ≤ 10⁻¹²·S²) α is undefined: its row is zero and the l1 row takes Δ → 0 on one side.
    A degenerate section (m00 = 0 or l1 = 0) divides by zero: inf/NaN, compiled (numba's numpy error model) as
    interpreted (M's entries are numpy floats).
    """
    m00, m10, m01, m20, m11, m02 = M[0, 0], M[1, 0], M[0, 1], M[2, 0], M[1, 1], M[0, 2]
    a = m00
    xg, yg = m10 / m00, m01 / m00
    mu20, mu02, mu11 = m20 - m00 * xg * xg, m02 - m00 * yg * yg, m11 - m00 * xg * yg
    # Differentials against (m00, m10, m01, m20, m11, m02) of the centred moments (μ20 = m20 − m10²/m00, …):
    #   dμ20 = (xg², −2xg, 0, 1, 0, 0), dμ02 = (yg², 0, −2yg, 0, 0, 1), dμ11 = (xg·yg, −yg, −xg, 0, 1, 0),
    # hence of d = μ20 − μ02 and S = μ20 + μ02:
    xx, yy, xy = xg * xg, yg * yg, xg * yg
    d_d = (xx - yy, -2.0 * xg, 2.0 * yg, 1.0, 0.0, -1.0)
    d_S = (xx + yy, -2.0 * xg, -2.0 * yg, 1.0, 0.0, 1.0)
    d_mu11 = (xy, -yg, -xg, 0.0, 1.0, 0.0)
    d = mu20 - mu02
    delta2 = d * d + 4.0 * mu11 * mu11
    delta = math.sqrt(delta2) if delta2 >= 0.0 else math.nan
    S = mu20 + mu02
    l1_squared = 2.0 / a * (S + delta)
    two_l1 = 2.0 * (math.sqrt(l1_squared) if l1_squared >= 0.0 else math.nan)
    circular = not delta2 > 1e-12 * S * S
    c = 2.0 / a
    for k in range(6):
        J[0, k] = J[1, k] = J[4, k] = 0.0
        # α = ½ atan2(2μ11, d): dα = (d·dμ11 − μ11·dd) / Δ²;  Δ = sqrt(d² + 4μ11²): dΔ = (d·dd + 4μ11·dμ11) / Δ.
        J[2, k] = 0.0 if circular else (d * d_mu11[k] - mu11 * d_d[k]) / delta2
        d_delta = 0.0 if circular else (d * d_d[k] + 4.0 * mu11 * d_mu11[k]) / delta
        # l1² = (2/a)(S + Δ): d(l1²) = −(2/a²)(S + Δ)·da + (2/a)(dS + dΔ), da = (1, 0, …); dl1 = d(l1²) / (2 l1).
        if k == 0:
            J[3, 0] = (-2.0 / (a * a) * (S + delta) + c * (d_S[0] + d_delta)) / two_l1
        else:
            J[3, k] = c * (d_S[k] + d_delta) / two_l1
    J[0, 0], J[0, 1] = -xg / a, 1.0 / a
    J[1, 0], J[1, 2] = -yg / a, 1.0 / a
    J[4, 0] = 1.0
