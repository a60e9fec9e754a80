"""The fused control tick against the bindings' path, A/B in one process: the default loop's CPU time per simulated
second and its ratio to the physics floor, each way (`usvs.sim.robot.FUSED_TICK` switched between runs).

Runs alternate (bindings, fused, bindings, …) so that both see the same load of the shared machine; each run's
final world state (qpos, qvel, ctrl, time) and monitor counters are compared, bit for bit, with its partner's.
"""

from __future__ import annotations

import time

import numpy as np

from usvs.analysis.loop_timing import DEFAULT_SCENE, experiment, physics_floor
from usvs.sim import robot
from usvs.sim.loop import run_loop


def one_run(fused: bool, duration: float) -> tuple[float, tuple]:
    """(CPU s per simulated s, the final state) of the default loop run for `duration` simulated s (convergence
    tolerance 1e-9: it never stops early), the fused tick allowed or not."""
    saved, robot.FUSED_TICK = robot.FUSED_TICK, fused
    try:
        exp = experiment(DEFAULT_SCENE, {"duration_s": duration, "convergence.tolerance": 1e-9})
        c0 = time.process_time()
        result = run_loop(exp)
        cpu = time.process_time() - c0
    finally:
        robot.FUSED_TICK = saved
    data = exp.world.data
    final = (data.qpos.tolist(), data.qvel.tolist(), data.ctrl.tolist(), data.time, result.status,
             result.frames[-1].error_norm)
    return cpu / result.frames[-1].t, final


def fused_tick_ab(duration: float = 10.0, repeats: int = 9) -> dict:
    """Interleaved runs (`one_run`, after one short run each way to load everything) and the floor (the best
    `physics_floor`, one before each pair): per way the best and median CPU ms per simulated second and their floor
    ratios, the gain of the fused tick (1 − fused / bindings, of the best and of the medians), and whether every
    pair ended equal."""
    one_run(False, 0.2), one_run(True, 0.2)
    cpu: dict[str, list[float]] = {"bindings": [], "fused": []}
    identical, floors = True, []
    for _ in range(repeats):
        floors.append(physics_floor()["cpu_s_per_sim_s"])
        bindings, final_bindings = one_run(False, duration)
        fused, final_fused = one_run(True, duration)
        cpu["bindings"].append(bindings)
        cpu["fused"].append(fused)
        identical = identical and final_bindings == final_fused
    floor = min(floors)
    out: dict = {"duration_s": duration, "repeats": repeats, "physics_floor_ms_per_sim_s": 1e3 * floor,
                 "identical": identical}
    for way, values in cpu.items():
        best, median = min(values), float(np.median(values))
        out[way] = {"best_ms_per_sim_s": 1e3 * best, "median_ms_per_sim_s": 1e3 * median,
                    "best_floor_ratio": best / floor, "median_floor_ratio": median / floor}
    out["gain_best"] = 1.0 - out["fused"]["best_ms_per_sim_s"] / out["bindings"]["best_ms_per_sim_s"]
    out["gain_median"] = 1.0 - out["fused"]["median_ms_per_sim_s"] / out["bindings"]["median_ms_per_sim_s"]
    return out
