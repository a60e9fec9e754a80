"""The compiled mesh section (usvs.imaging.compiled_section): the same polygons as the numpy path it replaced (kept
here as the reference), the same floats compiled and interpreted, and the same image moments."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_section import lopsided_torus, oblique_poses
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
    """Same loops, same vertex order and faces; points, normals, areas and moments equal to 1e-12 (relative)."""
    slicer = MeshSlicer(mesh)
    scale, compared = float(np.max(mesh.extents)), 0
    for sMo in oblique_poses(25, seed=5):
        sMo = sMo.copy()
        sMo[:3, 3] *= scale / 0.1  # (the poses are sized for the paper ellipsoid, ~0.1 m)
        ours, reference = slicer.loops(sMo), numpy_loops(slicer, sMo)
        assert len(ours) == len(reference)
        for section, (contour, normals, faces, area) in zip(ours, reference, strict=True):
            np.testing.assert_array_equal(section.faces, faces)
            np.testing.assert_allclose(section.contour, contour, rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(section.normals, normals, rtol=0, atol=1e-12)
            assert section.area == pytest.approx(area, rel=1e-12)
            assert section.n_loops == len(reference)
            compared += 1
    assert compared >= 20


def test_kernels_give_the_same_floats_compiled_and_interpreted():
    """Bit for bit (no fast-math): the first sections of a process run interpreted, the loop's compiled."""
    slicer = MeshSlicer(lopsided_torus())
    for sMo in [*oblique_poses(5, seed=2), make_pose(np.eye(3), [0.0, 0.0, 0.0])]:
        outputs = []
        for kernel in (compiled_section.cut_segments, compiled.jitted(compiled_section.cut_segments)):
            buffers = [slicer._local.copy(), np.empty_like(slicer._d)] + [np.empty_like(slicer._cut) for _ in range(3)]
            buffers.append(np.empty_like(slicer._points))
            n = kernel(slicer.vertices, slicer.faces, slicer._face_edges_flat, slicer.edges, sMo,
                       compiled_section.START_SLOT, compiled_section.END_SLOT, *buffers)
            np.testing.assert_array_equal(buffers[0], slicer._local)  # (left all −1)
            outputs.append((n, *(b[:n] for b in buffers[2:]), buffers[1]))
            gathered = []
            for gather in (compiled_section.gather_loop, compiled.jitted(compiled_section.gather_loop)):
                out = np.empty((n, 2)), np.empty(n, dtype=np.intp), np.empty((n, 3))
                m = gather(buffers[-1], buffers[2], np.arange(n), slicer.face_normals, sMo, *out)
                gathered.append((m, *(o[:m] for o in out)))
            for x, y in zip(*gathered, strict=True):
                np.testing.assert_array_equal(x, y)
        for x, y in zip(*outputs, strict=True):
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
