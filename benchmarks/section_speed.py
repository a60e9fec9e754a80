"""Median time of one B-scan section per organ mesh, against trimesh's plane-mesh intersection.

For each shipped organ (paper ellipsoid, egg, heart), random oblique image planes through points
inside the organ; times `usvs.imaging.section.section` (ordered loop, normals, largest loop; slicer cached)
and, for reference, `trimesh.intersections.mesh_plane` (unordered segments only) on the same planes.
Also reports the worst area error of the ellipsoid mesh against the exact ellipse
(`usvs.analysis.section_timing`).

    python benchmarks/section_speed.py [--planes 300] [--repeats 5] [--results DIR]

Prints a table and writes section_speed.json in the results folder.
"""

from __future__ import annotations

import argparse

import numpy as np
import trimesh

from usvs.analysis.section_timing import ellipsoid_area_error, organ_row, shipped_organs
from usvs.analysis.timing import add_results_option, write_results


def print_rows(rows: list[dict], accuracy: dict) -> None:
    print(f"{'organ':<10} {'faces':>6} {'points':>7} {'section ms':>11} {'(mean)':>8} {'mesh_plane ms':>14}")
    for r in rows:
        print(
            f"{r['organ']:<10} {r['faces']:>6} {r['contour_points_median']:>7.0f} {r['section_ms_median']:>11.3f}"
            f" {r['section_ms_mean_of_repeats']:>8.3f} {r['trimesh_mesh_plane_ms_median']:>14.3f}"
        )
    print(f"ellipsoid mesh ({accuracy['faces']} faces), worst |area error| over {accuracy['planes']} planes:")
    for f, e in accuracy["worst_abs_error_by_min_fraction"].items():
        print(f"  sections >= {float(f):.0%} of the largest parallel one: {100 * e:.3f} %")
    print(f"  mean error {100 * accuracy['mean_error']:+.4f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planes", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    add_results_option(parser)
    args = parser.parse_args()
    rows = [organ_row(name, mesh, args.planes, args.repeats) for name, mesh in shipped_organs().items()]
    accuracy = ellipsoid_area_error(2000, seed=1)
    print_rows(rows, accuracy)
    path = write_results("section_speed", {"planes": args.planes, "repeats": args.repeats, "numpy": np.__version__,
                                           "trimesh": trimesh.__version__, "organs": rows,
                                           "ellipsoid_area_error": accuracy}, args.results)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
