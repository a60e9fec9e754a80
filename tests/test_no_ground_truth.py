"""No ground truth in the servo path (B-mode and estimated modes; geometric mode is an oracle sensor).

- The probe motion the estimated L̂ and the drift term use is the robot's own estimate (flange kinematics ×
  the estimated calibration): a calibration error changes an estimated-mode run, none leaves it as it was.
- B-mode: the twists do not change when the true section (contour and normals) is falsified once the image is
  rendered; the same falsification changes a geometric run (an oracle sensor).
- The robot executes its twist for the probe frame it believes in (flange × its calibration belief), and its
  speed limits hold on that frame, the one it measures; the true probe's speed is only reported.
- B-mode: whether the target is in view is decided from the image, not from the true section.
"""

import dataclasses

import numpy as np
import pytest

import usvs.imaging.sensors as sensors
from usvs.geometry import inverse
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.world import probe_pose

_true_section = sensors.section

TINY = SCENES_DIR / "tiny"
CALIBRATION_ERROR = {"position_m": [0.005, 0.0, 0.0], "rotation_deg": [10.0, 0.0, 0.0]}


def _twists(name: str, overrides: dict, *, true_probe_motion: bool = False) -> np.ndarray:
    """The commanded twists (frames, 6) of a tiny run; true_probe_motion: the servo measures the probe's motion
    on the true probe site (the ground truth the robot does not have) instead of its own estimate."""
    path = TINY / name
    exp = build_experiment(load_scene(path, overrides), path)
    if true_probe_motion:
        exp.estimated_probe_pose = lambda wMe=None: probe_pose(exp.world)
    return np.array([f.twist for f in run_loop(exp).frames])


def test_estimated_interaction_measures_the_probe_motion_with_the_estimated_calibration():
    estimated = {"servo.interaction": "estimated", "duration_s": 0.6, "convergence.tolerance": 1e-9}
    exact_calibration = _twists("ellipsoid_short.yaml", estimated)
    on_true_site = _twists("ellipsoid_short.yaml", estimated, true_probe_motion=True)
    np.testing.assert_allclose(exact_calibration, on_true_site, atol=1e-9)  # no calibration error: unchanged
    wrong = {**estimated, "probe.calibration_error": CALIBRATION_ERROR}
    believed = _twists("ellipsoid_short.yaml", wrong)
    true_site = _twists("ellipsoid_short.yaml", wrong, true_probe_motion=True)
    assert np.abs(believed - true_site).max() > 1e-4  # the robot's belief reaches L̂


def test_the_robot_executes_its_twist_for_the_probe_frame_it_believes_in():
    """With a calibration error C = sMŝ the flange moves as the twist of the believed frame ŝ asks: the true
    probe site moves with Ad(C) @ twist, the same flange motion (a rigid body): checked on the flange's twist
    measured by forward kinematics over one image period, against the flange twist the belief implies."""
    from usvs.geometry import twist_adjoint, twist_log
    from usvs.sim.driver import ArmDriver
    from usvs.sim.monitor import SafetyMonitor
    from usvs.sim.world import flange_pose, probe_calibration

    path = TINY / "ellipsoid_short.yaml"
    flange_twists = {}
    for name, overrides in (("exact", {}), ("wrong", {"probe.calibration_error": CALIBRATION_ERROR})):
        scene = load_scene(path, overrides)
        exp = build_experiment(scene, path)
        servo = scene.servo
        arm = ArmDriver(exp, SafetyMonitor(exp.world, servo.max_linear_speed_m_s, servo.max_angular_speed_rad_s,
                                           exp.ik.max_joint_speed))
        twist_s_hat = np.array([0.002, -0.001, 0.001, 0.02, 0.01, -0.015])  # (v m/s, ω rad/s) in ŝ
        for _ in range(8):  # past the rate limiter's ramp: a steady twist
            assert arm.hold(twist_s_hat) is None
        wMe0 = flange_pose(exp.world)
        assert arm.hold(twist_s_hat) is None
        dt = 1.0 / scene.rates.image_hz
        flange_twists[name] = twist_log(inverse(wMe0) @ flange_pose(exp.world)) / dt  # in {e}
        eMs_hat = probe_calibration(exp.world) @ scene.probe.calibration_error.matrix()
        expected = twist_adjoint(eMs_hat) @ twist_s_hat  # the flange twist the robot's belief asks for
        np.testing.assert_allclose(flange_twists[name], expected, rtol=0.02, atol=2e-5)
    assert np.abs(flange_twists["wrong"] - flange_twists["exact"]).max() > 1e-3


def test_the_speed_limits_hold_on_the_probe_frame_the_robot_measures():
    """A calibration error whose believed frame ŝ sits 15 cm from the true probe, and a pure rotation of ŝ at
    0.1 rad/s: ŝ barely moves, so the robot (IK and monitor) allows the rotation in full, although the true probe,
    on the 15 cm lever, moves at 15 mm/s, over the 10 mm/s limit. The robot cannot know that speed (it would need
    the true calibration): it is reported as ground truth, not enforced. Checked on both frames' twists over one
    steady image period, by forward kinematics."""
    from usvs.geometry import twist_log
    from usvs.sim.driver import ArmDriver
    from usvs.sim.monitor import SafetyMonitor
    from usvs.sim.world import BELIEVED_PROBE_SITE, flange_pose, probe_calibration

    path, limit = TINY / "ellipsoid_short.yaml", 0.01
    lever = {"probe.calibration_error": {"position_m": [0.0, 0.15, 0.0], "rotation_deg": [0.0, 0.0, 0.0]},
             "servo.max_linear_speed_m_s": limit}
    scene = load_scene(path, lever)
    exp = build_experiment(scene, path)
    assert exp.world.control_site == BELIEVED_PROBE_SITE and exp.world.control_site_id != exp.world.probe_site_id
    monitor = SafetyMonitor(exp.world, limit, scene.servo.max_angular_speed_rad_s, exp.ik.max_joint_speed)
    arm = ArmDriver(exp, monitor)
    rotation = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])  # ω about x_ŝ, perpendicular to the lever along y_s
    for _ in range(8):  # past the rate limiter's ramp
        assert arm.hold(rotation) is None  # no protective stop, no IK refusal
    eMs_hat = probe_calibration(exp.world) @ scene.probe.calibration_error.matrix()
    before = flange_pose(exp.world) @ eMs_hat, probe_pose(exp.world)
    assert arm.hold(rotation) is None
    after = flange_pose(exp.world) @ eMs_hat, probe_pose(exp.world)
    believed, true = (twist_log(inverse(a) @ b) * scene.rates.image_hz for a, b in zip(before, after, strict=True))
    np.testing.assert_allclose(believed, rotation, atol=2e-3)  # the rotation in full, ŝ still
    assert np.linalg.norm(true[:3]) == pytest.approx(0.015, rel=0.05)  # the true probe: over the limit
    summary = monitor.summary()
    assert summary["max_probe_speed_m_s"] <= limit and summary["speed_limit_violations"] == 0
    assert summary["max_true_probe_speed_m_s"] > limit  # reported, and warned of
    from usvs.output.summary import warnings
    assert any("true probe" in w for w in warnings({**summary, "scene_resolved": scene.model_dump(mode="json")}))


def test_with_a_calibration_error_the_scene_poses_are_the_true_probes_and_the_record_the_believed_frames():
    """The initial and desired poses place the true probe (they set the experiment up), the control site sits at
    flange × the believed calibration, and the achieved twist on record is that of the frame the twist is
    commanded for: it tracks the command (on the true probe, 15 cm away, it would be off by ~50 %)."""
    from usvs.geometry import pose_error
    from usvs.sim.experiment import probe_pose_joints
    from usvs.sim.world import control_pose, flange_pose, probe_calibration, set_joint_positions

    path = TINY / "ellipsoid_short.yaml"
    lever = {"probe.calibration_error": {"position_m": [0.0, 0.15, 0.0], "rotation_deg": [5.0, 0.0, 0.0]},
             "duration_s": 1.0, "convergence.tolerance": 1e-9}
    scene = load_scene(path, lever)
    exp = build_experiment(scene, path)
    wMo = scene.organ.pose_at(0.0)
    C = scene.probe.calibration_error.matrix()
    for oMs in (scene.initial.pose.matrix(), scene.desired.pose.matrix()):
        set_joint_positions(exp.world, probe_pose_joints(scene, exp.ik, wMo @ oMs))
        error_m, error_rad = pose_error(probe_pose(exp.world), wMo @ oMs)
        assert error_m < 1e-5 and error_rad < 1e-4
        np.testing.assert_allclose(control_pose(exp.world), flange_pose(exp.world) @ probe_calibration(exp.world) @ C,
                                   atol=1e-12)
    frames = run_loop(build_experiment(scene, path)).frames
    commanded = np.array([f.twist[:3] for f in frames[5:-1]])
    achieved = np.array([f.measured_twist[:3] for f in frames[6:]])
    relative = np.linalg.norm(achieved - commanded, axis=1) / np.linalg.norm(commanded, axis=1)
    assert np.median(relative) < 0.15


def _poisoned(cut):
    """A falsified true section: moved 10 cm (out of any image), normals reversed (None stays None)."""
    if cut is None:
        return None
    return dataclasses.replace(cut, contour=cut.contour + [0.1, 0.002], normals=-cut.normals)


def _run_poisoned(name: str, overrides: dict, monkeypatch, poison: bool) -> np.ndarray:
    """The commanded twists (frames, 6); poison: the sensor's true section is falsified after the image is
    rendered (B-mode) or as it is cut (geometric: the section is the image). (The true calibration is the world's
    probe site, which renders the image; the loop reads the robot's belief only: the first test.)"""
    path = TINY / name
    exp = build_experiment(load_scene(path, overrides), path)
    if poison:
        if isinstance(exp.imaging, sensors.BmodeImaging):
            render = exp.imaging.render
            exp.imaging.render = lambda sMo: (lambda image, cut: (image, _poisoned(cut)))(*render(sMo))
        else:
            monkeypatch.setattr(sensors, "section", lambda mesh, sMo: _poisoned(_true_section(mesh, sMo)))
    twists = np.array([f.twist for f in run_loop(exp).frames])
    monkeypatch.undo()
    return twists


@pytest.mark.parametrize("interaction", ["paper", "estimated"])
def test_bmode_servo_reads_no_ground_truth(interaction, monkeypatch):
    short = {"servo.interaction": interaction, "duration_s": 0.4, "convergence.tolerance": 1e-9}
    clean = _run_poisoned("bmode_short.yaml", short, monkeypatch, poison=False)
    poisoned = _run_poisoned("bmode_short.yaml", short, monkeypatch, poison=True)
    assert len(clean) >= 10 and np.abs(clean).max() > 1e-4
    np.testing.assert_array_equal(poisoned, clean)


def test_the_same_poisoning_changes_a_geometric_run(monkeypatch):
    short = {"duration_s": 0.4, "convergence.tolerance": 1e-9}
    clean = _run_poisoned("ellipsoid_boundary.yaml", short, monkeypatch, poison=False)
    poisoned = _run_poisoned("ellipsoid_boundary.yaml", short, monkeypatch, poison=True)
    assert np.abs(poisoned - clean).max() > 1e-4


def _observe_shifted(imaging, oMs: np.ndarray, dx_m: float):
    """The observation with the probe moved dx_m along its x axis from oMs (a fresh first frame)."""
    shift = np.eye(4)
    shift[0, 3] = dx_m
    imaging.reset()
    return imaging.observe(inverse(oMs @ shift))


def test_bmode_target_lost_is_decided_from_the_image(monkeypatch):
    """The section's own field-of-view test always answering "out of view" stops a geometric sensor, not a
    B-mode one; a B-mode organ moved across the image border is lost, for a reason read in the image."""
    path = TINY / "bmode_short.yaml"
    exp = build_experiment(load_scene(path), path)
    geometric_path = TINY / "ellipsoid_short.yaml"
    geometric = build_experiment(load_scene(geometric_path), geometric_path)
    monkeypatch.setattr(sensors, "leaves_field_of_view", lambda *args: True)
    assert len(_observe_shifted(exp.imaging, exp.oMs_star, 0.0).contour) > 20
    with pytest.raises(sensors.TargetLost, match="field of view"):
        _observe_shifted(geometric.imaging, geometric.oMs_star, 0.0)
    monkeypatch.undo()
    with pytest.raises(sensors.TargetLost, match="contour extraction failed"):
        _observe_shifted(exp.imaging, exp.oMs_star, 0.02)  # half the 3.84 cm image: the organ is cut by its side
