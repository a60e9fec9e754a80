"""Choosing a sixth feature: conditioning of the 6×6 L̂ and convergence domain of the 6-feature servo.

The five features s = (xg, yg, α, l1, a) leave one direction of probe motion unobservable (docs/design.md).
A sixth feature s6 that is invariant to in-plane motion keeps the in-plane block of eq 9 decoupled, so the
6×6 L̂ is invertible iff the out-of-plane 3×3 block of (l1, a, s6) is. Candidates
(`usvs.analysis.sixth_feature`): in-plane-invariant functions of the central moments of order 3 and 4
(Hu/Flusser invariants, principal-frame skewness products, phases, fourth-order ones), all unaffected by
the α → α + π ambiguity.

1. Conditioning (`usvs.analysis.conditioning`) over random oblique cuts of
   - "heart": the shipped `usvs/models/heart.ply` (geodesic frequency 14, 3920 faces),
   - "heart ref": the same surface at frequency 42 (`usvs/models/make_heart.py`), the reference shape,
   - "egg": the shipped `usvs.imaging.organs.egg_mesh()` (frequency 10, 2000 faces),
   - "egg ref": the analytic egg surface (no facets): contour by ray bisection, analytic normals.
   Reported per shape: median cond of diag(1/SCALE6)·L (rows scaled, as `usvs.vision.servo` does) and
   the fraction of cuts above 1e4 ("near-singular"); the same with the columns also scaled to
   (1 mm, 1 mm, 1 mm, 1°, 1°, 1°) (threshold 1e3); and the facet error: the median relative change of the
   s6 row from the shipped mesh to the reference shape on the same cut (how much of the row is faceting, a
   proxy for contour-noise sensitivity).
2. Convergence domain of the kinematic servo (`usvs.analysis.basin`, no robot): sMo ← exp(−v·dt)·sMo with
   v from `usvs.vision.servo.control_twist`, L̂ the mean of the current and desired exact L, from random
   offsets of (5 mm, 10°) around random targets of the shipped meshes; outcomes: probe pose reached
   (1 mm, 1°), image only (the features reached at another pose), stuck, section lost; for the 5-feature
   law, the shipped feature (`usvs.vision.features6`, analytic) and a few candidates.

3. On organs with no mirror plane (`--organs kidney liver`, the CT-like meshes; `usvs.analysis.organ_conditioning`):
   per candidate, the unit refitted on those organs and the median / p90 / fraction > 1e3 of the row- and
   column-scaled cond of the 6×6 L on random cuts; the shipped χ with its own unit beside.

    python benchmarks/features6.py [--cuts 400] [--targets 12] [--offsets 5] [--organs kidney liver] [--seed 0]
                                   [--results DIR]

Writes features6.json in the results folder. About 6 min on one core with the defaults (--targets 0: 15 s).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from usvs.analysis.basin import OFFSET_DEG, OFFSET_M, SERVO, basin, basin_models
from usvs.analysis.conditioning import (
    NEAR_SINGULAR_ROWS,
    NEAR_SINGULAR_ROWS_COLUMNS,
    chosen_check,
    collect,
    five_feature_conditions,
    study,
)
from usvs.analysis.egg_surface import EXACT_EGG_POINTS
from usvs.analysis.organ_conditioning import organ_conditioning
from usvs.analysis.sixth_feature import ORDER
from usvs.analysis.timing import add_results_option, write_results
from usvs.vision.features import SCALE
from usvs.vision.features6 import SCALE6


def print_basin(results: dict[str, dict]) -> None:
    print(f"\nkinematic servo from ({OFFSET_M * 1e3:g} mm, {OFFSET_DEG:g}°) offsets, L̂ = mean of current and desired:"
          " final probe pose within 1 mm and 1° / image only / stuck / lost (median final pose error)")
    for kind, per_model in results.items():
        for name, r in per_model.items():
            print(f"  {kind:<6}{name:<22}{r['pose']:>4} /{r['image only']:>4} /{r['stuck']:>4} /{r['lost']:>4}"
                  f"  of {r['runs']:>3}   ({r['median_pose_error_mm']:.3g} mm, {r['median_pose_error_deg']:.3g}°)")


def print_table(results: dict, kinds: Sequence[str]) -> None:
    labels = [lab for k in kinds for lab in (k, f"{k} ref")]
    print("cond(diag(1/SCALE6)·L), rows scaled: median / fraction > 1e4  |  rows and columns (mm, deg) scaled:"
          " median / fraction > 1e3;  facet: median relative row change shipped mesh → reference shape")
    head = f"{'candidate':<16}{'unit':>9} " + "".join(f"{lab:>27}" for lab in labels)
    head += "".join(f"{k + ' facet':>12}" for k in kinds)
    print(head)
    for name, e in results.items():
        line = f"{name:<16}{e['unit']:9.2e} "
        for lab in labels:
            s = e[lab]
            line += (f"  {s['median_rows']:8.3g} {s['near_singular_rows']:4.2f} |"
                     f"{s['median_rows_columns']:6.3g} {s['near_singular_rows_columns']:4.2f}")
        line += "".join(f"{e[f'{k} facet_error']:12.3f}" for k in kinds)
        print(line)


def print_chosen(chosen: dict[str, dict[str, float]]) -> None:
    print(f"\nshipped feature (usvs.vision.features6, SCALE6[5] = {SCALE6[5]:g}):")
    for label, s in chosen.items():
        print(f"  {label:<10} rows: median {s['median_rows']:.3g}, p90 {s['p90_rows']:.3g}, "
              f"> 1e4: {s['near_singular_rows']:.2f} | rows+columns: median {s['median_rows_columns']:.3g}, "
              f"> 1e3: {s['near_singular_rows_columns']:.2f}")


def print_organs(results: dict, kinds: Sequence[str]) -> None:
    print("\norgans with no mirror plane: cond(diag(1/scale)·L·diag(1 mm, 1°)) median / p90 / fraction > 1e3,"
          " unit refitted on these organs")
    print(f"{'candidate':<20}{'unit':>10}" + "".join(f"{k:>28}" for k in kinds))
    for name, e in results.items():
        print(f"{name:<20}{e['unit']:10.2e}" + "".join(
            f"{e[k]['median']:>10.3g}{e[k]['p90']:>11.3g}{e[k]['near_singular']:>7.2f}" for k in kinds))


def settings(args: argparse.Namespace) -> dict:
    return {"cuts": args.cuts, "seed": args.seed, "order": ORDER, "scale5": SCALE.tolist(),
            "near_singular_rows": NEAR_SINGULAR_ROWS, "near_singular_rows_columns": NEAR_SINGULAR_ROWS_COLUMNS,
            "exact_egg_points": EXACT_EGG_POINTS, "targets": args.targets, "offsets": args.offsets,
            "offset_m": OFFSET_M, "offset_deg": OFFSET_DEG,
            "servo": {"gain": SERVO.law.gain, "inverse": SERVO.law.inverse, "dt": SERVO.dt_s, "steps": SERVO.steps,
                      "estimate_at": "mean"}}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cuts", type=int, default=400, help="random cuts per organ (default 400)")
    parser.add_argument("--targets", type=int, default=12, help="servo targets per organ (default 12; 0: skip)")
    parser.add_argument("--offsets", type=int, default=5, help="initial offsets per target (default 5)")
    parser.add_argument("--organs", nargs="*", default=[], help="organ kinds for part 3 (e.g. kidney liver)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_results_option(parser)
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    kinds = ("heart", "egg")
    data = {kind: collect(kind, args.cuts, rng) for kind in kinds}
    results = study(data)
    print_table(results, kinds)
    five = five_feature_conditions(data)
    print("\n5-feature L (5×6, rows scaled) median cond: " + ", ".join(f"{k} {v:.3g}" for k, v in five.items()))
    chosen = chosen_check(data)
    print_chosen(chosen)
    basins = {}
    if args.targets > 0:
        models, scales = basin_models({name: entry["unit"] for name, entry in results.items()})
        basins = {kind: basin(kind, models, scales, args.targets, args.offsets, args.seed + 1) for kind in kinds}
        print_basin(basins)
    organs = {}
    if args.organs:
        organs = organ_conditioning(tuple(args.organs), min(args.cuts, 150), args.seed)
        print_organs(organs, args.organs)
    elapsed = time.perf_counter() - t0
    payload = {"settings": settings(args), "candidates": results, "five_feature_median_cond": five,
               "shipped_feature": chosen, "shipped_scale6": SCALE6.tolist(), "basin": basins,
               "organs": organs, "elapsed_s": elapsed}
    print("\nwrote", write_results("features6", payload, args.results))
    print(f"elapsed {elapsed:.1f} s")


if __name__ == "__main__":
    main()
