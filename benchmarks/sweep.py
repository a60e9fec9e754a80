"""Monte-Carlo sweep of the closed loop: how often and how fast the servo converges, on Dask.

A trial is one closed-loop run (`usvs.sim.loop.run_loop`, geometric imaging) of one organ with one
interaction model from a random initial probe pose. For each organ and trial index j the random draws
are made once (seeded by ``(seed, organ, j)``) and shared by every model, so the models are compared on
the same starts (paired trials):

- initial pose: oMs_0 = oMs* · Δ, with oMs* the scene's desired pose and Δ a random offset expressed in
  the desired probe frame {s*}: a translation of uniformly random direction and length uniform in
  [0, max_position], and a rotation about the probe origin (the centre of the transducer face) of
  uniformly random axis and angle uniform in [0, max_angle];
- modelling errors of the paper's L̂ (used by the model ``paper_errors`` only, drawn for all): each
  estimated semi-axis times (1 + u), u uniform in [−50 %, 50 %], about the base estimate (the true axes of
  the ellipsoid; the scene's ellipsoid approximation ``servo.model.semi_axes_m`` of the egg and the
  heart); an organ pose estimate bMo_est = bMo · E (``servo.model.organ_pose_error``), E a rotation of
  random axis and angle uniform in [0, 30°] and a translation uniform in [−1, 1] cm on each axis of {o}.

Models: ``paper_exact`` (the paper's L̂, eqs 7, 20–23, with the base semi-axes and the true organ pose;
for the egg and the heart the base semi-axes are already only an ellipsoid approximation),
``paper_errors`` (the same with the random errors above), ``boundary`` (the exact L̂ from the contour
and the true mesh normals) and ``estimated`` (the same contour integral with normals learnt online from
the images and the probe's motion: no shape model, no organ pose).
Organs: the scenes ``ellipsoid_exact``, ``egg_bmode`` and ``heart_bmode``
turned into geometric scenes by overrides (``imaging.mode: geometric``, no contour noise, a 20 × 20 cm
field of view so that only a plane missing the organ, or a section partly behind the probe face (y < 0:
the probe inside the organ), loses it),
with one common gain and convergence tolerance (the B-mode scenes' low gains and loose tolerances are
for their noisy contours; override with ``--gain``/``--tolerance``).

A trial whose initial pose the arm cannot reach (`SceneError` from `build_experiment`) or whose first
image has no usable section (``target_lost`` at frame 0) is *invalid*: counted apart, not as a failure
of the servo. Success rate = converged / valid trials.

Rates: the scenes' (image 25 Hz, IK 250 Hz, physics 2 ms) by default; ``--fast`` uses image 25 Hz,
IK 125 Hz, physics 4 ms (two MuJoCo steps per IK step): half the IK and physics work per simulated
second. ``--rates IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S`` sets any other consistent combination.

Dask: a `distributed.LocalCluster` of ``--workers`` processes (default: the usable cores), one thread
each, BLAS/OpenMP limited to one thread before the workers import numpy (the nanny's
``distributed.nanny.pre-spawn-environ``), scheduler and workers on 127.0.0.1 and no dashboard; or an
existing scheduler with ``--scheduler ADDRESS`` (its workers need ``usvs`` installed and this repository
at the same path for the scene files; this file is shipped to them with ``Client.upload_file``).
``--workers 0`` runs the trials in this process without Dask. Trials are submitted in batches of one
organ (``--batch`` trials per task); each worker process keeps the organ meshes it has built (and so
their section precomputation) for later tasks.

    python benchmarks/sweep.py --trials 10                  # 10 trials per organ x model cell (90 runs)
    python benchmarks/sweep.py --total 1000 --fast          # ≥ 1000 runs in all: 112 per cell, 1008
    python benchmarks/sweep.py --organs ellipsoid --models boundary paper_exact --trials 40

Writes benchmarks/results/sweep.json (configuration, timings, every trial, aggregates per organ × model
and per offset bin) and benchmarks/results/sweep.png (success rate against the initial position and
angle offsets, one line per model, one panel per organ, grey bars for the invalid trials), and prints a
summary table (column ``<1``: valid runs whose final scaled error norm is below 1, i.e. about 1 mm and
1°, converged or not; ``e/e0``: median ratio of the final to the initial error norm); ``--out NAME``
changes the file names. Timings: per run the wall clock of the build and of the loop, and the CPU time
of the worker process; in ``timing``, runs/s, the real-time factor per worker and per CPU second, and
``cpu_bound_wall_estimate_s`` = CPU seconds / workers, what the trials take when the cores are not
shared with other processes (which slow the wall clock, not the CPU time).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"

#: Organ name → scene file (relative to the repository).
ORGANS: dict[str, str] = {
    "ellipsoid": "scenes/ellipsoid_exact.yaml",
    "egg": "scenes/egg_bmode.yaml",
    "heart": "scenes/heart_bmode.yaml",
}
MODELS: tuple[str, ...] = ("paper_exact", "paper_errors", "boundary", "estimated")
LOOP_STATUSES = ("converged", "timeout", "target_lost", "error")

#: Rates (image_hz, control_hz, physics_dt_s).
DEFAULT_RATES = (25.0, 250.0, 0.002)
FAST_RATES = (25.0, 125.0, 0.004)

#: Geometric field of view of the sweep (width, depth), metres: far larger than every section.
FIELD_OF_VIEW_M = (0.2, 0.2)

#: A looser threshold on the final scaled error norm, reported beside the success rate (≈ 1 mm, 1°).
NEAR_TOLERANCE = 1.0

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class SweepConfig:
    """Everything a trial needs besides its own draws (the same for all trials of a sweep).

    duration_s: simulated duration of a run (s); gain: servo λ (1/s) or None for the scene's;
    tolerance: convergence tolerance on the scaled error norm, or None for the scene's;
    convergence_frames: consecutive frames below it, or None for the scene's;
    rates: (image_hz, control_hz, physics_dt_s); max_position_m, max_angle_rad: initial offset ranges;
    axes_error: relative half-range of the semi-axes error; orientation_error_rad: largest organ
    orientation error; position_error_m: half-range of the organ position error per axis; seed;
    repo: the repository folder on the workers (where the scene files are).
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
    repo: str = str(REPO)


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
    """One run: organ, model, trial index and its draws."""

    organ: str
    model: str
    index: int
    draw: TrialDraw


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
    position = _unit_vector(rng) * rng.uniform(0.0, config.max_position_m)
    rotation = _unit_vector(rng) * rng.uniform(0.0, config.max_angle_rad)
    factors = 1.0 + rng.uniform(-config.axes_error, config.axes_error, size=3)
    organ_rotation = _unit_vector(rng) * rng.uniform(0.0, config.orientation_error_rad)
    organ_position = rng.uniform(-config.position_error_m, config.position_error_m, size=3)

    def triple(v: np.ndarray) -> tuple[float, float, float]:
        return (float(v[0]), float(v[1]), float(v[2]))

    return TrialDraw(triple(position), triple(rotation), triple(factors), triple(organ_position),
                     triple(organ_rotation))


def make_specs(config: SweepConfig, organs: Sequence[str], models: Sequence[str], trials: int) -> list[TrialSpec]:
    """All runs of the sweep, organ-major (so that a batch holds one organ)."""
    specs = []
    for organ in organs:
        for index in range(trials):
            draw = draw_trial(config, organ, index)
            specs.extend(TrialSpec(organ, model, index, draw) for model in models)
    return specs


# ---------------------------------------------------------------------------------------------
# One trial (runs in the workers).


def _pose_dict(position_m: np.ndarray, rotvec_rad: np.ndarray) -> dict:
    return {"position_m": [float(x) for x in position_m], "rotation_deg": [float(x) for x in np.degrees(rotvec_rad)]}


def initial_pose(oMs_star: np.ndarray, draw: TrialDraw) -> np.ndarray:
    """(4, 4) oMs_0 = oMs* · Δ (Δ in the desired probe frame, rotation about the probe origin)."""
    from usvs.geometry import pose_from_rotvec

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
    if config.gain is not None:
        overrides["servo.gain"] = float(config.gain)
        overrides["servo.adaptive_gain"] = None
    if config.tolerance is not None:
        overrides["convergence.tolerance"] = float(config.tolerance)
    if config.convergence_frames is not None:
        overrides["convergence.frames"] = int(config.convergence_frames)
    if spec.model == "paper_errors":
        overrides["servo.model.semi_axes_m"] = [float(a) for a in base_axes * np.asarray(spec.draw.axes_factor)]
        overrides["servo.model.organ_pose_error"] = _pose_dict(
            np.asarray(spec.draw.organ_position_error_m), np.asarray(spec.draw.organ_rotvec_error_rad))
    return overrides


#: Per-process caches: organ meshes by organ section (JSON), base scenes by organ name.
_MESHES: dict = {}
_BASE: dict = {}
_CACHE_STATS = {"mesh_hits": 0, "mesh_builds": 0}


@contextlib.contextmanager
def _mesh_cache() -> Iterator[None]:
    """Make `usvs.sim.experiment.build_experiment` reuse the organ meshes this process has built.

    `build_experiment` calls `usvs.sim.experiment.organ_mesh(scene)`; while the context is active that name
    is a memoised version keyed by the scene's ``organ`` section (the mesh depends on nothing else).
    Keeping the same mesh object also keeps its `usvs.imaging.section.MeshSlicer` (cached per mesh object).
    Meshes are only read by the loop. One thread per worker: no concurrent patching.
    """
    import usvs.sim.experiment as experiment

    original = experiment.organ_mesh

    def cached(scene):
        key = scene.organ.model_dump_json(exclude={"pose", "motion"})
        mesh = _MESHES.get(key)
        if mesh is None:
            mesh = _MESHES[key] = original(scene)
            _CACHE_STATS["mesh_builds"] += 1
        else:
            _CACHE_STATS["mesh_hits"] += 1
        return mesh

    experiment.organ_mesh = cached
    try:
        yield
    finally:
        experiment.organ_mesh = original


def _base(organ: str, repo: str) -> tuple[Path, np.ndarray, np.ndarray]:
    """(scene path, oMs* (4, 4), base semi-axes (3,) of the paper's model) of an organ, cached."""
    if (organ, repo) not in _BASE:
        from usvs.imaging.organs import half_extents
        from usvs.scene import load_scene
        from usvs.sim.experiment import organ_mesh

        path = Path(repo) / ORGANS[organ]
        scene = load_scene(path, {"imaging.mode": "geometric"})
        axes = scene.estimated_semi_axes_m
        base_axes = np.asarray(axes if axes is not None else half_extents(organ_mesh(scene)), float)
        _BASE[organ, repo] = (path, scene.desired.pose.matrix(), base_axes)
    return _BASE[organ, repo]


def run_trial(spec: TrialSpec, config: SweepConfig) -> dict:
    """Run one trial; returns its record (plain JSON-able values). Never raises: a failure of the
    harness itself is recorded with status ``exception`` and its traceback."""
    from usvs.geometry import inverse, pose_error
    from usvs.scene import SceneError, load_scene
    from usvs.sim.experiment import build_experiment
    from usvs.sim.loop import run_loop, summary

    t0, cpu0 = time.perf_counter(), time.process_time()
    draw = spec.draw
    record: dict = {
        "organ": spec.organ, "model": spec.model, "trial": spec.index,
        "offset_position_mm": float(np.linalg.norm(draw.offset_position_m) * 1e3),
        "offset_angle_deg": float(np.degrees(np.linalg.norm(draw.offset_rotvec_rad))),
        "offset_position_m": list(draw.offset_position_m),
        "offset_rotvec_deg": [float(x) for x in np.degrees(draw.offset_rotvec_rad)],
        "status": None, "valid": False, "invalid_reason": None, "converged": False,
    }
    path, oMs_star, base_axes = _base(spec.organ, config.repo)
    if spec.model == "paper_errors":
        record["model_error"] = {
            "axes_factor": list(draw.axes_factor),
            "axes_estimate_m": [float(a) for a in base_axes * np.asarray(draw.axes_factor)],
            "organ_orientation_error_deg": float(np.degrees(np.linalg.norm(draw.organ_rotvec_error_rad))),
            "organ_position_error_m": list(draw.organ_position_error_m),
        }
    try:
        scene = load_scene(path, scene_overrides(spec, config, oMs_star, base_axes))
        try:
            exp = build_experiment(scene, path)
        except SceneError as err:
            record.update(status="invalid", invalid_reason=f"build: {err.field}: {err.reason}")
            return _finish(record, t0, time.perf_counter(), cpu0)
        t_built = time.perf_counter()
        result = run_loop(exp)
        if result.status == "target_lost" and result.status_frame == 0:
            record.update(status="invalid", invalid_reason=f"initial section lost: {result.message}")
            return _finish(record, t0, t_built, cpu0)
        s = summary(exp, result)
        first = result.frames[0]
        p0, a0 = pose_error(inverse(first.wMo) @ first.wMs, exp.oMs_star)
        e0, e1 = s["error_norm_initial"], s["error_norm_final"]
        record.update(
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
            gain=scene.servo.gain, tolerance=scene.convergence.tolerance,
        )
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
    with _mesh_cache():
        return [run_trial(spec, config) for spec in specs]


def warm_up(organs: Sequence[str], repo: str) -> None:
    """Import the loop and build each organ's base scene and mesh in this process (before the clock)."""
    import usvs.sim.loop  # noqa: F401
    from usvs.scene import load_scene

    with _mesh_cache():
        import usvs.sim.experiment as experiment

        for organ in organs:
            path, _, _ = _base(organ, repo)
            experiment.organ_mesh(load_scene(path, {"imaging.mode": "geometric"}))


def worker_environment() -> dict:
    """What a worker runs with: thread variables, pid, cache counters (to check the set-up)."""
    return {"pid": os.getpid(), **{k: os.environ.get(k) for k in THREAD_VARIABLES}, **_CACHE_STATS}


# ---------------------------------------------------------------------------------------------
# Aggregates.


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float | None, float | None]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return (None, None)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _values(records: list[dict], key: str) -> list[float]:
    """record[key] of the records where it is set."""
    return [r[key] for r in records if r.get(key) is not None]


def _quantile(values: list[float], q: float) -> float | None:
    return float(np.quantile(values, q)) if values else None


def cell_stats(records: list[dict]) -> dict:
    """Counts, success rate (converged / valid, with its Wilson interval), the fraction of valid runs that end
    with a scaled error norm below `NEAR_TOLERANCE`, and timing of a set of trials."""
    valid = [r for r in records if r["valid"]]
    converged = [r for r in valid if r["converged"]]
    times = [r["convergence_time_s"] for r in converged]
    ratios = [r["error_ratio"] for r in valid if r.get("error_ratio") is not None]
    lo, hi = wilson_interval(len(converged), len(valid))
    near = [r for r in valid if r.get("error_norm_final") is not None and r["error_norm_final"] < NEAR_TOLERANCE]
    statuses = {s: sum(r["status"] == s for r in records) for s in (*LOOP_STATUSES, "invalid", "exception")}
    return {
        "trials": len(records), "valid": len(valid), "invalid": statuses["invalid"],
        "exceptions": statuses["exception"], "converged": len(converged), "statuses": statuses,
        "success_rate": len(converged) / len(valid) if valid else None, "success_ci95": [lo, hi],
        "final_below_1": len(near), "final_below_1_rate": len(near) / len(valid) if valid else None,
        "convergence_time_median_s": _quantile(times, 0.5), "convergence_time_p90_s": _quantile(times, 0.9),
        "error_ratio_median": _quantile(ratios, 0.5), "error_ratio_p90": _quantile(ratios, 0.9),
        "final_position_error_median_mm": _quantile([r["final_position_error_mm"] for r in converged], 0.5),
        "final_angle_error_median_deg": _quantile([r["final_angle_error_deg"] for r in converged], 0.5),
        "wall_median_s": _quantile([r["wall_s"] for r in records], 0.5),
        "twist_tracking_linear_median": _quantile(_values(valid, "twist_tracking_linear_median"), 0.5),
        "twist_tracking_angular_median": _quantile(_values(valid, "twist_tracking_angular_median"), 0.5),
        "runs_with_limit_violations": sum(
            bool(r.get("speed_limit_violations") or r.get("joint_limit_violations")
                 or r.get("joint_speed_limit_violations")) for r in valid),
    }


def binned_stats(records: list[dict], key: str, edges: np.ndarray) -> list[dict]:
    """`cell_stats` of the trials in each bin [edges[i], edges[i+1]) of record[key] (last bin closed)."""
    out = []
    for i in range(len(edges) - 1):
        lo, hi = edges[i], edges[i + 1]
        last = i == len(edges) - 2
        sel = [r for r in records if lo <= r[key] < hi or (last and r[key] == hi)]
        out.append({"bin": [float(lo), float(hi)], **cell_stats(sel)})
    return out


def aggregate(records: list[dict], organs: Sequence[str], models: Sequence[str], position_edges: np.ndarray,
              angle_edges: np.ndarray) -> dict:
    """Per organ × model: `cell_stats`, and the same per initial position and angle offset bin; per model
    over all organs."""
    cells: dict = {}
    for organ in organs:
        for model in models:
            sel = [r for r in records if r["organ"] == organ and r["model"] == model]
            cells[f"{organ}/{model}"] = {
                "organ": organ, "model": model, **cell_stats(sel),
                "by_position_offset_mm": binned_stats(sel, "offset_position_mm", position_edges),
                "by_angle_offset_deg": binned_stats(sel, "offset_angle_deg", angle_edges),
            }
    per_model = {model: cell_stats([r for r in records if r["model"] == model]) for model in models}
    return {"cells": cells, "per_model": per_model, "all": cell_stats(records)}


# ---------------------------------------------------------------------------------------------
# Output.


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def print_table(agg: dict) -> None:
    """One line per organ × model."""
    head = (f"{'organ':<10}{'model':<14}{'runs':>5}{'inval':>6}{'valid':>6}{'conv':>6}{'success':>9}"
            f"{'95% CI':>14}{'<1':>5}{'t50 s':>7}{'t90 s':>7}{'e/e0':>9}{'tmout':>6}{'lost':>5}{'err':>5}{'wall s':>8}")
    print(head)
    print("-" * len(head))
    for c in agg["cells"].values():
        lo, hi = c["success_ci95"]
        ci = f"[{_fmt(lo, '.0%')}, {_fmt(hi, '.0%')}]" if lo is not None else "—"
        st = c["statuses"]
        print(f"{c['organ']:<10}{c['model']:<14}{c['trials']:>5}{c['invalid']:>6}{c['valid']:>6}"
              f"{c['converged']:>6}{_fmt(c['success_rate'], '.1%'):>9}{ci:>14}{c['final_below_1']:>5}"
              f"{_fmt(c['convergence_time_median_s'], '.2f'):>7}{_fmt(c['convergence_time_p90_s'], '.2f'):>7}"
              f"{_fmt(c['error_ratio_median'], '.1e'):>9}"
              f"{st['timeout']:>6}{st['target_lost']:>5}{st['error'] + st['exception']:>5}"
              f"{_fmt(c['wall_median_s'], '.2f'):>8}")


def plot(agg: dict, organs: Sequence[str], models: Sequence[str], path: Path, title: str) -> None:
    """Success rate (with 95 % Wilson intervals) against the initial position offset (top row) and angle
    offset (bottom row), one panel per organ, one line per model; grey bars: invalid trials per bin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(organs), figsize=(4.2 * len(organs), 6.4), squeeze=False, sharey=True)
    for col, organ in enumerate(organs):
        for row, (key, label) in enumerate((("by_position_offset_mm", "initial position offset (mm)"),
                                            ("by_angle_offset_deg", "initial angle offset (deg)"))):
            ax = axes[row, col]
            # invalid trials per bin (the same draws for every model): grey bars
            first = agg["cells"][f"{organ}/{models[0]}"][key]
            width = first[0]["bin"][1] - first[0]["bin"][0]
            invalid = [100 * b["invalid"] / b["trials"] if b["trials"] else 0.0 for b in first]
            ax.bar([0.5 * (b["bin"][0] + b["bin"][1]) for b in first], invalid, width=0.9 * width, color="0.85",
                   zorder=0, label="invalid (% of trials)")
            for k, model in enumerate(models):
                bins = agg["cells"][f"{organ}/{model}"][key]
                shift = (k - (len(models) - 1) / 2) * 0.06 * width  # side by side error bars
                x = np.array([0.5 * (b["bin"][0] + b["bin"][1]) for b in bins]) + shift
                y = np.array([np.nan if b["success_rate"] is None else b["success_rate"] for b in bins])
                lo = np.array([np.nan if b["success_ci95"][0] is None else b["success_ci95"][0] for b in bins])
                hi = np.array([np.nan if b["success_ci95"][1] is None else b["success_ci95"][1] for b in bins])
                yerr = 100 * np.clip([y - lo, hi - y], 0.0, None)  # Wilson bounds bracket y (up to rounding)
                ax.errorbar(x, 100 * y, yerr=yerr, marker="o", capsize=3, label=model)
            ax.set_ylim(-3, 103)
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel("success rate (% of valid trials)")
            if row == 0:
                ax.set_title(organ)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Running on Dask.


def _batches(specs: list[TrialSpec], size: int) -> list[list[TrialSpec]]:
    """Consecutive runs of one organ, at most `size` per batch."""
    out: list[list[TrialSpec]] = []
    for spec in specs:
        if out and len(out[-1]) < size and out[-1][0].organ == spec.organ:
            out[-1].append(spec)
        else:
            out.append([spec])
    return out


def _start_client(args: argparse.Namespace, workers: int):
    """A Dask client on a new LocalCluster (localhost only, no dashboard) or on --scheduler."""
    import dask
    from distributed import Client, LocalCluster

    if args.scheduler:
        client = Client(args.scheduler)
        client.upload_file(str(Path(__file__).resolve()))
        return client, None
    # The nanny puts these in the environment before it spawns a worker, so they are set when the worker
    # imports numpy; variables already in this process's environment take precedence, hence the override.
    env = {k: "1" for k in THREAD_VARIABLES}
    os.environ.update(env)
    dask.config.set({"distributed.nanny.pre-spawn-environ": {**dask.config.get("distributed.nanny.pre-spawn-environ"),
                                                             **env}})
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, worker_dashboard_address=None, silence_logs=40)
    client = Client(cluster)
    return client, cluster


def run_all(specs: list[TrialSpec], config: SweepConfig, args: argparse.Namespace) -> tuple[list[dict], dict]:
    """Run every trial; returns (records, timing and set-up information)."""
    from tqdm import tqdm

    info: dict = {}
    t0 = time.perf_counter()
    if args.workers == 0:
        records = []
        warm_up(list(dict.fromkeys(s.organ for s in specs)), config.repo)
        info["startup_s"] = time.perf_counter() - t0
        with tqdm(total=len(specs), unit="run", desc="sweep") as bar:
            for batch in _batches(specs, args.batch or 8):
                records.extend(run_batch(batch, config))
                bar.update(len(batch))
        info["run_s"] = time.perf_counter() - t0 - info["startup_s"]
        info.update(backend="serial (this process)", workers=1, workers_env=[worker_environment()])
        return records, info

    from distributed import as_completed

    module = sys.modules[__name__]  # `sweep` (see the end of the file), importable on the workers

    workers = args.workers or _cores()
    client, cluster = _start_client(args, workers)
    try:
        n_workers = len(client.scheduler_info(n_workers=-1)["workers"]) if args.scheduler else workers
        batch = args.batch or max(1, min(8, math.ceil(len(specs) / (4 * max(1, n_workers)))))
        batches = _batches(specs, batch)
        client.run(module.warm_up, list(dict.fromkeys(s.organ for s in specs)), config.repo)  # imports, meshes
        info.update(backend=f"dask {args.scheduler or 'LocalCluster'}", workers=n_workers, batch=batch,
                    tasks=len(batches), startup_s=time.perf_counter() - t0)
        t1 = time.perf_counter()
        config_future = client.scatter(config, broadcast=True)
        futures = [client.submit(module.run_batch, b, config_future, pure=False) for b in batches]
        records: list[dict] = []
        with tqdm(total=len(specs), unit="run", desc="sweep") as bar:
            for future in as_completed(futures):
                out = future.result()
                records.extend(out)
                bar.update(len(out))
                done = [r for r in records if r["valid"]]
                if done:
                    bar.set_postfix(success=f"{sum(r['converged'] for r in done) / len(done):.0%}")
        info["run_s"] = time.perf_counter() - t1
        info["workers_env"] = list(client.run(module.worker_environment).values())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return records, info


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _parse_rates(text: str) -> tuple[float, float, float]:
    try:
        image_hz, control_hz, dt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S (got {text!r})") from None
    return (image_hz, control_hz, dt)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    n = p.add_mutually_exclusive_group()
    n.add_argument("--trials", type=int, default=None,
                   help="trials per organ × model cell (the same starts for every model); default 10")
    n.add_argument("--total", type=int, default=None,
                   help="or: runs in all, split evenly over the organ × model cells (rounded up)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    p.add_argument("--organs", nargs="+", choices=list(ORGANS), default=list(ORGANS))
    p.add_argument("--models", nargs="+", choices=list(MODELS), default=list(MODELS))
    p.add_argument("--max-position-mm", type=float, default=15.0, help="largest initial position offset")
    p.add_argument("--max-angle-deg", type=float, default=20.0, help="largest initial rotation offset")
    p.add_argument("--axes-error", type=float, default=0.5, help="paper_errors: semi-axes × (1 ± up to this)")
    p.add_argument("--orientation-error-deg", type=float, default=30.0, help="paper_errors: organ orientation")
    p.add_argument("--position-error-mm", type=float, default=10.0, help="paper_errors: per organ position axis")
    p.add_argument("--gain", type=float, default=1.5, help="servo gain λ (1/s) for every organ; 0 = the scene's")
    p.add_argument("--tolerance", type=float, default=0.1,
                   help="convergence tolerance on the scaled error norm for every organ; 0 = the scene's")
    p.add_argument("--convergence-frames", type=int, default=5, help="frames below the tolerance; 0 = scene's")
    rates = p.add_mutually_exclusive_group()
    rates.add_argument("--fast", action="store_true",
                       help=f"rates image/IK/physics = {FAST_RATES[0]:g} Hz/{FAST_RATES[1]:g} Hz/{FAST_RATES[2]:g} s "
                            f"instead of {DEFAULT_RATES[0]:g}/{DEFAULT_RATES[1]:g}/{DEFAULT_RATES[2]:g}")
    rates.add_argument("--rates", type=_parse_rates, default=None, metavar="IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: usable cores); 0 = no Dask, run here")
    p.add_argument("--batch", type=int, default=None, help="runs per Dask task (default: about 4 tasks per worker"
                                                             ", at most 8)")
    p.add_argument("--out", default="sweep", help="name of the outputs benchmarks/results/NAME.{json,png}")
    p.add_argument("--bins", type=int, default=5, help="offset bins in the aggregates and the figure")
    args = p.parse_args(argv)
    if args.trials is not None and args.trials < 1 or args.total is not None and args.total < 1:
        p.error("--trials and --total must be >= 1")
    if args.duration <= 0 or args.max_position_mm < 0 or args.max_angle_deg < 0 or args.bins < 1:
        p.error("--duration must be > 0, offsets >= 0, --bins >= 1")
    if args.workers is not None and args.workers < 0 or args.batch is not None and args.batch < 1:
        p.error("--workers must be >= 0 and --batch >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    organs, models = list(dict.fromkeys(args.organs)), list(dict.fromkeys(args.models))
    cells = len(organs) * len(models)
    trials = args.trials if args.trials is not None else (math.ceil(args.total / cells) if args.total else 10)
    rates = args.rates or (FAST_RATES if args.fast else DEFAULT_RATES)
    config = SweepConfig(
        duration_s=args.duration, gain=args.gain or None, tolerance=args.tolerance or None,
        convergence_frames=args.convergence_frames or None, rates=rates,
        max_position_m=args.max_position_mm * 1e-3, max_angle_rad=math.radians(args.max_angle_deg),
        axes_error=args.axes_error, orientation_error_rad=math.radians(args.orientation_error_deg),
        position_error_m=args.position_error_mm * 1e-3, seed=args.seed,
    )
    # Fail fast (exit 2, one line) on a bad rate combination or scene before starting any worker.
    from usvs.scene import SceneError, load_scene

    try:
        for organ in organs:
            load_scene(REPO / ORGANS[organ], {"rates.image_hz": rates[0], "rates.control_hz": rates[1],
                                              "rates.physics_dt_s": rates[2], "imaging.mode": "geometric"})
    except SceneError as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2

    specs = make_specs(config, organs, models, trials)
    print(f"sweep: {len(organs)} organs × {len(models)} models × {trials} trials = {len(specs)} runs of "
          f"{args.duration:g} s, rates {rates[0]:g} Hz / {rates[1]:g} Hz / {rates[2] * 1e3:g} ms, "
          f"gain {config.gain or 'scene'}, tolerance {config.tolerance or 'scene'}")
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    records, info = run_all(specs, config, args)
    wall = time.perf_counter() - t0
    order = {(s.organ, s.model, s.index): k for k, s in enumerate(specs)}
    records.sort(key=lambda r: order[(r["organ"], r["model"], r["trial"])])

    position_edges = np.linspace(0.0, args.max_position_mm, args.bins + 1)
    angle_edges = np.linspace(0.0, args.max_angle_deg, args.bins + 1)
    agg = aggregate(records, organs, models, position_edges, angle_edges)
    sim_total = sum(r.get("sim_time_s") or 0.0 for r in records)
    busy = sum(r["wall_s"] for r in records)
    cpu = sum(r["cpu_s"] for r in records)
    timing = {
        **{k: v for k, v in info.items() if k != "workers_env"},
        "wall_total_s": wall, "runs": len(records),
        "runs_per_s": len(records) / info["run_s"],
        "load_average_before": list(load_before), "load_average_after": list(os.getloadavg()),
        "simulated_s_total": sim_total, "run_wall_sum_s": busy,
        "real_time_factor_per_worker": sim_total / busy if busy else None,
        "run_cpu_sum_s": cpu, "real_time_factor_per_cpu_s": sim_total / cpu if cpu else None,
        "cpu_bound_wall_estimate_s": cpu / info["workers"],
        "trial_wall_median_s": _quantile([r["wall_s"] for r in records], 0.5),
        "trial_build_median_s": _quantile([r["wall_build_s"] for r in records], 0.5),
        "trial_loop_median_s": _quantile([r["wall_run_s"] for r in records if r["valid"]], 0.5),
        "full_duration_loop_median_s": _quantile(
            [r["wall_run_s"] for r in records if r["valid"] and r["status"] == "timeout"], 0.5),
    }
    title = (f"{len(specs)} runs, {args.duration:g} s, rates {rates[0]:g}/{rates[1]:g} Hz/{rates[2] * 1e3:g} ms, "
             f"λ = {config.gain or 'scene'}, tol {config.tolerance or 'scene'}, offsets ≤ {args.max_position_mm:g} mm,"
             f" ≤ {args.max_angle_deg:g}°, seed {args.seed}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    json_path, png_path = RESULTS / f"{args.out}.json", RESULTS / f"{args.out}.png"
    payload = {
        "benchmark": "sweep", "date": datetime.now().isoformat(timespec="seconds"), "machine": platform.machine(),
        "python": platform.python_version(), "cores": _cores(), "command": " ".join(sys.argv),
        "config": {**asdict(config), "trials_per_cell": trials, "organs": organs, "models": models,
                   "scenes": {o: ORGANS[o] for o in organs}, "field_of_view_m": FIELD_OF_VIEW_M,
                   "position_edges_mm": position_edges.tolist(), "angle_edges_deg": angle_edges.tolist()},
        "timing": timing, "workers_env": info.get("workers_env"), "aggregates": agg, "trials": records,
    }
    json_path.write_text(json.dumps(payload, indent=1, default=float))
    plot(agg, organs, models, png_path, title)

    print()
    print_table(agg)
    a = agg["all"]
    print(f"\nall: {a['trials']} runs, {a['invalid']} invalid, {a['exceptions']} exceptions, success "
          f"{_fmt(a['success_rate'], '.1%')} of valid; median convergence "
          f"{_fmt(a['convergence_time_median_s'], '.2f')} s")
    print(f"wall {wall:.1f} s ({info['backend']}, {info['workers']} workers, start-up {info['startup_s']:.1f} s, "
          f"trials {info['run_s']:.1f} s = {timing['runs_per_s']:.2f} runs/s); per run median "
          f"{_fmt(timing['trial_wall_median_s'], '.3f')} s (build {_fmt(timing['trial_build_median_s'], '.3f')} s), "
          f"full {args.duration:g} s loop {_fmt(timing['full_duration_loop_median_s'], '.3f')} s; "
          f"{_fmt(timing['real_time_factor_per_worker'], '.1f')}× real time per worker "
          f"({_fmt(timing['real_time_factor_per_cpu_s'], '.1f')}× per CPU second: "
          f"{timing['cpu_bound_wall_estimate_s']:.1f} s of trials on {info['workers']} uncontended workers)")
    print(f"wrote {json_path} and {png_path}")
    errors = [r for r in records if r["status"] == "exception"]
    if errors:
        print(f"{len(errors)} runs raised in the harness; first:\n{errors[0]['traceback']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    # Run as the importable module `sweep`, not as __main__: Dask then sends its functions and dataclasses
    # by reference (the workers import the same module once and keep its caches) rather than by value.
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import sweep

    raise SystemExit(sweep.main())
