"""The MuJoCo world: the arm with its probe, and the organ as a mocap body.

The model is composed with ``mujoco.MjSpec`` (no MJCF string pasting): the arm spec is loaded from
the MJCF of an `ArmConfig` (default ``models/arm.xml``), a probe site is added on the flange when the
arm has none (``ArmConfig.probe_offset``), a mocap body ``organ`` carrying the organ mesh (a visual mesh
geom that collides with nothing, semi-transparent) is added at the pose wMo, and the physics timestep
is set.

Frames (docs/design.md): {w} world = robot base {b}; {e} flange (site ``ArmConfig.flange_site``,
default ``flange``); {s} probe (site ``ArmConfig.probe_site``, default ``probe``, origin at the centre
of the transducer face, x lateral, y axial into the medium, z = x × y); {o} organ (the mocap body
``organ``, in which the mesh vertices are given). Poses are 4x4 arrays ``aMb`` in metres.
"""

from __future__ import annotations

import copy
import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from usvs.errors import UsvsError
from usvs.geometry import inverse, make_pose, matrix_from_quat_wxyz, quat_wxyz_from_matrix
from usvs.resources import DEFAULT_ARM_PATH

if TYPE_CHECKING:  # trimesh (half a second at import) only for mesh files; a generated organ is an OrganMesh
    import trimesh

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 7))
"""Joint names of the default arm (``models/arm.xml``), base to flange."""
PROBE_SITE = "probe"
#: Site of the probe frame the robot believes in, {ŝ} = {s}·sMŝ, added with a calibration error (`build_world`).
BELIEVED_PROBE_SITE = "probe_believed"
FLANGE_SITE = "flange"
ORGAN_BODY = "organ"
HOME_KEY = "home"
ORGAN_RGBA = (0.85, 0.35, 0.35, 0.4)
PROBE_RGBA = (0.92, 0.92, 0.90, 1.0)
"""Colour of the visual probe geom added with ``ArmConfig.probe_offset``."""
PROBE_RADIUS = 0.015
"""m, radius of that visual probe geom (a capsule from the flange to the probe face)."""
N_JOINTS = 6


class WorldError(UsvsError, ValueError):
    """The arm model, its `ArmConfig` or the organ mesh cannot make a valid world."""


@dataclass(frozen=True)
class ArmConfig:
    """Which MJCF is the arm, and the names of what the simulation needs in it.

    Attributes:
        model_path: MJCF of a 6-DOF arm (None: ``models/arm.xml``).
        joint_names: the 6 hinge joints, base to flange, each driven by one position actuator
            (found by the joint it drives, whatever its name).
        flange_site: site of the flange frame {e}.
        probe_site: site of the probe frame {s}.
        home_keyframe: keyframe the arm starts at and the IK's posture task pulls to; None: the
            model's ``qpos0``.
        probe_offset: (4, 4) eMs, the probe calibration. When given, a site named ``probe_site`` is
            added (with ``MjSpec``) on the flange site's body at the pose flange · eMs, with a small
            visual probe geom; the model must then not have a site of that name. None: the model
            has the probe site.

    Raises:
        WorldError: not 6 distinct joint names, or a probe_offset that is not a (4, 4) rigid transform.
    """

    model_path: Path = DEFAULT_ARM_PATH
    joint_names: tuple[str, ...] = JOINT_NAMES
    flange_site: str = FLANGE_SITE
    probe_site: str = PROBE_SITE
    home_keyframe: str | None = HOME_KEY
    probe_offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        path = DEFAULT_ARM_PATH if self.model_path is None else Path(self.model_path)
        object.__setattr__(self, "model_path", path)
        names = tuple(self.joint_names)
        object.__setattr__(self, "joint_names", names)
        if len(names) != N_JOINTS or len(set(names)) != N_JOINTS:
            raise WorldError(f"{path}: ArmConfig.joint_names must be {N_JOINTS} distinct joints, got {names}")
        if self.probe_offset is not None:
            object.__setattr__(self, "probe_offset", _rigid_transform(self.probe_offset, path))

    def _key(self) -> tuple:
        offset = None if self.probe_offset is None else tuple(self.probe_offset.ravel().tolist())
        return (self.model_path, self.joint_names, self.flange_site, self.probe_site, self.home_keyframe, offset)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ArmConfig) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def _rigid_transform(T: object, path: Path, what: str = "ArmConfig.probe_offset") -> np.ndarray:
    """T as a read-only (4, 4) float array, checked to be a rigid transform (rotation, translation)."""
    try:
        M = np.array(T, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WorldError(f"{path}: {what} is not a (4, 4) array: {exc}") from exc
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise WorldError(f"{path}: {what} must be a finite (4, 4) transform, got shape {M.shape}")
    R = M[:3, :3]
    rigid = np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0.0
    if not rigid or not np.array_equal(M[3], [0.0, 0.0, 0.0, 1.0]):
        raise WorldError(f"{path}: {what} must be a rigid transform (rotation, last row 0 0 0 1)")
    M.setflags(write=False)
    return M


@dataclass(frozen=True, eq=False)
class World:
    """A compiled MuJoCo world and the ids the rest of the code needs.

    Attributes:
        model: compiled model (timestep = physics dt).
        data: its data; ``data.qpos[qpos_adr]`` are the 6 arm joint angles in rad.
        probe_site_id: id of the probe site ({s}, ``arm.probe_site``): the true probe, which images.
        flange_site_id: id of the flange site ({e}, ``arm.flange_site``).
        control_site: the site the robot moves and measures: the probe frame it believes in, flange × its
            calibration (eq 27's eMs estimate): ``BELIEVED_PROBE_SITE`` with a calibration error, else the
            probe site itself. control_site_id: its id.
        organ_body_id: id of the body ``organ``.
        organ_mocap_id: index of ``organ`` in ``data.mocap_pos`` / ``data.mocap_quat``.
        qpos_adr: (6,) int, qpos addresses of the arm joints (``arm.joint_names``, in order).
        dof_adr: (6,) int, dof (qvel) addresses of the arm joints.
        actuator_ids: (6,) int, the position actuator driving each arm joint.
        joint_limits: (6, 2) joint ranges [lower, upper] in rad.
        home_q: (6,) joint angles of the home keyframe (or ``qpos0``), in rad.
        servo_lag: (6,) s, (kv + joint damping) / kp of each position servo: at a constant joint
            speed q̇ the joint trails its target by servo_lag · q̇, so a target offset by that much
            (velocity feedforward, ``usvs.sim.robot.send_joint_targets``) removes the lag.
        arm: the arm's configuration: its file and the names of its joints, sites and keyframe.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    probe_site_id: int
    flange_site_id: int
    control_site: str
    control_site_id: int
    organ_body_id: int
    organ_mocap_id: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    joint_limits: np.ndarray
    home_q: np.ndarray
    servo_lag: np.ndarray
    arm: ArmConfig

    @property
    def measures_true_probe(self) -> bool:
        """Whether the control site is the probe site itself: no calibration error, the robot moves and measures
        the true probe."""
        return self.control_site_id == self.probe_site_id

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The 6 arm joint names, in the order of ``qpos_adr``."""
        return self.arm.joint_names


def build_world(
    organ_mesh: trimesh.Trimesh,
    wMo: np.ndarray,
    arm: ArmConfig | None = None,
    *,
    arm_path: Path | None = None,
    physics_dt: float = 0.002,
    calibration_error: np.ndarray | None = None,
) -> World:
    """Compose the arm and the organ into a compiled world, with the arm at its home configuration.

    Args:
        organ_mesh: organ surface, vertices in {o} in metres (any closed or open triangle mesh).
        wMo: (4, 4) pose of the organ frame {o} in the world.
        arm: the arm and its names (default ``ArmConfig()``: ``models/arm.xml``, joints
            joint1..joint6, sites ``flange`` and ``probe``, keyframe ``home``).
        arm_path: shorthand for ``ArmConfig(model_path=arm_path)`` (default names); not with ``arm``.
        physics_dt: physics timestep in s.
        calibration_error: (4, 4) sMŝ, how the probe frame the robot believes in sits in the true one (the
            scene's ``probe.calibration_error``). Unless None or the identity, a site ``BELIEVED_PROBE_SITE``
            is added at {s}·sMŝ, rigid with the probe: the world's control site (`World`).

    Returns:
        The world, forward kinematics done (``data`` at the home keyframe, ctrl = home).

    Raises:
        WorldError: bad timestep, empty mesh, or an arm file missing (or having a wrong) required
            element, named with the file in a one-line message.
    """
    if not physics_dt > 0.0:
        raise WorldError(f"physics_dt must be > 0 s, got {physics_dt}")
    vertices = np.asarray(organ_mesh.vertices, dtype=float)
    faces = np.asarray(organ_mesh.faces, dtype=np.int32)
    if len(vertices) < 4 or len(faces) < 4:
        raise WorldError(f"organ mesh too small: {len(vertices)} vertices, {len(faces)} faces")
    if arm is not None and arm_path is not None:
        raise WorldError(f"build_world: give arm (ArmConfig) or arm_path, not both (arm_path = {arm_path})")
    arm = arm if arm is not None else ArmConfig(model_path=arm_path)
    path = arm.model_path
    if not path.is_file():
        raise WorldError(f"arm model not found: {path}")
    model, control_site = _compiled(arm, vertices, faces, np.asarray(wMo, float), physics_dt, calibration_error)
    data = mujoco.MjData(model)
    world = _make_world(model, data, arm, control_site)
    if arm.home_keyframe is None:
        mujoco.mj_resetData(model, data)
    else:
        mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, arm.home_keyframe))
    set_organ_pose(world, wMo)
    data.ctrl[world.actuator_ids] = world.home_q
    mujoco.mj_forward(model, data)
    return world


#: Compiled worlds kept per process (least recently used first out), by everything their compile reads
#: (`_compiled`): a sweep or a test suite builds the same world again and again, and MuJoCo's compile of a CT-like
#: organ's 20k-face mesh takes some 40 ms. Files the arm's MJCF includes (meshes) are not part of the key.
MODEL_CACHE_SIZE = 8
_MODELS: OrderedDict[bytes, tuple[mujoco.MjModel, str]] = OrderedDict()
_MODELS_LOCK = threading.Lock()


def _compiled(arm: ArmConfig, vertices: np.ndarray, faces: np.ndarray, wMo: np.ndarray, physics_dt: float,
              calibration_error: np.ndarray | None) -> tuple[mujoco.MjModel, str]:
    """(a model of its own, the control site's name): the arm's MJCF (its file's size and modification time in the
    key) with the organ (vertices (n, 3) m, faces (k, 3), at wMo (4, 4)), the probe site and the believed probe
    site, compiled at the timestep physics_dt s; a copy of the same compile when one was kept (`_MODELS`)."""
    stat = arm.model_path.stat()
    key = hashlib.blake2b(repr((arm._key(), stat.st_size, stat.st_mtime_ns, float(physics_dt), vertices.shape,
                                faces.shape)).encode())
    calibration = np.eye(4) if calibration_error is None else np.asarray(calibration_error, float)
    for array in (vertices, faces, wMo, calibration):
        key.update(np.ascontiguousarray(array).tobytes())
    digest = key.digest()
    with _MODELS_LOCK:  # (a threaded caller: one dict, consistent)
        kept = _MODELS.get(digest)
        if kept is not None:
            _MODELS.move_to_end(digest)
    if kept is None:
        spec = _load_spec(arm.model_path)
        spec.option.timestep = physics_dt
        _add_organ(spec, vertices, faces, wMo)
        if arm.probe_offset is not None:
            _attach_probe(spec, arm)
        control_site = _attach_believed_probe(spec, arm, calibration_error)
        kept = _compile(spec, arm.model_path), control_site
        _skip_collisions_if_none(kept[0])
        with _MODELS_LOCK:
            _MODELS[digest] = kept
            while len(_MODELS) > MODEL_CACHE_SIZE:
                _MODELS.popitem(last=False)
    model, control_site = kept
    return copy.copy(model), control_site


def _skip_collisions_if_none(model: mujoco.MjModel) -> None:
    """Disable MuJoCo's contact stage when no two geoms can collide (the default arm and the organ: contype and
    conaffinity 0 everywhere; no explicit pairs, no flexes): its broad phase then finds nothing anyway, so the
    trajectory is the same, bit for bit, and each step is cheaper. A model whose geoms may touch keeps it."""
    contype = np.bitwise_or.reduce(model.geom_contype) if model.ngeom else 0
    conaffinity = np.bitwise_or.reduce(model.geom_conaffinity) if model.ngeom else 0
    if model.npair == 0 and model.nflex == 0 and not int(contype) & int(conaffinity):
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT


def _one_line(exc: Exception) -> str:
    """MuJoCo's multi-line parser/compiler message on one line."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _load_spec(path: Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:  # MuJoCo parse errors
        raise WorldError(f"cannot read the arm model {path}: {_one_line(exc)}") from exc


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:  # MuJoCo compile errors
        raise WorldError(f"cannot compile the world from {path}: {_one_line(exc)}") from exc


def _add_organ(spec: mujoco.MjSpec, vertices: np.ndarray, faces: np.ndarray, wMo: np.ndarray) -> None:
    """Add the organ: a mesh (vertices (n, 3) in {o}, m; faces (k, 3)) on a mocap body at wMo (4, 4)."""
    # Shell inertia: valid for open meshes too; the organ's mass plays no role (mocap body).
    spec.add_mesh(
        name=ORGAN_BODY,
        uservert=vertices.ravel().tolist(),
        userface=faces.ravel().tolist(),
        inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL,
    )
    organ = spec.worldbody.add_body(
        name=ORGAN_BODY, mocap=True, pos=wMo[:3, 3], quat=quat_wxyz_from_matrix(wMo[:3, :3])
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


def _attach_probe(spec: mujoco.MjSpec, arm: ArmConfig) -> None:
    """Add the probe site at flange · eMs (``arm.probe_offset``) on the flange site's body, and a
    visual probe (a massless capsule from the flange origin to the probe face, colliding with nothing).

    The flange pose in its body, bMe, is read from a compilation of the spec as it is (the site may be
    given with any MJCF orientation, or in a frame); the new site is then bMs = bMe · eMs.
    """
    path = arm.model_path
    if spec.site(arm.probe_site) is not None:
        raise WorldError(
            f"{path}: already has a site named {arm.probe_site!r}: ArmConfig.probe_offset adds it "
            f"(give no probe_offset, or another probe_site)"
        )
    flange = spec.site(arm.flange_site)
    if flange is None:
        raise WorldError(f"{path}: no site named {arm.flange_site!r} (ArmConfig.flange_site)")
    bare = _compile(spec, path)
    fid = mujoco.mj_name2id(bare, mujoco.mjtObj.mjOBJ_SITE, arm.flange_site)
    bMe = make_pose(matrix_from_quat_wxyz(bare.site_quat[fid]), bare.site_pos[fid])
    bMs = bMe @ arm.probe_offset
    body = flange.parent
    body.add_site(name=arm.probe_site, pos=bMs[:3, 3], quat=quat_wxyz_from_matrix(bMs[:3, :3]), size=[0.003] * 3)
    visual = {"contype": 0, "conaffinity": 0, "group": 1, "density": 0.0, "mass": 0.0, "rgba": PROBE_RGBA}
    if np.linalg.norm(bMs[:3, 3] - bMe[:3, 3]) > PROBE_RADIUS:
        fromto = np.concatenate([bMe[:3, 3], bMs[:3, 3]])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=fromto, size=[PROBE_RADIUS, 0, 0], **visual)
    else:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=bMs[:3, 3], size=[PROBE_RADIUS, 0, 0], **visual)


def _attach_believed_probe(spec: mujoco.MjSpec, arm: ArmConfig, sMs_hat: np.ndarray | None) -> str:
    """The world's control site: the probe site when sMŝ (4, 4) is None or the identity; else the site
    ``BELIEVED_PROBE_SITE``, added at bMs · sMŝ on the probe site's body (bMs read from a compilation of the spec
    as it is, like `_attach_probe`). Returns its name."""
    if sMs_hat is None or np.array_equal(sMs_hat, np.eye(4)):
        return arm.probe_site
    path = arm.model_path
    sMs_hat = _rigid_transform(sMs_hat, path, "calibration_error")
    probe = spec.site(arm.probe_site)
    if probe is None:
        raise WorldError(f"{path}: no site named {arm.probe_site!r} (ArmConfig.probe_site)")
    if spec.site(BELIEVED_PROBE_SITE) is not None:
        raise WorldError(f"{path}: already has a site named {BELIEVED_PROBE_SITE!r}, which a calibration error adds")
    bare = _compile(spec, path)
    sid = mujoco.mj_name2id(bare, mujoco.mjtObj.mjOBJ_SITE, arm.probe_site)
    bMs_hat = make_pose(matrix_from_quat_wxyz(bare.site_quat[sid]), bare.site_pos[sid]) @ sMs_hat
    probe.parent.add_site(name=BELIEVED_PROBE_SITE, pos=bMs_hat[:3, 3], quat=quat_wxyz_from_matrix(bMs_hat[:3, :3]),
                          size=[0.002] * 3, group=5)
    return BELIEVED_PROBE_SITE


def _need(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str, path: Path, field: str) -> int:
    """Id of the element `name` of type `obj`; WorldError naming the file, the element and the ArmConfig field."""
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        kind = obj.name.removeprefix("mjOBJ_").lower()
        kind = "keyframe" if kind == "key" else kind
        raise WorldError(f"{path}: no {kind} named {name!r}" + (f" (ArmConfig.{field})" if field else ""))
    return int(i)


def _arm_joints(model: mujoco.MjModel, arm: ArmConfig) -> np.ndarray:
    """(6,) ids of the arm joints, checked to be hinges with a range."""
    path = arm.model_path
    joint_ids = np.array([_need(model, mujoco.mjtObj.mjOBJ_JOINT, n, path, "joint_names") for n in arm.joint_names])
    for name, jid in zip(arm.joint_names, joint_ids, strict=True):
        if model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(int(model.jnt_type[jid])).name.removeprefix("mjJNT_").lower()
            raise WorldError(f"{path}: joint {name!r} must be a hinge joint, it is a {kind} joint")
        if not model.jnt_limited[jid]:
            raise WorldError(f"{path}: joint {name!r} must have a range")
    return joint_ids


def _is_position_servo(model: mujoco.MjModel, actuator_ids: np.ndarray) -> np.ndarray:
    """(n,) bool: the actuators are position servos, force = kp·(ctrl − q) − kv·q̇ with kp > 0."""
    kp = model.actuator_gainprm[actuator_ids, 0]
    return (
        (model.actuator_gaintype[actuator_ids] == mujoco.mjtGain.mjGAIN_FIXED)
        & (model.actuator_biastype[actuator_ids] == mujoco.mjtBias.mjBIAS_AFFINE)
        & (kp > 0.0)
        & np.isclose(model.actuator_biasprm[actuator_ids, 1], -kp)
    )


def _position_actuators(model: mujoco.MjModel, arm: ArmConfig, joint_ids: np.ndarray) -> np.ndarray:
    """(6,) ids of the one position actuator driving each arm joint (found by its joint, not its name)."""
    actuator_ids = []
    on_joint = model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
    for name, jid in zip(arm.joint_names, joint_ids, strict=True):
        driving = np.flatnonzero(on_joint & (model.actuator_trnid[:, 0] == jid))
        hits = driving[_is_position_servo(model, driving)]
        if len(hits) != 1:
            others = f" (and {len(driving) - len(hits)} other actuators)" if len(driving) > len(hits) else ""
            raise WorldError(
                f"{arm.model_path}: joint {name!r} needs exactly one position actuator (kp > 0, bias −kp·q), "
                f"found {len(hits)}{others}"
            )
        actuator_ids.append(int(hits[0]))
    return np.array(actuator_ids)


def _make_world(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmConfig, control_site: str) -> World:
    """Resolve names to ids, with a clear error naming the file and the missing element."""
    path = arm.model_path
    joint_ids = _arm_joints(model, arm)
    actuator_ids = _position_actuators(model, arm, joint_ids)
    kp = model.actuator_gainprm[actuator_ids, 0]
    kv = -model.actuator_biasprm[actuator_ids, 2]
    servo_lag = (kv + model.dof_damping[model.jnt_dofadr[joint_ids]]) / kp
    qpos_adr = model.jnt_qposadr[joint_ids].copy()
    if arm.home_keyframe is None:
        home_q = model.qpos0[qpos_adr].copy()
    else:
        key_id = _need(model, mujoco.mjtObj.mjOBJ_KEY, arm.home_keyframe, path, "home_keyframe")
        home_q = model.key_qpos[key_id][qpos_adr].copy()
    organ_body_id = _need(model, mujoco.mjtObj.mjOBJ_BODY, ORGAN_BODY, path, "")
    return World(
        model=model,
        data=data,
        probe_site_id=_need(model, mujoco.mjtObj.mjOBJ_SITE, arm.probe_site, path, "probe_site"),
        flange_site_id=_need(model, mujoco.mjtObj.mjOBJ_SITE, arm.flange_site, path, "flange_site"),
        control_site=control_site,
        control_site_id=_need(model, mujoco.mjtObj.mjOBJ_SITE, control_site, path, "probe_site"),
        organ_body_id=organ_body_id,
        organ_mocap_id=int(model.body_mocapid[organ_body_id]),
        qpos_adr=qpos_adr,
        dof_adr=model.jnt_dofadr[joint_ids].copy(),
        actuator_ids=actuator_ids,
        joint_limits=model.jnt_range[joint_ids].copy(),
        home_q=home_q,
        servo_lag=servo_lag,
        arm=arm,
    )


def _site_pose(data: mujoco.MjData, site_id: int) -> np.ndarray:
    """(4, 4) the pose of site site_id in the world, from MuJoCo's site_xmat (row-major) and site_xpos (m): the
    `usvs.geometry.make_pose` of them, its floats copied as they are (one array built from plain floats)."""
    (r00, r01, r02, r10, r11, r12, r20, r21, r22), (t0, t1, t2) = \
        data.site_xmat[site_id].tolist(), data.site_xpos[site_id].tolist()
    return np.array([r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2, 0.0, 0.0, 0.0, 1.0]).reshape(4, 4)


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


def control_pose(world: World) -> np.ndarray:
    """wMŝ (4, 4): pose of the frame the robot moves and measures (``world.control_site``: the probe frame it
    believes in; the probe frame {s} itself without a calibration error), at the current ``data.qpos``."""
    mujoco.mj_kinematics(world.model, world.data)
    return _site_pose(world.data, world.control_site_id)


def probe_and_flange_poses(world: World) -> tuple[np.ndarray, np.ndarray]:
    """(wMs, wMe), both (4, 4), at the current ``data.qpos``: `probe_pose` and `flange_pose` from one
    ``mj_kinematics``."""
    mujoco.mj_kinematics(world.model, world.data)
    return _site_pose(world.data, world.probe_site_id), _site_pose(world.data, world.flange_site_id)


def probe_calibration(world: World | mujoco.MjModel, arm: ArmConfig | None = None) -> np.ndarray:
    """eMs (4, 4): the constant flange → probe transform of the model (the probe calibration).

    Computed by forward kinematics at ``qpos0`` as (wMe)⁻¹ · wMs; independent of the configuration
    since the probe is rigid on the flange.

    Args:
        world: a world (its flange and probe sites), or a bare model whose sites are named by
            ``arm`` (default ``ArmConfig()``: ``flange`` and ``probe``).
        arm: the site names for a bare model; not with a world (which has its own).

    Raises:
        WorldError: a bare model without those sites, or a world given with an ``arm``.
    """
    if isinstance(world, World):
        if arm is not None:
            raise WorldError("probe_calibration: a World carries its own ArmConfig; give no arm")
        model, flange_id, probe_id = world.model, world.flange_site_id, world.probe_site_id
    else:
        model, arm = world, arm if arm is not None else ArmConfig()
        flange_id = _need(model, mujoco.mjtObj.mjOBJ_SITE, arm.flange_site, arm.model_path, "flange_site")
        probe_id = _need(model, mujoco.mjtObj.mjOBJ_SITE, arm.probe_site, arm.model_path, "probe_site")
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return inverse(_site_pose(data, flange_id)) @ _site_pose(data, probe_id)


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
    return world.data.qpos[world.qpos_adr]  # (fancy indexing copies)


def set_joint_positions(world: World, q: np.ndarray) -> None:
    """Teleport the arm to q (6,) rad at rest: qpos = q, qvel = 0, actuator targets = q.

    Runs ``mj_forward`` so every derived quantity matches the new state.
    """
    q = np.asarray(q, dtype=float)
    world.data.qpos[world.qpos_adr] = q
    world.data.qvel[world.dof_adr] = 0.0
    world.data.ctrl[world.actuator_ids] = q
    mujoco.mj_forward(world.model, world.data)
