"""Chattering at saturation, before/after: law pseudo_inverse (the twist scaled to the limits) against
smooth_saturation, from 1–2 cm / 15–20° starts on the kidney, the liver and the heart (paired trials).

    nice python benchmarks/chattering.py --trials 6          (about ten minutes)

Prints one row per organ × L̂ model × law (converged with zero violations / valid runs, runs with a
violation, timeouts, saturated fraction of frames, mean and largest turn of the saturated twist between
images, flips > 90°) and writes chattering.json in the results folder. The study is
`usvs.analysis.chattering_study`.
"""

from __future__ import annotations

import argparse

from usvs.analysis.chattering_study import LAWS, MODELS, ORGANS, compare_laws, law_rows
from usvs.analysis.timing import add_results_option, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=6, help="starts per organ (each run by every model and law)")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run")
    parser.add_argument("--organs", nargs="+", default=list(ORGANS), choices=list(ORGANS))
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--seed", type=int, default=0)
    add_results_option(parser)
    args = parser.parse_args()
    records = compare_laws(args.organs, args.models, LAWS, args.trials, args.duration, args.seed)
    rows = law_rows(records)
    print("| organ | L̂ | law | converged, 0 violations | with violations | timeouts | saturated frames | "
          "chattering (mean turn) | largest turn | flips > 90° |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['organ']} | {r['model']} | {r['law']} | {r['clean']}/{r['valid']} | {r['with_violations']} | "
              f"{r['timeouts']} | {r['saturated_fraction'] * 100:.0f} % | {r['chattering_deg']:.1f}° | "
              f"{r['turn_max_deg']:.0f}° | {r['flips']} |")
    config = {"trials": args.trials, "duration_s": args.duration, "seed": args.seed, "organs": args.organs,
              "models": args.models, "offsets": "1-2 cm, 15-20 degrees"}
    print("wrote", write_results("chattering", {"config": config, "rows": rows, "trials": records}, args.results))


if __name__ == "__main__":
    main()
