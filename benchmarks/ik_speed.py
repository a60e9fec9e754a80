"""Robot side of the loop: one differential IK step, one physics step, one control tick, and where the
IK time goes; plus a reachability sweep of the organ region. Budget: the loop must run ≥ 100× real time
at 25 Hz images / 250 Hz IK / 2 ms physics, i.e. one simulated second (250 ticks of IK + 2 physics steps,
25 images) in ≤ 10 ms of wall time. The measurements are `usvs.analysis.robot_timing`.

    python benchmarks/ik_speed.py [--results DIR]
"""

from __future__ import annotations

import argparse

from usvs.analysis.robot_timing import reachability, timings
from usvs.analysis.timing import add_results_option, print_table, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_results_option(parser)
    args = parser.parse_args()
    rows = timings()
    print_table(rows, "Robot side (goal: IK step well under 0.4 ms; ≥ 100× real time overall)")
    tick_us = rows["control tick (IK, ctrl, 2 mj_step)"]["median_us"]
    realtime = 1e6 / (250 * tick_us)
    print(f"  robot side alone: 250 ticks per simulated second → {realtime:.0f}× real time")
    reach = reachability()
    print("Reachability (rotation scaled by 0.1 m in the Jacobian):")
    for key, value in reach.items():
        print(f"  {key:<40}{value:.4g}")
    results = {**rows, "robot_side_realtime_factor": realtime, "reachability": reach}
    print("wrote", write_results("ik_speed", results, args.results))


if __name__ == "__main__":
    main()
