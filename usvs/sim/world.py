"""The MuJoCo world: the arm with its probe, and the organ as a mocap body.

The model is composed with ``mujoco.MjSpec`` (no MJCF string pasting): the arm spec is loaded from
``models/arm.xml``, a mocap body ``organ`` carrying the organ mesh (a visual mesh geom that collides
with nothing, semi-transparent) is added at the pose wMo, and the physics timestep is set.

Frames (DESIGN.md): {w} world = robot base {b}; {e} flange (site ``flange``); {s} probe (site
``probe``, origin at the centre of the transducer face, x lateral, y axial into the medium,
z = x × y); {o} organ (the mocap body ``organ``, in which the mesh vertices are given). Poses are
4x4 arrays ``aMb`` in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from usvs.geometry import inverse, make_pose, matrix_from_quat_wxyz, quat_wxyz_from_matrix
from usvs.resources import DEFAULT_ARM_PATH

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 7))
PROBE_SITE = "probe"
FLANGE_SITE = "flange"
ORGAN_BODY = "organ"
HOME_KEY = "home"
ORGAN_RGBA = (0.85, 0.35, 0.35, 0.4)


class WorldError(ValueError):
    """The arm model or the organ mesh cannot make a valid world."""


@dataclass(frozen=True, eq=False)
class World:
    """A compiled MuJoCo world and the ids the rest of the code needs.

    Attributes:
        model: compiled model (timestep = physics dt).
        data: its data; ``data.qpos[qpos_adr]`` are the 6 arm joint angles in rad.
        probe_site_id: id of the site ``probe`` ({s}).
        flange_site_id: id of the site ``flange`` ({e}).
        organ_body_id: id of the body ``organ``.
        organ_mocap_id: index of ``organ`` in ``data.mocap_pos`` / ``data.mocap_quat``.
        qpos_adr: (6,) int, qpos addresses of joint1..joint6.
        dof_adr: (6,) int, dof (qvel) addresses of joint1..joint6.
        actuator_ids: (6,) int, the position actuator driving each of joint1..joint6.
        joint_limits: (6, 2) joint ranges [lower, upper] in rad.
        home_q: (6,) joint angles of the ``home`` keyframe, in rad.
        servo_lag: (6,) s, (kv + joint damping) / kp of each position servo: at a constant joint
            speed q̇ the joint trails its target by servo_lag · q̇, so a target offset by that much
            (velocity feedforward, ``usvs.sim.robot.send_joint_targets``) removes the lag.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    probe_site_id: int
    flange_site_id: int
    organ_body_id: int
    organ_mocap_id: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    joint_limits: np.ndarray
    home_q: np.ndarray
    servo_lag: np.ndarray


def build_world(
    organ_mesh: trimesh.Trimesh,
    wMo: np.ndarray,
    *,
    arm_path: Path | None = None,
    physics_dt: float = 0.002,
) -> World:
    """Compose the arm and the organ into a compiled world, with the arm at its ``home`` keyframe.

    Args:
        organ_mesh: organ surface, vertices in {o} in metres (any closed or open triangle mesh).
        wMo: (4, 4) pose of the organ frame {o} in the world.
        arm_path: MJCF of the arm (default ``models/arm.xml``); it must define joints
            joint1..joint6 with one position actuator each, sites ``probe`` and ``flange`` and a
            keyframe ``home``.
        physics_dt: physics timestep in s.

    Returns:
        The world, forward kinematics done (``data`` at the home keyframe, ctrl = home).

    Raises:
        WorldError: bad timestep, empty mesh, or an arm file missing a required element.
    """
    if not physics_dt > 0.0:
        raise WorldError(f"physics_dt must be > 0 s, got {physics_dt}")
    vertices = np.asarray(organ_mesh.vertices, dtype=float)
    faces = np.asarray(organ_mesh.faces, dtype=np.int32)
    if len(vertices) < 4 or len(faces) < 4:
        raise WorldError(f"organ mesh too small: {len(vertices)} vertices, {len(faces)} faces")
    path = Path(arm_path) if arm_path is not None else DEFAULT_ARM_PATH
    if not path.is_file():
        raise WorldError(f"arm model not found: {path}")

    spec = mujoco.MjSpec.from_file(str(path))
    spec.option.timestep = physics_dt
    # Shell inertia: valid for open meshes too; the organ's mass plays no role (mocap body).
    spec.add_mesh(
        name=ORGAN_BODY,
        uservert=vertices.ravel().tolist(),
        userface=faces.ravel().tolist(),
        inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL,
    )
    organ = spec.worldbody.add_body(
        name=ORGAN_BODY,
        mocap=True,
        pos=np.asarray(wMo, float)[:3, 3],
        quat=quat_wxyz_from_matrix(np.asarray(wMo, float)[:3, :3]),
    )
    organ.add_geom(
        name=ORGAN_BODY,
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=ORGAN_BODY,
        contype=0,
        conaffinity=0,
        group=2,
        rgba=ORGAN_RGBA,
    )
    try:
        model = spec.compile()
    except ValueError as exc:  # MuJoCo compile errors
        raise WorldError(f"cannot compile the world from {path}: {exc}") from exc
    data = mujoco.MjData(model)
    world = _make_world(model, data, path)
    mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY))
    set_organ_pose(world, wMo)
    data.ctrl[world.actuator_ids] = world.home_q
    mujoco.mj_forward(model, data)
    return world


def _make_world(model: mujoco.MjModel, data: mujoco.MjData, path: Path) -> World:
    """Resolve names to ids, with a clear error naming the file and the missing element."""

    def need(obj: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, obj, name)
        if i < 0:
            raise WorldError(f"{path}: no {obj.name.removeprefix('mjOBJ_').lower()} named {name!r}")
        return int(i)

    joint_ids = np.array([need(mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES])
    if np.any(model.jnt_type[joint_ids] != mujoco.mjtJoint.mjJNT_HINGE):
        raise WorldError(f"{path}: joint1..joint6 must be hinge joints")
    if not np.all(model.jnt_limited[joint_ids]):
        raise WorldError(f"{path}: joint1..joint6 must have a range")
    actuator_ids = []
    for name, jid in zip(JOINT_NAMES, joint_ids, strict=True):
        hits = np.flatnonzero(
            (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) & (model.actuator_trnid[:, 0] == jid)
        )
        if len(hits) != 1:
            raise WorldError(f"{path}: joint {name!r} needs exactly one actuator, found {len(hits)}")
        actuator_ids.append(int(hits[0]))
    actuator_ids = np.array(actuator_ids)
    kp = model.actuator_gainprm[actuator_ids, 0]
    is_position = (
        (model.actuator_gaintype[actuator_ids] == mujoco.mjtGain.mjGAIN_FIXED)
        & (model.actuator_biastype[actuator_ids] == mujoco.mjtBias.mjBIAS_AFFINE)
        & (kp > 0.0)
        & np.isclose(model.actuator_biasprm[actuator_ids, 1], -kp)
    )
    if not np.all(is_position):
        raise WorldError(f"{path}: the actuators of joint1..joint6 must be position servos (kp > 0)")
    kv = -model.actuator_biasprm[actuator_ids, 2]
    servo_lag = (kv + model.dof_damping[model.jnt_dofadr[joint_ids]]) / kp
    key_id = need(mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
    organ_body_id = need(mujoco.mjtObj.mjOBJ_BODY, ORGAN_BODY)
    qpos_adr = model.jnt_qposadr[joint_ids].copy()
    return World(
        model=model,
        data=data,
        probe_site_id=need(mujoco.mjtObj.mjOBJ_SITE, PROBE_SITE),
        flange_site_id=need(mujoco.mjtObj.mjOBJ_SITE, FLANGE_SITE),
        organ_body_id=organ_body_id,
        organ_mocap_id=int(model.body_mocapid[organ_body_id]),
        qpos_adr=qpos_adr,
        dof_adr=model.jnt_dofadr[joint_ids].copy(),
        actuator_ids=actuator_ids,
        joint_limits=model.jnt_range[joint_ids].copy(),
        home_q=model.key_qpos[key_id][qpos_adr].copy(),
        servo_lag=servo_lag,
    )


def _site_pose(data: mujoco.MjData, site_id: int) -> np.ndarray:
    return make_pose(data.site_xmat[site_id].reshape(3, 3), data.site_xpos[site_id])


def probe_pose(world: World) -> np.ndarray:
    """wMs (4, 4): pose of the probe frame {s} in the world, at the current ``data.qpos``.

    Runs ``mj_kinematics`` first: after ``mj_step`` MuJoCo's site poses are those of the state
    before the step, so reading them directly would lag by one physics step.
    """
    mujoco.mj_kinematics(world.model, world.data)
    return _site_pose(world.data, world.probe_site_id)


def flange_pose(world: World) -> np.ndarray:
    """wMe (4, 4): pose of the flange frame {e} in the world, at the current ``data.qpos``."""
    mujoco.mj_kinematics(world.model, world.data)
    return _site_pose(world.data, world.flange_site_id)


def probe_calibration(model: mujoco.MjModel) -> np.ndarray:
    """eMs (4, 4): the constant flange → probe transform of the model (the probe calibration).

    Computed by forward kinematics at ``qpos0`` as (wMe)⁻¹ · wMs; independent of the configuration
    since the probe is rigid on the flange.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    wMe = _site_pose(data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, FLANGE_SITE))
    wMs = _site_pose(data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, PROBE_SITE))
    return inverse(wMe) @ wMs


def set_organ_pose(world: World, wMo: np.ndarray) -> None:
    """Move the organ (mocap body) to wMo (4, 4). Takes effect in the next kinematics/step."""
    wMo = np.asarray(wMo, dtype=float)
    world.data.mocap_pos[world.organ_mocap_id] = wMo[:3, 3]
    world.data.mocap_quat[world.organ_mocap_id] = quat_wxyz_from_matrix(wMo[:3, :3])


def organ_pose(world: World) -> np.ndarray:
    """wMo (4, 4): the organ pose currently set on the mocap body."""
    return make_pose(
        matrix_from_quat_wxyz(world.data.mocap_quat[world.organ_mocap_id]),
        world.data.mocap_pos[world.organ_mocap_id],
    )


def joint_positions(world: World) -> np.ndarray:
    """q (6,): the measured arm joint angles in rad (a copy)."""
    return world.data.qpos[world.qpos_adr].copy()


def set_joint_positions(world: World, q: np.ndarray) -> None:
    """Teleport the arm to q (6,) rad at rest: qpos = q, qvel = 0, actuator targets = q.

    Runs ``mj_forward`` so every derived quantity matches the new state.
    """
    q = np.asarray(q, dtype=float)
    world.data.qpos[world.qpos_adr] = q
    world.data.qvel[world.dof_adr] = 0.0
    world.data.ctrl[world.actuator_ids] = q
    mujoco.mj_forward(world.model, world.data)
