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

The machine is shared: compare ratios from one run, not absolute times across runs.

    python benchmarks/normal_estimation.py [--repeats 7] [--results DIR]
"""

from __future__ import annotations

import argparse

from usvs.analysis.normals_study import accuracy, timing
from usvs.analysis.timing import add_results_option, print_table, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    add_results_option(parser)
    args = parser.parse_args()
    rows = timing(args.repeats)
    print_table(rows, "normal estimation, per image frame")
    acc = accuracy()
    print("\naccuracy (angle to the true normals in degrees; relative error of the vz, ωx, ωy columns)")
    for name, r in acc.items():
        a, c = r["angle_deg"], r["column_error_vz_wx_wy"]
        print(f"  {name:<56} angle {a['median']:.2f} / {a['p95']:.2f} / {a['max']:.2f}   columns median "
              f"{' '.join(f'{x:.3f}' for x in c['median'])}  max {' '.join(f'{x:.3f}' for x in c['max'])}")
    path = write_results("normal_estimation", {"timing_us": rows, "accuracy": acc}, args.results)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
