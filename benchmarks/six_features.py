"""Six features with the estimated L̂ on the CT-like organs: is the desired probe *pose* reached?

For each scene (default the shipped kidney_six and liver_six: six features, L̂ from the normals learnt online, at
the current image), N paired random starts exactly 5 mm / 10° from the desired pose (random direction, random
axis), each run in the full simulator for each variant (`usvs.analysis.pose_trials.DEFAULT_VARIANTS`: six features
estimated, six exact, five estimated). Per scene and variant: valid trials, pose reached (≤ 1 mm and ≤ 1° of the
desired pose with no limit violation), converged, runs with a violation, median / largest final pose error.

    python benchmarks/six_features.py [--scenes kidney_six liver_six] [--trials 20] [--variants NAME ...]
                                      [--seed 0] [--results DIR]

Writes six_features.json (every trial's record) in the results folder. A run takes seconds (about 10 min in
all with the defaults on one core).
"""

from __future__ import annotations

import argparse

from usvs.analysis.pose_trials import DEFAULT_VARIANTS, PoseTrialConfig, pose_trials
from usvs.analysis.timing import add_results_option, write_results


def print_table(results: dict, config: PoseTrialConfig) -> None:
    print(f"\nfrom {config.offset_m * 1e3:g} mm / {config.offset_deg:g}° starts: pose reached = within "
          f"{config.position_tol_m * 1e3:g} mm and {config.angle_tol_deg:g}° with no limit violation")
    print(f"  {'scene':<14}{'variant':<16}{'valid':>6}{'reached':>9}{'rate':>7}{'conv':>6}{'viol':>6}"
          f"{'med mm':>9}{'max mm':>9}{'med °':>8}{'max °':>8}")
    for scene, per_variant in results.items():
        for variant, r in per_variant.items():
            s = r["summary"]
            print(f"  {scene:<14}{variant:<16}{s['valid']:>6}{s['pose_reached']:>9}{s['pose_reached_rate']:>7.0%}"
                  f"{s['converged']:>6}{s['with_violations']:>6}{s['final_position_mm_median']:>9.3f}"
                  f"{s['final_position_mm_max']:>9.2f}{s['final_angle_deg_median']:>8.3f}{s['final_angle_deg_max']:>8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["kidney_six", "liver_six"])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(DEFAULT_VARIANTS))
    parser.add_argument("--seed", type=int, default=0)
    add_results_option(parser)
    args = parser.parse_args()
    config = PoseTrialConfig(trials=args.trials, seed=args.seed,
                             variants={name: DEFAULT_VARIANTS[name] for name in args.variants})

    def progress(scene: str, variant: str, index: int, record: dict) -> None:
        if record["valid"]:
            print(f"  {scene} {variant} #{index}: {record['status']}, {record['final_position_mm']:.3f} mm "
                  f"{record['final_angle_deg']:.3f}°, {record['violations']} violations", flush=True)
        else:
            print(f"  {scene} {variant} #{index}: invalid ({record['reason']})", flush=True)

    results = pose_trials(args.scenes, config, progress)
    print_table(results, config)
    path = write_results("six_features", {"config": {"trials": args.trials, "seed": args.seed,
                                                     "offset_m": config.offset_m, "offset_deg": config.offset_deg,
                                                     "variants": config.variants},
                                          "scenes": results}, args.results)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
