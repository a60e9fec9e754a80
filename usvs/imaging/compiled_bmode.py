"""Kernels of the B-mode contour extraction, written once as plain Python loops and compiled by numba where it pays.

`usvs.imaging.segment._smooth_path`, the dynamic programme of the optimal smooth closed boundary, is a loop over the
~300 rows of its tiled cost: vectorised over the states it is three numpy calls a row (~1 ms a frame), compiled it
is ~30 µs. The kernel does the same float32 additions and minima in the same order (no fast-math: no reassociation,
no fused multiply-adds), so its path is the numpy version's bit for bit (tests/test_segment.py checks both on ties).
Like `usvs.imaging.compiled_section`, `kernel` hands out the compiled kernel only once numba is loaded in the process
or after `PLAIN_CALLS` calls, so a scene's build and its first frames never import numba; before that the caller
runs its numpy version.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from usvs.sim import compiled

PLAIN_CALLS = 8
"""Calls of a process answered by the caller's numpy version before the kernel is compiled (unless numba is
loaded already)."""

_calls = [0]


def kernel(fn: Callable) -> Callable | None:
    """`fn` (one of this module's kernels) compiled (`usvs.sim.compiled.jitted`) once numba is loaded or after
    `PLAIN_CALLS` calls in the process, else None (the caller's numpy version: the same floats)."""
    _calls[0] += 1
    if _calls[0] > PLAIN_CALLS or compiled.numba_loaded():
        return compiled.jitted(fn)
    return None


def smooth_path(tiled: np.ndarray, penalty: np.ndarray, start: int, path: np.ndarray) -> None:
    """The optimal path through the tiled cost (L, K) float32 (`usvs.imaging.segment._smooth_path`): per row r ≥ 1
    and state k, total_r[k] = tiled[r, k] + min_s (total_{r−1}[k − S + s] + penalty[s]) over the states in range
    (penalty (2S + 1,) float32, the first of equal minima); then back from the best final state. path (L − start,)
    int64 ← the states of rows start … L − 1."""
    L, K = tiled.shape
    S = (penalty.shape[0] - 1) // 2
    choice = np.zeros((L, K), np.int8)
    total = tiled[0].copy()
    new = np.empty(K, np.float32)
    for r in range(1, L):
        for k in range(K):
            best = np.float32(np.inf)
            arg = 0
            for s in range(2 * S + 1):
                j = k - S + s
                if 0 <= j < K:
                    v = total[j] + penalty[s]
                    if v < best:
                        best = v
                        arg = s
            new[k] = tiled[r, k] + best
            choice[r, k] = arg
        total[:] = new
    k = 0
    for j in range(1, K):  # the first of equal minima, as np.argmin
        if total[j] < total[k]:
            k = j
    m = path.shape[0]
    path[m - 1] = k
    for i in range(m - 1, 0, -1):
        k += choice[start + i, k] - S
        path[i - 1] = k
