"""One scene run headless (no recording), with the loop's summary, its wall time and real-time factor."""

from __future__ import annotations

import time
from pathlib import Path

from usvs.experiment import build_experiment
from usvs.loop import run_loop, summary
from usvs.scene import load_scene


def run_scene(path: str | Path, overrides: dict | None = None) -> dict:
    """`usvs.loop.summary` of one run of the scene file with the dotted-key `overrides` and recording off;
    plus "wall_time_s" (build and loop, s) and "real_time_factor" (simulated over wall time)."""
    scene = load_scene(path, {**(overrides or {}), "record.enabled": False})
    t0 = time.perf_counter()
    exp = build_experiment(scene, path)
    result = run_loop(exp)
    out = summary(exp, result, wall_time_s=time.perf_counter() - t0)
    out["real_time_factor"] = out["sim_time_s"] / out["wall_time_s"]
    return out
