"""summary.json: what a run did, every key of the run contract (docs/design.md) and a few more.

The feature vectors (`s_star`, `s_initial`, `s_final`, `error_final`) hold the run's feature set in its
own order, named by `feature_names`; `error_norm_*` use the set's scales.
"""

from __future__ import annotations

import numpy as np

from usvs.geometry import inverse, pose_error
from usvs.sim.experiment import Experiment
from usvs.sim.loop import RunResult
from usvs.sim.trace import FrameRecord

#: Commanded speeds below these are too small for a meaningful relative tracking error.
_TRACKING_MIN_LINEAR = 1e-3  # m/s
_TRACKING_MIN_ANGULAR = 1e-2  # rad/s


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
    """summary.json content (module docstring)."""
    frames = result.frames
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
    }
    out.update(result.monitor.summary())
    out.update(result.extras)
    return out
