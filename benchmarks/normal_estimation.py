"""Cost and accuracy of the model-free normal estimator (`usvs.vision.normal_estimation`).

Cost (median over repeats of the mean of many calls, µs): one image frame of the loop, i.e.
`NormalEstimator.observe(contour, twist, dt)` (prepare the new contour, learn from the previous one, the
estimate on the new one), for exact ellipse contours of 110 / 200 / 400 vertices and an egg mesh section;
its stages; and `boundary_interaction` with the estimated normals, for comparison.

Accuracy (ground truth): after a 3–4 s kinematic sequence (varied twist, 25 Hz), the angle between the
estimated and the true normals (median / 95th percentile / max, degrees) and the relative error per
out-of-plane column (vz, ωx, ωy) of `boundary_interaction` with the estimate, rows scaled by
`usvs.vision.features.SCALE`, against central finite differences of the exact features (ellipsoids) or against
`boundary_interaction` with the cut faces' normals (meshes: exact for the mesh). Cases: the paper
ellipsoid on 8 random oblique cuts, exact and with 0.05 mm contour noise; an ellipsoid of the paper's egg
size; the egg mesh; the heart mesh (arc-length bins). The measurements are `usvs.analysis.normals_study`.

Noisy contours (`usvs.analysis.noisy_normals`): the median normal error on an ellipsoid with 0 and 0.3 mm
contour noise under the model's dither, plain vs the robust options (`EstimatedModel`'s NOISY_CONTOUR_OPTIONS
and variants); with --bmode also the closed loop on heart_bmode with the estimated L̂ (status, final / initial
error, median L̂ error vs the exact L, median |k̂ − k|; minutes of wall time), plain and robust on the scene's
seed, then the robust estimator on each of --seeds (status, convergence time, final / initial error: the filtered
one the servo acts on, the last image's as measured, and the true sections' (ground truth); L̂ error).

The machine is shared: compare ratios from one run, not absolute times across runs.

    python benchmarks/normal_estimation.py [--repeats 7] [--results DIR]
        [--bmode [--seeds 1 2 3 4 5] [--no-plain] [--bmode-only]]
"""

from __future__ import annotations

import argparse

import numpy as np

from usvs.analysis.noisy_normals import PLAIN_NOISY, bmode_seeds, bmode_table, noise_table
from usvs.analysis.normals_study import accuracy, timing
from usvs.analysis.timing import add_results_option, print_table, write_results
from usvs.vision.interaction_model import NOISY_CONTOUR_OPTIONS


def print_seed_table(rows: list[dict]) -> None:
    """One line per seed of `bmode_seeds`, and the medians."""
    print("\nheart_bmode, estimated L̂ (robust), λ = 0.07, per seed: e/e0 filtered (the servo's) / measured / true")
    for r in rows:
        t = r["convergence_time_s"]
        true = r["error_ratio_true"]
        print(f"  seed {r['seed']:<3} {r['status']:<10} t_conv {'—' if t is None else f'{t:6.1f} s':>8}  e/e0 "
              f"{r['error_ratio']:.3f} / {r['error_ratio_measured']:.3f} / {'—' if true is None else f'{true:.3f}'}"
              f"  L̂ error (median, t ≥ 5 s) {r['median_interaction_error']:.2f}  |k̂ − k| {r['median_k_error']:.2f}"
              f"  {r['wall_time_s']:.0f} s")
    errors = [r["median_interaction_error"] for r in rows]
    converged = sum(r["status"] == "converged" for r in rows)
    print(f"  converged {converged}/{len(rows)}; L̂ error, median over seeds {float(np.median(errors)):.2f}")


def estimator_tables(repeats: int) -> dict:
    """The estimator alone: its cost per frame, its accuracy on exact sections, on noisy contours."""
    rows = timing(repeats)
    print_table(rows, "normal estimation, per image frame")
    acc = accuracy()
    print("\naccuracy (angle to the true normals in degrees; relative error of the vz, ωx, ωy columns)")
    for name, r in acc.items():
        a, c = r["angle_deg"], r["column_error_vz_wx_wy"]
        print(f"  {name:<56} angle {a['median']:.2f} / {a['p95']:.2f} / {a['max']:.2f}   columns median "
              f"{' '.join(f'{x:.3f}' for x in c['median'])}  max {' '.join(f'{x:.3f}' for x in c['max'])}")
    configs = {"plain": PLAIN_NOISY, "robust (model default)": NOISY_CONTOUR_OPTIONS,
               "robust + outliers": {**NOISY_CONTOUR_OPTIONS, "outlier_sigma": 3.0}}
    noisy = noise_table(configs)
    print("\nnoisy contours, ellipsoid, dither + drift 6 s: median normal error (degrees) per seed")
    for r in noisy:
        print(f"  {r['config']:<24} noise {r['noise_mm']:.1f} mm  {' '.join(f'{a:.2f}' for a in r['median_deg'])}"
              f"  mean {r['mean_deg']:.2f}")
    return {"timing_us": rows, "accuracy": acc, "noisy": noisy}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--bmode", action="store_true", help="also the heart_bmode closed loop (minutes)")
    parser.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3, 4, 5], help="heart_bmode seeds (--bmode)")
    parser.add_argument("--no-plain", action="store_true", help="--bmode: skip the plain-vs-robust table")
    parser.add_argument("--bmode-only", action="store_true", help="--bmode: skip the estimator's own tables")
    add_results_option(parser)
    args = parser.parse_args()
    results = {} if args.bmode and args.bmode_only else estimator_tables(args.repeats)
    if args.bmode and not args.no_plain:
        results["bmode"] = bmode_table()
        print("\nheart_bmode, estimated L̂, λ = 0.07")
        for r in results["bmode"]:
            print(f"  {r['config']:<24} {r['status']:<10} e/e0 {r['error_ratio']:.3f}  L̂ error (median, t ≥ 5 s) "
                  f"{r['median_interaction_error']:.2f}  |k̂ − k| {r['median_k_error']:.2f}")
    if args.bmode and args.seeds:
        results["bmode_seeds"] = seeds = bmode_seeds(seeds=args.seeds)
        print_seed_table(seeds)
    path = write_results("normal_estimation", results, args.results)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
