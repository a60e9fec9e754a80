"""Per-frame servo math: polygon moments (order 4, 500 vertices), features, both interaction matrices
and the control law; the rigid-transform helpers of the loop; and the per-physics-step safety check.
Goal (issue 2): the whole per-frame math under 0.2 ms median.

Rows (median over repeats of the mean of many calls, µs; `usvs.analysis.math_timing`):
- per image frame (25 Hz): polygon_moments, features, paper_interaction, boundary_interaction, the control
  law, whole frames (moments → features → error → L̂ → twist) with either L̂; twist_log and inverse (the
  measured twist `usvs.sim.robot.measured_twist`), pose_error;
- per control tick (250 Hz): twist_exp of the held twist;
- per physics step (500 Hz): SafetyMonitor.check (a small world: the arm and an 80-face organ, at the
  home keyframe after a few steps).

The machine is shared: compare ratios from one run, not absolute times across runs.

    python benchmarks/core_math.py [--repeats 7] [--results DIR]
"""

from __future__ import annotations

import argparse

from usvs.analysis.math_timing import FRAME_BUDGET_US, servo_math_rows
from usvs.analysis.timing import add_results_option, print_table, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per row (median reported)")
    add_results_option(parser)
    args = parser.parse_args()
    rows = servo_math_rows(args.repeats)
    print_table(rows, f"Per-frame servo math (goal: whole frame < {FRAME_BUDGET_US:.0f} µs median)")
    for name in ("whole frame, paper L", "whole frame, boundary L"):
        verdict = "meets" if rows[name]["median_us"] < FRAME_BUDGET_US else "MISSES"
        print(f"  {name}: {verdict} the {FRAME_BUDGET_US:.0f} µs goal")
    print("wrote", write_results("core_math", rows, args.results))


if __name__ == "__main__":
    main()
