"""The fused control tick against the bindings' path, A/B in one process: the default loop's CPU time per simulated
second and its ratio to the physics floor, each way (`usvs.sim.robot.FUSED_TICK` switched between runs).

Runs alternate (bindings, fused, fused, bindings, …: each way first in every other pair) so that both see the same
load of the shared machine; each run's final world state (qpos, qvel, ctrl, time) and monitor counters are compared,
bit for bit, with its partner's, and the fused runs count the ticks that went fused (a fused tick silently off would
show a gain of nothing, and equal states).
"""

from __future__ import annotations

import time

import numpy as np

from usvs.analysis.loop_timing import DEFAULT_SCENE, experiment, physics_floor
from usvs.scene import load_scene
from usvs.sim import robot
from usvs.sim.loop import run_loop


def one_run(fused: bool, duration: float) -> tuple[float, tuple, int]:
    """(CPU s per simulated s, the final state, the ticks that went fused) of the default loop run for `duration`
    simulated s (convergence tolerance 1e-9: it never stops early), the fused tick allowed or not (when allowed, its
    ticks are counted by a wrapper: ~0.1 µs a tick against the fused way)."""
    saved, saved_tick, robot.FUSED_TICK = robot.FUSED_TICK, robot.TwistTracker._fused_tick, fused
    fused_ticks = [0]

    def counted(tracker: robot.TwistTracker, *args: object) -> int:
        answer = saved_tick(tracker, *args)
        fused_ticks[0] += answer == robot.compiled.TICK_DONE
        return answer

    if fused:
        robot.TwistTracker._fused_tick = counted
    try:
        exp = experiment(DEFAULT_SCENE, {"duration_s": duration, "convergence.tolerance": 1e-9})
        c0 = time.process_time()
        result = run_loop(exp)
        cpu = time.process_time() - c0
    finally:
        robot.FUSED_TICK, robot.TwistTracker._fused_tick = saved, saved_tick
    data = exp.world.data
    final = (data.qpos.tolist(), data.qvel.tolist(), data.ctrl.tolist(), data.time, result.status,
             result.frames[-1].error_norm)
    return cpu / result.frames[-1].t, final, fused_ticks[0]


def fused_tick_ab(duration: float = 10.0, repeats: int = 9) -> dict:
    """Interleaved runs (`one_run`, after one short run each way to load everything) and the floor (the best
    `physics_floor`, one before each pair): per way the best and median CPU ms per simulated second and their floor
    ratios, the gain of the fused tick (1 − fused / bindings, of the best and of the medians), whether every pair
    ended equal, and the share of the fused runs' ticks that went fused."""
    one_run(False, 0.2), one_run(True, 0.2)
    cpu: dict[str, list[float]] = {"bindings": [], "fused": []}
    identical, floors, fused_ticks = True, [], 0
    for k in range(repeats):
        floors.append(physics_floor()["cpu_s_per_sim_s"])
        runs = {way: one_run(way == "fused", duration) for way in (("bindings", "fused"), ("fused", "bindings"))[k % 2]}
        for way, (cpu_per_sim_s, _, ticks) in runs.items():
            cpu[way].append(cpu_per_sim_s)
            fused_ticks += ticks
        identical = identical and runs["bindings"][1] == runs["fused"][1]
    floor = min(floors)
    ticks_per_run = round(duration * load_scene(DEFAULT_SCENE).rates.control_hz)
    out: dict = {"duration_s": duration, "repeats": repeats, "physics_floor_ms_per_sim_s": 1e3 * floor,
                 "identical": identical, "fused_tick_share": fused_ticks / (repeats * ticks_per_run)}
    for way, values in cpu.items():
        best, median = min(values), float(np.median(values))
        out[way] = {"best_ms_per_sim_s": 1e3 * best, "median_ms_per_sim_s": 1e3 * median,
                    "best_floor_ratio": best / floor, "median_floor_ratio": median / floor}
    out["gain_best"] = 1.0 - out["fused"]["best_ms_per_sim_s"] / out["bindings"]["best_ms_per_sim_s"]
    out["gain_median"] = 1.0 - out["fused"]["median_ms_per_sim_s"] / out["bindings"]["median_ms_per_sim_s"]
    return out
