"""The fused control tick (IK, actuators, physics and checks in one compiled call: `TwistTracker._fused_tick`) against
the bindings' path it replaces: the same trajectory bit for bit, the same fault at the same step, and the cases that
must keep the bindings' path."""

import mujoco
import numpy as np
import pytest

from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim import compiled, robot
from usvs.sim.driver import ArmDriver
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.robot import ProbeIK, TwistTracker

TINY = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"
TWIST = np.array([0.03, -0.02, 0.01, 0.2, -0.3, 0.1])  # (m/s, rad/s) near the limits: the IK's bounds turn active


@pytest.fixture
def fused(monkeypatch):
    """Count the fused ticks and the general path's IK steps (the methods themselves run unchanged)."""
    counts = {"fused": 0, "general": 0}
    fused_tick, targets = TwistTracker._fused_tick, TwistTracker._targets

    def counted_fused(self, *args):
        counts["fused"] += 1
        return fused_tick(self, *args)

    def counted_targets(self, *args):
        counts["general"] += 1
        return targets(self, *args)

    monkeypatch.setattr(TwistTracker, "_fused_tick", counted_fused)
    monkeypatch.setattr(TwistTracker, "_targets", counted_targets)
    return counts


def experiment(**overrides):
    return build_experiment(load_scene(TINY, overrides or None), TINY)


def driven(enabled: bool, monkeypatch, max_joint_speed=None, probe_speed_scale=1.0, **overrides):
    """(the experiment, its driver and monitor) with the fused tick allowed or not; the monitor's probe speed limits
    those of the scene times probe_speed_scale."""
    monkeypatch.setattr(robot, "FUSED_TICK", enabled)
    exp = experiment(**overrides)
    servo = exp.scene.servo
    monitor = SafetyMonitor(exp.world, probe_speed_scale * servo.max_linear_speed_m_s,
                            probe_speed_scale * servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed if max_joint_speed is None else max_joint_speed)
    return exp, ArmDriver(exp, monitor), monitor


def state(exp, monitor):
    data = exp.world.data
    return (data.qpos.tolist(), data.qvel.tolist(), data.ctrl.tolist(), data.act.tolist(), data.time,
            monitor.summary())


def test_the_fused_tick_follows_the_bindings_path_bit_for_bit(monkeypatch, fused):
    """Many ticks towards twists that saturate the IK's limits (its general path, daqp) and that do not: the same
    qpos, qvel, ctrl, time and monitor counters after every image period, the fused tick doing most of them."""
    runs = {}
    for enabled in (False, True):
        exp, driver, monitor = driven(enabled, monkeypatch, probe_speed_scale=3.0)
        trace = []
        for k in range(40):
            assert driver.hold(TWIST * (1.0 if k % 10 < 5 else -0.3)) is None
            trace.append(state(exp, monitor))
        driver.tracker.hold(TWIST * 5.0)  # (beyond the IK's speed limits, at once: its bounds turn active)
        for _ in range(60):
            driver.tracker.tick(None, monitor.check, monitor.check_computed)
            trace.append(state(exp, monitor))
        runs[enabled] = trace, dict(fused)
        fused["fused"] = fused["general"] = 0
    assert runs[True][0] == runs[False][0]
    assert runs[False][1]["fused"] == 0
    assert runs[True][1]["fused"] > 150  # of 220 ticks
    assert runs[True][1]["general"] == runs[False][1]["general"] > 0  # (limits active: the same general steps)


def test_a_whole_run_is_the_same_with_and_without_the_fused_tick(monkeypatch, fused):
    frames = {}
    for enabled in (False, True):
        monkeypatch.setattr(robot, "FUSED_TICK", enabled)
        result = run_loop(experiment(duration_s=1.0))
        frames[enabled] = [(f.t, f.error_norm, f.twist.tolist(), f.wMs.tolist()) for f in result.frames]
        assert result.status in ("converged", "timeout")
    assert frames[True] == frames[False]
    assert fused["fused"] > 50  # of 100 ticks


def joint_speeds_per_check(monkeypatch):
    """The largest |q̇| after each physics step's check of the bindings' path (its checks wrapped: no fused tick)."""
    exp, driver, monitor = driven(True, monkeypatch)
    speeds, check = [], monitor.check_computed

    def recording():
        check()
        speeds.append(float(np.max(np.abs(exp.world.data.qvel))))

    monitor.check_computed = recording
    for _ in range(10):
        driver.hold(TWIST)
    return speeds


def test_a_limit_exceeded_inside_a_tick_stops_there_with_the_same_message(monkeypatch, fused):
    """A joint speed limit between the maxima of two checks: the run stops at the check that exceeds it, a check
    inside a tick (the first of a tick's two, followed by its mj_step2: an even index from 0), after some fused
    ticks, with the same message, steps and counters either way."""
    speeds = joint_speeds_per_check(monkeypatch)
    running = np.maximum.accumulate(speeds)
    inside = [j for j in range(20, len(speeds), 2) if speeds[j] > running[j - 1] * 1.0001]
    assert inside, "no new maximum on a check inside a tick"
    j = inside[0]
    limit = 0.5 * (running[j - 1] + speeds[j])
    outcomes = {}
    for enabled in (False, True):
        exp, driver, monitor = driven(enabled, monkeypatch, max_joint_speed=limit)
        stop = None
        while stop is None:
            stop = driver.hold(TWIST)
        outcomes[enabled] = (stop, state(exp, monitor), driver.tracker._step1_at)
    assert outcomes[True] == outcomes[False]
    assert outcomes[True][0].message.startswith("protective stop: joint")
    assert outcomes[True][1][-1]["physics_steps_checked"] == j + 1
    assert outcomes[True][1][-1]["joint_speed_limit_violations"] == 1
    assert fused["fused"] > 0


def binding_after_a_few_ticks(exp, monitor, check=None, before_step=None, **tracker_options):
    tracker = TwistTracker(exp.world, exp.ik, 0.01, check_ahead=True, **tracker_options)
    tracker.hold(TWIST * 0.1)
    check = monitor.check_computed if check is None else check
    for _ in range(4):
        tracker.tick(before_step, monitor.check, check)
    return tracker._fused


def test_the_fused_tick_runs_only_where_nothing_is_in_the_way(monkeypatch):
    exp, _, monitor = driven(True, monkeypatch)
    assert binding_after_a_few_ticks(exp, monitor) is not None
    assert binding_after_a_few_ticks(exp, monitor, check=lambda: monitor.check_computed()) is None  # wrapped
    assert binding_after_a_few_ticks(exp, monitor, before_step=lambda: None) is None
    exp_mink = experiment()
    exp_mink.ik = ProbeIK(exp_mink.world, backend="mink")
    assert binding_after_a_few_ticks(exp_mink, SafetyMonitor(exp_mink.world, 0.05, 0.5, np.pi)) is None
    rk4 = experiment()
    rk4.world.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    assert binding_after_a_few_ticks(rk4, SafetyMonitor(rk4.world, 0.05, 0.5, np.pi)) is None
    calibrated = experiment(**{"probe.calibration_error": {"position_m": [0.0, 0.01, 0.0]}})
    assert not calibrated.world.measures_true_probe
    assert binding_after_a_few_ticks(calibrated, SafetyMonitor(calibrated.world, 0.05, 0.5, np.pi)) is None
    monkeypatch.setattr(robot, "FUSED_TICK", False)
    assert binding_after_a_few_ticks(exp, monitor) is None


def test_physics_that_could_raise_a_mujoco_error_keeps_the_bindings(monkeypatch):
    """From a kernel a MuJoCo error would end the process: contacts on, or a small arena, keep the bindings."""
    exp = experiment()
    world, ik = exp.world, exp.ik
    assert robot._physics_cannot_fail(world, ik)
    world.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    assert not robot._physics_cannot_fail(world, ik)
    world.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    monkeypatch.setattr(robot, "_MIN_ARENA_BYTES", world.data.narena + 1)
    assert not robot._physics_cannot_fail(world, ik)


def test_a_step_with_every_joint_beyond_a_limit_uses_a_small_part_of_the_arena_minimum():
    """What `_MIN_ARENA_BYTES` is sized from: the memory MuJoCo's step uses with all constraint rows active."""
    exp = experiment()
    model, data = exp.world.model, exp.world.data
    data.qpos[:] = model.jnt_range[:, 1] + 0.01
    data.qvel[:] = 1.0
    for _ in range(20):
        mujoco.mj_step(model, data)
    assert data.maxuse_efc == 6
    assert (data.maxuse_stack + data.maxuse_arena) * 100 < robot._MIN_ARENA_BYTES


def test_the_kernel_uncompiled_gives_the_same_floats_as_compiled(monkeypatch):
    """`compiled.fused_tick` run as plain Python (MuJoCo through ctypes, views by numpy) and compiled, on two
    identical worlds: the same state after the same ticks."""
    results = []
    for kernel in (compiled.fused_tick, compiled.jitted(compiled.fused_tick)):
        exp, driver, monitor = driven(True, monkeypatch)
        driver.hold(TWIST * 0.1)
        tracker = driver.tracker
        fused = tracker._fused
        for _ in range(5):
            out = np.empty((3, 6))
            wMs_target = np.dot(tracker.wMs_target, tracker._displacement)
            answer = kernel(fused.table, wMs_target, tracker.q_target, tracker.last_step, tracker.ctrl, out,
                            np.inf, False)
            assert answer == compiled.TICK_DONE
            tracker.q_target, tracker.last_step, tracker.ctrl, tracker.wMs_target = out[0], out[1], out[2], wMs_target
        results.append(state(exp, monitor)[:5])
    assert results[0] == results[1]


CACHE_PROBE = """
import json
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim import compiled
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
path = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"
run_loop(build_experiment(load_scene(path, {"duration_s": 0.2}), path))
stats = compiled.jitted(compiled.fused_tick).stats
print(json.dumps([sum(stats.cache_hits.values()), sum(stats.cache_misses.values())]))
"""


def test_a_later_process_loads_the_fused_kernel_from_numbas_cache():
    """MuJoCo's functions are linked by name: numba's cache keeps the kernel, a later process loads it (fresh
    interpreters: the first may compile it, the second must not)."""
    import json
    import subprocess
    import sys

    answers = [json.loads(subprocess.run([sys.executable, "-c", CACHE_PROBE], check=True, capture_output=True,
                                         text=True).stdout.splitlines()[-1]) for _ in range(2)]
    assert sum(answers[0]) == 1
    assert answers[1] == [1, 0]


def test_a_subclass_with_its_own_check_keeps_the_bindings(monkeypatch):
    """The kernel makes the monitor's own check: a monitor whose check is another (a subclass) keeps the bindings."""
    class StricterMonitor(SafetyMonitor):
        def _check_state(self) -> None:
            super()._check_state()

    exp, _, _ = driven(True, monkeypatch)
    assert binding_after_a_few_ticks(exp, StricterMonitor(exp.world, 0.05, 0.5, np.pi)) is None


def test_a_tick_without_after_step_makes_no_checks_fused_or_not(monkeypatch):
    """``tick(None, None, check_computed)`` steps without checks on the bindings' path: so does it fused."""
    steps = {}
    for enabled in (False, True):
        exp, _, monitor = driven(enabled, monkeypatch)
        tracker = ArmDriver(exp, monitor).tracker
        tracker.hold(TWIST * 0.1)
        for _ in range(20):
            tracker.tick(None, None, monitor.check_computed)
        steps[enabled] = monitor.steps, state(exp, monitor)[:5]
    assert steps[True] == steps[False] and steps[True][0] == 0


def test_a_mujoco_callback_set_during_a_run_is_called_through_the_bindings(monkeypatch):
    """A Python callback raising inside MuJoCo becomes an exception only in a bindings' call (from the kernel it would
    end the process): one set after the fused tick is bound sends the next tick through the bindings."""
    exp, driver, monitor = driven(True, monkeypatch)
    tracker = driver.tracker
    tracker.hold(TWIST * 0.1)
    for _ in range(4):
        tracker.tick(None, monitor.check, monitor.check_computed)
    assert tracker._fused is not None

    def control(model, data):
        raise ValueError("a user's control callback failed")

    assert robot._physics_cannot_fail(exp.world, exp.ik)
    mujoco.set_mjcb_control(control)
    try:
        assert not robot._physics_cannot_fail(exp.world, exp.ik)
        with pytest.raises(Exception, match="control callback failed"):
            for _ in range(3):
                tracker.tick(None, monitor.check, monitor.check_computed)
    finally:
        mujoco.set_mjcb_control(None)
    tracker.tick(None, monitor.check, monitor.check_computed)  # (the callback gone: fused again)
