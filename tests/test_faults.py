"""Fail safe: each fault is injected into a real run and its outcome checked (issue 6).

Faults are injected at their source: a sensor that returns a corrupted contour, an organ that moves
out of the image plane, a physics state made unstable, IK bounds made infeasible, tight speed limits.
"""


import mujoco
import numpy as np
import pytest

from usvs.output.summary import summary
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.monitor import ProtectiveStop, SafetyMonitor
from usvs.sim.step import ConvergenceTest

TINY = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"


def experiment(**overrides):
    return build_experiment(load_scene(TINY, overrides or None), TINY)


class CorruptingSensor:
    """Wraps the real imaging: from frame `at` on, the contour gets `value` in one coordinate."""

    def __init__(self, imaging, at: int, value: float) -> None:
        self.imaging, self.at, self.value, self.frame = imaging, at, value, 0

    def reset(self):
        self.imaging.reset()

    def observe(self, sMo):
        obs = self.imaging.observe(sMo)
        self.frame += 1
        if self.frame > self.at:
            contour = obs.contour.copy()
            contour[3, 0] = self.value
            obs = type(obs)(contour, obs.normals, obs.image, obs.true_section)
        return obs


def assert_held_still(exp, result):
    """The arm's actuator targets are the measured joints (no feed-forward) and the last twist is zero."""
    np.testing.assert_array_equal(result.frames[-1].twist, np.zeros(6))
    data = exp.world.data
    np.testing.assert_allclose(data.ctrl[exp.world.actuator_ids], data.qpos[exp.world.qpos_adr])


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_contour_never_reaches_the_arm(value):
    exp = experiment(duration_s=2.0, **{"convergence.tolerance": 1e-6})
    exp.imaging = CorruptingSensor(exp.imaging, at=5, value=value)
    result = run_loop(exp)
    assert result.status == "error" and result.status_frame == 5
    assert "unusable contour at frame 5" in result.message
    assert np.all(np.isfinite(exp.world.data.ctrl)) and np.all(np.isfinite(exp.world.data.qpos))
    assert_held_still(exp, result)


def test_section_lost_when_the_organ_moves_away():
    """A 6 cm organ motion takes the organ out of the image plane: target_lost, zero twist, frame named."""
    exp = experiment(duration_s=3.0, **{"convergence.tolerance": 1e-6,
                                        "organ.motion": {"amplitude_m": [0.0, 0.0, 0.06], "frequency_hz": 0.3}})
    result = run_loop(exp)
    assert result.status == "target_lost"
    assert f"target lost at frame {result.status_frame}" in result.message
    assert result.frames[-1].contour is None and np.all(np.isnan(result.frames[-1].s))
    assert_held_still(exp, result)
    assert summary(exp, result)["status_frame"] == result.status_frame


def test_section_leaving_the_field_of_view_is_target_lost():
    """Start 2 cm to the side of the desired pose in a 5 cm wide image: the section sticks out."""
    shifted = {"position_m": [0.00902, -0.02035, 0.04139], "rotation_deg": [-67.0, 24.4, -34.8]}
    exp = experiment(duration_s=1.0, **{"probe.image_width_m": 0.05, "initial.pose": shifted})
    result = run_loop(exp)
    assert result.status == "target_lost" and result.status_frame == 0
    assert "field of view" in result.message


def test_mujoco_warning_stops_the_run():
    """An unstable physics state (MuJoCo would silently reset it) is caught on the step it happens."""
    exp = experiment(duration_s=2.0, **{"convergence.tolerance": 1e-6})
    exp.world.data.qvel[exp.world.dof_adr[0]] = 1e20  # a blown-up joint speed: MuJoCo flags BADQVEL
    result = run_loop(exp)
    assert result.status == "error" and "MuJoCo warning" in result.message
    assert result.status_frame == 0


def test_ik_without_solution_holds_the_arm_and_says_so():
    exp = experiment(duration_s=2.0, **{"convergence.tolerance": 1e-6})
    # A joint state far outside its range (a corrupted encoder reading): the IK's joint-limit and
    # joint-speed bounds then contradict each other and its QP has no solution.
    exp.q_initial = exp.q_initial.copy()
    exp.q_initial[0] = exp.world.joint_limits[0, 0] - 0.5
    result = run_loop(exp)
    assert result.status == "error" and "IK has no solution" in result.message
    data = exp.world.data
    np.testing.assert_allclose(data.ctrl[exp.world.actuator_ids], data.qpos[exp.world.qpos_adr])


def test_speed_limits_hold_with_tight_limits():
    limits = {"servo.max_linear_speed_m_s": 0.005, "servo.max_angular_speed_rad_s": 0.05}
    exp = experiment(duration_s=2.0, **{"convergence.tolerance": 1e-6}, **limits)
    result = run_loop(exp)
    out = summary(exp, result)
    assert out["speed_limit_violations"] == 0 and out["joint_limit_violations"] == 0
    assert out["joint_speed_limit_violations"] == 0
    assert out["max_probe_speed_m_s"] <= 0.005
    assert out["max_probe_angular_speed_rad_s"] <= 0.05
    assert out["physics_steps_checked"] == round(result.frames[-1].t / exp.scene.rates.physics_dt_s)


def test_ill_conditioned_interaction_gives_a_bounded_twist():
    """A desired cut parallel to a principal plane makes the out-of-plane rows of L vanish: the damped
    inverse keeps the twist within the limits and the condition number is reported."""
    # Probe 4 cm from the centre along −y_o looking along +y_o: the image plane is z_o = 0.
    principal = {"position_m": [0.0, -0.04, 0.0], "rotation_deg": [0.0, 0.0, 0.0]}
    nearby = {"position_m": [0.002, -0.04, 0.003], "rotation_deg": [3.0, -2.0, 1.0]}
    exp = experiment(duration_s=1.0, **{"desired.pose": principal, "initial.pose": nearby,
                                        "convergence.tolerance": 1e-9})
    result = run_loop(exp)
    conditions = [f.condition for f in result.frames if np.isfinite(f.condition)]
    assert max(conditions) > 1e3
    for f in result.frames:
        assert np.linalg.norm(f.twist[:3]) <= exp.scene.servo.max_linear_speed_m_s + 1e-12
        assert np.linalg.norm(f.twist[3:]) <= exp.scene.servo.max_angular_speed_rad_s + 1e-12


def test_converges_with_contour_and_pose_noise():
    """Stated noise level: 0.1 mm on contour points and 1 mm / 1° on the pose estimate (paper L̂)."""
    tiny_paper = TINY.parent / "ellipsoid_short.yaml"
    scene = load_scene(tiny_paper, {"duration_s": 6.0, "convergence.tolerance": 1.5, "imaging.contour_noise_m": 1e-4,
                                    "servo.model.pose_noise": {"position_m": 1e-3, "rotation_deg": 1.0}})
    result = run_loop(build_experiment(scene, tiny_paper))
    assert result.status == "converged", result.message


# ---------------------------------------------------------------------- protective stop (issue 12)
def monitor_at_rest():
    """A monitor on the tiny scene's world, arm at rest at its start (limits 5 cm/s, 0.5 rad/s, 1.5 rad/s)."""
    exp = experiment()
    servo = exp.scene.servo
    return exp, SafetyMonitor(exp.world, servo.max_linear_speed_m_s, servo.max_angular_speed_rad_s,
                              exp.ik.max_joint_speed)


@pytest.mark.parametrize("side", ["lower", "upper"])
@pytest.mark.parametrize("joint", range(6))
def test_monitor_stops_on_each_joint_limit(joint, side):
    """Every joint, both ends of its range: a joint just beyond it is a protective stop naming it."""
    exp, monitor = monitor_at_rest()
    world = exp.world
    lower, upper = world.joint_limits[joint]
    world.data.qpos[world.qpos_adr[joint]] = lower - 0.01 if side == "lower" else upper + 0.01
    with pytest.raises(ProtectiveStop, match=f"joint {world.joint_names[joint]} at .* beyond its {side} limit"):
        monitor.check()
    assert monitor.joint_limit_violations == 1
    world.data.qpos[world.qpos_adr[joint]] = lower + 0.01 if side == "lower" else upper - 0.01  # inside: fine
    monitor.check()


@pytest.mark.parametrize("joint", range(6))
def test_monitor_stops_on_each_joint_speed(joint):
    exp, monitor = monitor_at_rest()
    world = exp.world
    world.data.qvel[world.dof_adr[joint]] = -1.51  # limit 1.5 rad/s
    with pytest.raises(ProtectiveStop, match=rf"joint {world.joint_names[joint]} speed 1\.51 rad/s exceeds its limit "
                                             r"1\.5 rad/s at t = \d+\.\d{3} s"):
        monitor.check()
    assert monitor.joint_speed_limit_violations == 1 and monitor.max_joint_speed_seen == pytest.approx(1.51)


@pytest.mark.parametrize("part", ["linear", "angular"])
def test_monitor_stops_on_the_probe_speed(part):
    """A joint speed that moves the probe just over one of its limits (measured at the probe site, in {s})."""
    exp, monitor = monitor_at_rest()
    world = exp.world
    limit = 0.05 if part == "linear" else 0.5
    twist = np.zeros(6)  # (v, ω) in {s}: only the part under test moves
    (twist[:3] if part == "linear" else twist[3:])[:] = np.array([0.6, 0.0, 0.8]) * 1.01 * limit
    world.data.qvel[world.dof_adr] = np.linalg.solve(exp.ik.probe_jacobian(exp.q_initial), twist)
    mujoco.mj_forward(world.model, world.data)
    unit = "m/s" if part == "linear" else "rad/s"
    with pytest.raises(ProtectiveStop, match=f"probe {part} speed .* {unit} exceeds the limit"):
        monitor.check()
    assert monitor.speed_limit_violations == 1
    speed = monitor.max_probe_speed if part == "linear" else monitor.max_probe_angular_speed
    assert speed == pytest.approx(1.01 * limit, rel=1e-6)


# ---------------------------------------------------------------------- the stop frame of convergence
def test_convergence_test_stops_on_the_frame_that_completes_the_streak():
    """frames = 3: converged exactly at the third frame in a row below tolerance, never one frame late,
    and the streak restarts after a frame above it."""
    test = ConvergenceTest(tolerance=1.0, frames=3)
    norms = [5.0, 0.5, 0.5, 2.0, 0.9, 0.8, 0.7, 0.6]
    done = [test.update(0.04 * k, e) for k, e in enumerate(norms)]
    assert done == [False, False, False, False, False, False, True, True]
    assert test.streak_start == pytest.approx(0.04 * 4)


def test_run_stops_on_the_frame_the_error_stayed_below_tolerance_long_enough():
    exp = experiment(duration_s=2.0)
    result = run_loop(exp)
    assert result.status == "converged", result.message
    tolerance, n = exp.scene.convergence.tolerance, exp.scene.convergence.frames
    norms = np.array([f.error_norm for f in result.frames])
    k = result.status_frame
    assert k == len(result.frames) - 1
    assert np.all(norms[k - n + 1 : k + 1] < tolerance)  # the streak is complete at k ...
    assert not np.all(norms[k - n : k] < tolerance)  # ... and was not one frame earlier: not one frame late
    assert result.convergence_time_s == pytest.approx(result.frames[k - n + 1].t)


def test_a_value_error_bug_in_a_frame_is_a_bug_not_a_named_stop():
    """A plain ValueError (a programming error such as a shape mismatch) inside the servo step is not taken
    for a degenerate contour: the run stops as an internal error and keeps the exception (the CLI exits 1);
    a degenerate contour is a `NumericalFault`, a stop the run names."""
    from usvs.errors import NumericalFault
    from usvs.vision.feature_set import FEATURE_SETS, PaperFeatures

    class ShapeBug(PaperFeatures):
        calls = 0

        def features(self, M):
            type(self).calls += 1
            if type(self).calls > 1:  # the first call is the desired image at build time
                raise ValueError("operands could not be broadcast together")
            return PaperFeatures.features(M)

    with FEATURE_SETS.scoped():
        FEATURE_SETS.register("shape_bug", ShapeBug)
        exp = build_experiment(load_scene(TINY, {"servo.features": "shape_bug"}), TINY)
        result = run_loop(exp)
    assert result.status == "error" and isinstance(result.exception, ValueError)
    assert not isinstance(result.exception, NumericalFault)
    assert "internal error at frame 0" in result.message and "unusable contour" not in result.message


def stop_of_a_held_twist(joint_speed_limit: float, check_ahead: bool) -> tuple[int, str]:
    """(the monitor's steps, the stop's message) of the tiny scene's arm driven from rest by a held twist with a
    monitor at joint_speed_limit (rad/s), its ticks checked ahead (`TwistTracker.check_ahead`) or not."""
    from usvs.sim.driver import ArmDriver

    exp, _ = monitor_at_rest()
    servo = exp.scene.servo
    monitor = SafetyMonitor(exp.world, servo.max_linear_speed_m_s, servo.max_angular_speed_rad_s, joint_speed_limit)
    driver = ArmDriver(exp, monitor)
    assert driver.tracker.check_ahead and driver.tracker.n_physics == 2  # (a static organ; two steps a tick)
    driver.tracker.check_ahead = check_ahead
    twist = np.array([0.02, -0.01, 0.01, 0.1, 0.05, -0.1])
    for _ in range(20):
        stop = driver.hold(twist)
        if stop is not None:
            return monitor.steps, stop.message
    return monitor.steps, ""


def test_a_limit_exceeded_on_the_first_step_of_a_tick_stops_at_that_step_checked_ahead_or_not():
    """Checked ahead (each tick's last state by the next tick's mj_step1), a joint speed over its limit on the
    first of a tick's two physics steps stops the run at that step with its own time, as a check after every
    mj_step does (the limits: between the speeds of successive steps as the arm speeds up from rest)."""
    first_steps, dt = set(), load_scene(TINY).rates.physics_dt_s
    for limit in np.geomspace(2e-4, 0.05, 9):
        steps, message = stop_of_a_held_twist(limit, True)
        assert (steps, message) == stop_of_a_held_twist(limit, False)
        assert message.startswith("protective stop: joint") and message.endswith(f"at t = {steps * dt:.3f} s")
        if steps % 2 == 1:
            first_steps.add(steps)
    assert len(first_steps) >= 3


def test_the_checked_probe_velocity_is_mujocos_bit_for_bit():
    """The monitor's probe velocity (`usvs.sim.compiled.site_velocity`, inside its check) is
    ``mj_objectVelocity``'s in the site's own frame, bit for bit, at every physics step of a moving run."""
    from usvs.sim import compiled
    from usvs.sim.driver import ArmDriver

    exp, monitor = monitor_at_rest()
    model, data = exp.world.model, exp.world.data
    expected, compared = np.zeros(6), []
    check_computed = monitor.check_computed

    def check_and_compare():
        check_computed()
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, exp.world.control_site_id, expected, 1)
        compared.append(np.array_equal(monitor._velocity, expected) and np.any(expected != 0.0))

    monitor.check_computed = check_and_compare
    driver = ArmDriver(exp, monitor)
    for _ in range(6):
        assert driver.hold(np.array([0.01, -0.005, 0.005, 0.05, 0.02, -0.05])) is None
    assert len(compared) == monitor.steps and all(compared[2:])  # (the first steps from rest may be all zero)
    site, body, root = monitor._index[2, :3].tolist()
    out = np.empty(6)
    compiled.site_velocity(data.cvel, data.subtree_com, data.site_xpos, data.site_xmat, site, body, root, out)
    np.testing.assert_array_equal(out, monitor._velocity)  # interpreted: the same floats


def test_a_world_integrated_by_rk4_steps_whole_and_checks_every_step():
    """RK4's mj_step2 integrates by Euler, so the checked ticks' split steps (mj_step1, check, mj_step2) would
    change an RK4 world's trajectory: there every physics step is a whole mj_step, checked after it. The checked
    ticks then follow the unchecked ones bit for bit, and the monitor sees every step."""
    from usvs.sim.robot import TwistTracker

    twist, positions = np.array([0.01, -0.005, 0.005, 0.05, 0.02, -0.05]), []
    for checked in (True, False):
        exp, monitor = monitor_at_rest()
        exp.world.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        tracker = TwistTracker(exp.world, exp.ik, 1.0 / exp.scene.rates.control_hz, q_target=exp.q_initial,
                               check_ahead=True)
        assert tracker.whole_steps and not tracker.check_ahead
        tracker.hold(twist)
        for _ in range(10):
            tracker.tick(None, *((monitor.check, monitor.check_computed) if checked else (None, None)))
        positions.append(exp.world.data.qpos.copy())
        assert monitor.steps == (10 * tracker.n_physics if checked else 0)
    assert np.any(positions[0] != exp.q_initial) and np.array_equal(positions[0], positions[1])
