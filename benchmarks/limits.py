"""Motion limits: the largest measured probe and joint speeds of every shipped scene, the singular starts
and a gain sweep, each against its limit.

    python benchmarks/limits.py [--duration S] [--only SCENE ...] [--results DIR]    (--duration 0: full runs)

Prints one row per run (probe linear and angular speed, joint speed, each as maximum/limit; limit
violations; status) and writes limits.json in the results folder (default benchmarks/results here).
The rows are `usvs.analysis.limits.measure_all`.
"""

from __future__ import annotations

import argparse

from usvs.analysis.limits import measure_all, print_rows
from usvs.analysis.timing import add_results_option, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=2.0,
                        help="simulated seconds of each shipped scene (0: the scene's own duration)")
    parser.add_argument("--only", nargs="*", default=None, help="shipped scene names (default: all)")
    add_results_option(parser)
    args = parser.parse_args()
    rows = measure_all(args.duration or None, args.only)
    print_rows(rows)
    print("wrote", write_results("limits", {"duration_s": args.duration, "runs": rows}, args.results))


if __name__ == "__main__":
    main()
