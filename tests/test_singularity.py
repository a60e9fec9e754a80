"""Hard motion limits near arm singularities (issue 12): the measured probe and joint speeds stay within the
scene's limits at every physics step, from the elbow straight and from the wrist aligned, and the pieces
that make it so (the speed polytopes in the IK, the singularity guard, the start at rest) do what they say."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from usvs.analysis.limits import ELBOW_STRAIGHT_Q, TINY, start_at_joints, wrist_aligned_q
from usvs.output.summary import summary
from usvs.scene import load_scene
from usvs.sim.driver import ArmDriver
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.motion_limits import (
    BALL_DIRECTIONS,
    BALL_INSCRIBED_RATIO,
    SingularityGuard,
    condition_number,
    twist_rows,
)
from usvs.sim.robot import IK_HEADROOM, ProbeIK
from usvs.vision.servo import SPEED_HEADROOM


def tiny_experiment(overrides: dict | None = None):
    return build_experiment(load_scene(TINY, overrides), TINY)


def singular_start(which: str) -> dict:
    q0 = np.array(ELBOW_STRAIGHT_Q) if which == "elbow" else wrist_aligned_q()
    return start_at_joints(TINY, q0)


@pytest.mark.parametrize("which", ["elbow", "wrist"])
def test_singular_start_keeps_every_measured_speed_within_its_limit(which):
    """Elbow straight (q3 = 0) or wrist aligned (q5 = 0): before issue 12 these drove the probe at 0.47 and
    0.13 m/s (limit 0.05) and the joints at 3.4 and 2.5 rad/s (limit 1.5), and the first still said converged."""
    exp = tiny_experiment({**singular_start(which), "duration_s": 1.5})
    assert condition_number(exp.ik.probe_jacobian(exp.q_initial)) > 1e6  # really singular at the start
    result = run_loop(exp)
    out = summary(exp, result)
    servo = exp.scene.servo
    assert out["physics_steps_checked"] > 100
    assert out["max_probe_speed_m_s"] <= servo.max_linear_speed_m_s
    assert out["max_probe_angular_speed_rad_s"] <= servo.max_angular_speed_rad_s
    assert out["max_joint_speed_rad_s"] <= exp.scene.robot.joint_velocity_limit_rad_s
    assert out["speed_limit_violations"] == out["joint_speed_limit_violations"] == out["joint_limit_violations"] == 0
    assert "protective stop" not in result.message
    assert out["max_probe_speed_m_s"] > 1e-3  # the arm did move (the guard does not just freeze it)


def test_a_violation_is_never_converged():
    """The monitor's joint speed limit below what the IK commands (a hand-made inconsistency): the run stops
    with status error on the step it happens, names the limit, the value and the time, and holds the arm."""
    exp = tiny_experiment({"servo.gain": 15.0})
    exp.ik.max_joint_speed = np.full(6, 0.02)  # the monitor reads its limits from here; the IK keeps its own
    result = run_loop(exp)
    out = summary(exp, result)
    assert result.status == "error" and out["status"] == "error"
    assert "protective stop: joint joint" in result.message and "exceeds its limit 0.02 rad/s at t = " in result.message
    assert out["joint_speed_limit_violations"] == 1
    data = exp.world.data
    np.testing.assert_allclose(data.ctrl[exp.world.actuator_ids], data.qpos[exp.world.qpos_adr])


def test_the_arm_starts_at_rest():
    """A zero twist from the start: not the slightest motion (the settling moved the probe at 0.4 mm/s)."""
    exp = tiny_experiment()
    servo = exp.scene.servo
    monitor = SafetyMonitor(exp.world, servo.max_linear_speed_m_s, servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    arm = ArmDriver(exp, monitor)
    q0 = exp.world.data.qpos[:6].copy()
    for _ in range(10):
        assert arm.hold(np.zeros(6)) is None
    out = monitor.summary()
    assert out["physics_steps_checked"] == 10 * arm.ticks_per_image * arm.tracker.n_physics
    assert out["max_probe_speed_m_s"] < 1e-7 and out["max_probe_angular_speed_rad_s"] < 1e-6
    assert out["max_joint_speed_rad_s"] < 1e-6
    np.testing.assert_allclose(exp.world.data.qpos[:6], q0, atol=1e-9)


# ---------------------------------------------------------------------- the speed polytopes
def polytope_vertices(normals: np.ndarray, h: float) -> np.ndarray:
    """Every vertex of {x : |n_i · x| ≤ h} (3-D), by intersecting the facet planes three at a time."""
    planes = np.vstack([normals, -normals])
    vertices = []
    for rows in itertools.combinations(range(len(planes)), 3):
        A = planes[list(rows)]
        if abs(np.linalg.det(A)) < 1e-9:
            continue
        x = np.linalg.solve(A, np.full(3, h))
        if np.all(planes @ x <= h + 1e-9):
            vertices.append(x)
    return np.array(vertices)


def test_speed_polytope_is_inscribed_in_the_ball_and_keeps_the_servos_twist():
    np.testing.assert_allclose(np.linalg.norm(BALL_DIRECTIONS, axis=1), 1.0)
    vertices = polytope_vertices(BALL_DIRECTIONS, BALL_INSCRIBED_RATIO)
    assert len(vertices) > 20
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1).max(), 1.0, atol=1e-9)  # inscribed: on the ball
    # The facets lie at the ratio: the servo's saturated twist (SPEED_HEADROOM of the limits) is inside the
    # IK's polytope (IK_HEADROOM of the limits), so the IK never bends a twist the servo sent.
    assert BALL_INSCRIBED_RATIO * IK_HEADROOM > SPEED_HEADROOM


def test_twist_rows_bound_the_probe_twist_step(rng):
    J = rng.normal(size=(6, 6))
    A, b = twist_rows(J, 0.004, 0.05, 0.5)
    assert A.shape == (42, 6) and b.shape == (42,)
    for _ in range(200):  # any joint step satisfying the rows moves the probe within the balls
        dq = rng.normal(size=6)
        dq *= 0.999 / np.max(np.abs(A @ dq) / b)  # scaled onto the polytope's boundary
        assert np.linalg.norm(J[:3] @ dq) <= 0.05 * 0.004 + 1e-15
        assert np.linalg.norm(J[3:] @ dq) <= 0.5 * 0.004 + 1e-15


@pytest.mark.parametrize("backend", ["direct", "mink"])
def test_ik_step_keeps_the_probe_twist_within_its_limits(backend):
    exp = tiny_experiment()
    ik = ProbeIK(exp.world, backend=backend, max_linear_speed=0.05, max_angular_speed=0.5)
    q = exp.q_initial
    dt = 0.01
    far = ik.forward(q) @ np.block([[np.eye(3), np.array([[0.03], [-0.02], [0.01]])], [np.zeros((1, 3)), 1.0]])
    dq = ik.step(q, far, dt) - q
    J = ik.probe_jacobian(q)
    linear = np.linalg.norm(J[:3] @ dq) / dt
    assert linear <= IK_HEADROOM * 0.05 + 1e-6
    assert linear > 0.8 * BALL_INSCRIBED_RATIO * IK_HEADROOM * 0.05  # the polytope is what stopped it
    assert np.linalg.norm(J[3:] @ dq) / dt <= IK_HEADROOM * 0.5 + 1e-6


def test_direct_and_mink_backends_agree_with_every_limit(rng):
    exp = tiny_experiment()
    kwargs = {"max_linear_speed": 0.05, "max_angular_speed": 0.5}
    direct = ProbeIK(exp.world, **kwargs)
    reference = ProbeIK(exp.world, backend="mink", **kwargs)
    for case in range(8):
        q = exp.q_initial + rng.normal(0.0, 0.05, 6)
        step = rng.normal(0.0, 0.02 if case % 2 else 1e-4, 6)
        target = direct.forward(q) @ np.block([[np.eye(3), step[:3, None]], [np.zeros((1, 3)), 1.0]])
        last = rng.normal(0.0, 0.003, 6) if case % 3 else None
        np.testing.assert_allclose(direct.step(q, target, 0.01, last), reference.step(q, target, 0.01, last),
                                   atol=1e-8)


def test_joint_acceleration_limit_bounds_the_change_of_the_joint_step():
    exp = tiny_experiment()
    ik, q, dt = exp.ik, exp.q_initial, 0.01
    far = ik.forward(q) @ np.block([[np.eye(3), np.array([[0.0], [0.0], [0.05]])], [np.zeros((1, 3)), 1.0]])
    dq = ik.step(q, far, dt, np.zeros(6)) - q
    change = ik.acceleration_limit.max_acceleration * dt * dt
    assert np.all(np.abs(dq) <= change + 1e-12) and np.any(np.isclose(np.abs(dq), change))


# ---------------------------------------------------------------------- the singularity guard
def test_singularity_guard_slows_down_towards_and_never_away():
    exp = tiny_experiment()
    ik = exp.ik
    guard = SingularityGuard(slow_down=20.0, hard_stop=40.0)
    regular = exp.q_initial
    twist = np.array([0.01, 0.0, 0.0, 0.0, 0.1, 0.0])
    assert guard.scale(ik.probe_jacobian(regular), twist, lambda dq: ik.probe_jacobian(regular + dq)) == 1.0
    scales = []
    for q3 in (0.6, 0.4, 0.25, 0.1):  # the elbow straightening: κ ≈ 20, 31, 49, 123
        q = regular.copy()
        q[2] = q3
        J = ik.probe_jacobian(q)
        U, _, Vt = np.linalg.svd(J)
        # The weakest probe direction, signed towards the singularity (q3 → 0).
        towards = U[:, -1] * np.sign(-Vt[-1][2])
        at = lambda dq, q=q: ik.probe_jacobian(q + dq)  # noqa: E731
        scales.append(guard.scale(J, 0.01 * towards, at))
        assert guard.scale(J, -0.01 * towards, at) == 1.0  # moving away is never slowed down
    assert scales[0] == pytest.approx(1.0, abs=0.05) and 0.0 < scales[1] < 1.0
    assert scales[2] == scales[3] == 0.0  # hard stop
    assert scales == sorted(scales, reverse=True)


def test_singularity_guard_rejects_bad_thresholds():
    with pytest.raises(ValueError, match="slow_down < hard_stop"):
        SingularityGuard(slow_down=30.0, hard_stop=20.0)


def test_driver_scale_is_the_guards_with_its_shortcut(rng):
    """`ArmDriver.singularity_scale` (κ surely below the slow-down: 1 without the SVD) equals the guard's own
    answer at random joint targets, well conditioned and near the elbow and wrist singularities."""
    exp = tiny_experiment()
    servo = exp.scene.servo
    arm = ArmDriver(exp, SafetyMonitor(exp.world, servo.max_linear_speed_m_s, servo.max_angular_speed_rad_s,
                                       exp.ik.max_joint_speed))
    ik, slowed = exp.ik, 0
    for case in range(90):
        q0 = [exp.q_initial, np.array(ELBOW_STRAIGHT_Q), wrist_aligned_q()][case % 3]
        arm.tracker.q_target = q = q0 + rng.normal(0.0, 10.0 ** rng.uniform(-3, -0.5), 6)
        twist = rng.normal(size=6) * [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]
        expected = arm.guard.scale(ik.probe_jacobian(q), twist, lambda dq, q=q: ik.probe_jacobian(q + dq))
        assert arm.singularity_scale(twist) == expected, case
        slowed += expected < 1.0
    assert slowed >= 5
