"""Accuracy of the interaction matrices against the exact one, over the workspace.

Ground truth: central finite differences of the exact ellipse features under the probe twist
(`usvs.analysis.cuts.exact_L`). Measured (`usvs.analysis.interaction_study`), for three ellipsoids (the
paper's (1, 2.5, 4) cm, a near-spheroid (2, 2, 3) cm and the egg estimate (0.56, 0.8, 1.65) cm):

1. the paper's L̂ (eqs 7, 20–23) with the exact model (true semi-axes and pose): relative error per column,
   overall and binned by the plane offset and by the angle between the plane normal and the long axis; the
   ratio paper/exact of the area row for vz, checked against its explanation (a weighted mean of
   |ñ|²·(nx² + ny²) along the contour).
2. the same with the paper's modelling errors (50 % on the semi-axes, 30° on the orientation, 1 cm per
   position axis), and the local stability condition of IBVS (the eigenvalues of L·L̂⁺ have positive real
   parts) for every model.
3. the boundary form with the mesh normals (section of `ellipsoid_mesh`) and with the analytic normals on
   the exact polygon.
4. a few named poses with their per-column errors, to quote.

Relative column error (rows scaled by SCALE so all features weigh alike):
‖(L − L_ref)/SCALE‖_col / ‖L_ref/SCALE‖_col.

    python benchmarks/accuracy.py [--trials 300] [--seed 0] [--no-plot] [--results DIR]

Writes accuracy.json and accuracy.png in the results folder (default benchmarks/results here).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usvs.analysis.accuracy import COLUMNS, OUT_OF_PLANE
from usvs.analysis.interaction_study import (
    OFFSET_EDGES,
    SHAPES,
    measure_poses,
    run_shape,
    settings,
    sphere_ratio_check,
)
from usvs.analysis.timing import add_results_option, results_dir, write_results


def _fmt(x: float | None) -> str:
    if x is None:
        return "      —"
    if x < 5e-4:  # below 0.05 %: show the order of magnitude
        return f"{100 * x:7.0e}"
    return f"{100 * x:7.1f}" if x < 10 else f"{100 * x:7.0f}"


def print_summary(title: str, summary: dict, columns: Sequence[str] = COLUMNS) -> None:
    """Rows median/p90/max, one column per twist component, in %."""
    print(f"  {title}  (relative column error, %)")
    print("    " + f"{'':<8}" + "".join(f"{c:>8}" for c in columns))
    for stat in ("median", "p90", "max"):
        print("    " + f"{stat:<8}" + "".join(f"{_fmt(summary[c][stat]):>8}" for c in columns))


def print_bins(title: str, bins: list[dict], unit: str) -> None:
    print(f"  {title}  (median relative error %, out-of-plane columns)")
    print(f"    {'bin ' + unit:<14}{'n':>5}" + "".join(f"{COLUMNS[k]:>8}" for k in OUT_OF_PLANE))
    for b in bins:
        label = f"{b['lo']:g}–{b['hi']:g}"
        print(f"    {label:<14}{b['count']:>5}" + "".join(f"{_fmt(b[COLUMNS[k]]):>8}" for k in OUT_OF_PLANE))


def report_shape(name: str, r: dict) -> None:
    print(f"\n=== {name}: {r['cuts']} cuts ({r['rejected']} near-circular sections rejected) ===")
    print_summary("1. paper L̂, exact model", r["paper_exact"]["summary"])
    print_bins("   by plane offset d/h", r["paper_exact"]["by_offset"], "d/h")
    print_bins("   by angle normal–long axis", r["paper_exact"]["by_long_axis_angle_deg"], "deg")
    f = r["area_factor"]
    print(f"  1b. area row, ȧ per vz, ratio paper/exact ({f['meaningful_cuts']} cuts without cancellation):"
          f" median {f['ratio_median']:.2f}, p10–p90 {f['ratio_p10']:.2f}–{f['ratio_p90']:.2f},"
          f" range {f['ratio_min']:.2f}–{f['ratio_max']:.2f}")
    print(f"      g = |ñ|²(nx²+ny²) along a contour: median range {f['g_range_median'][0]:.2f}–"
          f"{f['g_range_median'][1]:.2f}, extreme {f['g_range_extreme'][0]:.3f}–{f['g_range_extreme'][1]:.2f}")
    print(f"      check paper ȧ_vz = −∮|ñ|²nzρ ds: {f['max_check_paper_equals_g_weighted_exact_speed']:.1e};"
          f" exact ȧ_vz = −∮nz/ρ ds: {f['max_check_exact_equals_minus_nz_over_rho']:.1e};"
          f" ratio vs k-weighted mean of g: {f['max_ratio_vs_prediction_rel']:.1e} (max rel)")
    print("      by offset: " + ", ".join(
        f"{b['lo']:g}–{b['hi']:g}: {b['median_ratio']:.2f} (n={b['count']})" for b in f["by_offset"] if b["count"]))
    for kind, s in r["model_errors"]["errors"].items():
        print_summary(f"2. paper L̂, {kind}", s, [COLUMNS[k] for k in OUT_OF_PLANE])
    print("  2b. local stability over the cuts: Re eig(L·L̂⁺) > 0 (stable), sym. part PD in SCALE units (monotone)")
    print(f"    {'model':<34}{'stable':>8}{'monotone':>10}{'med min Re':>12}{'p10 min Re':>12}")
    stab = dict(r["model_errors"]["stability"])
    for key, b in r["boundary"].items():
        if "stability" in b:
            stab[f"boundary, {key}"] = b["stability"]
    for kind, s in stab.items():
        print(f"    {kind:<34}{100 * s['stable_fraction']:>7.1f}%{100 * s['monotone_fraction']:>9.1f}%"
              f"{s['median_min_real_eig']:>12.3f}{s['p10_min_real_eig']:>12.3f}")
    for key, b in r["boundary"].items():
        print_summary(f"3. boundary form, {key}, vs exact L", b["vs_exact"])
        if "vs_mesh_finite_differences" in b:
            print_bins("   by plane offset d/h", b["vs_exact_by_offset"], "d/h")
            print_summary(f"   same vs finite differences of the mesh section ({b['cuts']} cuts)",
                          b["vs_mesh_finite_differences"])
            print_summary("   paper L̂ (exact model) on the mesh contour, vs exact L",
                          b["paper_on_mesh_contour_vs_exact"], [COLUMNS[k] for k in OUT_OF_PLANE])


def report_poses(poses: dict) -> None:
    print("\n=== 4. named poses, paper ellipsoid: relative column error % (vx vy vz wx wy wz) ===")
    for name, p in poses.items():
        print(f"  {name}: normal_o {p['normal_o']}, d/h {p['offset']:.2f}, {p['long_axis_angle_deg']:.0f}° to"
              f" long axis, section {p['section_semi_axes_cm']} cm, ȧ_vz ratio"
              f" {p['area_vz_ratio_paper_over_exact']:.2f}")
        for model in ("paper_exact", "paper_fixed_error", "boundary_mesh"):
            print(f"    {model:<20}" + "".join(f"{_fmt(v):>8}" for v in p[model])
                  + f"   min Re eig {p['min_real_eig'][model]:.3f}")


def plot(results: dict, path: Path) -> None:
    """Paper-vs-exact error per out-of-plane column against the plane offset: exact model (top row),
    all three modelling errors (bottom row), one panel per shape, with bin medians."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = list(results)
    fig, axs = plt.subplots(2, len(shapes), figsize=(5 * len(shapes), 8), sharex=True, sharey="row")
    colors = {"vz": "tab:blue", "wx": "tab:orange", "wy": "tab:green"}
    centers = 0.5 * (OFFSET_EDGES[:-1] + OFFSET_EDGES[1:])
    for j, name in enumerate(shapes):
        r = results[name]
        off = np.array(r["paper_exact"]["samples"]["offset"])
        rows = (("exact model", np.array(r["paper_exact"]["samples"]["errors"])),
                ("50 % axes, 30°, 1 cm/axis", np.array(r["model_errors"]["errors_samples_all_three"])))
        for i, (label, err) in enumerate(rows):
            ax = axs[i, j]
            for k in OUT_OF_PLANE:
                c = COLUMNS[k]
                ax.scatter(off, 100 * err[:, k], s=6, alpha=0.35, color=colors[c])
                med = [np.median(err[(off >= lo) & (off <= hi), k]) if np.any((off >= lo) & (off <= hi))
                       else np.nan for lo, hi in zip(OFFSET_EDGES[:-1], OFFSET_EDGES[1:], strict=True)]
                ax.plot(centers, 100 * np.array(med), "-o", color=colors[c], label=f"{c} (bin median)")
            ax.axhline(100.0, color="k", lw=0.8, ls="--")
            ax.set_yscale("log")
            ax.set_title(f"{name}\npaper L̂, {label}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            if j == 0:
                ax.set_ylabel("relative column error vs exact L (%)")
            if i == 1:
                ax.set_xlabel("plane offset from centre / largest offset (d/h)")
    axs[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=300, help="random cuts per shape (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")
    add_results_option(parser)
    args = parser.parse_args(argv)
    if args.trials < 10:
        parser.error("--trials must be at least 10")
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    results = {name: run_shape(axes, args.trials, rng) for name, axes in SHAPES.items()}
    for name, r in results.items():
        report_shape(name, r)
    sphere = sphere_ratio_check(rng)
    dev = sphere["max_abs_deviation_from_1_minus_offset_sq"]
    print(f"\n  sphere check, ȧ_vz ratio = 1 − (d/R)²: max deviation {dev:.1e} over {sphere['cuts']} cuts")
    poses = measure_poses(SHAPES["paper ellipsoid (1, 2.5, 4) cm"])
    report_poses(poses)
    payload = {"settings": settings(args.trials, args.seed), "shapes": results, "sphere_check": sphere,
               "named_poses": poses, "elapsed_s": time.perf_counter() - t0}
    print("\nwrote", write_results("accuracy", payload, args.results))
    if not args.no_plot:
        png = results_dir(args.results) / "accuracy.png"
        plot(results, png)
        print("wrote", png)
    print(f"elapsed {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
