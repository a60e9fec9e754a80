"""The closed loop on tiny scenes: convergence, twist tracking, limits, summary contract."""


import numpy as np
import pytest

from usvs.output.summary import summary, tracking_error
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import STATUSES, run_loop

TINY = SCENES_DIR / "tiny"

CONTRACT_KEYS = {
    "scene", "status", "frames", "sim_time_s", "wall_time_s", "s_star", "s_initial", "s_final", "error_final",
    "error_norm_initial", "error_norm_final", "probe_pose_error_final", "max_probe_speed_m_s",
    "max_probe_angular_speed_rad_s", "joint_limit_violations",
}


def run_tiny(name: str, **overrides):
    path = TINY / name
    scene = load_scene(path, overrides or None)
    exp = build_experiment(scene, path)
    return exp, run_loop(exp)


@pytest.mark.parametrize("name", ["ellipsoid_short.yaml", "ellipsoid_boundary.yaml"])
def test_tiny_scene_reduces_the_error_and_respects_limits(name):
    exp, result = run_tiny(name)
    assert result.status in STATUSES
    norms = np.array([f.error_norm for f in result.frames])
    assert norms[-1] < 0.5 * norms[0]
    out = summary(exp, result)
    assert CONTRACT_KEYS <= out.keys()
    assert out["joint_limit_violations"] == 0
    assert out["speed_limit_violations"] == 0
    assert out["max_probe_speed_m_s"] <= exp.scene.servo.max_linear_speed_m_s * 1.02
    assert out["max_probe_angular_speed_rad_s"] <= exp.scene.servo.max_angular_speed_rad_s * 1.02


def test_first_frame_features_match_the_section_at_the_initial_pose():
    exp, result = run_tiny("ellipsoid_short.yaml", duration_s=0.2)
    first = result.frames[0]
    oMs = np.linalg.inv(first.wMo) @ first.wMs
    np.testing.assert_allclose(oMs, exp.scene.initial.pose.matrix(), atol=2e-5)


def test_achieved_twist_tracks_the_commanded_one():
    """Steady-state tracking: the probe twist measured from MuJoCo over each image interval matches the
    twist the servo commanded for it within 5 % (median over the run)."""
    _, result = run_tiny("ellipsoid_boundary.yaml", duration_s=2.0)
    err = tracking_error(result.frames)
    assert err["linear"]["intervals"] + err["angular"]["intervals"] > 10
    for part in ("linear", "angular"):
        if err[part]["intervals"]:
            assert err[part]["median"] < 0.05, err


def test_converges_and_stops_early():
    exp, result = run_tiny("ellipsoid_boundary.yaml", duration_s=20.0, **{"convergence.tolerance": 0.5})
    assert result.status == "converged"
    assert result.frames[-1].error_norm < 0.5
    assert result.convergence_time_s is not None and result.frames[-1].t < 20.0


def test_motion_compensation_reduces_the_tracking_error():
    """A breathing-like organ motion (4 mm at 0.25 Hz): the drift term keeps the section much closer."""
    desired = {"position_m": [-0.0063, -0.0075, 0.0414], "rotation_deg": [-67.0, 24.4, -34.8]}
    common = {"duration_s": 4.0, "convergence.tolerance": 1e-9, "initial.pose": desired, "servo.gain": 1.5,
              "organ.motion": {"amplitude_m": [0.0015, 0.0, 0.004], "frequency_hz": 0.25}}
    rms = {}
    for compensate in (False, True):
        exp, result = run_tiny("ellipsoid_boundary.yaml", **common, **{"servo.motion_compensation": compensate})
        assert result.status == "timeout"
        rms[compensate] = summary(exp, result)["error_norm_rms"]
    assert rms[True] < 0.5 * rms[False], rms


def test_estimated_normals_converge_like_the_exact_matrix():
    """Model-free L̂ (normals learnt online): converges, and its distance to the exact L shrinks."""
    exp, result = run_tiny("ellipsoid_boundary.yaml", duration_s=6.0,
                           **{"servo.interaction": "estimated", "convergence.tolerance": 0.3})
    assert result.status == "converged", result.message
    assert exp.model.confidence > 0.5
    from usvs.sim.step import relative_interaction_error
    from usvs.vision.moments import polygon_moments

    last = result.frames[-1]
    obs = exp.imaging.observe(np.linalg.inv(last.wMs) @ last.wMo)
    L_exact = exp.exact_interaction(obs)
    L_est = exp.model.interaction(obs, polygon_moments(obs.contour), None, np.zeros(6), 0.04)
    assert relative_interaction_error(L_est, L_exact, exp.feature_set.scale) < 0.1


def test_sixth_feature_reaches_the_desired_pose_not_only_the_image():
    """On the heart, five features reach the image at another pose; six reach the pose (1 mm, 1°)."""
    path = TINY.parent / "heart_six.yaml"
    fast = {"duration_s": 8.0, "rates.control_hz": 125.0, "rates.physics_dt_s": 0.004}
    errors = {}
    for six in (False, True):
        scene = load_scene(path, {**fast, "servo.features": "paper_chi" if six else "paper"})
        exp = build_experiment(scene, path)
        result = run_loop(exp)
        assert result.status == "converged", result.message
        errors[six] = summary(exp, result)["probe_pose_error_final"]
    assert errors[True]["position_m"] < 1e-3 and errors[True]["angle_rad"] < np.deg2rad(1.0)
    assert errors[False]["angle_rad"] > np.deg2rad(2.0)
