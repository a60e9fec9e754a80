"""Time of one B-scan section per organ mesh (`usvs.imaging.section.section`), against trimesh's
plane-mesh intersection, and the area accuracy of the ellipsoid mesh against the exact ellipse.

Poses sMo (4, 4): the organ in the probe frame {s} (image plane z = 0); lengths in metres, times as named.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.analysis.timing import median_time
from usvs.geometry import inverse, make_pose
from usvs.imaging.ellipsoid import exact_section
from usvs.imaging.organs import PAPER_ELLIPSOID_AXES, egg_mesh, ellipsoid_mesh, heart_mesh
from usvs.imaging.section import MeshSlicer, section


def shipped_organs() -> dict[str, trimesh.Trimesh]:
    """The organ meshes measured: the paper ellipsoid, the egg and the heart."""
    return {"ellipsoid": ellipsoid_mesh(PAPER_ELLIPSOID_AXES), "egg": egg_mesh(), "heart": heart_mesh()}


def random_planes(mesh: trimesh.Trimesh, n: int, seed: int) -> list[np.ndarray]:
    """n poses sMo whose image plane passes through a random point of the central box (±30 % extents)."""
    rng = np.random.default_rng(seed)
    poses = []
    for R in Rotation.random(n, random_state=seed).as_matrix():
        p = rng.uniform(-0.3, 0.3, 3) * mesh.extents
        poses.append(make_pose(R, -R @ p))
    return poses


def per_call_median(fn: Callable[[np.ndarray], object], poses: list[np.ndarray]) -> float:
    """Median single-call time (s) over the poses."""
    times = []
    for sMo in poses:
        t0 = time.perf_counter()
        fn(sMo)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def mean_of_repeats(fn: Callable[[np.ndarray], object], poses: list[np.ndarray], repeats: int) -> float:
    """Median over `repeats` of the mean time per call (s) over the poses (`median_time`)."""
    return median_time(lambda: [fn(sMo) for sMo in poses], repeats=repeats, number=1)["median_us"] * 1e-6 / len(poses)


def organ_row(name: str, mesh: trimesh.Trimesh, planes: int, repeats: int) -> dict:
    """Timings (ms) of `section` and of `trimesh.intersections.mesh_plane` on `planes` random planes, the
    slicer's build time and the median contour size."""
    poses = random_planes(mesh, planes, seed=0)
    section(mesh, poses[0])  # build the cached slicer

    def ours(sMo: np.ndarray):
        return section(mesh, sMo)

    def reference(sMo: np.ndarray):
        oMs = inverse(sMo)
        return trimesh.intersections.mesh_plane(mesh, plane_normal=oMs[:3, 2], plane_origin=oMs[:3, 3])

    t0 = time.perf_counter()
    MeshSlicer(mesh)
    build = time.perf_counter() - t0
    points = [len(s.contour) for s in map(ours, poses) if s is not None]
    return {
        "organ": name,
        "faces": len(mesh.faces),
        "vertices": len(mesh.vertices),
        "contour_points_median": float(np.median(points)),
        "section_ms_median": 1e3 * per_call_median(ours, poses),
        "section_ms_mean_of_repeats": 1e3 * mean_of_repeats(ours, poses, repeats),
        "trimesh_mesh_plane_ms_median": 1e3 * per_call_median(reference, poses),
        "slicer_build_ms": 1e3 * build,
    }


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
