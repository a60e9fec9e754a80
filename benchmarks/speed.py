"""Where the closed loop's time goes: the median time of every stage and the loop's real-time factor.

First, ratios to the physics floor, measured in this process (`usvs.analysis.loop_timing.floor_ratios`): a
bare Python loop of ``mj_step`` on the arm's MJCF (2 ms steps) against the default loop without and with
recording, egg_bmode and heart_bmode (CPU time per simulated second, best of ``--ratio-repeats``: the
machine is shared; real-time factors from the median wall time), and the time to the first frame of
``python -m usvs.run`` in a fresh process (median of ``--first-frame-runs``; bytecode written, as in a user's
installation; ``--first-frame-only`` measures only that), and the one-off cost of the compiled
tick (numba's import and its kernels' load from the cache, or their compile with a cold cache) in fresh processes.

Stages (median over repeats of the mean of many calls, µs), on the default scene
`usvs/scenes/ellipsoid_exact.yaml` at its initial joint angles (the section at the desired pose of each
organ's shipped scene): mesh section per organ, polygon moments, features, the paper and boundary L̂,
the control law (eq 28), the pose estimate (eq 27, with the flange FK), one IK step, one physics step
(mj_step), one safety check, twist_exp of the held twist, a B-mode image (180 × 210, `usvs/scenes/egg_bmode.yaml`)
and its contour extraction, and one recorded frame (Recorder.log_frame into a temporary .rrd, replaying
the frames of a real run so that the probe path grows as it does in a run); plus the loop's own glue
per image frame and per control tick.

Whole loop: `run_loop` on the default scene for 10 simulated seconds (convergence tolerance 1e-9 so
it never stops early), recording off and on (a Recorder writing to a temporary directory), at the
scene's rates (25 Hz images, 250 Hz IK, 2 ms physics) and at control_hz 125; several repeats,
interleaved, median. "Where the time goes" then puts, per simulated second, the cost predicted from
the isolated stage medians (calls per simulated second × median) next to the cost measured inside
the loop: one more run per configuration with every stage wrapped by a timer in place (usvs.sim.loop's
module-level names, the experiment's IK, imaging, interaction and estimator, the recorder), which also
counts the calls; what the timers do not cover is the loop's own overhead. Wrapped one by one, the tick's stages
take the bindings' path (`usvs.sim.robot.FUSED_TICK`'s fused tick needs the monitor's own check): these tables
describe that path, not the default run's fused tick, which `benchmarks/fused_tick.py` compares with it.

OpenCV runs single-threaded (`cv2.setNumThreads(1)`). The machine is shared: compare ratios from one
run, not absolute times across runs.

    python benchmarks/speed.py [--repeats 5] [--loop-repeats 9] [--duration 10] [--bmode-duration 4]
                               [--ratio-repeats 3] [--ratios-only] [--first-frame-runs 5] [--first-frame-only]
                               [--results DIR]

Prints the tables and writes speed.json in the results folder (default benchmarks/results here).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import cv2

from usvs.analysis.instrument import instrumented_run, where_the_time_goes
from usvs.analysis.loop_timing import DEFAULT_SCENE, floor_ratios, loop_configs, loop_timings, time_to_first_frame
from usvs.analysis.stage_timing import stage_timings
from usvs.analysis.timing import add_results_option, print_table, write_results
from usvs.scene import load_scene


def print_budget(title: str, b: dict) -> None:
    instrumented = b["instrumented_run_us_per_sim_s"]

    def row(name: str, calls: str, isolated: float | None, in_loop: float | None) -> None:
        iso = f"{isolated / 1e3:>10.2f}" if isolated is not None else f"{'':>10}"
        inl = f"{in_loop / 1e3:>9.2f}{100 * in_loop / instrumented:>8.1f}%" if in_loop is not None else ""
        print(f"  {name:<38}{calls:>8}{iso}{inl}")

    print(title)
    print(f"  {'item':<38}{'calls/s':>8}{'isolated':>10}{'in loop':>9}{'share':>9}   (ms per simulated s)")
    for name, v in sorted(b["items"].items(), key=lambda kv: -kv[1]["in_loop_us_per_sim_s"]):
        row(name, f"{v['calls_per_sim_s']:.0f}", v["isolated_us_per_sim_s"], v["in_loop_us_per_sim_s"])
    iso, inl = b["isolated_sum_us_per_sim_s"], b["in_loop_sum_us_per_sim_s"]
    row("sum of the stages", "", iso, inl)
    row("loop overhead (not in any stage)", "", None, instrumented - inl)
    row("instrumented run (timers on)", "", None, instrumented)
    best, median = b["measured_best_us_per_sim_s"], b["measured_median_us_per_sim_s"]
    print(f"  {'measured loop, no timers: best / median':<38}{'':>8}{best / 1e3:>10.2f}{median / 1e3:>9.2f}")
    print(f"  isolated medians predict {100 * iso / best:.0f}% of the best loop time ({100 * iso / median:.0f}% of "
          f"the median); in-loop stage times are {inl / iso:.2f}× their isolated medians")


def print_loop(loop: dict, sim: float, scene_name: str, loop_repeats: int) -> None:
    print(f"Whole loop, {sim:g} simulated s of {scene_name} (median of {loop_repeats}, interleaved):")
    print(f"  {'configuration':<28}{'wall s':>8}{'(min':>7}{'max)':>7}{'ms/sim s':>10}{'× real time':>13}"
          f"{'best':>8}{'incl. close':>13}")
    for name, r in loop.items():
        print(f"  {name:<28}{r['wall_s_median']:>8.3f}{r['wall_s_min']:>7.3f}{r['wall_s_max']:>7.3f}"
              f"{r['ms_per_sim_second']:>10.1f}{r['realtime_factor']:>12.1f}×{r['realtime_factor_best']:>7.1f}×"
              f"{r['realtime_factor_with_close']:>12.1f}×")
    print()


def print_ratios(ratios: dict) -> None:
    floor = ratios["physics_floor"]
    print(f"Ratios to the physics floor (bare mj_step loop of models/arm.xml: {floor['cpu_s_per_sim_s'] * 1e3:.2f} ms "
          f"CPU, {floor['wall_s_per_sim_s'] * 1e3:.2f} ms wall per simulated s), measured in this process:")
    print(f"  {'run':<30}{'sim s':>6}{'CPU ms/sim s':>14}{'× floor':>9}{'× real time':>13}{'(CPU)':>8}")
    for name, r in ratios.items():
        if "floor_ratio" in r:
            print(f"  {name:<30}{r['sim_time_s']:>6.2f}{r['cpu_s_per_sim_s'] * 1e3:>14.1f}{r['floor_ratio']:>9.1f}"
                  f"{r['realtime_factor']:>12.1f}×{r['realtime_factor_cpu']:>7.1f}×")
    print_first_frame(ratios["time to first frame"])
    kernels = ratios["compiled kernels one-off"]
    print("  compiled tick, once per process (CPU s; part of the loop's set-up, before frame 0): "
          f"numba import {kernels['warm']['numba_import_s']:.2f} + kernels from the cache "
          f"{kernels['warm']['kernels_s']:.2f}; cold cache (first run after an install or a kernel change): "
          f"{kernels['cold']['numba_import_s']:.2f} + compile {kernels['cold']['kernels_s']:.2f}")
    print()


def print_first_frame(first: dict) -> None:
    print(f"  time to first frame (python -m usvs.run --no-record, median of {first['runs']}; min "
          f"{first['first_frame_s_min']:.2f} s): {first['first_frame_s']:.2f} s (interpreter and CLI imports "
          f"{first['startup_s']:.2f}, scene {first['scene_s']:.2f}, simulation imports {first['imports_s']:.2f}, "
          f"build {first['build_s']:.2f}, loop set-up and frame 0 {first['loop_setup_s']:.2f})")


def first_frame_median(tmp: Path, first: dict, runs: int) -> dict:
    """The time to the first frame as the median (each stage and the whole) of `first` (a `time_to_first_frame`)
    and runs − 1 more fresh processes, with the fastest run's sum (one process is at the mercy of the load)."""
    samples = [first] + [time_to_first_frame(tmp) for _ in range(runs - 1)]
    median = {key: statistics.median(s[key] for s in samples) for key in first}
    return median | {"runs": len(samples), "first_frame_s_min": min(s["first_frame_s"] for s in samples)}


def print_stages(rows: dict[str, dict], facts: dict, scene_name: str) -> None:
    print_table(rows, f"Stage medians, isolated (default scene {scene_name}; B-mode: egg_bmode)")
    print("  contour points: ellipsoid {ellipsoid_contour_points_initial} (initial) / "
          "{ellipsoid_contour_points_desired} (desired), egg {egg_section_points}, heart {heart_section_points}, "
          "B-mode extracted {bmode_contour_points}".format(**facts))
    print(f"  timer wrapper of the instrumented runs: +{facts['timer_wrapper_overhead_us']:.2f} µs per call")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="repeats of each stage timing")
    parser.add_argument("--loop-repeats", type=int, default=9, help="repeats of each whole-loop run")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per loop run")
    parser.add_argument("--bmode-duration", type=float, default=4.0, help="simulated seconds per B-mode run")
    parser.add_argument("--ratio-repeats", type=int, default=3, help="repeats of each floor-ratio run (best CPU)")
    parser.add_argument("--ratios-only", action="store_true", help="only the ratios to the physics floor")
    parser.add_argument("--first-frame-runs", type=int, default=5,
                        help="fresh processes timed to their first frame (median)")
    parser.add_argument("--first-frame-only", action="store_true",
                        help="only the time to the first frame (--first-frame-runs fresh processes)")
    add_results_option(parser)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    t_start = time.perf_counter()
    print("OpenCV threads: 1 (cv2.setNumThreads(1)). Shared machine: compare ratios within one run.\n")
    scene_name = load_scene(DEFAULT_SCENE).name
    configs = loop_configs(args.duration)
    with tempfile.TemporaryDirectory(prefix="usvs_speed_") as tmpdir:
        tmp = Path(tmpdir)
        if args.first_frame_only:
            first = first_frame_median(tmp, time_to_first_frame(tmp), max(1, args.first_frame_runs))
            print_first_frame(first)
            print("wrote", write_results("speed", {"time to first frame": first}, args.results))
            return
        ratios = floor_ratios(tmp, args.duration, args.bmode_duration, args.ratio_repeats)
        ratios["time to first frame"] = first_frame_median(tmp, ratios["time to first frame"],
                                                           max(1, args.first_frame_runs))
        print_ratios(ratios)
        if args.ratios_only:
            print("wrote", write_results("speed", {"floor_ratios": ratios, "duration_s": args.duration}, args.results))
            return
        instrumented = {name: instrumented_run(overrides, record, tmp)
                        for name, (overrides, record) in configs.items()}
        frames = instrumented["250 Hz IK, no recording"][0]
        rows, facts = stage_timings(frames, tmp, args.repeats)
        loop = loop_timings(configs, args.loop_repeats, tmp)
    print_stages(rows, facts, scene_name)
    print_loop(loop, frames[-1].t, scene_name, args.loop_repeats)
    budgets = {}
    for name, (run_frames, timers, wall_s) in instrumented.items():
        budgets[name] = where_the_time_goes(rows, timers, run_frames[-1].t, wall_s, loop[name], configs[name][1])
        print_budget(f"Where the time goes per simulated second: {name}", budgets[name])
        print("  (stages timed one by one: the tick on the bindings' path, not fused; benchmarks/fused_tick.py)")
        print()
    elapsed = time.perf_counter() - t_start
    print(f"benchmark wall time {elapsed:.0f} s")
    results = {"floor_ratios": ratios, "stages": rows, "facts": facts, "loop": loop, "where_the_time_goes": budgets,
               "opencv_threads": 1, "duration_s": args.duration, "loop_repeats": args.loop_repeats,
               "benchmark_wall_s": elapsed}
    print("wrote", write_results("speed", results, args.results))


if __name__ == "__main__":
    main()
