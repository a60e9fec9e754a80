"""Plane sections of meshes, checked against exact ellipses, analytic normals, trimesh and shapely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose
from usvs.imaging.ellipsoid import exact_section, section_normals
from usvs.imaging.organs import ELLIPSOID_FREQUENCY, PAPER_ELLIPSOID_AXES, egg_mesh, ellipsoid_mesh, heart_mesh
from usvs.imaging.section import (
    MeshSlicer,
    Section,
    SectionError,
    leaves_field_of_view,
    section,
    section_loops,
)

AXES = np.array(PAPER_ELLIPSOID_AXES)
ICOSAHEDRON_EDGE_DEG = 63.43  # angle subtended by an icosahedron edge at the centre


@pytest.fixture(scope="module")
def ellipsoid() -> trimesh.Trimesh:
    return ellipsoid_mesh(AXES)


def oblique_poses(n: int, seed: int, d_max: float = np.sqrt(0.9)) -> list[np.ndarray]:
    """Random sMo cutting the paper ellipsoid at normalised distance ≤ d_max (section ≥ 10 % of max)."""
    rng = np.random.default_rng(seed)
    poses = []
    for R in Rotation.random(n, random_state=seed).as_matrix():
        sMo = make_pose(R, [*rng.uniform(-0.02, 0.02, 2), 0.0])
        sMo[2, 3] = -rng.uniform(0.0, d_max) * np.linalg.norm(AXES * R[2])
        poses.append(sMo)
    return poses


def centroid(contour: np.ndarray) -> np.ndarray:
    x, y = contour[:, 0], contour[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = cross.sum() / 2
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * a)


def angles_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(u * v, axis=1), -1.0, 1.0)))


def segments_of(sections: list[Section]) -> np.ndarray:
    """(M, 2, 2) segments contour[k] → contour[k+1] of every loop."""
    return np.concatenate([np.stack([s.contour, np.roll(s.contour, -1, axis=0)], axis=1) for s in sections])


def trimesh_segments(mesh: trimesh.Trimesh, sMo: np.ndarray) -> np.ndarray:
    """trimesh's (unordered) plane-mesh segments, mapped to (M, 2, 2) in the image plane of {s}."""
    oMs = inverse(sMo)
    seg = trimesh.intersections.mesh_plane(mesh, plane_normal=oMs[:3, 2], plane_origin=oMs[:3, 3])
    seg_s = seg @ sMo[:3, :3].T + sMo[:3, 3]
    assert np.abs(seg_s[..., 2]).max() < 1e-12
    return seg_s[..., :2]


def same_segment_set(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Same unordered segments (either endpoint order), within tol metres."""
    if len(a) != len(b):
        return False
    tree = cKDTree(np.concatenate([b.reshape(len(b), 4), b[:, ::-1].reshape(len(b), 4)]))
    dist, idx = tree.query(a.reshape(len(a), 4))
    return bool(dist.max() < tol and np.unique(idx % len(b)).size == len(b))


def test_ellipsoid_section_matches_exact_ellipse(ellipsoid):
    for sMo in oblique_poses(150, seed=1):
        ell = exact_section(AXES, sMo)
        s = section(ellipsoid, sMo)
        assert s is not None and s.n_loops == 1
        assert s.area == pytest.approx(ell.area, rel=0.005)
        # centroid within 0.6 % of the major semi-axis (the sphere-space bound mapped by the affine map)
        assert np.linalg.norm(centroid(s.contour) - ell.center) < 0.006 * ell.semi_axes[0]


def test_contour_is_ccw_simple_and_normals_point_outward(ellipsoid):
    for sMo in oblique_poses(40, seed=2):
        s = section(ellipsoid, sMo)
        ring = shapely.LinearRing(s.contour)
        assert ring.is_ccw and ring.is_simple and s.area > 0
        assert shapely.Polygon(s.contour).area == pytest.approx(s.area, rel=1e-12)
        # in-plane part of each face normal points to the right of the ccw tangent (outward)
        tangent = np.roll(s.contour, -1, axis=0) - s.contour
        right = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
        assert np.all(np.sum(s.normals[:, :2] * right, axis=1) > 0)
        np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-12)
        # every contour point lies on the mesh surface in the image plane
        oMs = inverse(sMo)
        oP = np.c_[s.contour, np.zeros(len(s.contour))] @ oMs[:3, :3].T + oMs[:3, 3]
        assert np.abs(trimesh.proximity.ProximityQuery(ellipsoid).signed_distance(oP[:5])).max() < 1e-12


def test_normals_match_the_analytic_ellipsoid_gradient(ellipsoid):
    """Face normals vs the normalised gradient (paper eq 16) at the segment midpoints.

    In the unit-sphere space of the affine map (normals ∝ diag(a)·n) a face normal is within the
    face's circumradius angle (about 0.75 of the edge angle, 63.4°/f) of the true normal anywhere on
    that face; mapped to {s} the anisotropy a3/a1 = 4 stretches the worst case, not the average.
    """
    worst_sphere, worst, means = 0.0, 0.0, []
    for sMo in oblique_poses(60, seed=3):
        s = section(ellipsoid, sMo)
        exact = section_normals(AXES, sMo, s.contour)
        ang = angles_deg(s.normals, exact)
        R = sMo[:3, :3]

        def to_sphere(n, R=R):
            q = (n @ R) * AXES
            return q / np.linalg.norm(q, axis=1, keepdims=True)

        worst_sphere = max(worst_sphere, angles_deg(to_sphere(s.normals), to_sphere(exact)).max())
        worst = max(worst, ang.max())
        means.append(ang.mean())
    assert worst_sphere < 0.75 * ICOSAHEDRON_EDGE_DEG / ELLIPSOID_FREQUENCY
    assert worst < 15.0
    assert np.mean(means) < 2.5


@pytest.mark.parametrize("organ", ["ellipsoid", "egg", "heart"])
def test_same_segment_set_as_trimesh(organ):
    mesh = {"ellipsoid": lambda: ellipsoid_mesh(AXES), "egg": egg_mesh, "heart": heart_mesh}[organ]()
    rng = np.random.default_rng(4)
    for R in Rotation.random(15, random_state=5).as_matrix():
        p = rng.uniform(-0.3, 0.3, 3) * mesh.extents
        sMo = make_pose(R, -R @ p)
        ours = segments_of(section_loops(mesh, sMo))
        assert same_segment_set(ours, trimesh_segments(mesh, sMo), tol=1e-12)


@pytest.mark.parametrize("organ", ["egg", "heart"])
def test_egg_and_heart_sections_through_the_centre_are_closed(organ):
    mesh = {"egg": egg_mesh, "heart": heart_mesh}[organ]()
    for R in Rotation.random(20, random_state=6).as_matrix():
        sMo = make_pose(R, [0.0, 0.03, 0.0])  # {o} centre in the image plane, 3 cm deep
        loops = section_loops(mesh, sMo)
        s = section(mesh, sMo)
        assert s is not None and s.area == loops[0].area and s.n_loops == len(loops) >= 1
        assert shapely.LinearRing(s.contour).is_simple and shapely.LinearRing(s.contour).is_ccw
        assert shapely.Polygon(s.contour).contains(shapely.Point(0.0, 0.03))
        # closed: the contour's segments are exactly trimesh's segments, each point used twice
        assert same_segment_set(segments_of(loops), trimesh_segments(mesh, sMo), tol=1e-12)


def lopsided_torus(thick: float = 0.3) -> trimesh.Trimesh:
    """Torus (R = 2 cm, r = 6 mm, axis z) whose tube radius is r·(1 + thick·cos θ) at ring angle θ."""
    torus = trimesh.creation.torus(major_radius=0.02, minor_radius=0.006, major_sections=64, minor_sections=32)
    p = np.array(torus.vertices)
    theta = np.arctan2(p[:, 1], p[:, 0])
    ring = 0.02 * np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    p = ring + (p - ring) * (1.0 + thick * np.cos(theta))[:, None]
    return trimesh.Trimesh(p, torus.faces, process=False)


def test_torus_cut_through_its_axis_gives_two_loops_and_the_larger_one():
    torus = lopsided_torus(0.3)
    # image plane = the plane through the axis at ring angle 7°: {s} x along the ring radius, y along −z
    c, s7 = np.cos(np.radians(7.0)), np.sin(np.radians(7.0))
    sRo = np.array([[c, s7, 0.0], [0.0, 0.0, -1.0], [-s7, c, 0.0]])
    sMo = make_pose(sRo)
    loops = section_loops(torus, sMo)
    assert len(loops) == 2 and all(loop.n_loops == 2 and loop.area > 0 for loop in loops)
    best = section(torus, sMo)
    assert best.area == loops[0].area > loops[1].area
    assert best.contour[:, 0].min() > 0  # the thick side of the tube, at ring angle 7°
    # ground truth: the tube sections are nearly discs of radius r(1 + 0.3 cos θ), θ = 7° and 187°
    r = 0.006 * (1.0 + 0.3 * np.cos(np.radians([7.0, 187.0])))
    np.testing.assert_allclose([loop.area for loop in loops], np.pi * r**2, rtol=0.03)
    # and trimesh's own section, made into polygons by shapely
    oMs = inverse(sMo)
    path = torus.section(plane_origin=oMs[:3, 3], plane_normal=oMs[:3, 2])
    planar, _ = path.to_2D(to_2D=sMo)
    areas = sorted((p.area for p in planar.polygons_full), reverse=True)
    np.testing.assert_allclose([loop.area for loop in loops], areas, rtol=1e-9)


def test_equatorial_torus_cut_orients_the_hole_clockwise():
    torus = trimesh.creation.torus(major_radius=0.02, minor_radius=0.006)
    loops = section_loops(torus, np.eye(4))
    assert len(loops) == 2 and loops[0].area > 0 > loops[1].area
    assert section(torus, np.eye(4)).area == pytest.approx(np.pi * 0.026**2, rel=0.01)


def test_plane_that_misses_gives_none(ellipsoid):
    sMo = np.eye(4)
    sMo[2, 3] = -1.01 * AXES[2]  # the plane z_o = 1.01·a3
    assert section(ellipsoid, sMo) is None
    assert section_loops(ellipsoid, sMo) == []


def test_vertices_exactly_on_the_plane():
    """The tie-break (d = 0 counts as below) gives the limit of the plane lifted by ε → 0+."""
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    # diagonal plane x = y through four box vertices: a √2 × 1 rectangle
    c = np.sqrt(0.5)
    sRo = np.array([[c, c, 0.0], [0.0, 0.0, 1.0], [c, -c, 0.0]])
    s = section(box, make_pose(sRo))
    assert s.area == pytest.approx(np.sqrt(2.0), rel=1e-12)
    assert shapely.LinearRing(s.contour).is_simple
    assert np.all(np.linalg.norm(np.roll(s.contour, -1, axis=0) - s.contour, axis=1) > 0)
    # bottom face in the plane: the whole square; top face in the plane: only touches, missed
    bottom, top = np.eye(4), np.eye(4)
    bottom[2, 3], top[2, 3] = 0.5, -0.5
    assert section(box, bottom).area == pytest.approx(1.0, rel=1e-12)
    assert section(box, top) is None
    # a plane touching a single corner misses
    n = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    corner = make_pose(Rotation.align_vectors([[0, 0, 1]], [n])[0].as_matrix())
    corner[2, 3] = -np.sqrt(3.0) / 2.0
    assert section(box, corner) is None


def test_cache_follows_mesh_changes():
    mesh = ellipsoid_mesh(AXES, frequency=4).copy()  # a trimesh.Trimesh (an OrganMesh cannot change)
    sMo = make_pose(Rotation.from_rotvec([0.4, -0.3, 0.2]).as_matrix())
    a0 = section(mesh, sMo).area
    mesh.apply_scale(2.0)
    assert section(mesh, sMo).area == pytest.approx(4.0 * a0, rel=1e-12)


def test_open_or_inward_mesh_is_refused():
    box = trimesh.creation.box()
    with pytest.raises(SectionError, match="open mesh"):
        MeshSlicer(trimesh.Trimesh(box.vertices, box.faces[:-1], process=False))
    inward = box.copy()
    inward.invert()
    with pytest.raises(SectionError, match="inward"):
        section(inward, np.eye(4))


def test_leaves_field_of_view():
    square = np.array([[-0.01, 0.01], [0.01, 0.01], [0.01, 0.03], [-0.01, 0.03]])
    assert not leaves_field_of_view(square, width_m=0.04, depth_m=0.05)
    assert leaves_field_of_view(square, width_m=0.015, depth_m=0.05)  # |x| > 7.5 mm
    assert leaves_field_of_view(square, width_m=0.04, depth_m=0.025)  # y > 25 mm
    assert leaves_field_of_view(square - [0.0, 0.02], width_m=0.04, depth_m=0.05)  # y < 0
    assert leaves_field_of_view(None, 0.04, 0.05)
    s = Section(square, np.zeros((4, 3)), np.zeros(4, int), 4e-4, 1)
    assert not leaves_field_of_view(s, 0.04, 0.05)
    with_nan = np.vstack([square, [[np.nan, 0.02], [0.03, 0.02]]])  # a NaN point does not hide the one outside
    assert leaves_field_of_view(with_nan, width_m=0.04, depth_m=0.05)
    assert not leaves_field_of_view(with_nan[:-1], width_m=0.04, depth_m=0.05)


def test_deferred_normals_and_area_are_the_eager_ones(ellipsoid):
    """A section's normals and area are computed on first read (`usvs.deferred`), from its own copy of the pose: the
    floats of the eager expressions (face normals rotated into {s}, the shoelace area) though the caller's pose
    changes in between, before or after a pickle; the geometric observation's normals are its section's."""
    import pickle

    from usvs.imaging.sensors import GeometricImaging
    from usvs.vision.moments import signed_area

    slicer = MeshSlicer(ellipsoid)
    for sMo in oblique_poses(10, seed=5):
        sMo[1, 3] += 0.05  # (the section in the field of view, y > 0)
        expected_normals = slicer.face_normals[section(ellipsoid, sMo).faces] @ sMo[:3, :3].T
        cut, obs = section(ellipsoid, sMo), GeometricImaging(ellipsoid, 1.0, 1.0).observe(sMo)
        copy = pickle.loads(pickle.dumps(cut))
        sMo[:3] = np.nan  # the caller reuses its array
        for got in (cut, copy, obs.true_section):
            np.testing.assert_array_equal(got.normals, expected_normals)
            assert got.area == signed_area(got.contour)
        np.testing.assert_array_equal(obs.normals, expected_normals)
        assert obs.normals is obs.true_section.normals  # (computed once, kept)
