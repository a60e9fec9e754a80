"""The Monte-Carlo sweep of the closed loop: random trials, one closed-loop run each.

A trial is one closed-loop run (`usvs.loop.run_loop`, geometric imaging) of one organ with one interaction
model and one feature set (`FEATURE_SETS`: the paper's five, or six with χ, from the organ's six-feature
scene `SIX_FEATURE_SCENES` when shipped) from a random initial probe pose. For each organ and trial index j
the random draws are made once (seeded by ``(seed, organ, j)``) and shared by every model and feature set,
so they are compared on the same starts (paired trials). The organs: the paper's ellipsoid and egg, the
heart-like mesh and the CT-like kidney and liver (`ORGANS`).

- initial pose: oMs_0 = oMs* · Δ, with oMs* the scene's desired pose and Δ a random offset expressed in
  the desired probe frame {s*}: a translation of uniformly random direction and length uniform in
  [min_position, max_position] (min 0 by default), and a rotation about the probe origin (the centre of the
  transducer face) of uniformly random axis and angle uniform in [min_angle, max_angle];
- modelling errors of the paper's L̂ (used by the model ``paper_errors`` only, drawn for all): each
  estimated semi-axis times (1 + u), u uniform in [−50 %, 50 %], about the base estimate (the true axes of
  the ellipsoid; the scene's ellipsoid approximation ``servo.model.semi_axes_m`` of the egg and the
  heart; the half-sizes of the mesh's bounding box in {o} for the CT-like organs, whose scenes use the
  estimated L̂ and give none: ``paper_exact`` uses that base estimate as it is); an organ pose estimate
  bMo_est = bMo · E (``servo.model.organ_pose_error``), E a rotation of random axis and angle uniform in
  [0, 30°] and a translation uniform in [−1, 1] cm on each axis of {o}.

A trial whose initial pose the arm cannot reach (`SceneError` from `build_experiment`) or whose first
image has no usable section (``target_lost`` at frame 0) is *invalid*: counted apart, not as a failure
of the servo. The functions a worker runs (`run_batch`, `warm_up`, `worker_environment`) are importable
module functions, so Dask sends them by reference; this module does not import Dask
(`usvs.analysis.sweep_dask` does). Aggregates: `usvs.analysis.sweep_stats`.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.analysis.chattering import run_chattering
from usvs.analysis.sweep_stats import FIVE_FEATURES
from usvs.experiment import Experiment, build_experiment
from usvs.geometry import inverse, pose_error, pose_from_rotvec
from usvs.imaging.organs import build_organ_mesh, half_extents
from usvs.loop import RunResult, run_loop, summary
from usvs.resources import SCENES_DIR
from usvs.scene import Organ, SceneError, load_scene

#: Organ name → shipped scene file (in `usvs.resources.SCENES_DIR`).
ORGANS: dict[str, str] = {
    "ellipsoid": "ellipsoid_exact.yaml",
    "egg": "egg_bmode.yaml",
    "heart": "heart_bmode.yaml",
    "kidney": "kidney.yaml",
    "liver": "liver.yaml",
}
MODELS: tuple[str, ...] = ("paper_exact", "paper_errors", "boundary", "estimated")
#: Organ name → its shipped six-feature scene, used for the trials of feature set ``paper_chi`` when the file
#: exists (else the organ's scene of `ORGANS` with ``servo.features: paper_chi``).
SIX_FEATURE_SCENES: dict[str, str] = {"egg": "egg_six.yaml", "heart": "heart_six.yaml",
                                      "kidney": "kidney_six.yaml", "liver": "liver_six.yaml"}
#: Feature sets of the sweep (``servo.features``): the paper's five and the six with χ.
FEATURE_SETS: tuple[str, ...] = ("paper", "paper_chi")

#: Rates (image_hz, control_hz, physics_dt_s).
DEFAULT_RATES = (25.0, 250.0, 0.002)
FAST_RATES = (25.0, 125.0, 0.004)

#: Geometric field of view of the sweep (width, depth), metres: far larger than every section.
FIELD_OF_VIEW_M = (0.2, 0.2)

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class SweepConfig:
    """Everything a trial needs besides its own draws (the same for all trials of a sweep).

    duration_s: simulated duration of a run (s); gain: servo λ (1/s) or None for the scene's;
    tolerance: convergence tolerance on the scaled error norm, or None for the scene's;
    convergence_frames: consecutive frames below it, or None for the scene's;
    rates: (image_hz, control_hz, physics_dt_s); [min_position_m, max_position_m], [min_angle_rad,
    max_angle_rad]: initial offset ranges; overrides: (dotted key, value) pairs applied to every trial's scene
    last (e.g. ``(("servo.law", "smooth_saturation"),)``);
    axes_error: relative half-range of the semi-axes error; orientation_error_rad: largest organ
    orientation error; position_error_m: half-range of the organ position error per axis; seed;
    scenes_dir: the folder of the scene files on the workers (the shipped scenes by default).
    """

    duration_s: float
    gain: float | None
    tolerance: float | None
    convergence_frames: int | None
    rates: tuple[float, float, float]
    max_position_m: float
    max_angle_rad: float
    axes_error: float
    orientation_error_rad: float
    position_error_m: float
    seed: int
    scenes_dir: str = str(SCENES_DIR)
    min_position_m: float = 0.0
    min_angle_rad: float = 0.0
    overrides: tuple[tuple[str, object], ...] = ()


@dataclass(frozen=True)
class TrialDraw:
    """The random part of a trial, shared by every model of the same organ and index.

    offset_position_m: (3,) translation of Δ in {s*}; offset_rotvec_rad: (3,) θu of Δ;
    axes_factor: (3,) factors on the estimated semi-axes; organ_position_error_m: (3,) translation of
    E in {o}; organ_rotvec_error_rad: (3,) θu of E.
    """

    offset_position_m: tuple[float, float, float]
    offset_rotvec_rad: tuple[float, float, float]
    axes_factor: tuple[float, float, float]
    organ_position_error_m: tuple[float, float, float]
    organ_rotvec_error_rad: tuple[float, float, float]


@dataclass(frozen=True)
class TrialSpec:
    """One run: organ, model, trial index, its draws and its feature set (`FEATURE_SETS`)."""

    organ: str
    model: str
    index: int
    draw: TrialDraw
    features: str = FIVE_FEATURES


# ---------------------------------------------------------------------------------------------
# Random draws.


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    """(3,) uniformly distributed unit vector."""
    while True:
        v = rng.normal(size=3)
        n = float(np.linalg.norm(v))
        if n > 1e-12:
            return v / n


def draw_trial(config: SweepConfig, organ: str, index: int) -> TrialDraw:
    """The draws of trial `index` of `organ`: a function of (seed, organ, index) only, so the same for
    every model and for any subset of organs, models or trial counts."""
    organ_key = list(ORGANS).index(organ)
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, organ_key, index]))
    position = _unit_vector(rng) * rng.uniform(config.min_position_m, config.max_position_m)
    rotation = _unit_vector(rng) * rng.uniform(config.min_angle_rad, config.max_angle_rad)
    factors = 1.0 + rng.uniform(-config.axes_error, config.axes_error, size=3)
    organ_rotation = _unit_vector(rng) * rng.uniform(0.0, config.orientation_error_rad)
    organ_position = rng.uniform(-config.position_error_m, config.position_error_m, size=3)

    def triple(v: np.ndarray) -> tuple[float, float, float]:
        return (float(v[0]), float(v[1]), float(v[2]))

    return TrialDraw(triple(position), triple(rotation), triple(factors), triple(organ_position),
                     triple(organ_rotation))


def make_specs(config: SweepConfig, organs: Sequence[str], models: Sequence[str], trials: int,
               feature_sets: Sequence[str] = (FIVE_FEATURES,)) -> list[TrialSpec]:
    """All runs of the sweep, organ-major (so that a batch holds one organ); each draw is shared by every
    model and feature set of its organ and index (paired trials)."""
    specs = []
    for organ in organs:
        for index in range(trials):
            draw = draw_trial(config, organ, index)
            specs.extend(TrialSpec(organ, model, index, draw, features)
                         for features in feature_sets for model in models)
    return specs


# ---------------------------------------------------------------------------------------------
# One trial (runs in the workers).


def _pose_dict(position_m: np.ndarray, rotvec_rad: np.ndarray) -> dict:
    """A scene pose: {"position_m": [3], "rotation_deg": [3] (rotation vector)}."""
    return {"position_m": [float(x) for x in position_m], "rotation_deg": [float(x) for x in np.degrees(rotvec_rad)]}


def initial_pose(oMs_star: np.ndarray, draw: TrialDraw) -> np.ndarray:
    """(4, 4) oMs_0 = oMs* · Δ (Δ in the desired probe frame, rotation about the probe origin)."""
    return oMs_star @ pose_from_rotvec(np.asarray(draw.offset_position_m), np.asarray(draw.offset_rotvec_rad))


def scene_overrides(spec: TrialSpec, config: SweepConfig, oMs_star: np.ndarray, base_axes: np.ndarray) -> dict:
    """Dotted-key overrides (`usvs.scene.load_scene`) that turn an organ's scene into this trial."""
    oMs0 = initial_pose(oMs_star, spec.draw)
    image_hz, control_hz, physics_dt = config.rates
    overrides: dict = {
        "name": f"sweep_{spec.organ}_{spec.model}_{spec.index}",
        "seed": int(config.seed * 1_000_003 + spec.index) % (2**31),
        "duration_s": float(config.duration_s),
        "record.enabled": False,
        "record.figure": False,
        "imaging.mode": "geometric",
        "imaging.contour_noise_m": 0.0,
        "probe.image_width_m": FIELD_OF_VIEW_M[0],
        "probe.image_depth_m": FIELD_OF_VIEW_M[1],
        "initial.pose": _pose_dict(oMs0[:3, 3], Rotation.from_matrix(oMs0[:3, :3]).as_rotvec()),
        "initial.joints_rad": None,
        "rates.image_hz": float(image_hz),
        "rates.control_hz": float(control_hz),
        "rates.physics_dt_s": float(physics_dt),
        "servo.interaction": spec.model if spec.model in ("boundary", "estimated") else "paper",
        "servo.model.organ_pose": None,
        "servo.model.organ_pose_error": None,
    }
    if spec.features != FIVE_FEATURES:
        overrides["servo.features"] = spec.features
    if config.gain is not None:
        overrides["servo.gain"] = float(config.gain)
        overrides["servo.adaptive_gain"] = None
    if config.tolerance is not None:
        overrides["convergence.tolerance"] = float(config.tolerance)
    if config.convergence_frames is not None:
        overrides["convergence.frames"] = int(config.convergence_frames)
    if spec.model == "paper_exact":  # the base estimate (the organ's scene may have none: the CT-like organs)
        overrides["servo.model.semi_axes_m"] = [float(a) for a in base_axes]
    if spec.model == "paper_errors":
        overrides["servo.model.semi_axes_m"] = [float(a) for a in base_axes * np.asarray(spec.draw.axes_factor)]
        overrides["servo.model.organ_pose_error"] = _pose_dict(
            np.asarray(spec.draw.organ_position_error_m), np.asarray(spec.draw.organ_rotvec_error_rad))
    overrides.update(config.overrides)
    return overrides


#: Per-process caches: organ meshes by organ section (JSON), base scenes by (organ, scenes folder, feature set).
_MESHES: dict[str, trimesh.Trimesh] = {}
_BASE: dict[tuple[str, str, str], tuple[Path, np.ndarray, np.ndarray]] = {}
_CACHE_STATS = {"mesh_hits": 0, "mesh_builds": 0}


def cached_mesh(organ: Organ) -> trimesh.Trimesh:
    """The organ mesh of an ``organ`` section, built once per process: keyed by the section without its pose
    and motion (the mesh depends on nothing else). Keeping the same mesh object also keeps its
    `usvs.imaging.section.MeshSlicer` (cached per mesh object). Meshes are only read by the loop."""
    key = organ.model_dump_json(exclude={"pose", "motion"})
    mesh = _MESHES.get(key)
    if mesh is None:
        mesh = _MESHES[key] = build_organ_mesh(organ)
        _CACHE_STATS["mesh_builds"] += 1
    else:
        _CACHE_STATS["mesh_hits"] += 1
    return mesh


def scene_path(organ: str, scenes_dir: str | Path = SCENES_DIR, features: str = FIVE_FEATURES) -> Path:
    """The scene file of an organ of `ORGANS` for a feature set: its `SIX_FEATURE_SCENES` file for six
    features when that exists, else its `ORGANS` file."""
    six = SIX_FEATURE_SCENES.get(organ)
    if features != FIVE_FEATURES and six is not None and (Path(scenes_dir) / six).is_file():
        return Path(scenes_dir) / six
    return Path(scenes_dir) / ORGANS[organ]


def _base(organ: str, scenes_dir: str, features: str = FIVE_FEATURES) -> tuple[Path, np.ndarray, np.ndarray]:
    """(scene path, oMs* (4, 4), base semi-axes (3,) of the paper's model) of an organ and feature set, cached."""
    key = (organ, scenes_dir, features)
    if key not in _BASE:
        path = scene_path(organ, scenes_dir, features)
        scene = load_scene(path, {"imaging.mode": "geometric"})
        axes = scene.estimated_semi_axes_m
        base_axes = np.asarray(axes if axes is not None else half_extents(cached_mesh(scene.organ)), float)
        _BASE[key] = (path, scene.desired.pose.matrix(), base_axes)
    return _BASE[key]


def _new_record(spec: TrialSpec, base_axes: np.ndarray) -> dict:
    """The trial's record before the run: its identity, initial offset and (paper_errors) model error."""
    draw = spec.draw
    record: dict = {
        "organ": spec.organ, "model": spec.model, "features": spec.features, "trial": spec.index,
        "offset_position_mm": float(np.linalg.norm(draw.offset_position_m) * 1e3),
        "offset_angle_deg": float(np.degrees(np.linalg.norm(draw.offset_rotvec_rad))),
        "offset_position_m": list(draw.offset_position_m),
        "offset_rotvec_deg": [float(x) for x in np.degrees(draw.offset_rotvec_rad)],
        "status": None, "valid": False, "invalid_reason": None, "converged": False,
    }
    if spec.model == "paper_errors":
        record["model_error"] = {
            "axes_factor": list(draw.axes_factor),
            "axes_estimate_m": [float(a) for a in base_axes * np.asarray(draw.axes_factor)],
            "organ_orientation_error_deg": float(np.degrees(np.linalg.norm(draw.organ_rotvec_error_rad))),
            "organ_position_error_m": list(draw.organ_position_error_m),
        }
    return record


def _outcome(exp: Experiment, result: RunResult) -> dict:
    """The record fields of a valid run: status, convergence, error norms, pose errors, limits, tracking."""
    s = summary(exp, result)
    first = result.frames[0]
    p0, a0 = pose_error(inverse(first.wMo) @ first.wMs, exp.oMs_star)
    e0, e1 = s["error_norm_initial"], s["error_norm_final"]
    return dict(
        status=result.status, valid=True, converged=result.status == "converged", message=result.message,
        convergence_time_s=result.convergence_time_s, sim_time_s=s["sim_time_s"], frames=s["frames"],
        error_norm_initial=e0, error_norm_final=e1,
        error_ratio=(e1 / e0) if (e0 and e1 is not None) else None,
        initial_pose_error_mm=p0 * 1e3, initial_pose_error_deg=math.degrees(a0),
        final_position_error_mm=s["probe_pose_error_final"]["position_m"] * 1e3,
        final_angle_error_deg=math.degrees(s["probe_pose_error_final"]["angle_rad"]),
        max_probe_speed_m_s=s.get("max_probe_speed_m_s"),
        max_probe_angular_speed_rad_s=s.get("max_probe_angular_speed_rad_s"),
        joint_limit_violations=s.get("joint_limit_violations"),
        speed_limit_violations=s.get("speed_limit_violations"),
        joint_speed_limit_violations=s.get("joint_speed_limit_violations"),
        twist_tracking_linear_median=s["twist_tracking_error"]["linear"]["median"],
        twist_tracking_angular_median=s["twist_tracking_error"]["angular"]["median"],
        gain=exp.scene.servo.gain, tolerance=exp.scene.convergence.tolerance,
        **run_chattering(result.frames, exp.law.max_linear_speed, exp.law.max_angular_speed),
    )


def run_trial(spec: TrialSpec, config: SweepConfig) -> dict:
    """Run one trial; returns its record (plain JSON-able values). Never raises: a failure of the
    harness itself is recorded with status ``exception`` and its traceback."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    path, oMs_star, base_axes = _base(spec.organ, config.scenes_dir, spec.features)
    record = _new_record(spec, base_axes)
    try:
        scene = load_scene(path, scene_overrides(spec, config, oMs_star, base_axes))
        try:
            exp = build_experiment(scene, path, mesh=cached_mesh(scene.organ))
        except SceneError as err:
            record.update(status="invalid", invalid_reason=f"build: {err.field}: {err.reason}")
            return _finish(record, t0, time.perf_counter(), cpu0)
        t_built = time.perf_counter()
        result = run_loop(exp)
        if result.exception is not None:  # a bug inside the loop, not a servo failure
            raise result.exception
        if result.status == "target_lost" and result.status_frame == 0:
            record.update(status="invalid", invalid_reason=f"initial section lost: {result.message}")
            return _finish(record, t0, t_built, cpu0)
        record.update(_outcome(exp, result))
        return _finish(record, t0, t_built, cpu0)
    except Exception as err:  # noqa: BLE001 (the sweep goes on; the record says what broke)
        record.update(status="exception", invalid_reason=f"{type(err).__name__}: {err}",
                      traceback=traceback.format_exc(limit=6))
        return _finish(record, t0, time.perf_counter(), cpu0)
def _finish(record: dict, t0: float, t_built: float, cpu0: float) -> dict:
    """Add the timings: wall clock of the build, of the loop and in all; CPU time of the worker process
    (unaffected by other processes competing for the cores)."""
    now = time.perf_counter()
    record.update(wall_build_s=t_built - t0, wall_run_s=now - t_built, wall_s=now - t0,
                  cpu_s=time.process_time() - cpu0, pid=os.getpid())
    return record


def run_batch(specs: Sequence[TrialSpec], config: SweepConfig) -> list[dict]:
    """The Dask task: several trials in a row (one organ), with the process's mesh cache."""
    return [run_trial(spec, config) for spec in specs]


def warm_up(organs: Sequence[str], scenes_dir: str) -> None:
    """Import the loop and build each organ's base scene and mesh in this process (before the clock)."""
    for organ in organs:
        path, _, _ = _base(organ, scenes_dir)
        cached_mesh(load_scene(path, {"imaging.mode": "geometric"}).organ)


def process_cpu_s() -> float:
    """CPU seconds of this process so far (every thread: a Dask worker's own threads count)."""
    return time.process_time()


def worker_environment() -> dict:
    """What a worker runs with: thread variables, pid, cache counters (to check the set-up)."""
    return {"pid": os.getpid(), **{k: os.environ.get(k) for k in THREAD_VARIABLES}, **_CACHE_STATS}




def check_scenes(config: SweepConfig, organs: Sequence[str], models: Sequence[str],
                 feature_sets: Sequence[str] = (FIVE_FEATURES,)) -> None:
    """Load the scene of the first trial of every organ × model × feature-set cell as its trials load it
    (`scene_overrides`: rates, model, features, geometric imaging); raises `SceneError` (one line naming the
    field) on a bad combination, before any worker starts."""
    for spec in make_specs(config, organs, models, 1, feature_sets):
        path, oMs_star, base_axes = _base(spec.organ, config.scenes_dir, spec.features)
        load_scene(path, scene_overrides(spec, config, oMs_star, base_axes))
