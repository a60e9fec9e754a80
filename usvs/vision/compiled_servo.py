"""The element-wise steps of the control law (eq 28), plain-Python kernels compiled by numba where it pays.

`usvs.vision.servo.control_twist` runs every image (25 Hz): between its LAPACK SVD and its two BLAS products (numpy's
and scipy's, kept: a loop would not reproduce their sums bit for bit) it did a dozen small numpy operations (the
finiteness test, the row scaling, the damped singular values, the saturation), each ~1 µs of call overhead, two to
three times that inside the loop where the control ticks between images leave the caches cold. These kernels do the
same element-wise floats in three calls. They follow `usvs.sim.compiled`'s pattern: plain functions on float64 arrays
(``math`` only, no fast-math), the same floats bit for bit interpreted or compiled by `usvs.sim.compiled.jitted`;
`usvs.vision.compiled_moments.frame_kernel` decides which one runs.
"""

from __future__ import annotations

import math

import numpy as np


def scaled_system(L_hat: np.ndarray, error: np.ndarray, scale: np.ndarray, gain: float, A: np.ndarray,
                  scaled_error: np.ndarray, target: np.ndarray) -> bool:
    """The row-scaled system of eq 28: A (k, 6) ← L̂/scale (row i divided by scale[i]), scaled_error (k,) ←
    error/scale, target (k,) ← gain·scaled_error, for L̂ (k, 6), the feature error (k,) and its scales (k,); numpy's
    ``L_hat / scale[:, None]``, ``error / scale`` and ``gain * scaled_error`` bit for bit. Returns False, with the
    outputs not all written, when an entry of L̂ or of the error is not finite."""
    k = L_hat.shape[0]
    for i in range(k):
        if not math.isfinite(error[i]):
            return False
        for j in range(L_hat.shape[1]):
            if not math.isfinite(L_hat[i, j]):
                return False
    for i in range(k):
        for j in range(L_hat.shape[1]):
            A[i, j] = L_hat[i, j] / scale[i]
        scaled_error[i] = error[i] / scale[i]
        target[i] = gain * scaled_error[i]
    return True


def singular_value_factors(sigma: np.ndarray, damped: bool, mu: float, inv: np.ndarray) -> float:
    """inv (n,) ← the factors that replace the singular values σ (n,) (descending) in L̂⁺ = V·diag(inv)·Uᵀ: damped,
    σ/(σ² + μ) (μ = damping·σ_max², from the caller); else the pseudo-inverse's 1/σ where σ > 10⁻¹²·σ_max, 0 below
    (numpy's ``np.where(sigma > 1e-12 * smax, 1.0 / np.where(sigma > 0, sigma, 1.0), 0.0)`` bit for bit). Returns the
    condition number σ_max/σ_min (inf when σ_min is 0)."""
    n = sigma.shape[0]
    smax, smin = sigma[0], sigma[n - 1]
    threshold = 1e-12 * smax
    for i in range(n):
        x = sigma[i]
        if damped:
            inv[i] = x / (x * x + mu)
        else:
            inv[i] = 1.0 / (x if x > 0.0 else 1.0) if x > threshold else 0.0
    return smax / smin if smin > 0.0 else math.inf


def saturated(twist: np.ndarray, max_linear: float, max_angular: float, out: np.ndarray) -> float:
    """out (6,) ← twist (6,) (v, ω) scaled by k = min(1, max_linear/‖v‖, max_angular/‖ω‖) (a zero part sets no
    bound), as Python's ``min`` picks it; returns k (`usvs.vision.servo.saturate`)."""
    vx, vy, vz, wx, wy, wz = twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]
    linear = math.sqrt(vx * vx + vy * vy + vz * vz)
    angular = math.sqrt(wx * wx + wy * wy + wz * wz)
    k = 1.0
    by_linear = max_linear / linear if linear > 0.0 else 1.0
    if by_linear < k:
        k = by_linear
    by_angular = max_angular / angular if angular > 0.0 else 1.0
    if by_angular < k:
        k = by_angular
    for i in range(6):
        out[i] = twist[i] * k
    return k
