"""Chattering at saturation: the metric (usvs.analysis.chattering) on hand-made twists, the law smooth_saturation
(usvs.vision.servo) against eq 28, and closed loops on the tiny CT-like kidney from a start that saturates: the
metric is low with smooth_saturation and measurably higher with a deliberately chattering (bang-bang) law."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usvs.analysis.chattering import FLIP_DEG, chattering, run_chattering
from usvs.experiment import build_experiment
from usvs.loop import run_loop
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.vision.features import SCALE
from usvs.vision.servo import (
    CONTROL_LAWS,
    PseudoInverseLaw,
    ServoLaw,
    ServoOutput,
    SmoothSaturationLaw,
    control_twist,
    limited_change,
    saturate,
    speed_ratio,
)

V, W = 0.05, 0.5  # m/s, rad/s
UNITS = np.array([V] * 3 + [W] * 3)


def test_metric_is_zero_for_a_steady_saturated_twist_and_180_for_a_reversing_one():
    steady = np.tile([V, 0, 0, 0, 0, 0], (10, 1))
    assert chattering(steady, V, W)["chattering_deg"] == 0.0 and chattering(steady, V, W)["saturated_frames"] == 10
    reversing = steady * np.where(np.arange(10) % 2, -1.0, 1.0)[:, None]
    out = chattering(reversing, V, W)
    assert out["chattering_deg"] == pytest.approx(180.0) and out["flips"] == 9 and out["turn_max_deg"] > FLIP_DEG


def test_metric_counts_only_pairs_of_saturated_twists_and_weighs_parts_by_their_limits():
    slow = np.tile([0.1 * V, 0, 0, 0, 0, 0], (4, 1)) * np.where(np.arange(4) % 2, -1.0, 1.0)[:, None]
    assert chattering(slow, V, W)["saturated_frames"] == 0 and chattering(slow, V, W)["chattering_deg"] == 0.0
    assert chattering(slow, V, W)["turn_mean_deg"] == pytest.approx(180.0)  # the turns of all pairs
    # a full-speed translation then a full-speed rotation: 90° in units of the limits (not 84° in SI units)
    swap = np.array([[V, 0, 0, 0, 0, 0], [0, 0, 0, W, 0, 0]])
    assert chattering(swap, V, W)["chattering_deg"] == pytest.approx(90.0)


def test_limited_change_bounds_the_change_in_units_of_the_limits_and_stays_within_them():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a, b = (saturate(rng.normal(size=6) * UNITS, V, W)[0] for _ in range(2))
        c = limited_change(a, b, 0.1, V, W)
        step, wanted = (c - a) / UNITS, (b - a) / UNITS
        assert np.linalg.norm(step) <= 0.1 + 1e-12 and speed_ratio(c, V, W) <= 1.0 + 1e-12
        assert step @ wanted == pytest.approx(np.linalg.norm(step) * np.linalg.norm(wanted))  # straight towards b
    assert np.array_equal(limited_change(a, a + 1e-6, 0.1, V, W), a + 1e-6)  # a small change passes unchanged


def _random_system(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random well-conditioned L (5, 6) in feature units and an error e (5,) of scaled norm ~1."""
    return rng.normal(size=(5, 6)) * SCALE[:, None] * 10.0, rng.normal(size=5) * SCALE


def test_smooth_law_is_eq_28_within_the_limits_and_rate_limited_beyond():
    rng = np.random.default_rng(0)
    law = ServoLaw(gain=1e-3, max_linear_speed=V, max_angular_speed=W)
    smooth = SmoothSaturationLaw(law, max_change=0.1)
    for _ in range(5):  # small gain: never saturated, exactly eq 28 at every image
        L, e = _random_system(rng)
        assert np.array_equal(smooth.twist(L, e, SCALE).twist, control_twist(L, e, law).twist)
    fast = SmoothSaturationLaw(ServoLaw(gain=1e3, max_linear_speed=V, max_angular_speed=W), max_change=0.1)
    previous = fast.twist(*_random_system(rng), SCALE).twist  # the first image: eq 28 scaled to the limits
    assert speed_ratio(previous, V, W) == pytest.approx(1.0)
    for _ in range(5):
        out = fast.twist(*_random_system(rng), SCALE)
        assert np.linalg.norm((out.twist - previous) / UNITS) <= 0.1 + 1e-12
        assert out.saturation < 1.0 and speed_ratio(out.twist, V, W) <= 1.0 + 1e-12
        previous = out.twist


class BangBangLaw(PseudoInverseLaw):
    """Deliberately chattering: each twist component at ± its share of the limit, by the sign of eq 28's."""

    def twist(self, L_hat: np.ndarray, error: np.ndarray, scale: np.ndarray,
              drift: np.ndarray | None = None) -> ServoOutput:
        out = control_twist(L_hat, error, self.law, drift=drift, scale=scale)
        limits = np.array([self.max_linear_speed] * 3 + [self.max_angular_speed] * 3) / math.sqrt(3.0)
        return out._replace(twist=np.sign(out.raw_twist) * limits)


def _tiny_kidney_run(law: str) -> dict:
    """1.2 s on the tiny kidney from the kidney scene's start (15 mm / 15°), exact L, a high gain so the twist
    saturates; the run's chattering figures."""
    scene_path = SCENES_DIR / "kidney.yaml"
    scene = load_scene(scene_path, {"organ.type": "kidney_tiny", "servo.interaction": "boundary", "servo.gain": 8.0,
                                    "servo.law": law, "duration_s": 1.2, "record.enabled": False,
                                    "record.figure": False, "rates.control_hz": 125.0, "rates.physics_dt_s": 0.004,
                                    "probe.image_width_m": 0.2, "probe.image_depth_m": 0.2})
    exp = build_experiment(scene, scene_path)
    result = run_loop(exp)
    assert result.status in ("timeout", "converged"), result.message
    assert result.monitor.speed_limit_violations == 0
    return run_chattering(result.frames, exp.law.max_linear_speed, exp.law.max_angular_speed)


def test_closed_loop_chattering_low_with_smooth_saturation_and_high_with_bang_bang():
    """Measured: bang-bang 30°, pseudo_inverse (the plain scaling) 16° with a 93° flip, smooth_saturation 4°."""
    with CONTROL_LAWS.scoped():
        CONTROL_LAWS.register("bang_bang", BangBangLaw)
        bang = _tiny_kidney_run("bang_bang")
    smooth = _tiny_kidney_run("smooth_saturation")
    plain = _tiny_kidney_run("pseudo_inverse")
    assert min(smooth["saturated_frames"], bang["saturated_frames"], plain["saturated_frames"]) >= 5  # all saturate
    assert smooth["chattering_deg"] <= 6.0 and smooth["flips"] == 0  # ≤ asin(0.1 / 0.98) per image
    assert bang["chattering_deg"] > 3.0 * max(smooth["chattering_deg"], 1.0) and bang["flips"] > 0
    assert plain["chattering_deg"] > 2.0 * smooth["chattering_deg"] and plain["turn_max_deg"] > FLIP_DEG
