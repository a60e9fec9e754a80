"""Six features (paper_chi) with the estimated L̂ at the current image on the CT-like organs: the dither that teaches
the normal estimator stops once the normals are learnt and leaves no residual error, and the servo reaches the
desired probe pose (full simulator: MuJoCo arm, mink IK, mesh sections; ground truth only scores the runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER_AXES
from scipy.spatial.transform import Rotation

from usvs.analysis.normals_study import random_case
from usvs.analysis.pose_trials import VIOLATION_KEYS, PoseTrialConfig, aggregate, draw_offset, pose_trials
from usvs.analysis.sweep import initial_pose
from usvs.experiment import build_experiment
from usvs.geometry import inverse, pose_error, twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section
from usvs.imaging.sensors import Observation
from usvs.loop import run_loop, summary
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.vision import interaction_model
from usvs.vision.feature_set import make_feature_set
from usvs.vision.interaction_model import EstimatedModel
from usvs.vision.normal_estimation import NormalEstimator

DT = 1.0 / 25.0
TINY = SCENES_DIR / "tiny"


def observe(model: EstimatedModel, sMo: np.ndarray, v: np.ndarray | None) -> None:
    """One image of the exact paper ellipsoid at sMo through the model (the probe moved by v over the last DT)."""
    contour = ellipse_polygon(exact_section(PAPER_AXES, sMo), 200)
    model.interaction(Observation(contour, None, None, None), None, None, v, None if v is None else DT)


def test_dither_stops_once_learnt_and_restarts_when_the_estimate_is_lost():
    """A still servo moved only by the model's own excitation: it dithers from the start, stops within 2 s once
    every segment's confidence reaches `LEARNT_CONFIDENCE` (then no excitation at any time), and dithers again
    when the estimate is lost (a fresh estimator, confidence 0 < `RELEARN_CONFIDENCE`)."""
    sMo, _ = random_case(4)
    model = EstimatedModel(make_feature_set("paper_chi"), NormalEstimator())
    observe(model, sMo, None)
    assert model.dithering and np.linalg.norm(model.excitation(0.25)) > 1e-3  # (1 − 0)·2 mm/s at the peak
    stopped_at = None
    for k in range(1, 51):
        v = model.excitation(k * DT)
        v = np.zeros(6) if v is None else v
        sMo = twist_exp(-v * DT) @ sMo
        observe(model, sMo, v)
        if stopped_at is None and not model.dithering:
            stopped_at = k
    assert stopped_at is not None and stopped_at * DT < 2.0
    assert model.confidence >= interaction_model.LEARNT_CONFIDENCE
    assert all(model.excitation(t) is None for t in np.linspace(0.0, 1.0, 11))
    model.estimator = NormalEstimator()
    observe(model, sMo, np.zeros(6))
    assert model.confidence < interaction_model.RELEARN_CONFIDENCE and model.dithering
    assert model.excitation(0.25) is not None


def run_scene(path, overrides=None):
    scene = load_scene(path, {"record.enabled": False, "record.figure": False, **(overrides or {})})
    exp = build_experiment(scene, path)
    return exp, run_loop(exp)


def final_pose_error(exp, result) -> tuple[float, float]:
    """(m, degrees) of the last frame's probe pose against the desired one (ground truth, scoring only)."""
    last = result.frames[-1]
    position, angle = pose_error(inverse(last.wMo) @ last.wMs, exp.oMs_star)
    return position, math.degrees(angle)


def heart_start(index: int) -> dict:
    """Overrides of heart_six: the estimated L̂ at the current image, fast rates, start `index` of the study."""
    base = load_scene(SCENES_DIR / "heart_six.yaml")
    oMs0 = initial_pose(base.desired.pose.matrix(), draw_offset(PoseTrialConfig(), "heart_six", index))
    pose = {"position_m": oMs0[:3, 3].tolist(),
            "rotation_deg": np.degrees(Rotation.from_matrix(oMs0[:3, :3]).as_rotvec()).tolist()}
    return {"initial.pose": pose, "initial.joints_rad": None, "servo.interaction": "estimated",
            "servo.estimate_at": "current", "rates.control_hz": 100.0, "rates.physics_dt_s": 0.005,
            "duration_s": 12.0, "convergence.frames": 3}


def test_stopped_dither_leaves_no_residual(monkeypatch):
    """heart_six with the estimated L̂ at the current image from a 5 mm / 10° start (the confidence levels off near
    0.985 on this mesh): the servo converges at the desired pose. With a dither that never stops (1 − confidence
    ≈ 0.015 of 2 mm/s) the pose is as close, but the out-of-plane features oscillate about s* at the dither's 1 Hz,
    with a zero mean and a χ amplitude above the tolerance, so the run never converges: the residual was the
    dither's."""
    path, overrides = SCENES_DIR / "heart_six.yaml", heart_start(3)
    exp, result = run_scene(path, overrides)
    assert result.status == "converged", result.message
    assert not exp.model.dithering and exp.model.confidence < 0.99
    position, angle = final_pose_error(exp, result)
    assert position < 1e-4 and angle < 0.1

    monkeypatch.setattr(interaction_model, "LEARNT_CONFIDENCE", 1.0)  # the dither of before: never stops
    exp, endless = run_scene(path, overrides)
    assert endless.status == "timeout" and exp.model.dithering
    scaled = np.array([f.error / exp.feature_set.scale for f in endless.frames[-75:]])  # the last 3 s
    tolerance = exp.scene.convergence.tolerance
    assert np.abs(scaled.mean(axis=0)).max() < 0.2 * tolerance  # no bias ...
    assert np.ptp(scaled[:, 5]) > 2.0 * tolerance  # ... an oscillation of χ larger than the tolerance
    assert final_pose_error(exp, endless)[0] < 1e-4


def test_six_estimated_features_reach_the_kidney_pose():
    """CT-like kidney (no mirror plane), 5 mm / 10° start: six features with the estimated L̂ at the current image
    reach the desired probe pose (< 0.1 mm, 0.1°) with no limit violation."""
    path = TINY / "kidney_six_short.yaml"
    exp, result = run_scene(path)
    assert result.status == "converged", result.message
    first = result.frames[0]
    p0, a0 = pose_error(inverse(first.wMo) @ first.wMs, exp.oMs_star)
    assert abs(p0 - 5e-3) < 1e-4 and abs(math.degrees(a0) - 10.0) < 0.1
    position, angle = final_pose_error(exp, result)
    assert position < 1e-4 and angle < 0.1
    assert all(not summary(exp, result).get(key) for key in VIOLATION_KEYS)


def test_pose_trials_pairs_exact_offsets_and_scores_the_pose():
    """The study's starts are exactly 5 mm / 10° from the desired pose, the same for every variant, and a run
    that reaches the pose within 1 mm / 1° with no violation counts as reached."""
    config = PoseTrialConfig(trials=1, variants={"six estimated": {}})
    draws = [draw_offset(config, "tiny/kidney_six_short", j) for j in range(3)]
    for d in draws:
        assert np.linalg.norm(d.offset_position_m) == pytest.approx(5e-3)
        assert math.degrees(np.linalg.norm(d.offset_rotvec_rad)) == pytest.approx(10.0)
    assert draws[0] == draw_offset(config, "tiny/kidney_six_short", 0) and draws[0] != draws[1]
    out = pose_trials(["tiny/kidney_six_short"], config)["tiny/kidney_six_short"]["six estimated"]
    (record,) = out["trials"]
    assert record["valid"]
    within = record["final_position_mm"] <= 1.0 and record["final_angle_deg"] <= 1.0
    assert record["pose_reached"] == (within and record["violations"] == 0)
    assert out["summary"] == aggregate(out["trials"])
    assert out["summary"]["pose_reached"] == int(record["pose_reached"])
