"""Does the servo reach the desired probe *pose*? Paired random starts at a fixed offset from a scene's desired pose.

For a shipped scene (e.g. ``kidney_six``: six features, estimated L̂ at the current image) and each trial index j,
one random initial pose oMs_0 = oMs*·Δ is drawn (seeded by ``(seed, scene name, j)``) and shared by every
variant of the scene (paired trials): Δ a translation of exactly `PoseTrialConfig.offset_m` along a uniformly
random direction and a rotation of exactly `offset_deg` about a uniformly random axis through the probe origin,
both in the desired probe frame {s*} (`usvs.analysis.sweep.initial_pose`). A variant is a set of dotted-key
scene overrides (e.g. the five-feature law, or the exact L); each trial is one closed-loop run of the full
simulator (MuJoCo arm, mink IK, geometric imaging), scored by ground truth after the run only:

- final probe pose error (position m, angle rad) of the last frame against oMs*;
- limit violations of the safety monitor (probe speed, joint speed, joint range);
- *pose reached*: within `position_tol_m` and `angle_tol_deg` of oMs* with no violation;
- *invalid*: the arm cannot reach the initial pose, or the first image has no section (counted apart).
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from usvs.analysis.sweep import TrialDraw, initial_pose
from usvs.experiment import build_experiment
from usvs.imaging.organs import build_organ_mesh
from usvs.loop import run_loop, summary
from usvs.resources import SCENES_DIR
from usvs.scene import SceneError, load_scene

#: Variant name → scene overrides: six features (paper_chi) or the paper's five, with the estimated L̂ (normals
#: learnt online) or the exact one (true normals, an oracle), always at the current image.
DEFAULT_VARIANTS: dict[str, dict] = {
    "six estimated": {"servo.features": "paper_chi", "servo.interaction": "estimated", "servo.estimate_at": "current"},
    "six exact": {"servo.features": "paper_chi", "servo.interaction": "boundary", "servo.estimate_at": "current"},
    "five estimated": {"servo.features": "paper", "servo.interaction": "estimated", "servo.estimate_at": "current"},
}
VIOLATION_KEYS = ("speed_limit_violations", "joint_speed_limit_violations", "joint_limit_violations")


@dataclass(frozen=True)
class PoseTrialConfig:
    """trials per scene; offset_m (m) and offset_deg (degrees): the exact size of each start's offset;
    position_tol_m (m), angle_tol_deg (degrees): the pose that counts as reached; duration_s: simulated time
    per run, None for the scene's; seed; variants: name → dotted-key overrides."""

    trials: int = 20
    offset_m: float = 0.005
    offset_deg: float = 10.0
    position_tol_m: float = 1e-3
    angle_tol_deg: float = 1.0
    duration_s: float | None = None
    seed: int = 0
    variants: Mapping[str, Mapping] = field(default_factory=lambda: dict(DEFAULT_VARIANTS))


def draw_offset(config: PoseTrialConfig, scene_name: str, index: int) -> TrialDraw:
    """Δ of trial `index` of a scene: a function of (seed, scene name, index) only (the same for every variant)."""
    key = zlib.crc32(scene_name.encode())
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, key, index]))
    direction, axis = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
    position = tuple(float(x) for x in config.offset_m * direction)
    rotation = tuple(float(x) for x in math.radians(config.offset_deg) * axis)
    return TrialDraw(position, rotation, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _trial_overrides(oMs0: np.ndarray, variant: Mapping, duration_s: float | None) -> dict:
    """Dotted-key overrides of one trial: the initial pose (θu in degrees), no recording, the variant's keys."""
    pose = {"position_m": [float(x) for x in oMs0[:3, 3]],
            "rotation_deg": [float(x) for x in np.degrees(Rotation.from_matrix(oMs0[:3, :3]).as_rotvec())]}
    overrides = {"initial.pose": pose, "initial.joints_rad": None, "record.enabled": False, "record.figure": False}
    if duration_s is not None:
        overrides["duration_s"] = float(duration_s)
    return {**overrides, **variant}


def run_pose_trial(scene_name: str, variant: Mapping, draw: TrialDraw, config: PoseTrialConfig, mesh) -> dict:
    """One closed-loop run from oMs*·Δ; returns its record (status, final pose error, violations, reached)."""
    path = SCENES_DIR / f"{scene_name}.yaml"
    base = load_scene(path, dict(variant))
    oMs0 = initial_pose(base.desired.pose.matrix(), draw)
    scene = load_scene(path, _trial_overrides(oMs0, variant, config.duration_s))
    t0 = time.perf_counter()
    try:
        exp = build_experiment(scene, path, mesh=mesh)
    except SceneError as err:
        return {"status": "invalid", "valid": False, "reason": f"{err.field}: {err.reason}"}
    result = run_loop(exp)
    if result.exception is not None:
        raise result.exception
    if result.status == "target_lost" and result.status_frame == 0:
        return {"status": "invalid", "valid": False, "reason": result.message}
    s = summary(exp, result)
    position_m = float(s["probe_pose_error_final"]["position_m"])
    angle_deg = math.degrees(float(s["probe_pose_error_final"]["angle_rad"]))
    violations = sum(int(s.get(k) or 0) for k in VIOLATION_KEYS)
    reached = position_m <= config.position_tol_m and angle_deg <= config.angle_tol_deg and violations == 0
    return {"status": result.status, "valid": True, "final_position_mm": position_m * 1e3,
            "final_angle_deg": angle_deg, "violations": violations, "pose_reached": bool(reached),
            "convergence_time_s": result.convergence_time_s, "error_norm_final": s["error_norm_final"],
            "wall_s": time.perf_counter() - t0}


def aggregate(records: Sequence[dict]) -> dict:
    """Counts and rates of a variant's trials: valid, pose reached, converged, with violations; the median and
    largest final pose errors of the valid ones."""
    valid = [r for r in records if r["valid"]]
    n = len(valid)
    reached = sum(r["pose_reached"] for r in valid)
    out = {"trials": len(records), "valid": n, "pose_reached": reached,
           "pose_reached_rate": reached / n if n else float("nan"),
           "converged": sum(r["status"] == "converged" for r in valid),
           "with_violations": sum(r["violations"] > 0 for r in valid)}
    for key in ("final_position_mm", "final_angle_deg"):
        values = [r[key] for r in valid]
        out[f"{key}_median"] = float(np.median(values)) if values else float("nan")
        out[f"{key}_max"] = float(np.max(values)) if values else float("nan")
    return out


def pose_trials(scene_names: Sequence[str], config: PoseTrialConfig, progress=None) -> dict:
    """{scene: {variant: {"summary": `aggregate`, "trials": [records]}}} over `config.trials` paired starts.

    progress: optional callable(scene, variant, index, record) called after each run.
    """
    out: dict = {}
    for name in scene_names:
        mesh = build_organ_mesh(load_scene(SCENES_DIR / f"{name}.yaml").organ)
        draws = [draw_offset(config, name, j) for j in range(config.trials)]
        out[name] = {}
        for variant, overrides in config.variants.items():
            records = []
            for j, draw in enumerate(draws):
                record = {"trial": j, **run_pose_trial(name, overrides, draw, config, mesh)}
                records.append(record)
                if progress is not None:
                    progress(name, variant, j, record)
            out[name][variant] = {"summary": aggregate(records), "trials": records}
    return out
