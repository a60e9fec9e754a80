"""Visual features s = (xg, yg, α, l1, a) from image moments (paper eqs 8, 24, 25, corrected).

Corrections to the paper (docs/design.md): α = ½·atan2(2μ11, μ20 − μ02) (eq 8 prints μ20 + μ02), and
l1 = sqrt((2/a)(μ20 + μ02 + sqrt((μ20 − μ02)² + 4μ11²))) (eq 25 drops the outer square root), so
that l1 is the semi-major axis of the ellipse with the same second moments, in metres.
"""

from __future__ import annotations

import math

import numpy as np

from usvs.errors import NumericalFault
from usvs.vision.compiled_features import jacobian_rows
from usvs.vision.compiled_moments import frame_kernel

FEATURE_NAMES = ("xg", "yg", "alpha", "l1", "a")
FEATURE_UNITS = ("m", "m", "rad", "m", "m^2")

#: Error scale for norms and tolerances: (1 mm, 1 mm, 1°, 1 mm, 10 mm²).
SCALE = np.array([1e-3, 1e-3, np.deg2rad(1.0), 1e-3, 10e-6])

#: The moments the features depend on, in the column order of `feature_jacobian`.
MOMENT_INDICES = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))

_HALF_PI = 0.5 * math.pi


def central_moments(M: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """(a, xg, yg, μ20, μ02, μ11) from the moment array M (M[i, j] = m_ij, order ≥ 2), as plain floats."""
    (m00, m01, m02), (m10, m11, _), (m20, _, _) = M[:3, :3].tolist()
    if m00 == 0.0:
        m00 = np.float64(m00)  # numpy's inf/NaN (with a warning) rather than ZeroDivisionError
    xg, yg = m10 / m00, m01 / m00
    return m00, xg, yg, m20 - m00 * xg * xg, m02 - m00 * yg * yg, m11 - m00 * xg * yg


def wrap_half_pi(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an orientation defined modulo π (α, in radians) into (−π/2, π/2]; float or array of any shape.

    π/2 − ((π/2 − angle) mod π). A float (np.float64 included) takes Python's %, which has numpy's sign
    rule and gives the same bits as np.mod, without the ufunc overhead; anything else goes through np.mod.
    """
    if isinstance(angle, float):
        return _HALF_PI - (_HALF_PI - angle) % math.pi
    return _HALF_PI - np.mod(_HALF_PI - angle, math.pi)


def _sqrt(x: float) -> float:
    """math.sqrt that returns NaN for negative input (as np.sqrt, without the warning)."""
    return math.sqrt(x) if x >= 0.0 else math.nan


def features(M: np.ndarray) -> np.ndarray:
    """Features s = (xg, yg, α, l1, a) (5,) in m, m, rad, m, m² from moments M (order ≥ 2).

    Eqs 8, 24, 25 with the two corrections of docs/design.md. α ∈ (−π/2, π/2].
    """
    if not M[0, 0] > 0.0:
        raise NumericalFault(f"features need a positive area m00, got {M[0, 0]}")
    a, xg, yg, mu20, mu02, mu11 = central_moments(M)
    d = mu20 - mu02
    delta = math.hypot(d, 2.0 * mu11)
    alpha = wrap_half_pi(0.5 * math.atan2(2.0 * mu11, d))
    l1 = _sqrt(2.0 / a * (mu20 + mu02 + delta))
    return np.array([xg, yg, alpha, l1, a])


def feature_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """Error s − s* (5,), with the α component wrapped into (−π/2, π/2] (α is defined modulo π)."""
    e = np.subtract(s, s_star, dtype=float)
    e[2] = wrap_half_pi(float(e[2]))
    return e


def error_norm(error: np.ndarray) -> float:
    """‖error / SCALE‖: the dimensionless error norm used for tolerances (docs/design.md)."""
    scaled = np.asarray(error, dtype=float) / SCALE
    return math.sqrt(scaled @ scaled)  # what np.linalg.norm computes for a vector


def feature_jacobian(M: np.ndarray) -> np.ndarray:
    """Analytic ∂s/∂m (5, 6): features against the moments of `MOMENT_INDICES` (`usvs.vision.compiled_features`).

    Columns follow (m00, m10, m01, m20, m11, m02); M: moments of order ≥ 2. For a circular section (μ20 = μ02,
    μ11 = 0) α is undefined; its row is then set to zero and the l1 row uses the limit Δ → 0 on one side. A
    degenerate section (zero area or l1) gives numpy's inf/NaN (with a warning).
    """
    J = np.empty((5, 6))
    frame_kernel(jacobian_rows)(M, J)
    return J
