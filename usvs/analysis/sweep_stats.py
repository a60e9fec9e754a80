"""Aggregates of the sweep's trial records (`usvs.analysis.sweep.run_trial`): success rates with their
Wilson intervals, convergence times, error ratios, per organ × model cell and per initial-offset bin.

A record is a dict with at least "organ", "model", "status", "valid", "converged", "wall_s" and, for valid
runs, the fields of `usvs.analysis.sweep` (times in s, pose errors in mm and degrees).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: The paper's feature set (``servo.features``), the default of a sweep trial: a record without "features" has it.
FIVE_FEATURES = "paper"

LOOP_STATUSES = ("converged", "timeout", "target_lost", "error")

#: A looser threshold on the final scaled error norm, reported beside the success rate (≈ 1 mm, 1°).
NEAR_TOLERANCE = 1.0


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float | None, float | None]:
    """Wilson score interval (lo, hi) of a proportion k/n, 95 % for z = 1.96; (None, None) when n = 0."""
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


def quantile(values: list[float], q: float) -> float | None:
    """The q-quantile of the values, or None when there are none."""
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
        "convergence_time_median_s": quantile(times, 0.5), "convergence_time_p90_s": quantile(times, 0.9),
        "error_ratio_median": quantile(ratios, 0.5), "error_ratio_p90": quantile(ratios, 0.9),
        "final_position_error_median_mm": quantile([r["final_position_error_mm"] for r in converged], 0.5),
        "final_angle_error_median_deg": quantile([r["final_angle_error_deg"] for r in converged], 0.5),
        "wall_median_s": quantile([r["wall_s"] for r in records], 0.5),
        "twist_tracking_linear_median": quantile(_values(valid, "twist_tracking_linear_median"), 0.5),
        "twist_tracking_angular_median": quantile(_values(valid, "twist_tracking_angular_median"), 0.5),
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
    """Per organ × model (× feature set, keyed ``organ/model/features``, when the records hold several):
    `cell_stats`, and the same per initial position and angle offset bin; per model over all organs."""
    cells: dict = {}
    feature_sets = list(dict.fromkeys(r.get("features", FIVE_FEATURES) for r in records)) or [FIVE_FEATURES]
    for organ in organs:
        for model in models:
            for features in feature_sets:
                sel = [r for r in records if r["organ"] == organ and r["model"] == model
                       and r.get("features", FIVE_FEATURES) == features]
                key = f"{organ}/{model}" if feature_sets == [FIVE_FEATURES] else f"{organ}/{model}/{features}"
                cells[key] = {
                    "organ": organ, "model": model, "features": features, **cell_stats(sel),
                    "by_position_offset_mm": binned_stats(sel, "offset_position_mm", position_edges),
                    "by_angle_offset_deg": binned_stats(sel, "offset_angle_deg", angle_edges),
                }
    per_model = {model: cell_stats([r for r in records if r["model"] == model]) for model in models}
    return {"cells": cells, "per_model": per_model, "all": cell_stats(records)}




def timing_summary(records: list[dict], info: dict, wall_s: float) -> dict:
    """Throughput of a sweep: runs/s, real-time factors per worker and per CPU second, the CPU-bound wall
    estimate (CPU seconds / workers), and median trial, build and loop times (s).

    info: what the runner reports ("run_s", "workers", "startup_s", …; "workers_env" is left out)."""
    sim_total = sum(r.get("sim_time_s") or 0.0 for r in records)
    busy = sum(r["wall_s"] for r in records)
    cpu = sum(r["cpu_s"] for r in records)
    return {
        **{k: v for k, v in info.items() if k != "workers_env"},
        "wall_total_s": wall_s, "runs": len(records),
        "runs_per_s": len(records) / info["run_s"],
        "simulated_s_total": sim_total, "run_wall_sum_s": busy,
        "real_time_factor_per_worker": sim_total / busy if busy else None,
        "run_cpu_sum_s": cpu, "real_time_factor_per_cpu_s": sim_total / cpu if cpu else None,
        "cpu_bound_wall_estimate_s": cpu / info["workers"],
        "trial_wall_median_s": quantile([r["wall_s"] for r in records], 0.5),
        "trial_build_median_s": quantile([r["wall_build_s"] for r in records], 0.5),
        "trial_loop_median_s": quantile([r["wall_run_s"] for r in records if r["valid"]], 0.5),
        "full_duration_loop_median_s": quantile(
            [r["wall_run_s"] for r in records if r["valid"] and r["status"] == "timeout"], 0.5),
    }
