"""Median time of one B-scan section per organ mesh, against trimesh's plane-mesh intersection.

For each shipped organ (paper ellipsoid, egg, heart), random oblique image planes through points
inside the organ; times `usvs.imaging.section.section` (ordered loop, normals, largest loop; slicer cached)
and, for reference, `trimesh.intersections.mesh_plane` (unordered segments only) on the same planes.
Also reports the worst area error of the ellipsoid mesh against the exact ellipse.

    python benchmarks/section_speed.py [--planes 300] [--repeats 5]

Prints a table and writes benchmarks/results/section_speed.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose
from usvs.imaging.ellipsoid import exact_section
from usvs.imaging.organs import PAPER_ELLIPSOID_AXES, egg_mesh, ellipsoid_mesh, heart_mesh
from usvs.imaging.section import MeshSlicer, section

OUT = Path(__file__).resolve().parent / "results" / "section_speed.json"


def random_planes(mesh: trimesh.Trimesh, n: int, seed: int) -> list[np.ndarray]:
    """n poses sMo whose image plane passes through a random point of the central box (±30 % extents)."""
    rng = np.random.default_rng(seed)
    poses = []
    for R in Rotation.random(n, random_state=seed).as_matrix():
        p = rng.uniform(-0.3, 0.3, 3) * mesh.extents
        poses.append(make_pose(R, -R @ p))
    return poses


def median_time(fn, poses: list[np.ndarray], repeats: int) -> float:
    """Median over repeats of the mean time per call (s) over the poses."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for sMo in poses:
            fn(sMo)
        runs.append((time.perf_counter() - t0) / len(poses))
    return float(np.median(runs))


def per_call_median(fn, poses: list[np.ndarray]) -> float:
    """Median single-call time (s) over the poses."""
    times = []
    for sMo in poses:
        t0 = time.perf_counter()
        fn(sMo)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def ellipsoid_area_error(n: int, seed: int) -> dict:
    """Worst |area / exact − 1| over n random oblique planes, by lower bound on the section fraction."""
    axes = np.array(PAPER_ELLIPSOID_AXES)
    mesh = ellipsoid_mesh(axes)
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.0, np.sqrt(0.95), n)
    err = np.empty(n)
    for k, R in enumerate(Rotation.random(n, random_state=seed).as_matrix()):
        sMo = make_pose(R, [*rng.uniform(-0.02, 0.02, 2), -d[k] * np.linalg.norm(axes * R[2])])
        err[k] = section(mesh, sMo).area / exact_section(axes, sMo).area - 1.0
    fraction = 1.0 - d**2  # section area / largest parallel section area
    return {
        "faces": len(mesh.faces),
        "planes": n,
        "worst_abs_error_by_min_fraction": {
            f"{f:.2f}": float(np.abs(err[fraction >= f]).max()) for f in (0.5, 0.25, 0.1, 0.05)
        },
        "mean_error": float(err.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planes", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    organs = {
        "ellipsoid": ellipsoid_mesh(PAPER_ELLIPSOID_AXES),
        "egg": egg_mesh(),
        "heart": heart_mesh(),
    }
    rows = []
    for name, mesh in organs.items():
        poses = random_planes(mesh, args.planes, seed=0)
        section(mesh, poses[0])  # build the cached slicer

        def ours(sMo, mesh=mesh):
            return section(mesh, sMo)

        def reference(sMo, mesh=mesh):
            oMs = inverse(sMo)
            return trimesh.intersections.mesh_plane(mesh, plane_normal=oMs[:3, 2], plane_origin=oMs[:3, 3])

        t0 = time.perf_counter()
        MeshSlicer(mesh)
        build = time.perf_counter() - t0
        points = [len(s.contour) for s in map(ours, poses) if s is not None]
        rows.append(
            {
                "organ": name,
                "faces": len(mesh.faces),
                "vertices": len(mesh.vertices),
                "contour_points_median": float(np.median(points)),
                "section_ms_median": 1e3 * per_call_median(ours, poses),
                "section_ms_mean_of_repeats": 1e3 * median_time(ours, poses, args.repeats),
                "trimesh_mesh_plane_ms_median": 1e3 * per_call_median(reference, poses),
                "slicer_build_ms": 1e3 * build,
            }
        )
    accuracy = ellipsoid_area_error(2000, seed=1)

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

    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {
                "planes": args.planes,
                "repeats": args.repeats,
                "python": platform.python_version(),
                "numpy": np.__version__,
                "trimesh": trimesh.__version__,
                "organs": rows,
                "ellipsoid_area_error": accuracy,
            },
            indent=2,
        )
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
