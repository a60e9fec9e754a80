"""The fused control tick (IK, actuators, physics steps and safety checks in one compiled call) against the
bindings' path, A/B in one process on the default loop: CPU ms per simulated second, × the physics floor, the gain,
and whether both ways ended in the same state bit for bit. The measurements are `usvs.analysis.fused_tick_ab`.

    python benchmarks/fused_tick.py [--duration 10] [--repeats 9] [--results DIR]
"""

from __future__ import annotations

import argparse

from usvs.analysis.fused_tick_ab import fused_tick_ab
from usvs.analysis.timing import add_results_option, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per run (> 0)")
    parser.add_argument("--repeats", type=int, default=9, help="runs each way, interleaved (≥ 1)")
    add_results_option(parser)
    args = parser.parse_args()
    if not args.duration > 0.0 or args.repeats < 1:
        parser.error(f"--duration must be > 0 and --repeats ≥ 1 (got {args.duration:g}, {args.repeats})")
    out = fused_tick_ab(args.duration, args.repeats)
    print(f"Default loop, {args.repeats} × {args.duration:g} simulated s each way, interleaved; physics floor "
          f"{out['physics_floor_ms_per_sim_s']:.2f} ms CPU per simulated s")
    print(f"  {'tick':<10}{'best ms/s':>11}{'× floor':>9}{'median ms/s':>13}{'× floor':>9}")
    for way in ("bindings", "fused"):
        r = out[way]
        print(f"  {way:<10}{r['best_ms_per_sim_s']:>11.2f}{r['best_floor_ratio']:>9.2f}"
              f"{r['median_ms_per_sim_s']:>13.2f}{r['median_floor_ratio']:>9.2f}")
    print(f"  gain of the fused tick: {out['gain_best']:.1%} (best), {out['gain_median']:.1%} (median); "
          f"same final states: {out['identical']}; ticks that went fused: {out['fused_tick_share']:.0%}")
    print("wrote", write_results("fused_tick", out, args.results))


if __name__ == "__main__":
    main()
