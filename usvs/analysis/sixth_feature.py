"""Candidate sixth features: in-plane-invariant, dimensionless functions of the central moments.

The five features s = (xg, yg, α, l1, a) leave one direction of probe motion unobservable (docs/design.md).
A sixth feature s6 invariant to in-plane motion keeps the in-plane block of eq 9 decoupled, so the 6×6 L̂ is
invertible iff the out-of-plane 3×3 block of (l1, a, s6) is. `candidates` lists the ones studied
(Hu/Flusser invariants, principal-frame skewness products, phases, fourth-order ones), all unaffected by
the α → α + π ambiguity; `candidate_gradients` their derivatives with respect to the raw moments.
"""

from __future__ import annotations

import math

import numpy as np

from usvs.vision.features import wrap_half_pi
from usvs.vision.moments import polygon_moments

ORDER = 4
#: The raw moments (i, j) with i + j ≤ ORDER, in the order of `usvs.vision.interaction.boundary_moment_rows`.
INDICES = [(i, k - i) for k in range(ORDER + 1) for i in range(k, -1, -1)]


def central_moments(M: np.ndarray) -> tuple[float, dict[tuple[int, int], float]]:
    """(a, {(p, q): μ_pq}) for p + q ≤ ORDER from raw moments M."""
    a = M[0, 0]
    xg, yg = M[1, 0] / a, M[0, 1] / a
    mu = {}
    for p in range(ORDER + 1):
        for q in range(ORDER + 1 - p):
            mu[p, q] = sum(
                math.comb(p, r) * math.comb(q, t) * (-xg) ** (p - r) * (-yg) ** (q - t) * M[r, t]
                for r in range(p + 1)
                for t in range(q + 1)
            )
    return a, mu




def candidates(M: np.ndarray) -> dict[str, float]:
    """All candidate sixth features of a section with moments M (order 4).

    Complex moments c_pq = ∬ (x + iy)^p (x − iy)^q (centred) turn by e^{i(p−q)θ} under an in-plane rotation
    θ; the primed ones are in the principal frame (rotated by −α), c'_pq = c_pq·e^{−i(p−q)α}, which flips
    sign under α → α + π when p − q is odd, so odd ones only enter squared or as products. Third-order
    quantities are divided by a·l1³, fourth-order ones by a·l1⁴.
    """
    a, mu = central_moments(M)
    d = mu[2, 0] - mu[0, 2]
    l1 = math.sqrt(2.0 / a * (mu[2, 0] + mu[0, 2] + math.hypot(d, 2.0 * mu[1, 1])))
    alpha = 0.5 * math.atan2(2.0 * mu[1, 1], d)
    n3, n4 = a * l1**3, a * l1**4
    c30 = complex(mu[3, 0] - 3 * mu[1, 2], 3 * mu[2, 1] - mu[0, 3]) / n3
    c21 = complex(mu[3, 0] + mu[1, 2], mu[2, 1] + mu[0, 3]) / n3
    c31 = complex(mu[4, 0] - mu[0, 4], 2 * (mu[3, 1] + mu[1, 3])) / n4
    c40 = complex(mu[4, 0] - 6 * mu[2, 2] + mu[0, 4], 4 * (mu[3, 1] - mu[1, 3])) / n4
    c22 = (mu[4, 0] + 2 * mu[2, 2] + mu[0, 4]) / n4
    r1, r2 = complex(math.cos(alpha), -math.sin(alpha)), complex(math.cos(2 * alpha), -math.sin(2 * alpha))
    p30, p21, p31, p40 = c30 * r1**3, c21 * r1, c31 * r2, c40 * r2 * r2
    # principal-frame third-order moments (sign flips with α → α + π)
    m30, m03 = (p30.real + 3 * p21.real) / 4, (3 * p21.imag - p30.imag) / 4
    m21, m12 = (p30.imag + p21.imag) / 4, (p21.real - p30.real) / 4
    phase21 = math.atan2(p21.imag, p21.real)
    phase30 = math.atan2(p30.imag, p30.real)
    return {
        "arg c'21": wrap_half_pi(phase21),
        "arg c'30": wrap_half_pi(phase30),
        "sin 2arg c'21": (p21 * p21).imag / abs(p21) ** 2,
        "Im c'21^2/|c21|": (p21 * p21).imag / abs(p21),
        "|c21|": abs(c21),
        "|c30|": abs(c30),
        "|T3|": math.sqrt(abs(c30) ** 2 + 3 * abs(c21) ** 2) / 2,
        "phi3=|c30|^2": abs(c30) ** 2,
        "phi4=|c21|^2": abs(c21) ** 2,
        "Re c'21^2": (p21 * p21).real,
        "Im c'21^2": (p21 * p21).imag,
        "Re c'30 c'21*": (p30 * p21.conjugate()).real,
        "Im c'30 c'21*": (p30 * p21.conjugate()).imag,
        "mu'30^2": m30 * m30,
        "mu'30 mu'12": m30 * m12,
        "mu'21 mu'03": m21 * m03,
        "mu'30 mu'03": m30 * m03,
        "mu'21 mu'12": m21 * m12,
        "|mu'30|": abs(m30),
        "|mu'03|": abs(m03),
        "c22": c22,
        "Re c'31": p31.real,
        "Im c'31": p31.imag,
        "Re c'40": p40.real,
        "Im c'40": p40.imag,
    }


NAMES = tuple(candidates(polygon_moments(np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 2.0], [0.0, 1.0]]), ORDER)))


_ANGLES = [k for k, name in enumerate(NAMES) if name.startswith("arg")]


def candidate_gradients(M: np.ndarray) -> np.ndarray:
    """∂(candidates)/∂m (C, K) for the moments of INDICES, central differences in dimensionless moments."""
    a = M[0, 0]
    length = math.sqrt(a)
    G = np.empty((len(NAMES), len(INDICES)))
    for k, (i, j) in enumerate(INDICES):
        h = 1e-6 * a * length ** (i + j)
        Mp, Mm = M.copy(), M.copy()
        Mp[i, j] += h
        Mm[i, j] -= h
        diff = np.array(list(candidates(Mp).values())) - np.array(list(candidates(Mm).values()))
        diff[_ANGLES] = [wrap_half_pi(v) for v in diff[_ANGLES]]
        G[:, k] = diff / (2 * h)
    return G


