"""Visual features s = (xg, yg, α, l1, a) from image moments (paper eqs 8, 24, 25, corrected).

Corrections to the paper (DESIGN.md): α = ½·atan2(2μ11, μ20 − μ02) (eq 8 prints μ20 + μ02), and
l1 = sqrt((2/a)(μ20 + μ02 + sqrt((μ20 − μ02)² + 4μ11²))) (eq 25 drops the outer square root), so
that l1 is the semi-major axis of the ellipse with the same second moments, in metres.
"""

from __future__ import annotations

import numpy as np

from usvs.ellipsoid import wrap_half_pi

FEATURE_NAMES = ("xg", "yg", "alpha", "l1", "a")
FEATURE_UNITS = ("m", "m", "rad", "m", "m^2")

#: Error scale for norms and tolerances: (1 mm, 1 mm, 1°, 1 mm, 10 mm²).
SCALE = np.array([1e-3, 1e-3, np.deg2rad(1.0), 1e-3, 10e-6])

#: The moments the features depend on, in the column order of `feature_jacobian`.
MOMENT_INDICES = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))


def central_moments(M: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """(a, xg, yg, μ20, μ02, μ11) from the moment array M (M[i, j] = m_ij, order ≥ 2)."""
    a = M[0, 0]
    xg, yg = M[1, 0] / a, M[0, 1] / a
    mu20 = M[2, 0] - a * xg * xg
    mu02 = M[0, 2] - a * yg * yg
    mu11 = M[1, 1] - a * xg * yg
    return a, xg, yg, mu20, mu02, mu11


def features(M: np.ndarray) -> np.ndarray:
    """Features s = (xg, yg, α, l1, a) (5,) in m, m, rad, m, m² from moments M (order ≥ 2).

    Eqs 8, 24, 25 with DESIGN.md's two corrections. α ∈ (−π/2, π/2].
    """
    if not M[0, 0] > 0.0:
        raise ValueError(f"features need a positive area m00, got {M[0, 0]}")
    a, xg, yg, mu20, mu02, mu11 = central_moments(M)
    d = mu20 - mu02
    delta = np.hypot(d, 2.0 * mu11)
    alpha = wrap_half_pi(0.5 * np.arctan2(2.0 * mu11, d))
    l1 = np.sqrt(2.0 / a * (mu20 + mu02 + delta))
    return np.array([xg, yg, alpha, l1, a])


def feature_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """Error s − s* (5,), with the α component wrapped into (−π/2, π/2] (α is defined modulo π)."""
    e = np.asarray(s, float) - np.asarray(s_star, float)
    e[2] = wrap_half_pi(e[2])
    return e


def error_norm(error: np.ndarray) -> float:
    """‖error / SCALE‖: the dimensionless error norm used for tolerances (DESIGN.md)."""
    return float(np.linalg.norm(np.asarray(error, float) / SCALE))


def feature_jacobian(M: np.ndarray) -> np.ndarray:
    """Analytic ∂s/∂m (5, 6): features against the moments of `MOMENT_INDICES`.

    Columns follow (m00, m10, m01, m20, m11, m02). For a circular section (μ20 = μ02, μ11 = 0) α is
    undefined; its row is then set to zero and the l1 row uses the limit Δ → 0 on one side.
    """
    a, xg, yg, mu20, mu02, mu11 = central_moments(M)
    # Centred moments against (m00, m10, m01, m20, m11, m02).
    d_mu20 = np.array([xg * xg, -2.0 * xg, 0.0, 1.0, 0.0, 0.0])
    d_mu02 = np.array([yg * yg, 0.0, -2.0 * yg, 0.0, 0.0, 1.0])
    d_mu11 = np.array([xg * yg, -yg, -xg, 0.0, 1.0, 0.0])
    d_a = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    J = np.zeros((5, 6))
    J[0] = [-xg / a, 1.0 / a, 0.0, 0.0, 0.0, 0.0]
    J[1] = [-yg / a, 0.0, 1.0 / a, 0.0, 0.0, 0.0]
    d = mu20 - mu02
    delta2 = d * d + 4.0 * mu11 * mu11
    delta = np.sqrt(delta2)
    S = mu20 + mu02
    tiny = 1e-12 * S * S
    if delta2 > tiny:
        # α = ½ atan2(2μ11, d): dα = (d·dμ11 − μ11·(dμ20 − dμ02)) / Δ².
        J[2] = (d * d_mu11 - mu11 * (d_mu20 - d_mu02)) / delta2
        d_delta = (d * (d_mu20 - d_mu02) + 4.0 * mu11 * d_mu11) / delta
    else:
        d_delta = np.zeros(6)
    l1_sq = 2.0 / a * (S + delta)
    d_l1_sq = -2.0 / (a * a) * (S + delta) * d_a + 2.0 / a * (d_mu20 + d_mu02 + d_delta)
    J[3] = d_l1_sq / (2.0 * np.sqrt(l1_sq))
    J[4] = d_a
    return J
