"""The arm model (models/arm.xml) and the composed world (usvs.sim.world): ground truth from MuJoCo."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from usvs.geometry import make_pose, pose_from_rotvec
from usvs.resources import MODELS_DIR
from usvs.sim.world import (
    DEFAULT_ARM_PATH,
    World,
    WorldError,
    build_world,
    flange_pose,
    joint_positions,
    organ_pose,
    probe_calibration,
    probe_pose,
    set_joint_positions,
    set_organ_pose,
)

ORGAN_CENTRE = np.array([0.45, 0.0, 0.2])


def small_organ() -> trimesh.Trimesh:
    """An ellipsoid-like closed mesh (80 faces) with semi-axes 1, 2.5, 4 cm, in {o}."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    mesh.apply_scale([0.01, 0.025, 0.04])
    return mesh


@pytest.fixture(scope="module")
def world() -> World:
    return build_world(small_organ(), pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3]))


def test_default_arm_path_is_in_the_repository():
    assert DEFAULT_ARM_PATH == MODELS_DIR / "arm.xml"
    assert DEFAULT_ARM_PATH.is_file()


def test_model_compiles_with_six_hinges_actuators_and_timestep(world):
    m = world.model
    assert (m.nq, m.nv, m.nu, m.nmocap) == (6, 6, 6, 1)
    assert m.opt.timestep == 0.002
    assert np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    assert sorted(world.actuator_ids.tolist()) == list(range(6))
    assert np.array_equal(m.actuator_trnid[world.actuator_ids, 0], np.arange(6))
    assert build_world(small_organ(), np.eye(4), physics_dt=0.001).model.opt.timestep == 0.001


def test_joint_limits_are_radians_and_sane(world):
    lo, hi = world.joint_limits.T
    # Read as degrees, "±6.28" would have compiled to ±0.11 rad: spans must be a few radians.
    assert np.all(lo < 0) and np.all(hi > 0)
    assert np.all(hi - lo >= np.pi) and np.all(hi - lo <= 4 * np.pi + 1e-9)
    assert np.all(world.model.jnt_limited == 1)


def test_dynamics_parameters_are_physical(world):
    m = world.model
    arm_bodies = [m.body(f"{n}").id for n in ("shoulder_link", "upper_arm_link", "forearm_link")]
    assert np.all(m.body_mass[arm_bodies] > 1.0)
    base = m.body("base").id
    moving = np.flatnonzero((m.body_rootid == base) & (np.arange(m.nbody) != base))  # the arm's links
    assert len(moving) == 7  # six links and the probe
    assert np.all(m.body_mass[moving] > 0) and np.all(m.body_inertia[moving] > 0)
    assert np.all(m.body_gravcomp[moving] == 1.0)
    assert np.all(m.dof_armature > 0) and np.all(m.dof_damping > 0)
    probe = m.body("probe").id
    assert 0.05 <= m.body_mass[probe] <= 0.5  # a light probe and holder


def test_home_keyframe_points_the_probe_down(world):
    set_joint_positions(world, world.home_q)
    wMs = probe_pose(world)
    np.testing.assert_allclose(wMs[:3, 1], [0.0, 0.0, -1.0], atol=1e-8)  # y_s axial = world −z
    np.testing.assert_allclose(wMs[:3, 3], [0.45, 0.0, 0.30], atol=1e-6)
    R = wMs[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(R[:, 0], R[:, 1]), R[:, 2], atol=1e-12)  # z = x × y


def test_home_is_away_from_limits_and_singularities(world):
    q = world.home_q
    lo, hi = world.joint_limits.T
    assert np.all(q - lo > 1.0) and np.all(hi - q > 1.0)
    # Elbow straight (q3 = 0) and wrist 2 at 0 or π are the singularities of this arm.
    assert abs(q[2]) > 0.5
    assert abs(np.sin(q[4])) > 0.9
    jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
    set_joint_positions(world, q)
    mujoco.mj_jacSite(world.model, world.data, jacp, jacr, world.probe_site_id)
    J = np.vstack([jacp, 0.1 * jacr])  # rotation in "metres at 10 cm"
    assert np.linalg.svd(J, compute_uv=False).min() > 0.03


def test_probe_frame_is_on_the_probe_face(world):
    """The probe site sits at the outer face of the lens geom, y_s along the probe's long axis."""
    m = world.model
    set_joint_positions(world, world.home_q)
    wMs = probe_pose(world)
    lens = m.geom("lens").id
    lens_centre = world.data.geom_xpos[lens]
    lens_R = world.data.geom_xmat[lens].reshape(3, 3)
    half = m.geom_size[lens]
    # The lens box's thinnest side is along y_s, and the face is its outer side (further along y_s).
    thin_axis = lens_R[:, int(np.argmin(half))]
    assert abs(thin_axis @ wMs[:3, 1]) == pytest.approx(1.0)
    np.testing.assert_allclose(wMs[:3, 3], lens_centre + half.min() * wMs[:3, 1], atol=1e-9)
    # The array (x_s) is along the lens' longest side.
    assert abs(lens_R[:, int(np.argmax(half))] @ wMs[:3, 0]) == pytest.approx(1.0)


def test_probe_calibration_is_the_flange_to_probe_transform(world, rng):
    eMs = probe_calibration(world.model)
    np.testing.assert_allclose(eMs[:3, :3].T @ eMs[:3, :3], np.eye(3), atol=1e-12)
    for _ in range(3):
        set_joint_positions(world, world.home_q + rng.uniform(-1, 1, 6))
        np.testing.assert_allclose(flange_pose(world) @ eMs, probe_pose(world), atol=1e-12)
    # y_s is the flange z axis (the tool axis), the face 15 cm out.
    np.testing.assert_allclose(eMs[:3, 1], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(eMs[:3, 3], [0, 0, 0.15], atol=1e-12)


def test_probe_pose_follows_qpos_after_a_physics_step(world):
    set_joint_positions(world, world.home_q)
    world.data.qvel[:] = 0.3
    mujoco.mj_step(world.model, world.data)
    wMs = probe_pose(world)
    check = mujoco.MjData(world.model)
    check.qpos[:] = world.data.qpos
    mujoco.mj_kinematics(world.model, check)
    np.testing.assert_allclose(wMs[:3, 3], check.site_xpos[world.probe_site_id], atol=1e-15)
    set_joint_positions(world, world.home_q)


def _organ_vertices_in_world(world: World) -> np.ndarray:
    m, d = world.model, world.data
    geom = m.geom("organ").id
    mesh = m.geom_dataid[geom]
    start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
    local = m.mesh_vert[start : start + count]
    return d.geom_xpos[geom] + local @ d.geom_xmat[geom].reshape(3, 3).T


def test_organ_mesh_is_placed_at_wMo_and_follows_the_mocap(world):
    mesh = small_organ()
    for wMo in (pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3]), pose_from_rotvec([0.4, 0.1, 0.25], [1, 0, 0])):
        set_organ_pose(world, wMo)
        mujoco.mj_forward(world.model, world.data)
        np.testing.assert_allclose(organ_pose(world), wMo, atol=1e-12)
        expected = (wMo[:3, :3] @ mesh.vertices.T).T + wMo[:3, 3]
        got = _organ_vertices_in_world(world)
        assert got.shape == expected.shape
        # Same vertex set (MuJoCo may reorder; it stores vertices in float32): every vertex has its
        # match within 1e-7 m.
        dist = np.linalg.norm(got[:, None, :] - expected[None, :, :], axis=2)
        assert dist.min(axis=1).max() < 1e-7 and dist.min(axis=0).max() < 1e-7


def test_organ_is_visual_only_and_semi_transparent(world):
    m = world.model
    organ_geom = m.geom("organ").id
    assert m.geom_type[organ_geom] == mujoco.mjtGeom.mjGEOM_MESH
    assert 0.0 < m.geom_rgba[organ_geom, 3] < 1.0
    assert m.body_mocapid[m.body("organ").id] == world.organ_mocap_id >= 0


def test_nothing_can_collide(world):
    m, d = world.model, world.data
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    # Put the organ right through the probe and the wrist: still no contact.
    set_joint_positions(world, world.home_q)
    wMs = probe_pose(world)
    set_organ_pose(world, wMs @ make_pose(None, [0.0, -0.02, 0.0]))
    mujoco.mj_forward(m, d)
    assert d.ncon == 0
    mujoco.mj_step(m, d, nstep=10)
    assert d.ncon == 0
    set_organ_pose(world, pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3]))


def test_gravity_compensation_holds_the_arm_without_sag(world):
    """Position servos at the home target: with gravcomp the arm stays put (no static deflection)."""
    set_joint_positions(world, world.home_q)
    mujoco.mj_step(world.model, world.data, nstep=500)  # 1 s
    np.testing.assert_allclose(joint_positions(world), world.home_q, atol=1e-9)
    # Without gravcomp the same servos would sag by ~ gravity torque / kp (> 1 mrad on joint 2).
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_ARM_PATH))
    model.body_gravcomp[:] = 0.0
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_step(model, data, nstep=500)
    assert np.abs(data.qpos - world.home_q).max() > 1e-3


def test_servo_lag_is_kv_plus_damping_over_kp(world):
    m = world.model
    kp = m.actuator_gainprm[world.actuator_ids, 0]
    kv = -m.actuator_biasprm[world.actuator_ids, 2]
    np.testing.assert_allclose(world.servo_lag, (kv + m.dof_damping) / kp)
    assert np.all(world.servo_lag > 0) and np.all(world.servo_lag < 0.1)


def test_bad_inputs_raise_world_error(tmp_path):
    with pytest.raises(WorldError, match="physics_dt"):
        build_world(small_organ(), np.eye(4), physics_dt=0.0)
    with pytest.raises(WorldError, match="not found"):
        build_world(small_organ(), np.eye(4), arm_path=tmp_path / "missing.xml")
    no_probe = DEFAULT_ARM_PATH.read_text().replace('name="probe" pos', 'name="tip" pos')
    (tmp_path / "arm.xml").write_text(no_probe)
    with pytest.raises(WorldError, match="site named 'probe'"):
        build_world(small_organ(), np.eye(4), arm_path=tmp_path / "arm.xml")
    with pytest.raises(WorldError, match="too small"):
        build_world(trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]]), np.eye(4))


def test_set_joint_positions_is_a_rest_state(world):
    q = world.home_q + 0.1
    set_joint_positions(world, q)
    np.testing.assert_allclose(joint_positions(world), q)
    assert np.all(world.data.qvel == 0)
    np.testing.assert_allclose(world.data.ctrl[world.actuator_ids], q)
    set_joint_positions(world, world.home_q)
