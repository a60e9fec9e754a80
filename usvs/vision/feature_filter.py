"""A causal filter on the measured features, what a real servo runs against image noise (``servo.feature_filter``).

A contour extracted from a B-mode image shakes from image to image (speckle, the snake's noise: the paper's
"very shaky" contour of section IV-C), and with it the features s. The law of eq 28 turns that noise into twist
noise, and the convergence test (error norm below a tolerance for several frames) sees it as an error that never
settles. `FeatureFilter` is the first-order low-pass (exponential moving average) a robot can run on s:

    ŝ_k = ŝ_{k−1} + β·(s_k − ŝ_{k−1}),  β = 1 − exp(−Δt/τ),

Δt the image period and τ the time constant (s); the angle entries of the feature set (α) are differenced wrapped
into (−π/2, π/2] (`usvs.vision.features.wrap_half_pi`) and kept wrapped, so the filter follows α across ±π/2.
White noise of standard deviation σ leaves sqrt(β/(2 − β))·σ; a ramp of slope r is followed with a lag τ·r. With
τ short against the loop's time constant 1/λ the closed loop stays a first-order one: the loop ė = −λ·ê with ê low
passed has the poles of τ·p² + p + λ = 0, real (no overshoot) for τ ≤ 1/(4λ) (3.6 s at the paper's λ = 0.07).

Nothing in it comes from ground truth: it sees only the features the servo measures.
"""

from __future__ import annotations

import math

import numpy as np

from usvs.vision.features import wrap_half_pi


def filter_weight(time_constant_s: float, dt: float) -> float:
    """β = 1 − exp(−dt/τ) in (0, 1], the weight of the newest measurement; τ = 0 (no filter) gives 1.

    time_constant_s: τ ≥ 0 (s); dt: the image period (s), > 0."""
    if not (time_constant_s >= 0.0 and math.isfinite(time_constant_s)):
        raise ValueError(f"time constant must be finite and >= 0, got {time_constant_s!r}")
    if not dt > 0.0:
        raise ValueError(f"image period must be > 0, got {dt!r}")
    return 1.0 if time_constant_s == 0.0 else -math.expm1(-dt / time_constant_s)


class FeatureFilter:
    """First-order low-pass ŝ ← ŝ + β·(s − ŝ) on the features (k,) of one run (module docstring).

    Args:
        time_constant_s: τ (s); 0 passes the features through unchanged.
        dt: the image period (s).
        angles: indices of the entries defined modulo π (`FeatureSet.angles`), differenced and kept wrapped.
    """

    def __init__(self, time_constant_s: float, dt: float, angles: tuple[int, ...] = ()) -> None:
        self.weight = filter_weight(time_constant_s, dt)
        self.angles = tuple(angles)
        self.state: np.ndarray | None = None

    def reset(self) -> None:
        """Start afresh from the next measurement (the features jumped: a loop event of the followed section)."""
        self.state = None

    def update(self, s: np.ndarray) -> np.ndarray:
        """The filtered features ŝ (k,) after the measurement s (k,) (SI units; the first one is taken as is)."""
        s = np.asarray(s, dtype=float)
        if self.state is None or self.weight == 1.0:
            self.state = s.copy()
            return self.state.copy()
        innovation = s - self.state
        for i in self.angles:
            innovation[i] = wrap_half_pi(innovation[i])
        state = self.state + self.weight * innovation
        for i in self.angles:
            state[i] = wrap_half_pi(state[i])
        self.state = state
        return state.copy()
