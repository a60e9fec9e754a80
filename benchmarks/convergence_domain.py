"""Convergence domain on the CT-like organs: five vs six features, exact vs estimated L̂, paired trials.

    nice python benchmarks/convergence_domain.py --trials 20 --figure-trials 5     (about 15 minutes)
    python benchmarks/convergence_domain.py --trials 2 --figure-trials 0           (a quick look)
    python benchmarks/convergence_domain.py --replot benchmarks/results/convergence_domain.json   (figure only)

Prints the must-show table (per CT-like organ at 5 mm / 10° starts: five features converged with zero
violations, six features within 1 mm / 1° of the desired pose, successes/valid trials) and the rates at
every level; writes convergence_domain.json in the results folder and the figure (default
docs/convergence_domain.png). The study is `usvs.analysis.domain`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from usvs.analysis.domain import (
    CELL_LABELS,
    LEVELS,
    MUST_SHOW,
    domain_table,
    must_show_table,
    plot_domain,
    run_domain,
)
from usvs.analysis.timing import add_results_option, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per organ x cell at the must-show level")
    parser.add_argument("--figure-trials", type=int, default=10, help="trials per cell at the other levels (0: none)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figure", default="docs/convergence_domain.png")
    parser.add_argument("--replot", metavar="JSON", help="redraw the figure and tables from a results file, no runs")
    add_results_option(parser)
    args = parser.parse_args()
    if args.replot:
        results = json.loads(Path(args.replot).read_text())["results"]
        records = results["trials"]
        levels = [lv for lv in LEVELS if lv.label in results["config"]["levels"]]
        print(must_show_table(records))
        plot_domain(records, args.figure, levels=levels)
        print("wrote", args.figure)
        return
    levels = [lv for lv in LEVELS if lv == MUST_SHOW or args.figure_trials > 0]
    counts = [args.trials if lv == MUST_SHOW else args.figure_trials for lv in levels]

    def progress(r: dict) -> None:
        print(f"  {r['level_position_mm']:g} mm {r['organ']:6s} {r['features']:9s} {r['model']:9s} #{r['trial']:<3d} "
              f"{r['status']:11s} pose {r.get('final_position_error_mm') or float('nan'):6.2f} mm "
              f"{r.get('final_angle_error_deg') or float('nan'):5.2f}° {r['wall_s']:.1f} s", flush=True)

    records = run_domain(levels=levels, trials=counts, duration_s=args.duration, seed=args.seed, progress=progress)
    print(must_show_table(records))
    rows = domain_table(records, levels=levels)
    for row in rows:
        rate = "—" if row["rate"] is None else f"{row['rate'] * 100:5.1f} %"
        print(f"{row['level']:>14s}  {row['organ']:6s}  {CELL_LABELS[(row['features'], row['model'])]:26s} {rate} "
              f"({row['successes']}/{row['valid']}, {row['trials'] - row['valid']} invalid, "
              f"{row['with_violations']} with violations, chattering {row['chattering_deg_mean'] or 0:.1f}°)")
    plot_domain(records, args.figure, levels=levels)
    print("wrote", args.figure)
    config = {"trials": args.trials, "figure_trials": args.figure_trials, "duration_s": args.duration,
              "seed": args.seed, "levels": [lv.label for lv in levels]}
    print("wrote", write_results("convergence_domain", {"config": config, "rows": rows, "trials": records},
                                 args.results))


if __name__ == "__main__":
    main()
