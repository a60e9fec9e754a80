"""The tick's compiled kernels (usvs.sim.compiled): the same floats compiled and interpreted, mink's QP and Jacobian,
LAPACK's singular values, daqp's solution, and every limit enforced where it is active."""

from __future__ import annotations

import math

import daqp
import mujoco
import numpy as np
import pytest
from mink.lie import _lie_ops_c as mink_lie

from usvs.geometry import twist_exp
from usvs.sim import compiled
from usvs.sim.motion_limits import BALL_DIRECTIONS, BALL_INSCRIBED_RATIO, ProbeTwistLimit, twist_rows
from usvs.sim.robot import IK_HEADROOM, ProbeIK, TwistTracker
from usvs.sim.world import build_world, set_joint_positions

DAQP_PRIMAL_TOL = 1e-6
"""daqp's default primal feasibility tolerance (absolute, rad here): where it solves, a row may be this far out."""


@pytest.fixture(scope="module")
def world():
    import trimesh

    from usvs.geometry import make_pose

    return build_world(trimesh.creation.icosphere(subdivisions=1, radius=0.03), make_pose(None, [0.45, 0.0, 0.2]))


def random_qp_inputs(rng: np.random.Generator) -> tuple:
    """Arguments of `compiled.qp_terms` with random (finite) entries, a posture task and an acceleration box."""
    box = np.vstack([-rng.uniform(1, 3, 6), rng.uniform(1, 3, 6), rng.uniform(1e-3, 1e-2, 6),
                     rng.normal(0, 1e-3, 6), rng.uniform(1e-4, 1e-3, 6)])
    return (rng.normal(size=6), rng.normal(size=(6, 6)), rng.normal(size=(6, 6)), rng.normal(0, 1e-2, 6),
            rng.uniform(0.5, 2, 6), 1.0, 0.0, rng.uniform(0, 1e-2, 6), rng.normal(size=6), 0.002, 0.0, 0.95, box,
            np.empty((6, 6)), np.empty((3, 6)))


def test_kernels_give_the_same_floats_compiled_and_interpreted(rng):
    """Bit for bit: the static IK runs them interpreted, the loop compiled (no fast-math, no contraction)."""
    for _ in range(20):
        args = random_qp_inputs(rng)
        twin = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
        assert compiled.jitted(compiled.qp_terms)(*args) == compiled.qp_terms(*twin)
        np.testing.assert_array_equal(args[-2], twin[-2])
        np.testing.assert_array_equal(args[-1], twin[-1])
        H, vectors = args[-2], args[-1]
        vectors[1:] = [-1.0], [1.0]
        x, x_twin = np.empty(6), np.empty(6)
        bounds = (1e-2, 1e-1)
        assert (compiled.jitted(compiled.unconstrained_if_feasible)(H, vectors, args[1], BALL_DIRECTIONS, *bounds, x)
                == compiled.unconstrained_if_feasible(H, vectors, args[1], BALL_DIRECTIONS, *bounds, x_twin))
        np.testing.assert_array_equal(x, x_twin)
        J, xmat, out, out_twin = rng.normal(size=(6, 6)), rng.normal(size=9), np.empty((6, 6)), np.empty((6, 6))
        compiled.jitted(compiled.body_jacobian)(J, xmat, out)
        compiled.body_jacobian(J, xmat, out_twin)
        np.testing.assert_array_equal(out, out_twin)
        assert compiled.jitted(compiled.condition_number)(J) == compiled.condition_number(J)


def test_body_jacobian_is_minks(world):
    """The IK's probe Jacobian equals mink's ``Configuration.get_frame_jacobian`` at random joint angles."""
    ik = ProbeIK(world)
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = world.home_q + rng.normal(0.0, 0.5, 6)
        ours = ik.probe_jacobian(q)
        np.testing.assert_allclose(ours, ik.configuration.get_frame_jacobian(world.probe_site_id, "site"),
                                   rtol=0, atol=1e-15)


def test_condition_number_matches_lapack_down_to_singular(rng):
    condition_number = compiled.jitted(compiled.condition_number)
    for decade in range(0, 13, 2):  # κ from 1 to 1e12
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        J = U @ np.diag(np.logspace(0, -decade, 6)) @ V.T
        sigma = np.linalg.svd(J, compute_uv=False)
        assert condition_number(J) == pytest.approx(sigma[0] / sigma[-1], rel=1e-12 * max(1.0, 10.0 ** (decade - 4)))
    assert condition_number(np.zeros((6, 6))) == np.inf
    singular = rng.normal(size=(6, 6))
    singular[:, 5] = 0.0
    assert condition_number(singular) == np.inf
    assert np.isnan(condition_number(np.full((6, 6), np.nan)))


def test_sure_condition_test_never_claims_more_than_lapack(rng):
    """`condition_surely_at_most` (the singularity guard's shortcut): where it says κ ≤ bound, LAPACK's κ is below
    the bound; it decides most well-conditioned cases (κ under a third of the bound) and never a singular or
    non-finite matrix. The same answers compiled and interpreted."""
    surely = compiled.jitted(compiled.condition_surely_at_most)
    decided_easy = easy = 0
    for case in range(400):
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        J = U @ np.diag(np.logspace(0, -rng.uniform(0, 3), 6)) @ V.T * [0.5, 0.5, 0.5, 1, 1, 1]
        sigma = np.linalg.svd(J, compute_uv=False)
        kappa, bound = sigma[0] / sigma[-1], 19.0
        answer = surely(J, bound)
        assert answer == compiled.condition_surely_at_most(J, bound)
        if answer:
            assert kappa <= bound, case
        if kappa < bound / 3:
            easy += 1
            decided_easy += answer
    assert easy >= 50 and decided_easy >= 0.8 * easy, (easy, decided_easy)
    singular = rng.normal(size=(6, 6))
    singular[:, 2] = 0.0
    assert not surely(singular, 1e6) and not surely(np.full((6, 6), np.nan), 1e6) and not surely(np.zeros((6, 6)), 19.0)


def test_joint_targets_are_numpys_clip_bit_for_bit(rng):
    """`compiled.joint_targets` (compiled and not) against the numpy expression it replaced, bounds active or not."""
    kernel = compiled.jitted(compiled.joint_targets)
    for _ in range(50):
        q, qdot, lag, last = rng.normal(size=6), rng.normal(size=6), rng.uniform(0, 0.1, 6), rng.normal(size=6)
        max_step = rng.uniform(0, 2, 6)
        reference = np.minimum(np.maximum(q + lag * qdot, last - max_step), last + max_step)
        ours, plain = np.empty(6), np.empty(6)
        kernel(q, qdot, lag, last, max_step, ours)
        compiled.joint_targets(q, qdot, lag, last, max_step, plain)
        np.testing.assert_array_equal(ours, reference)
        np.testing.assert_array_equal(plain, reference)


def test_qp_fast_path_is_daqps_solution_or_declines(rng):
    """The IK's fast path (`compiled.unconstrained_if_feasible`: −H⁻¹c by Cholesky, kept only when every bound and
    polytope row holds) returns daqp's solution of the same QP; when it declines, daqp's solution has an active
    constraint. Random QPs with box bounds and the probe-twist polytope rows, active and inactive cases."""
    fast_path = compiled.jitted(compiled.unconstrained_if_feasible)
    dt, limit = 0.004, ProbeTwistLimit("probe", 0.05, 0.5)
    taken = {"fast": 0, "box active": 0, "row active": 0}
    for case in range(300):
        W = rng.normal(size=(6, 6))
        H = W.T @ W + 1e-3 * np.eye(6)
        J = rng.normal(size=(6, 6)) * [0.5, 0.5, 0.5, 1.0, 1.0, 1.0]
        x_free = rng.normal(0.0, 10.0 ** rng.uniform(-4.5, -2.0), 6)
        c = -H @ x_free
        bound = 10.0 ** rng.uniform(-3.5, -2.0)
        lower, upper = np.full(6, -bound), np.full(6, bound)
        twisted = case % 4 != 0
        if not twisted:
            x_ref, _, flag, _ = daqp.solve(H, c, np.zeros((0, 6)), upper, lower)
            rows_active = False
            bounds = (np.inf, np.inf)
        else:
            A, b = twist_rows(J, dt, limit.max_linear, limit.max_angular)
            x_ref, _, flag, _ = daqp.solve(H, c, A, np.concatenate([upper, b]), np.concatenate([lower, -b]))
            rows_active = bool(np.any(np.abs(A @ x_ref) >= b * (1.0 - 1e-7)))
            bounds = (BALL_INSCRIBED_RATIO * limit.max_linear * dt, BALL_INSCRIBED_RATIO * limit.max_angular * dt)
        assert flag in (1, 2)
        box_active = bool(np.any(np.abs(x_ref) >= bound * (1.0 - 1e-7)))
        x = np.empty(6)
        if fast_path(H, np.vstack([c, lower, upper]), J, BALL_DIRECTIONS, *bounds, x):
            np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-14)
            taken["fast"] += 1
        else:
            assert box_active or rows_active, case
            taken["box active" if box_active else "row active"] += 1
    assert min(taken.values()) >= 10, taken


def test_ik_step_is_mink_solve_ik_and_keeps_every_bound(world):
    """On random configurations and targets, the compiled step equals ``mink.solve_ik``'s (central truth: mink),
    with the joint speed, acceleration and probe twist bounds each active in some cases and held in all."""
    pairs = [(ProbeIK(world, **limits), ProbeIK(world, backend="mink", **limits), limits)
             for limits in ({"max_linear_speed": 0.05, "max_angular_speed": 0.5},
                            {"max_linear_speed": 2.0, "max_angular_speed": 20.0})]
    rng, dt = np.random.default_rng(7), 0.004
    active = {"joint speed": 0, "acceleration": 0, "probe twist": 0, "none": 0}
    for case in range(60):
        ik, reference, limits = pairs[case % 3 != 0]
        q = world.home_q + rng.normal(0.0, 0.3, 6)
        size = 10.0 ** rng.uniform(-5, -1)
        target = ik.forward(q) @ np.block([[np.eye(3), rng.normal(0.0, size, (3, 1))], [np.zeros((1, 3)), 1.0]])
        last = rng.normal(0.0, 1e-4, 6) if case % 2 else None
        step = ik.step(q, target, dt, last) - q
        np.testing.assert_allclose(step, reference.step(q, target, dt, last) - q, rtol=0, atol=1e-9)
        speed_bound = ik.joint_step_bound(dt)
        assert np.all(np.abs(step) <= speed_bound * (1 + 1e-12))
        J = ik.probe_jacobian(q)
        A, b = twist_rows(J, dt, IK_HEADROOM * limits["max_linear_speed"], IK_HEADROOM * limits["max_angular_speed"])
        assert np.all(np.abs(A @ step) <= b + DAQP_PRIMAL_TOL)  # (the polytope is at IK_HEADROOM of the limits)
        change = ik.acceleration_limit.max_acceleration * dt * dt
        accel_held = last is not None and np.all(np.abs(step - last) <= change + DAQP_PRIMAL_TOL)
        which = ("joint speed" if np.any(np.abs(step) >= speed_bound * (1 - 1e-9)) else
                 "acceleration" if accel_held and np.any(np.abs(step - last) >= change * (1 - 1e-7)) else
                 "probe twist" if np.any(np.abs(A @ step) >= b * (1 - 1e-7)) else "none")
        active[which] += 1
    assert min(active.values()) >= 3, active


def test_lie_operations_are_minks_and_mujocos_bit_for_bit(rng):
    """The tick's ports (compiled and interpreted) of MuJoCo's mju_mat2Quat and of mink's C Lie operations give
    their floats, bit for bit: random poses from tiny to large rotations, nearly equal pairs (the small-angle
    branches) and a target pose drifted off orthonormal by many products, as the tracker's is."""
    drifted = np.eye(4)
    for case in range(400):
        scale = 10.0 ** rng.uniform(-9, 0.5)
        drifted = drifted @ twist_exp(rng.normal(0.0, 0.02, 6))
        T1 = drifted if case % 2 else twist_exp(np.r_[rng.normal(0.0, 0.3, 3), rng.normal(0.0, scale, 3)])
        T2 = T1 @ twist_exp(rng.normal(0.0, 10.0 ** rng.uniform(-10, 0), 6))
        a = np.empty(7)
        mujoco.mju_mat2Quat(a[:4], T1[:3, :3].flatten())
        a[4:] = T1[:3, 3]
        xmat, xpos = T2[:3, :3].flatten(), T2[:3, 3].copy()
        b = mink_lie.xmat_xpos_to_wxyz_xyz(xmat, xpos)
        relative = mink_lie.se3_inverse_multiply(a, b)
        expected = (a, b, relative, mink_lie.se3_rminus(a, b), mink_lie.se3_log(relative),
                    mink_lie.se3_jlog(relative).reshape(6, 6))
        for kernel in (lambda k: k, compiled.jitted):
            ours = np.empty(7), np.empty(7), np.empty(7), np.empty(6), np.empty(6), np.empty((6, 6))
            kernel(compiled.pose_wxyz_xyz)(T1, ours[0])
            kernel(compiled.frame_wxyz_xyz)(xmat, xpos, ours[1])
            kernel(compiled.se3_inverse_multiply)(a, b, ours[2])
            kernel(compiled.se3_rminus)(a, b, ours[3])
            kernel(compiled.se3_log)(relative, ours[4])
            kernel(compiled.se3_jlog)(relative, ours[5])
            for mine, theirs in zip(ours, expected, strict=True):
                np.testing.assert_array_equal(mine, theirs)


def test_shared_cholesky_is_the_same_compiled_and_interpreted(rng):
    """`compiled.cholesky_factor` (the fast path's and the guard's): L·Lᵀ = A − shift·I, the same floats compiled,
    interpreted and in place, and False where A − shift·I is not positive definite."""
    factor = compiled.jitted(compiled.cholesky_factor)
    for case in range(50):
        W = rng.normal(size=(6, 6))
        A, shift = W.T @ W + 1e-3 * np.eye(6), rng.uniform(0.0, 1e-3) if case % 2 else 0.0
        L, L_plain, in_place = np.zeros((6, 6)), np.zeros((6, 6)), A.copy()
        assert factor(A, shift, L) and compiled.cholesky_factor(A, shift, L_plain) and factor(in_place, shift, in_place)
        np.testing.assert_array_equal(L, L_plain)
        np.testing.assert_array_equal(np.tril(in_place), L)
        np.testing.assert_allclose(L @ L.T, A - shift * np.eye(6), rtol=0, atol=1e-12 * np.abs(A).max())
        assert not factor(A, np.linalg.eigvalsh(A)[0] * 1.01, np.empty((6, 6)))


def test_tick_step_gives_the_same_floats_compiled_and_interpreted(world, rng):
    """`compiled.tick_step` (the fused tick) compiled and interpreted: the same answer and the same floats, on the
    IK's own inputs near random joint angles, with each of its answers given in some cases."""
    ik = ProbeIK(world, max_linear_speed=0.05, max_angular_speed=0.5)
    dt = 0.004
    terms = ik.tick_terms(dt, world.servo_lag, ik.joint_step_bound(dt), True)
    answers = set()
    for _ in range(120):
        q = world.home_q + rng.normal(0.0, 0.3, 6)
        target = ik.forward(q) @ twist_exp(rng.normal(0.0, 10.0 ** rng.uniform(-6, -2), 6))
        last_step, last_ctrl = rng.normal(0.0, 10.0 ** rng.uniform(-6, -3), 6), q + rng.normal(0.0, 1e-3, 6)
        results = []
        for kernel in (compiled.tick_step, compiled.jitted(compiled.tick_step)):
            out, data_ctrl = np.full((3, 6), -1.0), np.full(6, -1.0)
            box = ik._box.copy()
            box[2] = ik.joint_step_bound(dt)
            ik.probe_jacobian(q)  # (the site Jacobian at q into ik._world_jacobian)
            jacobian = np.full((6, 6), -1.0)
            answer = kernel(target, ik._world_jacobian, ik._probe_xmat, ik._probe_xpos, jacobian, q, last_step, *terms,
                            box, BALL_DIRECTIONS, last_ctrl, out, data_ctrl, world.actuator_ids, math.inf)
            np.testing.assert_array_equal(jacobian, ik.probe_jacobian(q))
            results.append((answer, out, data_ctrl))
        (answer, out, data_ctrl), (answer_jit, out_jit, data_ctrl_jit) = results
        assert answer == answer_jit
        np.testing.assert_array_equal(out, out_jit)
        np.testing.assert_array_equal(data_ctrl, data_ctrl_jit)
        if answer == compiled.TICK_DONE:
            np.testing.assert_array_equal(data_ctrl, out[2])
        else:
            assert np.all(out == -1.0) and np.all(data_ctrl == -1.0)  # nothing written
        answers.add(answer)
    assert answers >= {compiled.TICK_DONE, compiled.TICK_LEAD_UNDECIDED, compiled.TICK_NEEDS_SOLVER}, answers


def test_fused_tick_is_the_general_tick_bit_for_bit():
    """Two identical arms, one ticking on the fused fast path where it can, one always on the general path
    (`_capped`, ``ProbeIK.step``, ``send_joint_targets``): the same joint targets, actuator commands and physics
    state, bit for bit, through a ramp of held twists that saturates the probe speed limit (the cap, daqp); the
    fused path's consecutive ticks call tick_step through its bound entry point (`ProbeIK.fused_step`'s
    typed_inputs), the first after a general tick through numba's dispatch."""
    import trimesh

    from usvs.geometry import make_pose

    def arm() -> TwistTracker:
        w = build_world(trimesh.creation.icosphere(subdivisions=1, radius=0.03), make_pose(None, [0.45, 0.0, 0.2]))
        set_joint_positions(w, w.home_q)
        return TwistTracker(w, ProbeIK(w, max_linear_speed=0.05, max_angular_speed=0.5), 0.004)

    fast, general = arm(), arm()
    general._fast_targets = lambda wMs_target, sure_bound=math.inf: compiled.TICK_NEEDS_SOLVER
    taken = 0
    for tick in range(400):
        v = np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.15]) * (1.0 + 2.0 * np.sin(tick / 40.0))  # up to 3× the limit
        for tracker in (fast, general):
            tracker.hold(v)
            tracker.tick()
        taken += fast.ctrl.base is not None  # (the fused path's ctrl: a row of its output array)
        np.testing.assert_array_equal(fast.q_target, general.q_target)
        np.testing.assert_array_equal(fast.ctrl, general.ctrl)
        np.testing.assert_array_equal(fast.wMs_target, general.wMs_target)
        np.testing.assert_array_equal(fast.world.data.qpos, general.world.data.qpos)
        np.testing.assert_array_equal(fast.world.data.ctrl, general.world.data.ctrl)
    assert 50 <= taken <= 390, taken  # both paths taken
    assert fast.ik._tick_entry is not None  # consecutive fused ticks ran through tick_step's bound entry point



def test_tick_if_conditioned_does_nothing_when_the_guard_is_undecided_and_is_the_tick_otherwise():
    """`TwistTracker.tick_if_conditioned`: with a bound no κ can be surely below (κ ≥ 1), False and nothing changed
    (joint and pose targets, actuator commands, physics state); with a bound far above κ, True and the same floats as
    `tick` on a twin arm, tick after tick (the guard's quick test in the fused step's compiled call)."""
    import trimesh

    from usvs.geometry import make_pose

    def arm() -> TwistTracker:
        w = build_world(trimesh.creation.icosphere(subdivisions=1, radius=0.03), make_pose(None, [0.45, 0.0, 0.2]))
        set_joint_positions(w, w.home_q)
        return TwistTracker(w, ProbeIK(w, max_linear_speed=0.05, max_angular_speed=0.5), 0.004)

    guarded, plain = arm(), arm()
    v = np.array([0.01, -0.005, 0.01, 0.05, -0.1, 0.08])
    for tracker in (guarded, plain):
        tracker.hold(v)
    before = (guarded.q_target.copy(), guarded.ctrl.copy(), guarded.wMs_target.copy(), guarded.world.data.qpos.copy(),
              guarded.world.data.ctrl.copy(), guarded.world.data.time)
    assert not guarded.tick_if_conditioned(1.0)
    after = (guarded.q_target, guarded.ctrl, guarded.wMs_target, guarded.world.data.qpos, guarded.world.data.ctrl,
             guarded.world.data.time)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)
    for _ in range(50):
        assert guarded.tick_if_conditioned(1e6)
        plain.tick()
        np.testing.assert_array_equal(guarded.q_target, plain.q_target)
        np.testing.assert_array_equal(guarded.wMs_target, plain.wMs_target)
        np.testing.assert_array_equal(guarded.world.data.qpos, plain.world.data.qpos)
        np.testing.assert_array_equal(guarded.world.data.ctrl, plain.world.data.ctrl)


NUMBA_PROBE = """
import json, sys
from usvs.analysis.limits import TINY
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
exp = build_experiment(load_scene(TINY, {"duration_s": 0.04}), TINY)
built = "numba" in sys.modules
run_loop(exp)
print(json.dumps([built, "numba" in sys.modules]))
"""


def test_numba_is_imported_by_the_loop_not_before_the_first_frame():
    """The scene's build (static IK included) runs without numba; the loop imports it (fresh interpreter)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", NUMBA_PROBE], check=True, capture_output=True, text=True)
    assert json.loads(out.stdout.splitlines()[-1]) == [False, True]


def test_bound_entry_point_is_the_kernel_bit_for_bit(world, rng):
    """`compiled.bound_entry_point` (the monitor's check without numba's dispatch) runs the kernel itself: the same
    answer and the same floats written as the kernel interpreted, on a moving state of the arm."""
    from usvs.sim.monitor import SafetyMonitor

    set_joint_positions(world, np.array([0.1, -0.6, 1.2, -0.3, 0.5, 0.2]))
    world.data.qvel[world.dof_adr] = rng.normal(0.0, 0.3, 6)
    mujoco.mj_step1(world.model, world.data)
    bound, interpreted = (SafetyMonitor(world, 10.0, 50.0, np.full(6, 30.0)) for _ in range(2))
    bound.check_computed()  # binds its entry point (the state is within every limit)
    assert bound._kernel is not compiled.jitted(compiled.check_state)
    answer = bound._kernel(*bound._state_args)
    assert answer == compiled.check_state(*interpreted._state_args) == compiled.jitted(compiled.check_state)(
        *interpreted._state_args)
    np.testing.assert_array_equal(bound._buffer, interpreted._buffer)
    assert bound.max_probe_speed > 0.0
    J = rng.normal(size=(6, 6))
    assert compiled.bound_entry_point(compiled.condition_number, (J,))(J) == compiled.condition_number(J)
