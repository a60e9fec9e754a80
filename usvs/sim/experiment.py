"""Everything a run needs, built from a validated scene: organ mesh, MuJoCo world, IK, imaging,
pose estimator, control law and the desired features s*.

This is the wiring between the scene file and the closed loop (`usvs.sim.loop`); each part is made by
its own module. Problems that only show once the scene is built (the desired image plane misses
the organ, the initial pose is out of reach) are reported as `SceneError`s naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from usvs.geometry import inverse
from usvs.imaging.bmode import BmodeParams, SpeckleField
from usvs.imaging.organs import OrganError, half_extents, make_organ_mesh
from usvs.imaging.sensors import BmodeImaging, GeometricImaging, Observation, TargetLost
from usvs.scene import Scene, SceneError
from usvs.sim.estimation import PoseEstimator
from usvs.sim.robot import IKError, ProbeIK
from usvs.sim.world import World, build_world, flange_pose, probe_calibration, set_joint_positions
from usvs.vision.features import SCALE, error_norm, feature_error, features
from usvs.vision.features6 import SCALE6, boundary_interaction6, error_norm6, feature6_error, features6
from usvs.vision.interaction import boundary_interaction, paper_interaction
from usvs.vision.moments import polygon_moments
from usvs.vision.normal_estimation import NormalEstimator
from usvs.vision.servo import AdaptiveGain, ServoLaw

#: The servo saturates its twist at this fraction of the scene's speed limits: the arm lags while it
#: accelerates and briefly exceeds the commanded speed while it catches up (a few per cent).
SPEED_HEADROOM = 0.9

#: Edge length of a unit geodesic sphere of subdivision frequency f is about this over f.
_GEODESIC_EDGE = 1.05


@dataclass
class Experiment:
    """A ready-to-run experiment (mutable: the world's state advances during the run).

    Attributes:
        scene: the validated scene; scene_path: its file (for error messages).
        mesh: organ mesh in {o}; world: MuJoCo world; ik: differential IK.
        imaging: the sensor (`GeometricImaging` or `BmodeImaging`).
        estimator: the pose estimate of eq 27; axes_estimate: (3,) semi-axes for the paper's L̂.
        law: the control law; eMs: the true probe calibration.
        oMs_star: (4, 4) desired probe pose in {o}; s_star: (5,) desired features ((6,) with χ);
        desired: the observation at the desired pose; L_star: (5, 6) L̂ at the desired pose, or None
            when the scene evaluates L̂ at the current features only.
        q_initial: (6,) initial joint angles.
    """

    scene: Scene
    scene_path: Path
    mesh: trimesh.Trimesh
    world: World
    ik: ProbeIK
    imaging: GeometricImaging | BmodeImaging
    estimator: PoseEstimator
    axes_estimate: np.ndarray
    law: ServoLaw
    eMs: np.ndarray
    oMs_star: np.ndarray
    s_star: np.ndarray
    desired: Observation
    L_star: np.ndarray | None
    q_initial: np.ndarray

    normal_estimator: NormalEstimator | None = None
    normal_confidence: float = 0.0

    @property
    def wMs_star(self) -> np.ndarray:
        """(4, 4) the desired probe pose in the world, at the organ's initial pose."""
        return self.scene.organ.pose_at(0.0) @ self.oMs_star

    @property
    def six(self) -> bool:
        """Whether the servo uses the sixth feature χ (`usvs.vision.features6`)."""
        return self.scene.servo.sixth_feature

    def features(self, M: np.ndarray) -> np.ndarray:
        """The servo's features (5,) or (6,) with χ, from the moments M (order ≥ 3)."""
        return features6(M) if self.six else features(M)

    def feature_error(self, s: np.ndarray) -> np.ndarray:
        """s − s* with α wrapped, (5,) or (6,)."""
        return feature6_error(s, self.s_star) if self.six else feature_error(s, self.s_star)

    def error_norm(self, error: np.ndarray) -> float:
        """Scaled norm of the error, with SCALE or SCALE6."""
        return error_norm6(error) if self.six else error_norm(error)

    @property
    def scale(self) -> np.ndarray:
        """Feature scales for the law's row scaling: SCALE or SCALE6."""
        return SCALE6 if self.six else SCALE

    def interaction(self, obs: Observation, sMo_estimate: np.ndarray, M: np.ndarray,
                    probe_twist: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        """L̂ (5, 6) of the scene's model at an observation ((6, 6) with the sixth feature).

        paper: eqs 7, 20–23 with the estimated pose sMo_estimate and semi-axes; boundary: the contour
        integral with the observation's true normals (the exact L); estimated: the contour integral
        with normals learnt online from the contours and the probe's measured twist (6,) over the
        last image interval dt (None on the first frame), which also updates `normal_confidence`.
        """
        model = self.scene.servo.interaction
        if model == "paper":
            return paper_interaction(M, sMo_estimate, self.axes_estimate)
        boundary = boundary_interaction6 if self.six else boundary_interaction
        if model == "boundary":
            return boundary(obs.contour, obs.normals)
        estimate = self.normal_estimator.observe(obs.contour, probe_twist, dt)
        self.normal_confidence = float(estimate.confidence.min())
        return boundary(obs.contour, estimate.normals)

    def exact_interaction(self, obs: Observation) -> np.ndarray | None:
        """The exact L (5, 6): the boundary form with the true normals, when the observation has them."""
        if obs.normals is None:
            return None
        return (boundary_interaction6 if self.six else boundary_interaction)(obs.contour, obs.normals)


def organ_mesh(scene: Scene) -> trimesh.Trimesh:
    """The organ mesh in {o} for the scene's `organ` section."""
    organ = scene.organ
    params: dict = {}
    if organ.type in ("ellipsoid", "egg"):
        params["semi_axes"] = organ.semi_axes_m
        if organ.resolution_m is not None:
            params["frequency"] = max(2, math.ceil(_GEODESIC_EDGE * max(organ.semi_axes_m) / organ.resolution_m))
    elif organ.type == "mesh":
        params.update(path=organ.file, scale=organ.scale)
    return make_organ_mesh(organ.type, **params)


def _servo_law(scene: Scene) -> ServoLaw:
    """The control law of the scene; its twist saturation keeps `SPEED_HEADROOM` below the scene's
    speed limits, room for the arm's tracking transients (the monitor checks the true limits)."""
    servo = scene.servo
    gain = servo.gain
    if servo.adaptive_gain is not None:
        g = servo.adaptive_gain
        gain = AdaptiveGain(g.at_zero, g.at_infinity, g.slope_at_zero)
    return ServoLaw(gain=gain, inverse=servo.inverse, damping=servo.damping,
                    max_linear_speed=SPEED_HEADROOM * servo.max_linear_speed_m_s,
                    max_angular_speed=SPEED_HEADROOM * servo.max_angular_speed_rad_s)


def _imaging(scene: Scene, mesh: trimesh.Trimesh, rng: np.random.Generator) -> GeometricImaging | BmodeImaging:
    imaging = scene.imaging
    if imaging.mode == "geometric":
        return GeometricImaging(mesh, scene.probe.image_width_m, scene.probe.image_depth_m,
                                imaging.contour_noise_m, rng)
    params = BmodeParams(**imaging.bmode.model_dump())
    margin = 3.0 * params.psf_elevation_m + 2e-3
    bounds = mesh.bounds + np.array([[-margin], [margin]])
    field = SpeckleField(scene.seed, bounds)
    # The boundary L̂ needs the true normals; the estimated one only for its comparison with the exact L.
    return BmodeImaging(mesh, params, field, imaging.contour_noise_m, rng,
                        with_normals=scene.servo.interaction in ("boundary", "estimated"))


def build_experiment(scene: Scene, scene_path: str | Path) -> Experiment:
    """Build every part of the run; raises `SceneError` naming the field for problems found here."""
    scene_path = Path(scene_path)
    rng = np.random.default_rng(scene.seed)
    try:
        mesh = organ_mesh(scene)
    except OrganError as err:
        raise SceneError(scene_path, str(err), "organ.file" if scene.organ.type == "mesh" else "organ") from None
    wMo = scene.organ.pose_at(0.0)
    world = build_world(mesh, wMo, arm_path=scene.robot.model, physics_dt=scene.rates.physics_dt_s)
    ik = ProbeIK(world, max_joint_speed=scene.robot.joint_velocity_limit_rad_s, posture_cost=scene.robot.posture_cost)

    if scene.initial.pose is not None:
        try:
            q0 = ik.solve_pose(wMo @ scene.initial.pose.matrix())
        except IKError as err:
            raise SceneError(scene_path, f"the arm cannot reach this probe pose: {err}", "initial.pose") from None
    else:
        q0 = np.asarray(scene.initial.joints_rad, float)
        lo, hi = world.joint_limits.T
        if np.any(q0 < lo) or np.any(q0 > hi):
            raise SceneError(scene_path, "outside the joint limits of the arm", "initial.joints_rad")

    eMs = probe_calibration(world.model)
    noise = scene.servo.model.pose_noise
    estimator = PoseEstimator(
        eMs @ scene.probe.calibration_error.matrix(), scene.estimated_organ_pose(),
        position_noise_m=noise.position_m, rotation_noise_rad=np.deg2rad(noise.rotation_deg), rng=rng,
    )
    axes = scene.estimated_semi_axes_m  # None only where the paper's L̂ is not used (validated)
    axes_estimate = half_extents(mesh) if axes is None else np.asarray(axes, float)

    imaging = _imaging(scene, mesh, rng)
    oMs_star = scene.desired.pose.matrix()
    try:
        desired = imaging.observe(inverse(oMs_star))
    except TargetLost as err:
        raise SceneError(scene_path, f"no usable desired image: {err}", "desired.pose") from None
    imaging.reset()
    M_star = polygon_moments(desired.contour)
    s_star = features6(M_star) if scene.servo.sixth_feature else features(M_star)

    experiment = Experiment(scene, scene_path, mesh, world, ik, imaging, estimator, axes_estimate,
                            _servo_law(scene), eMs, oMs_star, s_star, desired, None, q0)
    if scene.servo.interaction == "estimated":
        noisy = scene.imaging.mode == "bmode" or scene.imaging.contour_noise_m > 0.0
        convex = scene.organ.type in ("ellipsoid", "egg")
        experiment.normal_estimator = NormalEstimator(parametrisation="normal" if convex else "arclength",
                                                      smoothing=3 if noisy else 0)
    if scene.servo.estimate_at != "current":
        # L̂ at the desired pose, with the estimate the robot makes there (eq 27) when the image is learned.
        try:
            set_joint_positions(world, ik.solve_pose(wMo @ oMs_star, q0))
        except IKError as err:
            raise SceneError(scene_path, f"the arm cannot reach the desired pose: {err}", "desired.pose") from None
        experiment.L_star = experiment.interaction(desired, estimator.sMo(flange_pose(world)), M_star)
    set_joint_positions(world, q0)
    return experiment
