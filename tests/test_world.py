"""The arm model (models/arm.xml) and the composed world (usvs.sim.world): ground truth from MuJoCo.

Also a second arm written with other names (tests/data/ur5e_menagerie_style.xml: Menagerie joint
names, an ``attachment_site`` flange, no probe site), used through an `ArmConfig`.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from usvs.geometry import make_pose, pose_from_rotvec
from usvs.resources import MODELS_DIR
from usvs.sim.world import (
    BELIEVED_PROBE_SITE,
    DEFAULT_ARM_PATH,
    ArmConfig,
    World,
    WorldError,
    build_world,
    control_pose,
    flange_pose,
    joint_positions,
    organ_pose,
    probe_calibration,
    probe_pose,
    set_joint_positions,
    set_organ_pose,
)

ORGAN_CENTRE = np.array([0.45, 0.0, 0.2])
MENAGERIE_PATH = Path(__file__).parent / "data" / "ur5e_menagerie_style.xml"
MENAGERIE_JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
EMS = pose_from_rotvec([0.0, 0.0, 0.15], [np.pi / 2, 0.0, 0.0])
"""The probe calibration of models/arm.xml: y_s = flange z, the face 15 cm out along it."""
MENAGERIE_ARM = ArmConfig(
    model_path=MENAGERIE_PATH,
    joint_names=MENAGERIE_JOINTS,
    flange_site="attachment_site",
    probe_site="probe",
    home_keyframe="ready",
    probe_offset=EMS,
)
"""The Menagerie-style arm with the probe of models/arm.xml added by MjSpec."""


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



# ---------------------------------------------------------------------- another arm, through ArmConfig
@pytest.fixture(scope="module")
def menagerie_world() -> World:
    return build_world(small_organ(), pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3]), MENAGERIE_ARM)


def test_default_config_is_the_repository_arm_and_gives_the_same_world(world):
    assert world.arm == ArmConfig() and world.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    wMo = pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3])
    by_config = build_world(small_organ(), wMo, ArmConfig())
    for other in (by_config, build_world(small_organ(), wMo, arm_path=DEFAULT_ARM_PATH)):
        assert other.arm == world.arm
        np.testing.assert_array_equal(other.data.qpos, world.home_q)
        np.testing.assert_array_equal(probe_calibration(other), probe_calibration(world.model))
        np.testing.assert_array_equal(other.model.site_pos, world.model.site_pos)


def test_menagerie_arm_builds_with_its_names(menagerie_world):
    w, m = menagerie_world, menagerie_world.model
    assert w.arm == MENAGERIE_ARM and w.joint_names == MENAGERIE_JOINTS
    assert (m.nq, m.nv, m.nu) == (6, 6, 6)
    joint_ids = [m.joint(n).id for n in MENAGERIE_JOINTS]
    np.testing.assert_array_equal(w.qpos_adr, m.jnt_qposadr[joint_ids])
    # The actuators are listed wrist first and named after no joint: found by the joint they drive.
    assert w.actuator_ids.tolist() == [5, 4, 3, 2, 1, 0]
    np.testing.assert_array_equal(m.actuator_trnid[w.actuator_ids, 0], joint_ids)
    assert m.actuator(int(w.actuator_ids[0])).name == "shoulder_pan"
    np.testing.assert_array_equal(w.home_q, m.key("ready").qpos)
    np.testing.assert_array_equal(w.data.qpos, w.home_q)
    np.testing.assert_array_equal(w.data.ctrl[w.actuator_ids], w.home_q)
    # The probe site was added on the flange's body, with a massless visual geom that collides with nothing.
    assert w.flange_site_id == m.site("attachment_site").id
    assert m.site_bodyid[w.probe_site_id] == m.site_bodyid[w.flange_site_id] == m.body("wrist_3_link").id
    assert m.body_mass[m.body("wrist_3_link").id] == pytest.approx(0.365)
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


def test_menagerie_probe_pose_is_flange_pose_times_ems(menagerie_world, rng):
    w = menagerie_world
    np.testing.assert_allclose(probe_calibration(w), EMS, atol=1e-12)
    for _ in range(5):
        set_joint_positions(w, w.home_q + rng.uniform(-1.5, 1.5, 6))
        np.testing.assert_allclose(flange_pose(w) @ EMS, probe_pose(w), atol=1e-12)
    set_joint_positions(w, w.home_q)


def test_menagerie_arm_has_the_kinematics_of_the_default_arm(world, menagerie_world, rng):
    """Same kinematics and the same probe calibration: the same probe pose at every q."""
    for q in [world.home_q] + [world.home_q + rng.uniform(-1, 1, 6) for _ in range(3)]:
        set_joint_positions(world, q)
        set_joint_positions(menagerie_world, q)
        np.testing.assert_allclose(probe_pose(menagerie_world), probe_pose(world), atol=1e-12)
    np.testing.assert_allclose(menagerie_world.servo_lag, world.servo_lag, rtol=1e-12)
    set_joint_positions(world, world.home_q)
    set_joint_positions(menagerie_world, menagerie_world.home_q)
    wMs = probe_pose(menagerie_world)  # the `ready` keyframe is the default arm's home: probe down at 30 cm
    np.testing.assert_allclose(wMs[:3, 1], [0.0, 0.0, -1.0], atol=1e-8)
    np.testing.assert_allclose(wMs[:3, 3], [0.45, 0.0, 0.30], atol=1e-6)


def test_no_home_keyframe_starts_at_qpos0():
    w = build_world(small_organ(), np.eye(4), dataclasses.replace(MENAGERIE_ARM, home_keyframe=None))
    np.testing.assert_array_equal(w.home_q, np.zeros(6))
    np.testing.assert_array_equal(w.data.qpos, np.zeros(6))
    np.testing.assert_array_equal(w.data.ctrl, np.zeros(6))


def test_arm_config_is_a_value():
    same = dataclasses.replace(MENAGERIE_ARM, probe_offset=EMS.tolist(), joint_names=list(MENAGERIE_JOINTS))
    assert same == MENAGERIE_ARM and hash(same) == hash(MENAGERIE_ARM)
    assert same != dataclasses.replace(MENAGERIE_ARM, probe_offset=EMS @ make_pose(None, [0, 0, 1e-3]))
    assert isinstance(same.joint_names, tuple) and not same.probe_offset.flags.writeable
    assert ArmConfig(model_path=None).model_path == DEFAULT_ARM_PATH


def _variant(path: Path, old: str, new: str) -> Path:
    """A copy of the Menagerie-style arm at path, with one text replacement (which must occur)."""
    text = MENAGERIE_PATH.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    return path


def _bad_configs(tmp_path: Path) -> list[tuple[dict, str]]:
    """(ArmConfig changes from MENAGERIE_ARM, expected message pattern) for every kind of bad arm."""
    slide = _variant(tmp_path / "slide.xml", '<joint name="wrist_3_joint"', '<joint type="slide" name="wrist_3_joint"')
    wrist_2 = '<general class="size1" name="wrist_2" joint="wrist_2_joint"/>'
    motor = _variant(tmp_path / "motor.xml", wrist_2, '<motor name="wrist_2" joint="wrist_2_joint"/>')
    twice = _variant(tmp_path / "twice.xml", wrist_2, wrist_2 + wrist_2.replace('"wrist_2"', '"wrist_2_bis"'))
    not_joint6 = MENAGERIE_JOINTS[:5] + ("joint6",)
    return [
        ({"joint_names": not_joint6}, re.escape("no joint named 'joint6' (ArmConfig.joint_names)")),
        ({"flange_site": "tool0"}, re.escape("no site named 'tool0' (ArmConfig.flange_site)")),
        ({"flange_site": "tool0", "probe_offset": None}, re.escape("no site named 'probe' (ArmConfig.probe_site)")),
        ({"home_keyframe": "home"}, re.escape("no keyframe named 'home' (ArmConfig.home_keyframe)")),
        ({"probe_site": "attachment_site"}, "already has a site named 'attachment_site'"),
        ({"model_path": slide}, "joint 'wrist_3_joint' must be a hinge joint, it is a slide joint"),
        ({"model_path": motor}, r"'wrist_2_joint' needs exactly one position actuator .* found 0 \(and 1 other"),
        ({"model_path": twice}, r"'wrist_2_joint' needs exactly one position actuator .* found 2$"),
        ({"model_path": DEFAULT_ARM_PATH, "joint_names": ArmConfig().joint_names}, "already has a site named 'probe'"),
    ]


def test_bad_arm_configs_raise_world_error_naming_file_and_element(tmp_path):
    for changes, message in _bad_configs(tmp_path):
        arm = dataclasses.replace(MENAGERIE_ARM, **changes)
        with pytest.raises(WorldError, match=message) as info:
            build_world(small_organ(), np.eye(4), arm)
        text = str(info.value)
        assert text.startswith(f"{arm.model_path}: ") and "\n" not in text, text


def test_bad_arm_config_values_raise_world_error():
    cases = [
        ({"joint_names": MENAGERIE_JOINTS[:5]}, "6 distinct joints"),
        ({"joint_names": MENAGERIE_JOINTS[:5] + MENAGERIE_JOINTS[:1]}, "6 distinct joints"),
        ({"probe_offset": np.eye(3)}, r"probe_offset must be a finite \(4, 4\) transform, got shape \(3, 3\)"),
        ({"probe_offset": np.diag([1.0, 1.0, -1.0, 1.0])}, "rigid transform"),
        ({"probe_offset": "probe"}, r"not a \(4, 4\) array"),
    ]
    for changes, message in cases:
        with pytest.raises(WorldError, match=message) as info:
            dataclasses.replace(MENAGERIE_ARM, **changes)
        assert str(info.value).startswith(f"{MENAGERIE_PATH}: ") and "\n" not in str(info.value)
    with pytest.raises(WorldError, match="not both"):
        build_world(small_organ(), np.eye(4), MENAGERIE_ARM, arm_path=MENAGERIE_PATH)
    with pytest.raises(WorldError, match=re.escape(f"{MENAGERIE_PATH}: no site named 'flange'")):
        bare = mujoco.MjModel.from_xml_path(str(MENAGERIE_PATH))
        probe_calibration(bare, dataclasses.replace(MENAGERIE_ARM, flange_site="flange"))


def test_errors_are_usvs_errors(tmp_path):
    from usvs.errors import UsvsError

    assert issubclass(WorldError, UsvsError) and issubclass(WorldError, ValueError)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body>")
    with pytest.raises(WorldError, match="cannot read the arm model") as info:
        build_world(small_organ(), np.eye(4), arm_path=broken)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("arm", [None, MENAGERIE_ARM], ids=["probe site in the MJCF", "probe site added"])
def test_a_calibration_error_adds_the_believed_probe_site_rigid_with_the_probe(arm, rng):
    """The control site sits at {s}·C on the probe's body, whatever way the probe site came into the model; none
    is added without an error, and a non-rigid C is refused naming the argument."""
    C = pose_from_rotvec([0.004, -0.02, 0.01], [0.1, -0.05, 0.2])
    w = build_world(small_organ(), np.eye(4), arm, calibration_error=C)
    assert w.control_site == BELIEVED_PROBE_SITE and w.control_site_id != w.probe_site_id
    for _ in range(3):
        set_joint_positions(w, rng.uniform(*w.joint_limits.T))
        np.testing.assert_allclose(control_pose(w), probe_pose(w) @ C, atol=1e-12)
    exact = build_world(small_organ(), np.eye(4), arm, calibration_error=np.eye(4))
    assert exact.control_site_id == exact.probe_site_id and exact.model.nsite == w.model.nsite - 1
    with pytest.raises(WorldError, match="calibration_error must be a rigid transform"):
        build_world(small_organ(), np.eye(4), arm, calibration_error=np.diag([1.0, 1.0, -1.0, 1.0]))


def test_a_world_built_again_gets_its_own_copy_of_the_same_compile(tmp_path):
    """The per-process cache of compiled worlds: the same inputs give an equal model that is the caller's own (a
    change to it reaches neither the cache nor the next build), and an arm file rewritten on disk is compiled
    again."""
    wMo = pose_from_rotvec(ORGAN_CENTRE, [0.2, -0.1, 0.3])
    first, second = (build_world(small_organ(), wMo) for _ in range(2))
    assert first.model is not second.model
    for name in ("body_pos", "geom_size", "site_pos", "mesh_vert", "jnt_range", "actuator_gainprm"):
        np.testing.assert_array_equal(getattr(first.model, name), getattr(second.model, name))
    first.model.opt.timestep = 0.01
    assert build_world(small_organ(), wMo).model.opt.timestep == 0.002
    arm = tmp_path / "arm.xml"
    text = DEFAULT_ARM_PATH.read_text()
    arm.write_text(text)
    assert not np.any(build_world(small_organ(), wMo, arm_path=arm).model.jnt_range[:, 1] == 3.0)
    assert 'range="-6.283185307 6.283185307"' in text  # (a joint range of models/arm.xml)
    arm.write_text(text.replace('range="-6.283185307 6.283185307"', 'range="-3.0 3.0"', 1))
    assert np.any(build_world(small_organ(), wMo, arm_path=arm).model.jnt_range[:, 1] == 3.0)
