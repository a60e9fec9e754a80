"""The CT-like shipped organs (usvs/models/make_kidney.py, make_liver.py): reproducible, closed, sized like real
segmentations, with the voxel staircase, concavities and no mirror plane."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from usvs.analysis.cuts import random_cut
from usvs.geometry import inverse, make_pose
from usvs.imaging.organs import ellipsoid_mesh, half_extents, heart_mesh
from usvs.imaging.poses import principal_frame
from usvs.imaging.section import section, section_loops
from usvs.imaging.tracking import overlap_areas
from usvs.models import make_kidney, make_liver
from usvs.models.voxel_organ import export_organ
from usvs.resources import MODELS_DIR
from usvs.vision.features6 import features6
from usvs.vision.moments import polygon_moments

#: file name → voxel pitch (3,) m
ORGANS = {**make_kidney.PITCHES_M, **make_liver.PITCHES_M}
FOV_M = 0.12  # the default 12 × 12 cm image


def load(name: str) -> trimesh.Trimesh:
    return trimesh.load(MODELS_DIR / f"{name}.ply", force="mesh")


def canonical(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices sorted, faces in those indices, each rotated to start at its lowest index, sorted): equal for
    two meshes with the same vertices and oriented faces in any order."""
    v = np.asarray(mesh.vertices)
    order = np.lexsort(v.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    f = rank[np.asarray(mesh.faces)]
    f = np.array([np.roll(face, -int(np.argmin(face))) for face in f])
    return v[order], f[np.lexsort(f.T[::-1])]


@pytest.fixture(scope="module", params=sorted(ORGANS))
def organ(request) -> tuple[str, trimesh.Trimesh]:
    return request.param, load(request.param)


@pytest.mark.skipif(importlib.util.find_spec("skimage") is None, reason="needs scikit-image (extra: anatomy)")
@pytest.mark.parametrize("module, field", [(make_kidney, "kidney_field"), (make_liver, "liver_field")],
                         ids=["kidney", "liver"])
def test_generators_reproduce_the_committed_meshes(module, field, tmp_path):
    paths = export_organ(getattr(module, field)(), module.HALF_SIZE_M, module.PITCHES_M, tmp_path)
    assert len(paths) == 2
    for path in paths:
        generated, committed = canonical(trimesh.load(path, force="mesh")), canonical(load(path.stem))
        np.testing.assert_array_equal(generated[0], committed[0], err_msg=path.name)
        np.testing.assert_array_equal(generated[1], committed[1], err_msg=path.name)


def test_closed_outward_genus_zero_and_small(organ):
    name, mesh = organ
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.euler_number == 2  # one piece, no tunnel
    faces = len(mesh.faces)
    assert faces <= 3000 if name.endswith("_tiny") else 5000 <= faces <= 80000
    assert (MODELS_DIR / f"{name}.ply").stat().st_size <= 2_000_000


def test_sizes_in_metres():
    kidney, liver = load("kidney"), load("liver")
    np.testing.assert_allclose(np.sort(kidney.extents), [0.05, 0.06, 0.11], atol=0.006)  # ~11 × 6 × 5 cm
    assert 100e-6 < kidney.volume < 250e-6  # 100–250 cm³
    assert 0.08 <= liver.extents.max() <= 0.12 - 0.01  # sections fit the 12 cm image with margins
    for name in ("kidney", "liver"):
        np.testing.assert_allclose(load(f"{name}_tiny").extents, load(name).extents, atol=0.01)
        assert np.all(np.abs(load(name).bounds.mean(axis=0)) < 0.01)  # {o} near the organ's centre


def test_voxel_staircase_in_the_vertex_coordinates(organ):
    name, mesh = organ
    half = 0.5 * np.asarray(ORGANS[name])
    steps = np.asarray(mesh.vertices) / half
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # every vertex on the half-pitch lattice
    assert len(np.unique(np.round(mesh.face_normals, 6), axis=0)) < 300  # terraces: few face orientations
    assert len(np.unique(np.round(heart_mesh().face_normals, 6), axis=0)) > 3000  # a smooth mesh: all distinct


def mirror_differences(mesh: trimesh.Trimesh, n_slices: int = 25) -> np.ndarray:
    """(3,) relative volume of the symmetric difference of the mesh and its reflection in each principal plane
    through the centre of volume (a mirror plane of a solid is one of these: it preserves the inertia), by
    slices across the plane: 1 − Σ area(A ∩ B) / Σ area(A ∪ B) over the slices (rasterised, `overlap_areas`)."""
    centre, axes = principal_frame(mesh)
    out = []
    for k in range(3):
        n = axes[:, k]
        reflection = np.eye(4)
        reflection[:3, :3] -= 2.0 * np.outer(n, n)
        reflection[:3, 3] = 2.0 * (centre @ n) * n
        mirrored = mesh.copy()
        mirrored.apply_transform(reflection)
        R = np.roll(axes, -(k + 1), axis=1)  # a rotation whose z axis lies in the mirror plane
        span = np.ptp(np.asarray(mesh.vertices) @ R[:, 2])
        inter = union = 0.0
        for t in np.linspace(-0.4, 0.4, n_slices) * span:
            sMo = inverse(make_pose(R, centre + t * R[:, 2]))
            a, b = ([s.contour for s in section_loops(m, sMo) if s.area > 0] for m in (mesh, mirrored))
            i, area_a, area_b = overlap_areas(a, b)
            inter, union = inter + i.sum(), union + area_a.sum() + area_b.sum() - i.sum()
        out.append(1.0 - inter / union)
    return np.array(out)


def test_no_mirror_plane(organ):
    _, mesh = organ
    assert mirror_differences(mesh).min() > 0.05  # kidney ≥ 0.10, liver ≥ 0.16
    assert mirror_differences(ellipsoid_mesh((0.03, 0.025, 0.05), 8)).max() < 0.01  # a symmetric organ: ≤ 0.003


def chi_of_random_cuts(mesh: trimesh.Trimesh, n: int = 30) -> np.ndarray:
    """|χ| (n,) of the largest loop of random cuts through the central part of the mesh."""
    rng = np.random.default_rng(3)
    ext, centre = half_extents(mesh), mesh.bounds.mean(axis=0)
    values: list[float] = []
    while len(values) < n:
        cut = section(mesh, random_cut(rng, ext, 0.5) @ make_pose(None, -centre))
        if cut is not None and cut.area > 2e-4:
            values.append(abs(features6(polygon_moments(cut.contour, 3))[5]))
    return np.array(values)


@pytest.mark.parametrize("name", ["kidney", "liver"])
def test_chi_does_not_vanish_on_sections(name):
    chi = chi_of_random_cuts(load(name))
    assert np.median(chi) > 1e-6 and np.mean(chi > 1e-8) > 0.9
    assert chi_of_random_cuts(ellipsoid_mesh((0.03, 0.025, 0.05), 8)).max() < 1e-9  # χ ≡ 0 on an ellipsoid


def test_kidney_hilum_concavity():
    kidney = load("kidney")
    assert kidney.volume / kidney.convex_hull.volume < 0.97
    cut = section(kidney, inverse(make_pose(None, (0.0, 0.0, make_kidney.HILUM_CENTRE_M[2]))))
    assert cut.area / ConvexHull(cut.contour).volume < 0.98  # the notch of the hilum


@pytest.mark.parametrize("name", ["liver", "liver_tiny"])
def test_liver_cuts_give_several_loops(name):
    liver = load(name)
    low = [s for s in section_loops(liver, inverse(make_pose(None, (0.0, 0.0, -0.006)))) if s.area > 0]
    assert len(low) >= 2 and min(s.area for s in low[:2]) > 5e-4  # two lobes, each > 5 cm²
    high = section_loops(liver, inverse(make_pose(None, (0.0, 0.0, 0.010))))
    assert len(high) == 1
    rng = np.random.default_rng(4)
    n_outer = [sum(s.area > 1e-4 for s in section_loops(liver, random_cut(rng, half_extents(liver), 0.5)))
               for _ in range(100)]
    assert sum(n >= 2 for n in n_outer) >= 2  # (a convex organ: none)
