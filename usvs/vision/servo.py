"""The moment servo: v = −λ·L̂⁺·(s − s*) (paper eq 28) with the options users of visual servoing expect.

- L̂ at the current features, the desired ones, or their mean (`combine_interaction`).
- Plain pseudo-inverse (eq 29) or damped least squares when L̂ is ill-conditioned.
- A constant gain or an adaptive gain λ(x) of the scaled error norm x = ‖(s − s*)/SCALE‖.
- A saturation that scales the whole twist, so its direction is kept, to the linear and angular limits; law
  ``smooth_saturation`` also bounds how fast the saturated twist changes, so its direction cannot chatter.

The law is an extension point (`CONTROL_LAWS`, scene ``servo.law``): a `ControlLaw` turns L̂ at the current
image (and at the desired one, where the law evaluates it there) and the feature error into a twist. The
built-in ``pseudo_inverse`` is eq 28 with the options above.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
from scipy.linalg.lapack import dgesdd as _dgesdd

from usvs.errors import NumericalFault
from usvs.registry import Registry
from usvs.vision.compiled_moments import frame_kernel
from usvs.vision.compiled_servo import saturated, scaled_system, singular_value_factors
from usvs.vision.features import SCALE

if TYPE_CHECKING:
    from usvs.scene import Scene

EstimateAt = Literal["current", "desired", "mean"]
Inverse = Literal["pinv", "damped"]

@dataclass(frozen=True)
class AdaptiveGain:
    """λ(x) = (λ0 − λ∞)·exp(−λ'0·x / (λ0 − λ∞)) + λ∞ (the ViSP adaptive gain).

    λ(0) = at_zero, λ(∞) = at_infinity and dλ/dx(0) = −slope_at_zero, where x is the scaled error norm
    (docs/design.md SCALE, dimensionless). High gain near convergence, low gain far from it.
    """

    at_zero: float
    at_infinity: float
    slope_at_zero: float

    def __post_init__(self) -> None:
        if not (self.at_zero > 0 and self.at_infinity > 0 and self.slope_at_zero >= 0):
            raise ValueError("adaptive gain needs at_zero > 0, at_infinity > 0 and slope_at_zero ≥ 0")

    def __call__(self, x: float) -> float:
        span = self.at_zero - self.at_infinity
        if span == 0.0:
            return self.at_zero
        return span * float(np.exp(-self.slope_at_zero * x / span)) + self.at_infinity


@dataclass(frozen=True)
class ServoLaw:
    """Parameters of the control law (eq 28).

    gain: λ > 0 (1/s), or an `AdaptiveGain`.
    inverse: "pinv" (eq 29 via SVD) or "damped" (damped least squares, σ/(σ² + μ) with
        μ = damping·σ_max², so `damping` is relative and unit-free).
        Both act on the row-scaled system (L̂/SCALE)·v = −λ·e/SCALE: for a full-row-rank L̂ this leaves
        the pseudo-inverse solution of eq 29 unchanged (row scaling cancels in Lᵀ(LLᵀ)⁻¹) but makes
        the singular values, the condition number and the damping independent of the feature units.
    max_linear_speed: limit on ‖(vx, vy, vz)‖ in m/s; max_angular_speed: on ‖(ωx, ωy, ωz)‖ in rad/s.
    """

    gain: float | AdaptiveGain = 1.0
    inverse: Inverse = "damped"
    damping: float = 1e-9
    max_linear_speed: float = 0.05
    max_angular_speed: float = 0.5


class ServoOutput(NamedTuple):
    """twist (6,) in {s} (m/s, rad/s) after saturation; raw_twist before it; gain used; condition
    number σ_max/σ_min of the row-scaled L̂/SCALE; saturation factor in (0, 1]."""

    twist: np.ndarray
    raw_twist: np.ndarray
    gain: float
    condition: float
    saturation: float


def combine_interaction(L_current: np.ndarray | None, L_desired: np.ndarray | None, at: EstimateAt) -> np.ndarray:
    """L̂ at the current features, the desired ones, or the mean of both (5, 6)."""
    if at == "current":
        return L_current
    if at == "desired":
        return L_desired
    if at == "mean":
        return 0.5 * (L_current + L_desired)
    raise ValueError(f"estimate_at must be current, desired or mean, got {at!r}")


def _svd(L: np.ndarray, overwrite: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD (U, σ, Vᵀ) by LAPACK's gesdd, as ``np.linalg.svd(L, full_matrices=False)`` but without
    its Python-side overhead (about half the time of a 5x6 SVD); overwrite: L (Fortran-ordered) may be destroyed
    (no copy; the same factors)."""
    U, sigma, Vt, info = _dgesdd(L, compute_uv=1, full_matrices=0, overwrite_a=int(overwrite))
    if info != 0:
        raise np.linalg.LinAlgError(f"SVD did not converge (LAPACK gesdd info = {info})")
    return U, sigma, Vt


def _inverted_singular_values(sigma: np.ndarray, inverse: Inverse, damping: float) -> tuple[np.ndarray, float]:
    """(the factors that replace σ in L̂⁺ = V·diag(·)·Uᵀ, condition number σ_max/σ_min), by
    `usvs.vision.compiled_servo.singular_value_factors`."""
    if inverse not in ("damped", "pinv"):
        raise ValueError(f"inverse must be pinv or damped, got {inverse!r}")
    damped = inverse == "damped"
    mu = damping * float(sigma[0]) ** 2 if damped else 0.0  # (Python's power, as the law always had it)
    inv = np.empty(len(sigma))
    condition = frame_kernel(singular_value_factors)(sigma, damped, mu, inv)
    return inv, float(condition)


def pseudo_inverse(L: np.ndarray, inverse: Inverse = "pinv", damping: float = 0.0) -> tuple[np.ndarray, float]:
    """(L̂⁺ (6, 5), condition number) by SVD; "damped" uses σ/(σ² + damping·σ_max²)."""
    U, sigma, Vt = _svd(np.asarray(L, dtype=float))
    inv, condition = _inverted_singular_values(sigma, inverse, damping)
    return (Vt.T * inv) @ U.T, condition


def saturate(twist: np.ndarray, max_linear: float, max_angular: float) -> tuple[np.ndarray, float]:
    """Scale the whole twist (6,) by k ≤ 1 so that ‖v‖ ≤ max_linear and ‖ω‖ ≤ max_angular; returns (twist, k)
    (`usvs.vision.compiled_servo.saturated`)."""
    twist = np.asarray(twist, dtype=float)
    if twist.shape != (6,):
        raise ValueError(f"saturate: a twist (6,), got {twist.shape}")
    out = np.empty(6)
    k = frame_kernel(saturated)(twist, float(max_linear), float(max_angular), out)
    return out, float(k)


def all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all(), by the sum first: a finite sum proves every entry finite (NaN and inf propagate)."""
    return math.isfinite(a.sum()) or bool(np.isfinite(a).all())


def control_twist(L_hat: np.ndarray, error: np.ndarray, law: ServoLaw, *, drift: np.ndarray | None = None,
                  scale: np.ndarray | None = None) -> ServoOutput:
    """v = −λ·L̂⁺·(s − s*) (eq 28), saturated; with a drift estimate, v = −L̂⁺·(λ·(s − s*) + ∂e/∂t^).

    Args:
        L_hat: (k, 6) estimated interaction matrix (k = 5 for the paper's features).
        error: (k,) s − s* with α wrapped (`features.feature_error`).
        law: the law's parameters.
        drift: (k,) optional estimate of the part of ṡ not caused by the probe (a moving organ), in
            feature units per second; the classic compensation term for a moving target.
        scale: (k,) feature scales for the row scaling and the adaptive gain; default `SCALE` (k = 5).
    """
    L_hat, error = np.asarray(L_hat, dtype=float), np.asarray(error, dtype=float)
    if scale is None:
        if error.shape != (5,):
            raise ValueError(f"pass the feature scales (scale=...) for a {error.shape[0]}-feature law")
        scale = SCALE
    else:
        scale = np.asarray(scale, dtype=float)
    k = len(error)
    if L_hat.shape != (k, 6) or scale.shape != (k,):
        raise ValueError(f"control_twist: L̂ (k, 6), error (k,) and scale (k,), got {L_hat.shape}, {error.shape}, "
                         f"{scale.shape}")
    adaptive = isinstance(law.gain, AdaptiveGain)
    gain = 1.0 if adaptive else float(law.gain)
    # The row-scaled system (ServoLaw) and the scaled target, element-wise in one kernel (A in Fortran order: the
    # SVD factors it in place).
    A, scaled_error, target = np.empty((6, k)).T, np.empty(k), np.empty(k)
    if not frame_kernel(scaled_system)(L_hat, error, scale, gain, A, scaled_error, target):
        raise NumericalFault("interaction matrix or feature error is not finite")
    if drift is not None and not all_finite(np.asarray(drift, dtype=float)):
        raise NumericalFault("feature drift estimate is not finite")
    if adaptive:
        gain = law.gain(math.sqrt(scaled_error @ scaled_error))  # = error_norm(error)
        target = gain * scaled_error
    # Eq 28 on the row-scaled system (ServoLaw): v = −λ·V·diag(inv)·Uᵀ·(e/SCALE), L̂/SCALE = U·diag(σ)·Vᵀ.
    U, sigma, Vt = _svd(A, overwrite=True)
    inv, condition = _inverted_singular_values(sigma, law.inverse, law.damping)
    if drift is not None:
        target = target + np.asarray(drift, dtype=float) / scale
    raw = Vt.T @ (inv * (U.T @ target))
    raw *= -1.0
    twist = np.empty(6)
    saturation = frame_kernel(saturated)(raw, law.max_linear_speed, law.max_angular_speed, twist)
    return ServoOutput(twist, raw, gain, condition, float(saturation))


class FeatureDriftEstimator:
    """Estimate of the feature drift ∂e/∂t caused by a moving organ, for `control_twist(drift=...)`.

    Between two images the features change by ṡ·dt = (L·v_probe + ∂e/∂t)·dt, where v_probe is the
    probe's own measured twist (relative to the world) and ∂e/∂t what the organ's motion adds. The
    estimate is the part of the measured ṡ that L̂·v_probe does not explain, low-pass filtered:
    d ← d + β·((Δs/Δt − L̂·v_probe) − d).

    Args:
        smoothing: β in (0, 1], the weight of the newest measurement (1: no filtering).
    """

    def __init__(self, smoothing: float = 0.3) -> None:
        if not 0.0 < smoothing <= 1.0:
            raise ValueError(f"smoothing must be in (0, 1], got {smoothing}")
        self.smoothing = smoothing
        self.drift: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate (e.g. after the target was lost)."""
        self.drift = None

    def update(self, ds_dt: np.ndarray, L_hat: np.ndarray, probe_twist: np.ndarray) -> np.ndarray:
        """New estimate (k,) from the measured feature rate ds_dt (k,) (α difference wrapped), the L̂
        (k, 6) used over the interval and the probe's measured twist (6,) in {s}."""
        measured = np.asarray(ds_dt, dtype=float) - np.asarray(L_hat, dtype=float) @ np.asarray(probe_twist, float)
        if self.drift is None:
            self.drift = measured
        else:
            self.drift = self.drift + self.smoothing * (measured - self.drift)
        return self.drift


#: The servo saturates its twist at this fraction of the scene's speed limits: the arm lags while it
#: accelerates and briefly exceeds the commanded speed while it catches up (a few per cent).
SPEED_HEADROOM = 0.9


class ControlLaw(ABC):
    """Twist from L̂ and the feature error, at each image (eq 28 for the built-in law).

    Attributes:
        max_linear_speed, max_angular_speed: the law's saturation of ‖v‖ (m/s) and ‖ω‖ (rad/s); an
            excitation added to its twist is saturated to the same limits.
        uses_desired_interaction: whether `twist` needs L̂ at the desired image (computed once, at the start).
    """

    max_linear_speed: float
    max_angular_speed: float
    uses_desired_interaction: bool = False

    @classmethod
    @abstractmethod
    def from_scene(cls, scene: Scene) -> ControlLaw:
        """The law of the scene's ``servo`` section."""

    def interaction(self, L_current: np.ndarray, L_desired: np.ndarray | None) -> np.ndarray:
        """Where L̂ is evaluated: from L̂ (k, 6) at the current image and at the desired one (None unless
        `uses_desired_interaction`), the L̂ (k, 6) the law applies. Default: the current one."""
        return L_current

    @abstractmethod
    def twist(self, L_hat: np.ndarray, error: np.ndarray, scale: np.ndarray,
              drift: np.ndarray | None = None) -> ServoOutput:
        """The twist for L̂ (k, 6) (from `interaction`), error (k,) = s − s* and its scales (k,); drift (k,):
        the estimated feature drift of a moving organ (feature units per second), or None."""


CONTROL_LAWS: Registry[type[ControlLaw]] = Registry("control law")


@CONTROL_LAWS.register("pseudo_inverse")
class PseudoInverseLaw(ControlLaw):
    """v = −λ·L̂⁺·(s − s*) (eq 28) with `ServoLaw`'s options, L̂ at the current features, the desired ones or
    their mean (`combine_interaction`)."""

    def __init__(self, law: ServoLaw, estimate_at: EstimateAt = "current") -> None:
        self.law = law
        self.estimate_at = estimate_at
        self.max_linear_speed = law.max_linear_speed
        self.max_angular_speed = law.max_angular_speed
        self.uses_desired_interaction = estimate_at != "current"

    @classmethod
    def from_scene(cls, scene: Scene) -> PseudoInverseLaw:
        """The scene's gain, inverse and damping; the saturation `SPEED_HEADROOM` below its speed limits, room
        for the arm's tracking transients."""
        servo = scene.servo
        gain = servo.gain
        if servo.adaptive_gain is not None:
            g = servo.adaptive_gain
            gain = AdaptiveGain(g.at_zero, g.at_infinity, g.slope_at_zero)
        law = ServoLaw(gain=gain, inverse=servo.inverse, damping=servo.damping,
                       max_linear_speed=SPEED_HEADROOM * servo.max_linear_speed_m_s,
                       max_angular_speed=SPEED_HEADROOM * servo.max_angular_speed_rad_s)
        return cls(law, servo.estimate_at)

    def interaction(self, L_current: np.ndarray, L_desired: np.ndarray | None) -> np.ndarray:
        return combine_interaction(L_current, L_desired, self.estimate_at)

    def twist(self, L_hat: np.ndarray, error: np.ndarray, scale: np.ndarray,
              drift: np.ndarray | None = None) -> ServoOutput:
        return control_twist(L_hat, error, self.law, drift=drift, scale=scale)


def speed_ratio(twist: np.ndarray, max_linear: float, max_angular: float) -> float:
    """max(‖v‖ / max_linear, ‖ω‖ / max_angular) of a twist (6,) in m/s and rad/s: ≤ 1 within both limits."""
    vx, vy, vz, wx, wy, wz = twist.tolist()
    linear, angular = math.sqrt(vx * vx + vy * vy + vz * vz), math.sqrt(wx * wx + wy * wy + wz * wz)
    return max(linear / max_linear, angular / max_angular)


def limited_change(previous: np.ndarray, twist: np.ndarray, max_change: float, max_linear: float,
                 max_angular: float) -> np.ndarray:
    """The twist (6,) moved from `previous` (6,) towards `twist` by at most `max_change` in units of the limits:
    ‖((v − v_prev)/max_linear, (ω − ω_prev)/max_angular)‖ ≤ max_change. Both within the limits → the result
    too (it lies on the segment between them). m/s and rad/s."""
    units = np.array([max_linear] * 3 + [max_angular] * 3)
    step = (twist - previous) / units
    size = float(np.linalg.norm(step))
    if size <= max_change:
        return twist
    return previous + step * (max_change / size) * units


#: `SmoothSaturationLaw`: the fastest change of the commanded twist while saturated, in units of the speed limits
#: per second (at 25 Hz, 0.1 of the limits per image: a twist at the limit turns by ≤ 5.7° per image).
SATURATED_TWIST_RATE = 2.5


@CONTROL_LAWS.register("smooth_saturation")
class SmoothSaturationLaw(PseudoInverseLaw):
    """Eq 28 as `PseudoInverseLaw`, but while the twist is saturated (this image's or the previous one's) it
    changes by at most `max_change` of the limits per image (`limited_change`), so it turns smoothly instead of
    chattering where an ill-conditioned L̂ far from the goal swings the direction of L̂⁺·e from image to image.
    Within the limits on two successive images it is eq 28 exactly. Holds the previous twist: one law per run.

    max_change: the largest change per image, in units of the limits (`SATURATED_TWIST_RATE` / image rate).
    """

    def __init__(self, law: ServoLaw, estimate_at: EstimateAt = "current", max_change: float = 0.2) -> None:
        super().__init__(law, estimate_at)
        if not max_change > 0:
            raise ValueError(f"max_change must be > 0, got {max_change}")
        self.max_change = max_change
        self.previous: np.ndarray | None = None

    @classmethod
    def from_scene(cls, scene: Scene) -> SmoothSaturationLaw:
        """`PseudoInverseLaw.from_scene`'s law, changing by at most `SATURATED_TWIST_RATE` per second at the
        scene's image rate."""
        base = PseudoInverseLaw.from_scene(scene)
        return cls(base.law, base.estimate_at, SATURATED_TWIST_RATE / scene.rates.image_hz)

    def twist(self, L_hat: np.ndarray, error: np.ndarray, scale: np.ndarray,
              drift: np.ndarray | None = None) -> ServoOutput:
        out = control_twist(L_hat, error, self.law, drift=drift, scale=scale)
        limits = (self.law.max_linear_speed, self.law.max_angular_speed)
        previous = self.previous
        if previous is not None and (out.saturation < 1.0 or speed_ratio(previous, *limits) >= 1.0 - 1e-9):
            out = out._replace(twist=limited_change(previous, out.twist, self.max_change, *limits))
        self.previous = out.twist
        return out


CONTROL_LAWS.seal_builtins()
