"""The compiled mesh section (usvs.imaging.compiled_section): the same polygons as the numpy path it replaced (kept
here as the reference) bit for bit, the same answers compiled and interpreted, numba off a build's path."""

from __future__ import annotations

import numpy as np
import pytest
from test_section import lopsided_torus, oblique_poses

from usvs.geometry import make_pose
from usvs.imaging import compiled_section
from usvs.imaging.organs import PAPER_ELLIPSOID_AXES, ellipsoid_mesh, heart_mesh
from usvs.imaging.section import MeshSlicer
from usvs.sim import compiled
from usvs.vision.moments import signed_area

_START = np.array([0, 0, 1, 1, 2, 0, 2, 0], dtype=np.intp)
_END = np.array([0, 2, 0, 2, 1, 1, 0, 0], dtype=np.intp)


def numpy_loops(slicer: MeshSlicer, sMo: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """The vectorised numpy section before the kernels (commit b933b8b), largest area first: (contour, normals,
    faces, area) per loop."""
    d = slicer.vertices @ sMo[2, :3] + sMo[2, 3]
    above = (d > 0.0).astype(np.intp)
    code = above[slicer.faces[:, 0]] | (above[slicer.faces[:, 1]] << 1) | (above[slicer.faces[:, 2]] << 2)
    cut = np.flatnonzero((code > 0) & (code < 7))
    if cut.size == 0:
        return []
    cc, flat = code[cut], slicer._face_edges_flat
    start_edge, end_edge = flat[3 * cut + _START[cc]], flat[3 * cut + _END[cc]]
    local = np.full(len(slicer.edges), -1, dtype=np.intp)
    local[start_edge] = np.arange(cut.size)
    succ = local[end_edge].tolist()
    a, b = slicer.edges[start_edge, 0], slicer.edges[start_edge, 1]
    t = (d[a] / (d[a] - d[b]))[:, None]
    points = (slicer.vertices[a] + t * (slicer.vertices[b] - slicer.vertices[a])) @ sMo[:2, :3].T + sMo[:2, 3]
    out, visited = [], [False] * cut.size
    for first in range(cut.size):
        order, k = [], first
        while not visited[k]:
            visited[k] = True
            order.append(k)
            k = succ[k]
        if order:
            contour, faces = points[order], cut[order]
            keep = (contour != np.roll(contour, -1, axis=0)).any(axis=1)
            if not keep.all() and keep.sum() >= 3:
                contour, faces = contour[keep], faces[keep]
            out.append((contour, slicer.face_normals[faces] @ sMo[:3, :3].T, faces, signed_area(contour)))
    return sorted(out, key=lambda loop: loop[3], reverse=True)


@pytest.mark.parametrize("mesh", [ellipsoid_mesh(np.array(PAPER_ELLIPSOID_AXES)), heart_mesh(), lopsided_torus()],
                         ids=["ellipsoid", "heart", "torus"])
def test_compiled_section_is_the_numpy_section(mesh):
    """Same loops, same vertex order, faces, points, normals and areas, bit for bit, and the contour's exact
    bounds."""
    slicer = MeshSlicer(mesh)
    scale, compared = float(np.max(mesh.extents)), 0
    for sMo in oblique_poses(25, seed=5):
        sMo = sMo.copy()
        sMo[:3, 3] *= scale / 0.1  # (the poses are sized for the paper ellipsoid, ~0.1 m)
        ours, reference = slicer.loops(sMo), numpy_loops(slicer, sMo)
        assert len(ours) == len(reference)
        for section, (contour, normals, faces, area) in zip(ours, reference, strict=True):
            np.testing.assert_array_equal(section.faces, faces)
            np.testing.assert_array_equal(section.contour, contour)
            np.testing.assert_array_equal(section.normals, normals)
            assert section.area == area
            assert section.bounds == (*contour.min(axis=0), *contour.max(axis=0))
            assert section.n_loops == len(reference)
            compared += 1
    assert compared >= 20


def test_kernels_give_the_same_answers_compiled_and_interpreted():
    """The first sections of a process run interpreted, the loop's compiled: the same segments and loops."""
    slicer = MeshSlicer(lopsided_torus())
    for sMo in [*oblique_poses(5, seed=2), make_pose(np.eye(3), [0.0, 0.0, 0.0]), make_pose(np.eye(3), [0, 0, 9])]:
        d = slicer.vertices @ sMo[2, :3] + sMo[2, 3]
        above = (d > 0.0).astype(np.uint8)
        code = above[slicer.faces[:, 0]] | (above[slicer.faces[:, 1]] << 1) | (above[slicer.faces[:, 2]] << 2)
        cut = np.flatnonzero((code > 0) & (code < 7))
        outputs = []
        for kernels in ((compiled_section.link_segments, compiled_section.walk_loops, compiled_section.gather_loop),
                        tuple(compiled.jitted(k) for k in (compiled_section.link_segments, compiled_section.walk_loops,
                                                           compiled_section.gather_loop))):
            local, F = slicer._local.copy(), len(slicer.faces)
            succ, start, order, ends = (np.empty(F, dtype=np.intp) for _ in range(4))
            n = kernels[0](cut, code[cut], slicer._face_edges_flat, compiled_section.START_SLOT,
                           compiled_section.END_SLOT, local, succ, start)
            np.testing.assert_array_equal(local, slicer._local)  # (left all −1)
            loops = kernels[1](succ, n, np.empty(F, dtype=np.uint8), order, ends)
            points = np.random.default_rng(n).normal(size=(n, 2))
            if n >= 4:
                points[order[1]] = points[order[2]]  # one zero-length segment
            contour, faces, summary = np.empty((n, 2)), np.empty(n, dtype=np.intp), np.empty(4)
            m = kernels[2](points, cut, order[:n], contour, faces, summary) if n else 0
            outputs.append((n, loops, m, succ[:n], start[:n], order[:n], ends[:loops], contour[:m], faces[:m],
                            summary if n else None))
        assert outputs[0][0] == 0 or outputs[0][2] == outputs[0][0] - 1
        for x, y in zip(*outputs, strict=True):
            np.testing.assert_array_equal(x, y)
        walked = []  # the three steps in one call (`walked_segments`), compiled and interpreted: the same answers
        for kernel in (compiled_section.walked_segments, compiled.jitted(compiled_section.walked_segments)):
            local, F = slicer._local.copy(), len(slicer.faces)
            succ, start, order, ends = (np.empty(F, dtype=np.intp) for _ in range(4))
            points = np.empty((F, 3))
            n, loops = kernel(cut, code[cut], slicer._face_edges_flat, compiled_section.START_SLOT,
                              compiled_section.END_SLOT, local, succ, start, slicer.edges, d, slicer.vertices, points,
                              np.empty(F, dtype=np.uint8), order, ends)
            np.testing.assert_array_equal(local, slicer._local)
            walked.append((n, loops, succ[:n], start[:n], points[:n], order[:n], ends[:loops]))
        assert walked[0][:2] == outputs[0][:2]
        for x, y in zip(*walked, strict=True):
            np.testing.assert_array_equal(x, y)


def test_the_first_sections_of_a_process_run_without_numba():
    """A scene's build and first frame section a few times: interpreted, numba not imported (fresh interpreter)."""
    import subprocess
    import sys

    probe = ("import sys; from usvs.imaging.organs import heart_mesh; from usvs.imaging.section import section; "
             "from usvs.geometry import make_pose; import numpy as np; m = heart_mesh(); "
             "[section(m, make_pose(np.eye(3), [0, 0, 0.001 * k])) for k in range(3)]; print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True)
    assert out.stdout.split()[-1] == "False"


def test_side_codes_and_segment_points_compiled_are_the_vectorised_ones():
    """`near_side_codes` (compiled) gives the faces and codes numpy's `side_codes_vectorised` does, and `segment_points`
    numpy's element-wise intersection points, bit for bit, compiled and interpreted."""
    slicer = MeshSlicer(heart_mesh())
    F = len(slicer.faces)
    for sMo in [*oblique_poses(6, seed=3), make_pose(np.eye(3), [0.0, 0.0, 0.0])]:
        d = slicer.vertices @ sMo[2, :3] + sMo[2, 3]
        answers = []
        near = compiled.jitted(compiled_section.near_side_codes)
        for side_codes in (compiled_section.near_side_codes_vectorised, near):
            cut, code = np.full(F, -7, dtype=np.intp), np.zeros(F, dtype=np.uint8)
            n = side_codes(d, slicer._f0, slicer._f1, slicer._f2, sMo, slicer._scale_m, *slicer.clusters, cut, code)
            answers.append((cut[:n].copy(), code[:n].copy()))
        np.testing.assert_array_equal(answers[0][0], answers[1][0])
        np.testing.assert_array_equal(answers[0][1], answers[1][1])
        start = slicer._face_edges_flat[3 * answers[0][0]]  # any edges of the mesh cut by the plane
        start = start[(d[slicer.edges[start, 0]] > 0.0) != (d[slicer.edges[start, 1]] > 0.0)]
        a, b = slicer.edges[start].T
        t = (d[a] / (d[a] - d[b]))[:, None]
        reference = slicer.vertices[a] + t * (slicer.vertices[b] - slicer.vertices[a])
        for segment_points in (compiled_section.segment_points, compiled.jitted(compiled_section.segment_points)):
            out = np.empty((len(start), 3))
            segment_points(start, len(start), slicer.edges, d, slicer.vertices, out)
            np.testing.assert_array_equal(out, reference)


def _planes_through_the_mesh(slicer: MeshSlicer, count: int, seed: int) -> list[np.ndarray]:
    """Random sMo whose plane z = 0 passes exactly through a random vertex (its distance d is 0: the tie-break),
    or at a random offset within the mesh."""
    from scipy.spatial.transform import Rotation

    rng, poses = np.random.default_rng(seed), []
    for k, R in enumerate(Rotation.random(count, random_state=seed).as_matrix()):
        sMo = make_pose(R, [*rng.uniform(-0.03, 0.03, 2), 0.0])
        d = slicer.vertices @ sMo[2, :3]  # (the section's own products: d + offset is then exactly 0)
        sMo[2, 3] = -float(d[rng.integers(len(d))]) + (0.0 if k % 2 else rng.normal(0.0, 0.002))
        poses.append(sMo)
    return poses


@pytest.fixture(scope="module", params=["kidney", "liver"])
def ct_slicer(request) -> MeshSlicer:
    import trimesh

    from usvs.resources import MODELS_DIR

    return MeshSlicer(trimesh.load(MODELS_DIR / f"{request.param}.ply", force="mesh"))


def test_near_side_codes_are_the_side_codes_of_every_face_on_a_ct_like_organ(ct_slicer):
    """The clusters' culled test gives the cut faces and codes of the test of every face, bit for bit (compiled and
    interpreted), at random planes through the organ, half of them through a vertex exactly (d = 0); and the
    comparison catches a culling bound too tight (half the radii)."""
    slicer, F = ct_slicer, len(ct_slicer.faces)
    near = compiled.jitted(compiled_section.near_side_codes)
    too_tight = slicer.clusters._replace(radii=0.5 * slicer.clusters.radii)
    missed = compared = 0
    for sMo in _planes_through_the_mesh(slicer, 30, seed=7):
        d = slicer.vertices @ sMo[2, :3] + sMo[2, 3]
        answers = []
        for side_codes, clusters in ((compiled_section.near_side_codes_vectorised, slicer.clusters),
                                     (near, slicer.clusters), (compiled_section.near_side_codes, slicer.clusters),
                                     (near, too_tight)):
            cut, code = np.full(F, -7, dtype=np.intp), np.zeros(F, dtype=np.uint8)
            n = side_codes(d, slicer._f0, slicer._f1, slicer._f2, sMo, slicer._scale_m, *clusters, cut, code)
            answers.append((cut[:n].copy(), code[:n].copy()))
        compared += len(answers[0][0]) > 50  # (the plane cuts the organ)
        for cut, code in answers[1:3]:
            np.testing.assert_array_equal(cut, answers[0][0])
            np.testing.assert_array_equal(code, answers[0][1])
        missed += not np.array_equal(answers[3][0], answers[0][0])
    assert compared >= 20 and missed >= compared - 5


def test_ct_like_sections_are_the_numpy_sections(ct_slicer):
    """Every loop of the section (contour, normals, faces, area) through the clusters is the vectorised numpy
    section's, bit for bit, at random planes through a CT-like organ."""
    compared = 0
    for sMo in _planes_through_the_mesh(ct_slicer, 12, seed=11):
        ours, reference = ct_slicer.loops(sMo), numpy_loops(ct_slicer, sMo)
        assert len(ours) == len(reference)
        compared += len(ours)
        for section, (contour, normals, faces, area) in zip(ours, reference, strict=True):
            np.testing.assert_array_equal(section.faces, faces)
            np.testing.assert_array_equal(section.contour, contour)
            np.testing.assert_array_equal(section.normals, normals)
            assert section.area == area
    assert compared >= 8


def test_face_clusters_bound_their_faces():
    """Every face in exactly one cluster, in index order within it, every vertex within its cluster's radius."""
    from usvs.imaging.section import face_clusters

    slicer = MeshSlicer(heart_mesh())
    clusters = face_clusters(slicer.vertices, slicer.faces, per_cluster=8)
    np.testing.assert_array_equal(np.sort(clusters.faces), np.arange(len(slicer.faces)))
    np.testing.assert_array_equal(clusters.corners, slicer.faces[clusters.faces])
    for k in range(len(clusters.radii)):
        members = clusters.faces[clusters.start[k]:clusters.start[k + 1]]
        assert len(members) and np.all(np.diff(members) > 0)
        reach = np.linalg.norm(slicer.vertices[slicer.faces[members]] - clusters.centres[k], axis=2)
        assert reach.max() <= clusters.radii[k]
