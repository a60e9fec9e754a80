"""Everything a run needs, built from a validated scene: organ mesh, MuJoCo world, IK, imaging,
pose estimator, feature set, interaction model, control law and the desired features s*.

This is the wiring between the scene file and the closed loop (`usvs.sim.loop`). Each part is an object
chosen by name from its registry (`usvs.registry`): the feature set (``servo.features``), the
interaction model (``servo.interaction``), the control law (``servo.law``), the imaging mode
(``imaging.mode``) and the organ kind (``organ.type``), so a new one is added without editing this file.
Problems that only show once the scene is built (the desired image plane misses the organ, the initial
pose is out of reach, the arm model is not a valid MJCF, a mesh file over the face budget or of an
unphysical size, a speckle field over its budget) are reported as `SceneError`s naming the field.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from usvs.geometry import inverse
from usvs.imaging.organs import OrganError, build_organ_mesh
from usvs.imaging.sensors import IMAGING_MODES, Imaging, Observation, TargetLost
from usvs.limits import BudgetError
from usvs.scene import Scene, SceneError
from usvs.sim.estimation import PoseEstimator
from usvs.sim.robot import IKError, ProbeIK
from usvs.sim.world import World, WorldError, build_world, flange_pose, probe_calibration, set_joint_positions
from usvs.vision.feature_set import FeatureSet, make_feature_set
from usvs.vision.interaction_model import INTERACTION_MODELS, InteractionModel
from usvs.vision.moments import polygon_moments
from usvs.vision.servo import CONTROL_LAWS, ControlLaw

if TYPE_CHECKING:  # trimesh (half a second at import) only for mesh files; a generated organ is an OrganMesh
    import trimesh


@dataclass
class Experiment:
    """A ready-to-run experiment (mutable: the world's state advances during the run).

    Attributes:
        scene: the validated scene; scene_path: its file (for error messages).
        mesh: organ mesh in {o}; world: MuJoCo world; ik: differential IK.
        imaging: the sensor (`usvs.imaging.sensors.Imaging`).
        estimator: the robot's pose estimate of eq 27 (flange kinematics × its calibration belief).
        feature_set: the features s (k,) the servo regulates; model: how L̂ (k, 6) is obtained;
        law: the control law; eMs: the true probe calibration.
        oMs_star: (4, 4) desired probe pose in {o}; s_star: (k,) desired features;
        desired: the observation at the desired pose; L_star: (k, 6) L̂ at the desired pose, or None
            when the law evaluates L̂ at the current features only.
        q_initial: (6,) initial joint angles.
    """

    scene: Scene
    scene_path: Path
    mesh: trimesh.Trimesh
    world: World
    ik: ProbeIK
    imaging: Imaging
    estimator: PoseEstimator
    feature_set: FeatureSet
    model: InteractionModel
    law: ControlLaw
    eMs: np.ndarray
    oMs_star: np.ndarray
    s_star: np.ndarray
    desired: Observation
    L_star: np.ndarray | None
    q_initial: np.ndarray

    @property
    def wMs_star(self) -> np.ndarray:
        """(4, 4) the desired probe pose in the world, at the organ's initial pose."""
        return self.scene.organ.pose_at(0.0) @ self.oMs_star

    @property
    def scores_interaction(self) -> bool:
        """Whether the run can score its L̂ against the exact L (for the record): the model reports its error
        and the sensor gives the true normals (the desired observation has them)."""
        return bool(self.model.reports_error and self.desired.normals is not None)

    def estimated_probe_pose(self, wMe: np.ndarray) -> np.ndarray:
        """(4, 4) the probe pose the robot believes in, in the world: bMe·eMs_est (eq 27's first factor), the
        flange's forward kinematics from the joint encoders × the *estimated* calibration (scene
        ``probe.calibration_error``), never the true probe site. The probe motion the servo measures between
        images (for a model that learns L̂ and for the drift term) is the motion of this pose.

        wMe: the flange pose (4, 4) of the current state (`usvs.sim.world.probe_and_flange_poses`)."""
        return self.estimator.probe_pose(wMe)

    def exact_interaction(self, obs: Observation) -> np.ndarray | None:
        """The exact L (k, 6): the boundary form with the true normals, when the observation has them."""
        if obs.normals is None:
            return None
        return self.feature_set.boundary_interaction(obs.contour, obs.normals)


def _organ_mesh(scene: Scene, scene_path: Path) -> trimesh.Trimesh:
    try:
        return build_organ_mesh(scene.organ, scene.limits.mesh_faces, scene.limits.voxels)
    except BudgetError as err:
        raise SceneError(scene_path, str(err), err.field or "organ") from None
    except OrganError as err:
        field = err.field or ("file" if scene.organ.file is not None else None)
        raise SceneError(scene_path, str(err), f"organ.{field}" if field else "organ") from None


#: ArmConfig field (named in a WorldError as "(ArmConfig.<field>)") → the scene field that sets it.
_ARM_FIELDS = {"joint_names": "robot.joints", "flange_site": "robot.flange_site", "probe_site": "robot.probe_site",
               "home_keyframe": "robot.home_keyframe", "probe_offset": "robot.probe_offset"}


def _world(scene: Scene, scene_path: Path, mesh: trimesh.Trimesh, wMo: np.ndarray) -> World:
    """The MuJoCo world; a `WorldError` (bad arm model, names, offset) becomes a `SceneError` naming the field."""
    try:
        return build_world(mesh, wMo, scene.robot.arm_config(), physics_dt=scene.rates.physics_dt_s,
                           calibration_error=scene.probe.calibration_error.matrix())
    except WorldError as err:
        named = re.search(r"ArmConfig\.(\w+)", str(err))
        field = _ARM_FIELDS.get(named.group(1), "robot.model") if named else "robot.model"
        raise SceneError(scene_path, str(err), field) from None


def _imaging(scene: Scene, scene_path: Path, mesh: trimesh.Trimesh, rng: np.random.Generator,
             with_normals: bool) -> Imaging:
    """The scene's imaging mode; a size over its budget (the speckle field) becomes a `SceneError`."""
    try:
        return IMAGING_MODES.get(scene.imaging.mode).from_scene(scene, mesh, rng, with_normals=with_normals)
    except BudgetError as err:
        raise SceneError(scene_path, str(err), err.field or f"limits.{err.budget}") from None


def _probe_ik(scene: Scene, world: World) -> ProbeIK:
    """The differential IK with the scene's joint speed and acceleration limits and its probe speed limits
    (the IK keeps the measured probe twist inside them, `usvs.sim.motion_limits`)."""
    robot, servo = scene.robot, scene.servo
    return ProbeIK(world, max_joint_speed=robot.joint_velocity_limit_rad_s, posture_cost=robot.posture_cost,
                   max_joint_acceleration=robot.joint_acceleration_limit_rad_s2,
                   max_linear_speed=servo.max_linear_speed_m_s, max_angular_speed=servo.max_angular_speed_rad_s)


def probe_pose_joints(scene: Scene, ik: ProbeIK, wMs: np.ndarray, q0: np.ndarray | None = None) -> np.ndarray:
    """(6,) joint angles (rad) placing the true probe {s} at wMs (4, 4), by `ProbeIK.solve_pose` from q0.

    The IK moves the probe frame the robot believes in, {ŝ} = {s}·sMŝ (sMŝ: the scene's
    ``probe.calibration_error``), so it is sent to wMs·sMŝ. The scene's poses (initial, desired) are the true
    probe's: they set the experiment up (the teaching step places the probe as the operator did).
    """
    target = wMs if ik.world.measures_true_probe else wMs @ scene.probe.calibration_error.matrix()
    return ik.solve_pose(target, q0)


def _initial_joints(scene: Scene, scene_path: Path, world: World, ik: ProbeIK, wMo: np.ndarray) -> np.ndarray:
    """(6,) joint angles at the start: the IK solution of `initial.pose`, or `initial.joints_rad` checked."""
    if scene.initial.pose is not None:
        try:
            return probe_pose_joints(scene, ik, wMo @ scene.initial.pose.matrix())
        except IKError as err:
            raise SceneError(scene_path, f"the arm cannot reach this probe pose: {err}", "initial.pose") from None
    q0 = np.asarray(scene.initial.joints_rad, float)
    lo, hi = world.joint_limits.T
    if np.any(q0 < lo) or np.any(q0 > hi):
        raise SceneError(scene_path, "outside the joint limits of the arm", "initial.joints_rad")
    return q0


def _pose_estimator(scene: Scene, eMs: np.ndarray, rng: np.random.Generator) -> PoseEstimator:
    """Eq 27 with the calibration the robot believes in and the scene's organ pose estimate and noise."""
    noise = scene.servo.model.pose_noise
    return PoseEstimator(
        eMs @ scene.probe.calibration_error.matrix(), scene.estimated_organ_pose(),
        position_noise_m=noise.position_m, rotation_noise_rad=np.deg2rad(noise.rotation_deg), rng=rng,
    )


def _desired_observation(scene: Scene, scene_path: Path, imaging: Imaging) -> Observation:
    """The image at the desired pose (the paper's teaching step): the sensor is taught it (`Imaging.teach`), then
    forgets it as a previous image."""
    try:
        desired = imaging.observe(inverse(scene.desired.pose.matrix()))
    except TargetLost as err:
        raise SceneError(scene_path, f"no usable desired image: {err}", "desired.pose") from None
    imaging.teach(desired)
    imaging.reset()
    return desired


def _desired_interaction(exp: Experiment, wMo: np.ndarray) -> np.ndarray:
    """L̂ at the desired pose, with the estimate the robot makes there (eq 27) when the image is learned."""
    try:
        set_joint_positions(exp.world, probe_pose_joints(exp.scene, exp.ik, wMo @ exp.oMs_star, exp.q_initial))
    except IKError as err:
        raise SceneError(exp.scene_path, f"the arm cannot reach the desired pose: {err}", "desired.pose") from None
    M_star = polygon_moments(exp.desired.contour, exp.feature_set.moment_order)
    return exp.model.interaction(exp.desired, M_star, exp.estimator.sMo(flange_pose(exp.world)))


def build_experiment(scene: Scene, scene_path: str | Path, *, mesh: trimesh.Trimesh | None = None) -> Experiment:
    """Build every part of the run; raises `SceneError` naming the field for problems found here.

    mesh: the organ mesh in {o} when the caller already has it (a sweep reuses one per organ; it is only
    read); default built from the scene's ``organ`` section.
    """
    scene_path = Path(scene_path)
    rng = np.random.default_rng(scene.seed)
    mesh = _organ_mesh(scene, scene_path) if mesh is None else mesh
    wMo = scene.organ.pose_at(0.0)
    world = _world(scene, scene_path, mesh, wMo)
    ik = _probe_ik(scene, world)
    q0 = _initial_joints(scene, scene_path, world, ik, wMo)
    eMs = probe_calibration(world)
    estimator = _pose_estimator(scene, eMs, rng)

    feature_set = make_feature_set(scene.servo.features)
    model = INTERACTION_MODELS.get(scene.servo.interaction).from_scene(feature_set, scene, mesh)
    law = CONTROL_LAWS.get(scene.servo.law).from_scene(scene)
    imaging = _imaging(scene, scene_path, mesh, rng, model.uses_true_normals)
    desired = _desired_observation(scene, scene_path, imaging)
    s_star = feature_set.features(polygon_moments(desired.contour, feature_set.moment_order))

    exp = Experiment(scene, scene_path, mesh, world, ik, imaging, estimator, feature_set, model, law, eMs,
                     scene.desired.pose.matrix(), s_star, desired, None, q0)
    if law.uses_desired_interaction:
        exp.L_star = _desired_interaction(exp, wMo)
    set_joint_positions(world, q0)
    return exp
