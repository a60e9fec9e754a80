"""Differential IK (usvs.sim.robot) on the real arm model: mink as reference, MuJoCo as ground truth."""

from __future__ import annotations

import dataclasses

import mink
import numpy as np
import pytest
import trimesh
from test_world import MENAGERIE_ARM, MENAGERIE_JOINTS, MENAGERIE_PATH

from usvs.geometry import make_pose, pose_error, pose_from_rotvec, twist_exp
from usvs.sim.robot import (
    IK_HEADROOM,
    JOINT_HEADROOM,
    LEAD_TIME_S,
    UR5E_MAX_JOINT_SPEED,
    IKError,
    IKFailure,
    ProbeIK,
    TwistTracker,
    measured_twist,
    physics_steps_per_control,
    send_joint_targets,
)
from usvs.sim.world import World, WorldError, build_world, joint_positions, probe_pose, set_joint_positions

ORGAN_CENTRE = np.array([0.45, 0.0, 0.2])
CONTROL_DT = 0.004  # 250 Hz


@pytest.fixture(scope="module")
def world() -> World:
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.03)
    return build_world(mesh, make_pose(None, ORGAN_CENTRE), physics_dt=0.002)


@pytest.fixture(scope="module")
def ik(world) -> ProbeIK:
    return ProbeIK(world)


def probe_pose_above_organ(
    R_home: np.ndarray, tilt_rad: float, azimuth_rad: float, distance_m: float, spin_rad: float = 0.0
) -> np.ndarray:
    """wMs with the face `distance_m` from the organ centre along −y_s, the probe tilted by
    `tilt_rad` about the horizontal axis at `azimuth_rad`, and spun by `spin_rad` about y_s."""
    axis = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    R = pose_from_rotvec([0, 0, 0], tilt_rad * axis)[:3, :3] @ R_home
    R = R @ pose_from_rotvec([0, 0, 0], [0.0, spin_rad, 0.0])[:3, :3]
    return make_pose(R, ORGAN_CENTRE - distance_m * R[:, 1])


def test_direct_backend_solves_minks_qp(world, ik):
    """The direct daqp path gives mink.solve_ik's solution, limits active or not."""
    reference = ProbeIK(world, backend="mink")
    rng = np.random.default_rng(0)
    for case in range(12):
        q = world.home_q + rng.normal(0.0, 0.4, 6)
        if case % 3 == 2:  # next to an upper joint limit: the configuration limit is active
            q[case % 6] = world.joint_limits[case % 6, 1] - 1e-3
        step = 1e-4 if case % 2 else 0.05  # small: within speed limits; large: saturated
        target = ik.forward(q) @ pose_from_rotvec(rng.normal(0.0, step, 3), rng.normal(0.0, step, 3))
        np.testing.assert_allclose(ik.step(q, target, CONTROL_DT), reference.step(q, target, CONTROL_DT), atol=1e-10)


@pytest.mark.parametrize("distance_m", [0.03, 0.06])
def test_solve_pose_reaches_the_organ_region(world, ik, distance_m):
    R_home = ik.forward(world.home_q)[:3, :3]
    lo, hi = world.joint_limits.T
    for tilt in np.radians([0.0, 30.0, -30.0]):
        for azimuth in np.radians([0.0, 60.0, 135.0, 270.0]):
            for spin in np.radians([0.0, 45.0]):
                target = probe_pose_above_organ(R_home, tilt, azimuth, distance_m, spin)
                q = ik.solve_pose(target)
                err_m, err_rad = pose_error(ik.forward(q), target)
                assert err_m <= 1e-5 and err_rad <= 1e-4
                assert np.all(q >= lo) and np.all(q <= hi)
                # Independent check of the forward kinematics: MuJoCo's data of the world itself.
                set_joint_positions(world, q)
                assert pose_error(probe_pose(world), target)[0] <= 1e-5
    set_joint_positions(world, world.home_q)


def test_solve_pose_gives_the_same_joints_with_its_kernels_compiled_or_not(world, ik, monkeypatch):
    """The static IK runs its QP kernels interpreted until numba is loaded (a build before the first frame), compiled
    after (a sweep's worker): the same joint angles, bit for bit, either way."""
    import usvs.sim.robot as robot

    R_home = ik.forward(world.home_q)[:3, :3]
    targets = [probe_pose_above_organ(R_home, tilt, azimuth, 0.05) for tilt, azimuth in
               np.radians([[0.0, 0.0], [30.0, 60.0], [-30.0, 270.0]])]
    answers = {}
    for loaded in (False, True):
        monkeypatch.setattr(robot.compiled, "numba_loaded", lambda loaded=loaded: loaded)
        answers[loaded] = [ik.solve_pose(target) for target in targets]
    for plain, fast in zip(answers[False], answers[True], strict=True):
        assert np.array_equal(plain, fast)


def test_solve_pose_raises_ik_error_out_of_reach(ik):
    far = make_pose(ik.forward(ik.home_q)[:3, :3], [2.0, 0.0, 0.3])
    with pytest.raises(IKError, match="not reached"):
        ik.solve_pose(far, max_iters=50)


def test_step_limits_joint_speed(world):
    speed = np.array([1.0, 0.8, 1.2, 2.0, 2.0, 1.5])
    ik = ProbeIK(world, max_joint_speed=speed)
    q = world.home_q.copy()
    far = ik.forward(q) @ pose_from_rotvec([0.1, -0.05, 0.08], [0.5, 0.3, -0.4])
    q_next = ik.step(q, far, CONTROL_DT)
    dq = np.abs(q_next - q)
    bound = JOINT_HEADROOM * speed * CONTROL_DT  # the IK keeps a headroom below the limit for the servos
    assert np.all(dq <= bound + 1e-12)
    assert np.any(np.isclose(dq, bound, rtol=1e-9))  # the limit is what stopped it
    np.testing.assert_allclose(ik.joint_step_bound(CONTROL_DT), bound)
    assert ProbeIK(world).max_joint_speed.tolist() == [UR5E_MAX_JOINT_SPEED] * 6


def test_step_respects_joint_limits(world, ik):
    q = world.home_q.copy()
    upper = world.joint_limits[2, 1]
    q[2] = upper - 1e-3  # elbow at its limit, target asks to go past it
    qs = q.copy()
    qs[2] += 0.2
    beyond = ik.forward(qs)
    for _ in range(20):
        q = ik.step(q, beyond, CONTROL_DT)
        assert q[2] <= upper


def test_step_outside_limits_raises_ik_failure(world):
    q = world.home_q.copy()
    q[2] = world.joint_limits[2, 1] + 0.1  # far outside: no step can satisfy the bounds
    for backend in ("direct", "mink"):
        ik = ProbeIK(world, backend=backend)
        with pytest.raises(IKFailure, match="no joint step"):
            ik.step(q, ik.forward(world.home_q), CONTROL_DT)


def test_step_reaches_a_static_target_and_tracks_a_moving_one(ik):
    """Kinematics only: the joint targets follow the integrated target pose, step after step."""
    q = ik.home_q.copy()
    target = ik.forward(q) @ pose_from_rotvec([0.003, -0.002, 0.001], [0.01, 0.02, -0.01])
    for _ in range(10):
        q = ik.step(q, target, CONTROL_DT)
    err_m, err_rad = pose_error(ik.forward(q), target)
    assert err_m < 1e-7 and err_rad < 1e-6  # posture regulariser bias only
    v = np.array([0.01, -0.02, 0.015, 0.1, -0.05, 0.08])
    worst = (0.0, 0.0)
    for _ in range(250):
        target = target @ twist_exp(v * CONTROL_DT)
        q = ik.step(q, target, CONTROL_DT)
        worst = np.maximum(worst, pose_error(ik.forward(q), target))
    assert worst[0] < 1e-6 and worst[1] < 1e-5


def test_measured_twist_inverts_the_exponential():
    rng = np.random.default_rng(3)
    wMs = pose_from_rotvec(rng.normal(size=3), rng.normal(size=3))
    v = np.array([0.01, -0.005, 0.007, 0.1, 0.05, -0.08])
    np.testing.assert_allclose(measured_twist(wMs, wMs @ twist_exp(v * 0.004), 0.004), v, atol=1e-12)


def test_physics_steps_per_control(world):
    assert physics_steps_per_control(world, CONTROL_DT) == 2
    assert physics_steps_per_control(world, 0.002) == 1
    with pytest.raises(ValueError, match="multiple"):
        physics_steps_per_control(world, 0.003)


def test_send_joint_targets_feeds_velocity_forward(world):
    q = world.home_q + 0.01
    send_joint_targets(world, q)
    np.testing.assert_allclose(world.data.ctrl[world.actuator_ids], q)
    qdot = np.linspace(-0.5, 0.5, 6)
    send_joint_targets(world, q, qdot)
    np.testing.assert_allclose(world.data.ctrl[world.actuator_ids], q + world.servo_lag * qdot)
    set_joint_positions(world, world.home_q)


def test_send_joint_targets_moves_at_most_max_step(world):
    last = world.home_q.copy()
    max_step = np.full(6, 1e-3)
    ctrl = send_joint_targets(world, last + np.linspace(-0.01, 0.01, 6), last_ctrl=last, max_step=max_step)
    np.testing.assert_allclose(ctrl - last, np.clip(np.linspace(-0.01, 0.01, 6), -1e-3, 1e-3))
    np.testing.assert_array_equal(world.data.ctrl[world.actuator_ids], ctrl)
    set_joint_positions(world, world.home_q)


def test_tracker_starts_at_rest_and_its_actuator_targets_never_jump(world):
    """A zero twist leaves the joint targets exactly where they are (the IK's rest target balances the posture
    pull); a sudden 5 cm/s, 0.5 rad/s twist moves every actuator target by at most the IK's joint step bound
    per tick, feed-forward included, and the joint steps change by at most a_max·dt² per tick."""
    ik = ProbeIK(world, posture_cost=1e-2)  # a strong posture pull: without the rest target the arm would drift
    set_joint_positions(world, world.home_q + np.array([0.3, -0.2, 0.4, 0.1, 0.2, -0.3]))
    tracker = TwistTracker(world, ik, CONTROL_DT)
    q0 = tracker.q_target.copy()
    for _ in range(5):
        tracker.tick()
    np.testing.assert_allclose(tracker.q_target, q0, atol=1e-12)
    tracker.hold(np.array([0.05, 0.0, 0.0, 0.0, 0.5, 0.0]))
    bound = ik.joint_step_bound(CONTROL_DT)
    change = ik.acceleration_limit.max_acceleration * CONTROL_DT**2
    last_ctrl, last_step = tracker.ctrl.copy(), np.zeros(6)
    for _ in range(50):
        q = tracker.q_target.copy()
        tracker.tick()
        assert np.all(np.abs(tracker.ctrl - last_ctrl) <= bound + 1e-12)
        assert np.all(np.abs((tracker.q_target - q) - last_step) <= change + 1e-12)
        last_ctrl, last_step = tracker.ctrl.copy(), tracker.q_target - q
    assert np.abs(tracker.ctrl - q0).max() > 0.05  # it did move (rad)
    set_joint_positions(world, world.home_q)


def test_tracker_target_never_runs_away_from_the_ik(world):
    """A twist far beyond the probe speed limits: the IK moves at the limits, and the target pose leads it by
    no more than LEAD_TIME_S of motion at those limits (it would otherwise integrate the whole twist)."""
    ik = ProbeIK(world, max_linear_speed=0.05, max_angular_speed=0.5)
    set_joint_positions(world, world.home_q)
    tracker = TwistTracker(world, ik, CONTROL_DT)
    tracker.hold(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 5.0]))
    for _ in range(50):
        tracker.tick()
    lead_m, lead_rad = tracker.target_lead()
    assert lead_m <= IK_HEADROOM * 0.05 * LEAD_TIME_S + 1e-9 and lead_rad <= IK_HEADROOM * 0.5 * LEAD_TIME_S + 1e-9
    assert lead_m > 0.5 * IK_HEADROOM * 0.05 * LEAD_TIME_S  # the cap is what held it
    set_joint_positions(world, world.home_q)


def track_constant_twist(
    world: World, ik: ProbeIK, v: np.ndarray, duration_s: float, velocity_feedforward: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Run the control loop (IK 250 Hz, physics 2 ms) on a constant probe body twist v from rest.

    Returns the measured twists (n, 6) from finite differences of the true probe pose, one per
    control tick, and the pose lag (n, 2) (m, rad) of the true probe behind the target.
    """
    R_home = ik.forward(world.home_q)[:3, :3]
    q0 = ik.solve_pose(probe_pose_above_organ(R_home, np.radians(20.0), np.radians(50.0), 0.05))
    set_joint_positions(world, q0)
    tracker = TwistTracker(world, ik, CONTROL_DT, velocity_feedforward=velocity_feedforward)
    tracker.hold(v)
    wMs_prev = probe_pose(world)
    twists, lags = [], []
    for _ in range(round(duration_s / CONTROL_DT)):
        tracker.tick()
        wMs = probe_pose(world)
        twists.append(measured_twist(wMs_prev, wMs, CONTROL_DT))
        lags.append(pose_error(wMs, tracker.wMs_target))
        wMs_prev = wMs
    assert tracker.target_lead()[0] < 1e-6  # the speed limits never saturated
    return np.array(twists), np.array(lags)


@pytest.mark.parametrize("velocity_feedforward", [True, False])
def test_probe_tracks_a_commanded_twist_through_ik_and_physics(world, ik, velocity_feedforward):
    """1 cm/s and 0.1 rad/s in mixed directions for 1 s: steady-state error within 5 %."""
    v = np.concatenate([0.01 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3), 0.1 * np.array([-1.0, 1.0, 1.0]) / np.sqrt(3)])
    twists, lags = track_constant_twist(world, ik, v, 1.0, velocity_feedforward)
    steady = twists[len(twists) // 2 :]  # the last 0.5 s
    linear_error = np.linalg.norm(steady[:, :3] - v[:3], axis=1).max() / np.linalg.norm(v[:3])
    angular_error = np.linalg.norm(steady[:, 3:] - v[3:], axis=1).max() / np.linalg.norm(v[3:])
    assert linear_error < 0.05 and angular_error < 0.05
    if velocity_feedforward:  # the servo lag is fed forward: the probe stays on the target
        assert linear_error < 1e-3 and angular_error < 1e-3
        assert lags[len(lags) // 2 :, 0].max() < 1e-4 and lags[len(lags) // 2 :, 1].max() < 1e-3
    assert np.all(np.abs(joint_positions(world)) < 2 * np.pi)
    set_joint_positions(world, world.home_q)


def test_uses_mink_objects(ik):
    assert isinstance(ik.configuration, mink.Configuration)
    assert isinstance(ik.frame_task, mink.FrameTask) and ik.frame_task.frame_type == "site"
    assert isinstance(ik.posture_task, mink.PostureTask)
    np.testing.assert_array_equal(ik.posture_task.target_q, ik.home_q)


def test_tracker_integrates_the_held_twist_and_survives_ik_failure(world, ik):
    set_joint_positions(world, world.home_q)
    tracker = TwistTracker(world, ik, CONTROL_DT)
    start = tracker.wMs_target.copy()
    np.testing.assert_allclose(start, probe_pose(world), atol=1e-12)
    v = np.array([0.0, 0.0, 0.02, 0.0, 0.1, 0.0])
    tracker.hold(v)
    t0 = world.data.time
    for _ in range(25):  # 0.1 s
        tracker.tick()
    np.testing.assert_allclose(tracker.wMs_target, start @ twist_exp(v * 0.1), atol=1e-12)
    assert world.data.time - t0 == pytest.approx(0.1)
    # Joint targets outside their limits: the tick fails and leaves the state untouched.
    bad = tracker.q_target.copy()
    bad[2] = world.joint_limits[2, 1] + 0.1
    tracker.q_target = bad
    before = tracker.wMs_target.copy()
    with pytest.raises(IKFailure):
        tracker.tick()
    np.testing.assert_array_equal(tracker.q_target, bad)
    np.testing.assert_array_equal(tracker.wMs_target, before)
    tracker.resync()
    np.testing.assert_allclose(tracker.q_target, joint_positions(world))
    np.testing.assert_allclose(tracker.wMs_target, probe_pose(world), atol=1e-12)
    set_joint_positions(world, world.home_q)



# ---------------------------------------------------------------------- another arm, through ArmConfig
@pytest.fixture(scope="module")
def menagerie_world() -> World:
    """The Menagerie-named arm (tests/data/ur5e_menagerie_style.xml) with its probe added by MjSpec."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.03)
    return build_world(mesh, make_pose(None, ORGAN_CENTRE), MENAGERIE_ARM, physics_dt=0.002)


def test_ik_uses_the_worlds_names(menagerie_world):
    ik = ProbeIK(menagerie_world, max_joint_speed=np.arange(1.0, 7.0))
    assert ik.frame_task.frame_name == MENAGERIE_ARM.probe_site
    m = menagerie_world.model
    dofs = [m.jnt_dofadr[m.joint(n).id] for n in MENAGERIE_JOINTS]
    np.testing.assert_array_equal(ik.velocity_limit.indices, dofs)
    np.testing.assert_allclose(ik.joint_step_bound(1.0)[dofs], JOINT_HEADROOM * np.arange(1.0, 7.0))


def test_menagerie_ik_solves_a_pose_and_steps_like_the_default_arm(world, ik, menagerie_world):
    """Same kinematics as models/arm.xml: the same static IK and the same differential IK steps."""
    other = ProbeIK(menagerie_world)
    R_home = other.forward(menagerie_world.home_q)[:3, :3]
    target = probe_pose_above_organ(R_home, np.radians(25.0), np.radians(135.0), 0.04, np.radians(30.0))
    q = other.solve_pose(target)
    err_m, err_rad = pose_error(other.forward(q), target)
    assert err_m <= 1e-5 and err_rad <= 1e-4
    set_joint_positions(menagerie_world, q)
    assert pose_error(probe_pose(menagerie_world), target)[0] <= 1e-5  # MuJoCo's own data agrees
    nearby = target @ pose_from_rotvec([0.002, -0.001, 0.003], [0.01, -0.02, 0.01])
    q_default = q.copy()
    for _ in range(10):
        q_next = other.step(q, nearby, CONTROL_DT)
        np.testing.assert_allclose(q_next, ik.step(q_default, nearby, CONTROL_DT), atol=1e-9)
        q = q_default = q_next
    err_m, err_rad = pose_error(other.forward(q), nearby)
    assert err_m < 1e-7 and err_rad < 1e-6
    set_joint_positions(menagerie_world, menagerie_world.home_q)


def test_menagerie_probe_tracks_a_commanded_twist(menagerie_world):
    """A short TwistTracker run on the Menagerie-named arm: the probe moves with the commanded twist."""
    ik = ProbeIK(menagerie_world)
    v = np.array([0.005, 0.01, -0.008, -0.05, 0.08, 0.1])
    twists, lags = track_constant_twist(menagerie_world, ik, v, 0.4)
    steady = twists[-25:]  # the last 0.1 s
    assert np.linalg.norm(steady[:, :3] - v[:3], axis=1).max() < 0.01 * np.linalg.norm(v[:3])
    assert np.linalg.norm(steady[:, 3:] - v[3:], axis=1).max() < 0.01 * np.linalg.norm(v[3:])
    assert lags[-25:, 0].max() < 1e-4 and lags[-25:, 1].max() < 1e-3  # on the integrated target pose
    set_joint_positions(menagerie_world, menagerie_world.home_q)


def test_ik_refuses_a_model_with_other_joints(tmp_path):
    extra = '<body name="extra" pos="1 0 0"><inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>'
    extra += '<joint name="extra" axis="0 0 1"/></body></worldbody>'
    path = tmp_path / "extra_joint.xml"
    path.write_text(MENAGERIE_PATH.read_text().replace("</worldbody>", extra).replace('qpos="', 'qpos="0 ', 1))
    arm = dataclasses.replace(MENAGERIE_ARM, model_path=path)
    world = build_world(trimesh.creation.icosphere(1, radius=0.03), np.eye(4), arm)
    with pytest.raises(WorldError, match="only joints are shoulder_pan_joint, .*, wrist_3_joint, in this") as info:
        ProbeIK(world)
    assert str(info.value).startswith(f"{path}: ") and "nq = 7" in str(info.value)


def test_ik_errors_are_usvs_errors():
    from usvs.errors import UsvsError

    for error in (IKError, IKFailure):
        assert issubclass(error, UsvsError) and issubclass(error, RuntimeError)
