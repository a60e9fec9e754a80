"""Chattering at saturation: the same large starts run with the plain saturation and with `smooth_saturation`.

Paired sweep trials (`usvs.analysis.sweep`, geometric imaging) from starts 1–2 cm and 15–20° away (uniform
length and angle in those ranges, random directions, in the desired probe frame), on the large organs (the
CT-like kidney and liver, the heart with `ORGAN_OVERRIDES`), for each control law (`LAWS`) and interaction
model. Per cell: runs converged with no limit violation, runs with a violation, timeouts, and the chattering figures of
`usvs.analysis.chattering` (mean and largest turn between consecutive saturated twists, flips).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from usvs.analysis import sweep
from usvs.analysis.domain import clean, violated
from usvs.analysis.sweep import DEFAULT_RATES, SweepConfig, make_specs, run_batch

LAWS: tuple[str, ...] = ("pseudo_inverse", "smooth_saturation")
ORGANS: tuple[str, ...] = ("kidney", "liver", "heart")
MODELS: tuple[str, ...] = ("boundary", "estimated")
#: Per-organ scene overrides: the sweep's heart scene is heart_bmode (λ = 0.07 for the B-mode in-vitro run, which
#: needs ~47 s); here the heart runs with heart_estimated's geometric-mode gain and tolerance.
ORGAN_OVERRIDES: dict[str, tuple[tuple[str, object], ...]] = {
    "heart": (("servo.gain", 1.5), ("convergence.tolerance", 0.05)),
}
#: Initial offsets: [1, 2] cm and [15, 20]°.
POSITION_RANGE_M, ANGLE_RANGE_DEG = (0.01, 0.02), (15.0, 20.0)


def large_start_config(duration_s: float = 30.0, seed: int = 0) -> SweepConfig:
    """The sweep configuration of the large starts (the scenes' gains and tolerances)."""
    return SweepConfig(duration_s=duration_s, gain=None, tolerance=None, convergence_frames=None,
                       rates=DEFAULT_RATES, min_position_m=POSITION_RANGE_M[0], max_position_m=POSITION_RANGE_M[1],
                       min_angle_rad=math.radians(ANGLE_RANGE_DEG[0]), max_angle_rad=math.radians(ANGLE_RANGE_DEG[1]),
                       axes_error=0.0, orientation_error_rad=0.0, position_error_m=0.0, seed=seed)


def run_with_law(specs: Sequence[sweep.TrialSpec], config: SweepConfig, law: str) -> list[dict]:
    """The trials with ``servo.law`` set to `law` (`SweepConfig.overrides`), each record tagged with its ``law``."""
    records = run_batch(specs, replace(config, overrides=(*config.overrides, ("servo.law", law))))
    for r in records:
        r["law"] = law
    return records


def compare_laws(organs: Sequence[str] = ORGANS, models: Sequence[str] = MODELS, laws: Sequence[str] = LAWS,
                 trials: int = 6, duration_s: float = 30.0, seed: int = 0,
                 progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Every record, the same starts for every law and model (paired), serial in this process."""
    config = large_start_config(duration_s, seed)
    records = []
    for spec in make_specs(config, organs, models, trials):
        organ_config = replace(config, overrides=ORGAN_OVERRIDES.get(spec.organ, ()))
        for law in laws:
            record = run_with_law([spec], organ_config, law)[0]
            records.append(record)
            if progress is not None:
                progress(record)
    return records


def law_rows(records: list[dict]) -> list[dict]:
    """Per organ × model × law: valid runs, clean convergences, violations, timeouts, chattering figures."""
    rows = []
    keys = dict.fromkeys((r["organ"], r["model"], r["law"]) for r in records)
    for organ, model, law in keys:
        valid = [r for r in records if (r["organ"], r["model"], r["law"]) == (organ, model, law) and r["valid"]]
        if not valid:
            continue
        rows.append({"organ": organ, "model": model, "law": law, "valid": len(valid),
                     "clean": sum(clean(r) for r in valid), "with_violations": sum(violated(r) for r in valid),
                     "timeouts": sum(r["status"] == "timeout" for r in valid),
                     "saturated_fraction": float(np.mean([r["saturated_fraction"] for r in valid])),
                     "chattering_deg": float(np.mean([r["chattering_deg"] for r in valid])),
                     "turn_max_deg": float(max(r["turn_max_deg"] for r in valid)),
                     "flips": int(sum(r["flips"] for r in valid)),
                     "convergence_time_median_s": float(np.median([r["convergence_time_s"] for r in valid
                                                                   if r["converged"]] or [math.nan]))})
    return rows
