"""The polygon moments' quadrature rows (paper eq 1), one plain-Python kernel compiled by numba where it pays.

`usvs.vision.moments.polygon_moments` runs every image (25 Hz) on a contour of ~100–1000 vertices: as numpy calls (a
vertex operator product, slices, the powers, then the matrix product) it cost ~40 µs, most of it per-call overhead;
one loop over the edges compiled writes the same rows in a few µs, and the matrix product stays numpy's (its BLAS
sums, which a loop would not reproduce bit for bit: the loop's results stay those of before, not only close to
them). The kernel follows `usvs.sim.compiled`'s pattern: a plain function on float64 arrays (loops and ``math``
only, no fast-math), compiled by `usvs.sim.compiled.jitted`, the same floats bit for bit interpreted; `frame_kernel`
keeps it interpreted for the first calls of a process unless numba is loaded already
(`usvs.sim.compiled.compiled_once_it_pays`), so a scene's build and its first frame never import numba (a handful of
calls, ~20 µs a vertex interpreted: 2 ms for 100 vertices, 20 ms for 1000), while the loop and a pose search do.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from usvs.sim import compiled


def frame_kernel(kernel: Callable) -> Callable:
    """A frame-path kernel (this module's, `usvs.vision.compiled_features`', `usvs.vision.compiled_interaction`')
    for one more call: compiled once it pays (`usvs.sim.compiled.compiled_once_it_pays`), else itself,
    interpreted (the same floats)."""
    return compiled.compiled_once_it_pays(kernel) or kernel


def quadrature_rows(P: np.ndarray, nodes: np.ndarray, weights: np.ndarray, X: np.ndarray, Yw: np.ndarray) -> float:
    """The rows of the moments' product M = X·Ywᵀ (`usvs.vision.moments.polygon_moments`) for the polygon P (N, 2)
    (m, closed implicitly): X (order + 1, n·N) ← x^(i+1) and Yw (order + 1, n·N) ← w·dy·y^j at the n Gauss–Legendre
    nodes t_l (weights w_l) on [0, 1] of every edge k → k+1, column l·N + k (node-major), with
    x = (1 − t)·x_k + t·x_(k+1), the same for y, and w·dy = −w·y_k + w·y_(k+1): the element-wise floats of the
    vectorised numpy rows before this kernel, bit for bit.

    Returns the product of the polygon's x and y extents (m², for the caller's zero-area test), or −1 when a
    coordinate is not finite (X and Yw are then not written).
    """
    N, order, n = P.shape[0], X.shape[0] - 1, nodes.shape[0]
    x_min = x_max = P[0, 0]
    y_min = y_max = P[0, 1]
    for k in range(N):
        x, y = P[k, 0], P[k, 1]
        if not (math.isfinite(x) and math.isfinite(y)):
            return -1.0
        x_min, x_max, y_min, y_max = min(x_min, x), max(x_max, x), min(y_min, y), max(y_max, y)
    for node in range(n):
        t, w = nodes[node], weights[node]
        for k in range(N):
            x0, y0 = P[k, 0], P[k, 1]
            x1, y1 = P[(k + 1) % N, 0], P[(k + 1) % N, 1]
            c = node * N + k
            x, y = (1.0 - t) * x0 + t * x1, (1.0 - t) * y0 + t * y1
            X[0, c], Yw[0, c] = x, -w * y0 + w * y1
            for p in range(1, order + 1):
                X[p, c], Yw[p, c] = X[p - 1, c] * x, Yw[p - 1, c] * y
    return (x_max - x_min) * (y_max - y_min)
