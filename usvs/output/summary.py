"""summary.json: what a run did, every key of the run contract (docs/design.md) and a few more.

The feature vectors (`s_star`, `s_initial`, `s_final`, `error_final`) hold the run's feature set in its
own order, named by `feature_names`; `error_norm_*` use the set's scales. `wall_time_s` is the whole run's
wall time when the caller gives it (the command line: imports to outputs), `loop_wall_time_s` the loop's own.
`scene_record` adds what the run was asked to do (the resolved scene, overrides, seed, duration);
`stub_summary` stands for a run that produced no result (interrupted, or an internal failure outside the
loop); `warnings` lists what a user must not miss, worst first.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from usvs.geometry import inverse, pose_error
from usvs.imaging.mesh_repair import mesh_report
from usvs.scene import Scene
from usvs.scene.loader import scene_file
from usvs.sim.experiment import Experiment
from usvs.sim.loop import RunResult
from usvs.sim.trace import FrameRecord

#: Commanded speeds below these are too small for a meaningful relative tracking error.
_TRACKING_MIN_LINEAR = 1e-3  # m/s
_TRACKING_MIN_ANGULAR = 1e-2  # rad/s


def loop_events(frames: list[FrameRecord]) -> dict[str, int]:
    """How often the followed loop of a multi-loop section split, merged or switched (frames of zero twist)."""
    counts = {"SPLIT": 0, "MERGE": 0, "SWITCH": 0}
    for frame in frames:
        if frame.loop_event is not None:
            counts[frame.loop_event] += 1
    return counts


def organ_mesh(exp: Experiment) -> dict:
    """How the organ mesh was loaded (`usvs.imaging.mesh_repair.MeshReport`: faces and volume before and after,
    the volume change in %, the repair, the face budget, the origin and its shift), or for a generated organ its
    faces and volume only."""
    report = mesh_report(exp.mesh)
    if report is not None:
        return report.as_dict()
    return {"faces_final": len(exp.mesh.faces), "volume_final_m3": float(exp.mesh.volume)}


def tracking_error(frames: list[FrameRecord]) -> dict:
    """Relative error between the achieved probe twist over each image interval and the twist
    commanded for it, separately for the linear and angular parts: median and 90th percentile over
    the intervals where the commanded speed was significant (≥ 1 mm/s, ≥ 0.01 rad/s)."""
    lin, ang = [], []
    for prev, cur in zip(frames[:-1], frames[1:], strict=False):
        cmd, got = prev.twist, cur.measured_twist
        if np.linalg.norm(cmd[:3]) >= _TRACKING_MIN_LINEAR:
            lin.append(np.linalg.norm(got[:3] - cmd[:3]) / np.linalg.norm(cmd[:3]))
        if np.linalg.norm(cmd[3:]) >= _TRACKING_MIN_ANGULAR:
            ang.append(np.linalg.norm(got[3:] - cmd[3:]) / np.linalg.norm(cmd[3:]))

    def stats(values):
        return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                "intervals": len(values)} if values else {"median": None, "p90": None, "intervals": 0}

    return {"linear": stats(lin), "angular": stats(ang)}


def summary(exp: Experiment, result: RunResult, wall_time_s: float | None = None) -> dict:
    """summary.json content (module docstring); a run that stopped before its first frame record (a fault in
    frame 0) gets the contract's keys with null figures (`stub_summary`)."""
    frames = result.frames
    if not frames:
        return {**stub_summary(exp.scene.name, result.status, result.message, status_frame=result.status_frame),
                **result.monitor.summary(), **result.extras}
    seen = [f for f in frames if np.all(np.isfinite(f.s))]
    first, last = (seen[0], seen[-1]) if seen else (None, None)
    final = frames[-1]
    oMs_final = inverse(final.wMo) @ final.wMs
    position_error, angle_error = pose_error(oMs_final, exp.oMs_star)

    def listed(x):
        return None if x is None else [float(v) if np.isfinite(v) else None for v in x]

    out = {
        "scene": exp.scene.name,
        "status": result.status,
        "message": result.message,
        "status_frame": result.status_frame,
        "frames": len(frames),
        "sim_time_s": float(final.t),
        "wall_time_s": float(result.wall_time_s if wall_time_s is None else wall_time_s),
        "loop_wall_time_s": float(result.wall_time_s),
        "feature_set": exp.scene.servo.features,
        "feature_names": list(exp.feature_set.names),
        "s_star": listed(exp.s_star),
        "s_initial": listed(None if first is None else first.s),
        "s_final": listed(None if last is None else last.s),
        "error_final": listed(None if last is None else last.error),
        "error_norm_initial": None if first is None else float(first.error_norm),
        "error_norm_final": None if last is None else float(last.error_norm),
        "convergence_time_s": result.convergence_time_s,
        "probe_pose_error_final": {"position_m": position_error, "angle_rad": angle_error},
        "error_norm_rms": float(np.sqrt(np.mean([f.error_norm**2 for f in seen]))) if seen else None,
        "interaction": exp.scene.servo.interaction,
        "law": exp.scene.servo.law,
        "imaging": exp.scene.imaging.mode,
        "twist_tracking_error": tracking_error(frames),
        "loop_events": loop_events(frames),
        "organ_mesh": organ_mesh(exp),
    }
    out.update(result.monitor.summary())
    out.update(result.extras)
    return out


#: A median twist-tracking error above this (relative) is a warning.
TRACKING_WARNING = 0.2
#: Statuses whose message is itself a warning (the run stopped for a reason other than its end).
STOP_STATUSES = ("error", "target_lost", "interrupted")


def scene_record(scene: Scene, scene_path: str | Path, overrides: dict, duration_s: float) -> dict:
    """What the run was asked to do: the scene as given on the command line, its file and the SHA-256 of the file's
    bytes, the resolved scene after overrides (a JSON mapping), the overrides as given (dotted keys), the seed and
    the simulated duration actually run (s)."""
    file = scene_file(scene_path)
    try:
        digest = hashlib.sha256(file.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {
        "scene_argument": str(scene_path),
        "scene_file": str(file.resolve()),
        "scene_sha256": digest,
        "scene_resolved": scene.model_dump(mode="json"),
        "overrides": {key: _jsonable(value) for key, value in overrides.items()},
        "seed": scene.seed,
        "duration_s": float(duration_s),
    }


def _jsonable(value):
    """A YAML-read override value as JSON can hold it (dates and other scalars as text)."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return str(value)


def stub_summary(scene_name: str, status: str, message: str, **fields) -> dict:
    """summary.json of a run without a `RunResult` (interrupted, or failed outside the loop): the run contract's
    keys with null figures, `status` and `message` as given, plus `fields`."""
    out = dict.fromkeys(("status_frame", "sim_time_s", "s_star", "s_initial", "s_final", "error_final",
                         "error_norm_initial", "error_norm_final", "convergence_time_s", "probe_pose_error_final",
                         "max_probe_speed_m_s", "max_probe_angular_speed_rad_s", "joint_limit_violations"))
    out.update({"scene": scene_name, "status": status, "message": message, "frames": 0})
    out.update(fields)
    return out


def warnings(payload: dict) -> list[str]:
    """What went wrong or nearly so, worst first: a stop (error, protective or safety stop, target lost,
    interruption), limit violations (every ``*_violations`` counter), the true probe faster than the linear
    speed limit (possible under a calibration error: the robot holds it on its believed frame), a median
    twist-tracking error above `TRACKING_WARNING`, events of the followed loop (split, merge, switch)."""
    out = []
    if payload.get("status") in STOP_STATUSES:
        out.append(str(payload.get("message")))
    for key, value in payload.items():
        if key.endswith("_violations") and isinstance(value, int) and value > 0:
            out.append(f"{value} {key.replace('_', ' ')[: -len(' violations')]} violation(s)")
    true_speed, limit = payload.get("max_true_probe_speed_m_s"), \
        ((payload.get("scene_resolved") or {}).get("servo") or {}).get("max_linear_speed_m_s")
    if true_speed is not None and limit is not None and true_speed > limit:
        out.append(f"the true probe reached {true_speed:.3g} m/s, over the {limit:.3g} m/s limit the robot holds on "
                   "the probe frame it believes in (calibration error; ground truth)")
    for part, stats in (payload.get("twist_tracking_error") or {}).items():
        median = (stats or {}).get("median")
        if median is not None and median > TRACKING_WARNING:
            out.append(f"{part} twist tracking error {median:.0%} (median)")
    events = {name: n for name, n in (payload.get("loop_events") or {}).items() if n}
    if events:
        out.append("followed loop " + ", ".join(f"{name.lower()} ×{n}" for name, n in events.items())
                   + " (zero twist on those frames)")
    return out
