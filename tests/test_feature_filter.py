"""The causal feature filter (usvs.vision.feature_filter) and its scene field ``servo.feature_filter``.

- Step response: the exact first-order response 1 − (1 − β)^n, 63 % of the step after one time constant.
- White noise: its standard deviation reduced to sqrt(β/(2 − β)) (measured on 20 000 samples).
- α is followed across ±π/2 (defined modulo π): a small turn stays small.
- τ = 0 passes the features through; a tiny B-mode run with the filter: its summary gives the filtered, the
  measured and the true final error, and the filter sees no ground truth (a falsified true section after the
  image is rendered leaves the twists bit-identical).
- A bad value of the field: exit 2, one line naming the file and the field.
"""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

import usvs.imaging.sensors as sensors
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.vision.feature_filter import FeatureFilter, filter_weight
from usvs.vision.features import SCALE
from usvs.vision.moments import polygon_moments

DT = 0.04  # 25 Hz
BMODE_TINY = SCENES_DIR / "tiny" / "bmode_short.yaml"
FILTERED = {"servo.feature_filter.time_constant_s": 0.2}


def test_step_response_is_the_first_order_one():
    tau = 0.4
    filt = FeatureFilter(tau, DT)
    beta = 1.0 - math.exp(-DT / tau)
    assert filter_weight(tau, DT) == pytest.approx(beta, rel=1e-15)
    assert np.array_equal(filt.update(np.zeros(3)), np.zeros(3))  # the first measurement is taken as is
    step = np.array([1.0, -2.0, 5.0])
    out = [filt.update(step) for _ in range(50)]
    for n, value in enumerate(out, start=1):
        np.testing.assert_allclose(value, step * (1.0 - (1.0 - beta) ** n), rtol=1e-12)
    after_tau = out[round(tau / DT) - 1]  # n·dt = τ
    np.testing.assert_allclose(after_tau / step, 1.0 - math.exp(-1.0), rtol=1e-9)


def test_white_noise_is_reduced_by_the_first_order_factor():
    tau = 0.4
    beta = filter_weight(tau, DT)
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1.0, (20000, 5))
    filt = FeatureFilter(tau, DT)
    filtered = np.array([filt.update(x) for x in noise])[200:]  # after the start transient
    ratio = filtered.std(axis=0) / noise.std(axis=0)
    np.testing.assert_allclose(ratio, math.sqrt(beta / (2.0 - beta)), rtol=0.08)
    assert ratio.max() < 0.3


def test_alpha_is_followed_across_half_pi():
    filt = FeatureFilter(0.4, DT, angles=(2,))
    s = np.array([0.0, 0.0, math.pi / 2 - 0.01, 0.01, 1e-4])
    filt.update(s)
    turned = s.copy()
    turned[2] = -math.pi / 2 + 0.01  # the same axis turned by 0.02 rad
    for _ in range(200):
        out = filt.update(turned)
        assert abs(abs(out[2]) - math.pi / 2) < 0.011  # never swings through 0
    assert out[2] == pytest.approx(turned[2], abs=1e-9)


def test_zero_time_constant_passes_the_features_through_and_bad_values_are_refused():
    filt = FeatureFilter(0.0, DT, angles=(2,))
    for x in np.random.default_rng(0).normal(size=(5, 5)):
        assert np.array_equal(filt.update(x), x)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="time constant"):
            FeatureFilter(bad, DT)
    with pytest.raises(ValueError, match="image period"):
        FeatureFilter(0.1, 0.0)


def _final_true_norm(exp, frames) -> float:
    """Ground truth: the true section's features at the final pose against the true desired section's."""
    fs = exp.feature_set
    sMo = np.linalg.inv(frames[-1].wMs) @ frames[-1].wMo
    truth = sensors.section(exp.mesh, sMo)
    s_true = fs.features(polygon_moments(truth.contour, fs.moment_order))
    s_star = fs.features(polygon_moments(exp.desired.true_section.contour, fs.moment_order))
    return fs.error_norm(fs.error(s_true, s_star))


def test_filtered_bmode_run_reports_filtered_measured_and_true_errors():
    from usvs.loop import summary

    scene = load_scene(BMODE_TINY, {**FILTERED, "duration_s": 1.0, "convergence.tolerance": 1e-9})
    exp = build_experiment(scene, BMODE_TINY)
    result = run_loop(exp)
    out = summary(exp, result)
    last = result.frames[-1]
    assert out["error_norm_final"] == pytest.approx(last.error_norm)
    assert out["error_norm_final_measured"] != pytest.approx(last.error_norm, rel=1e-6)  # filtered ≠ measured
    assert out["error_norm_final_true"] == pytest.approx(_final_true_norm(exp, result.frames), rel=1e-9)
    # the recorded features are the filtered ones: smoother than the measured would be, and the filter lags
    s = np.array([f.s for f in result.frames]) / SCALE
    assert np.all(np.isfinite(s)) and len(s) == 26
    plain = run_loop(build_experiment(load_scene(BMODE_TINY, {"duration_s": 1.0, "convergence.tolerance": 1e-9}),
                                      BMODE_TINY))
    raw = np.array([f.s for f in plain.frames]) / SCALE
    assert np.abs(np.diff(s[:, 3:], axis=0)).mean() < np.abs(np.diff(raw[:, 3:], axis=0)).mean()


def test_without_the_filter_the_measured_error_is_the_servo_error():
    from usvs.loop import summary

    scene = load_scene(BMODE_TINY, {"duration_s": 0.4, "convergence.tolerance": 1e-9})
    exp = build_experiment(scene, BMODE_TINY)
    out = summary(exp, run_loop(exp))
    assert out["error_norm_final_measured"] == out["error_norm_final"]


def _poisoned(cut):
    """A falsified true section: moved 10 cm (out of any image), normals reversed (None stays None)."""
    if cut is None:
        return None
    return dataclasses.replace(cut, contour=cut.contour + [0.1, 0.002], normals=-cut.normals)


def test_the_filtered_servo_reads_no_ground_truth():
    """The true section falsified once the image is rendered: the same twists."""
    overrides = {**FILTERED, "duration_s": 0.4, "convergence.tolerance": 1e-9}
    twists = []
    for poison in (False, True):
        exp = build_experiment(load_scene(BMODE_TINY, overrides), BMODE_TINY)
        if poison:
            render = exp.imaging.render
            exp.imaging.render = lambda sMo, render=render: (lambda image, cut: (image, _poisoned(cut)))(*render(sMo))
        twists.append(np.array([f.twist for f in run_loop(exp).frames]))
    assert np.abs(twists[0]).max() > 1e-4
    np.testing.assert_array_equal(twists[1], twists[0])


@pytest.mark.parametrize("value", ["-0.5", "'fast'", "20.0"])
def test_bad_filter_time_constant_exits_2_naming_file_and_field(value, tmp_path):
    bad = tmp_path / "bad.yaml"
    text = BMODE_TINY.read_text().replace("  interaction: paper\n",
                                          f"  interaction: paper\n  feature_filter: {{time_constant_s: {value}}}\n")
    assert text != BMODE_TINY.read_text()
    bad.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "usvs.run", str(bad), "--out", str(tmp_path / "out"), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "servo.feature_filter.time_constant_s" in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_a_lost_target_still_reports_the_true_error_at_the_final_pose():
    """The sensor loses the target at the first frame: the true error is the mesh section's at that pose."""
    from usvs.imaging.sensors import TargetLost
    from usvs.sim.step import ServoStep

    exp = build_experiment(load_scene(BMODE_TINY, FILTERED), BMODE_TINY)

    def lost(sMo):
        raise TargetLost("contour extraction failed (test)")

    exp.imaging.observe = lost
    step = ServoStep(exp, 1.0, 26)
    record, stop = step.run(0)
    assert stop.status == "target_lost"
    errors = step.final_errors()
    assert errors["error_norm_final_measured"] is None
    assert errors["error_norm_final_true"] == pytest.approx(_final_true_norm(exp, [record]), rel=1e-12)
    assert errors["error_norm_final_true"] > 1.0  # bmode_short starts ≈ 7.6 from the goal
