"""Kernels of the B-mode frame (image and contour), written once as plain Python loops and compiled by numba where
it pays.

- `smooth_path`: the dynamic programme of the optimal smooth closed boundary (`usvs.imaging.profiles.smooth_path`),
  a loop over the ~300 rows of its tiled cost: three numpy calls a row vectorised (~1 ms a frame), ~30 µs compiled.
- `gather_near`, `select_slab`: the speckle slab of `usvs.imaging.speckle.TissueSpeckle.slab` (the pool's scatterers
  of the visited blocks, those surely off the slab dropped before the float32 map, then the box, slab and thinning
  tests and the compaction in one pass each); the map itself stays BLAS's (`affine_map`).
- `inside_layer`: the even–odd test of each scatterer against the section's band crossings (`bmode._echo`).
- `splat_complex`: the tissue's complex weights summed on the half-pixel grid (`bmode._splat`), one pass.
- `crossing_pairs`: the self-intersection sweep's pair tests (`usvs.imaging.contour_quality.crossings`).
- `near_edge_sums`: the edge fit's costs near each candidate edge (`usvs.imaging.profiles.near_edge_sse`), one pass
  with no (offsets, candidates, points) temporary, vectorised across the contour's points.
- `flat_costs`: the edge fit's flat costs, the clipped squared residuals summed from either end of the profiles
  (`usvs.imaging.profiles.edge_sse`; np.cumsum's additions along the samples).
- `echo_excess`: one round of the wall echo's estimate (`usvs.imaging.profiles._with_echo`): each point's best
  candidate, the excess of its profile over the model in the core, summed as numpy sums a row (`pairwise_sum`).
- `band_sums`: the region statistics' band means (`usvs.imaging.profiles.band_means`), numpy's pairwise row sums.
- `column_filter`: the Gaussian smoothing along a contour of one or two columns
  (`usvs.imaging.profiles.circular_smooth`), `cv2.filter2D`'s scalar path (~3× faster at these sizes).
- `hashed_uniforms`: the uniforms of new tissue blocks (`usvs.imaging.speckle._uniform`: splitmix64, uint64).

Each does the numpy version's float operations on the same values in the same order (no fast-math: no reassociation,
no fused multiply-adds; sums in float64 where `np.bincount` sums in float64, numpy's pairwise order where numpy
reduces a contiguous row; integer hashes in wrapping uint64), or only comparisons and copies, so the images and
contours are the numpy versions' bit for bit (tests/test_compiled_bmode.py, tests/test_segment.py). Like
`usvs.imaging.compiled_section`, `kernel` hands out a compiled kernel only once numba is loaded in the process or
after a few calls of it (`usvs.sim.compiled.compiled_once_it_pays`), so a scene's build and its first frames never
import numba; before that the callers run their numpy versions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from usvs.sim import compiled


def kernel(fn: Callable) -> Callable | None:
    """`fn` (one of this module's kernels) compiled once it pays (`usvs.sim.compiled.compiled_once_it_pays`), else
    None (the caller's numpy version: the same floats)."""
    return compiled.compiled_once_it_pays(fn)


def smooth_path(tiled: np.ndarray, penalty: np.ndarray, start: int, path: np.ndarray) -> None:
    """The optimal path through the tiled cost (L, K) float32 (`usvs.imaging.profiles.smooth_path`): per row r ≥ 1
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


def gather_near(slots: np.ndarray, kept: np.ndarray, per_block: int, positions: np.ndarray, plane: np.ndarray,
                half_thickness: float, out: np.ndarray, flat: np.ndarray) -> int:
    """The first kept[b] scatterers of each pool slot slots[b] (`usvs.imaging.speckle.TissueSpeckle.slab`), in
    order, less those surely outside the slab: q (3,) of positions (3, N) float32 in {o}, dropped when the float64
    distance |plane[:3]·q + plane[3]| exceeds half_thickness (the largest slab half-thickness widened by a margin
    far above float32's rounding of the map, so every scatterer the float32 tests keep is here). Writes out (3, n)
    ← q and flat (n,) int32 their pool index slot·M + m; returns n."""
    i = 0
    for b in range(slots.shape[0]):
        base = slots[b] * per_block
        for m in range(base, base + kept[b]):
            x, y, z = positions[0, m], positions[1, m], positions[2, m]
            c = plane[0] * np.float64(x) + plane[1] * np.float64(y) + plane[2] * np.float64(z) + plane[3]
            out[0, i], out[1, i], out[2, i] = x, y, z
            flat[i] = m
            i += abs(c) <= half_thickness
    return i


def select_slab(P: np.ndarray, flat: np.ndarray, per_block: int, box: np.ndarray, half_rows: np.ndarray,
                count: np.ndarray, amplitudes: np.ndarray, out: np.ndarray, amp: np.ndarray, own: np.ndarray) -> int:
    """The scatterers of `TissueSpeckle.slab` kept, in order: inside the box (a0, a1, b0, b1) float32 (open), within
    the row's slab |c| < half_rows[row] (row = ⌊b⌋ clipped) and thinned (member flat mod M < count[row'], row' =
    ⌊b + ½⌋ clipped). P (3, n) float32 mapped coordinates, flat (n,) pool indices; writes out (3, m) ← P, amp (m,)
    ← amplitudes[flat] (complex64 pool), own (m,) ← count[row'] float32; returns m. Comparisons and copies only:
    the numpy version's values."""
    n_rows = half_rows.shape[0]
    n_count = count.shape[0]
    m = 0
    for i in range(P.shape[1]):  # branch-free: every scatterer written at m, m advanced by the tests' outcome
        a, b, c = P[0, i], P[1, i], P[2, i]
        row = min(max(int(b), 0), n_rows - 1)
        own_row = min(max(int(b + np.float32(0.5)), 0), n_count - 1)
        keep = (a > box[0]) & (a < box[1]) & (b > box[2]) & (b < box[3]) & (abs(c) < half_rows[row]) & (
            flat[i] % per_block < count[own_row])
        out[0, m], out[1, m], out[2, m] = a, b, c
        amp[m] = amplitudes[flat[i]]
        own[m] = count[own_row]
        m += keep
    return m


def inside_layer(u: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, table: np.ndarray, v_start: np.float32,
                 bands: np.float32, value: np.float32, echo: np.ndarray) -> None:
    """echo[i] ← value for the points (u, v) (n,) float32 in the box lo … hi (2,) float64 (closed) and inside the
    polygons by the even–odd rule on their band's crossings: table (rows + 2, k) float32, each band's crossings
    sorted, +inf padded, a band of +inf above and below (`usvs.imaging.bmode._inside_points`); the point's band
    is ⌊clip((v − v_start)·bands, 0, rows + 1)⌋."""
    top = np.float32(table.shape[0] - 1)
    for i in range(u.shape[0]):
        if not (u[i] >= lo[0] and u[i] <= hi[0] and v[i] >= lo[1] and v[i] <= hi[1]):
            continue
        x = (v[i] - v_start) * bands
        b = int(min(max(x, np.float32(0.0)), top))
        left = 0
        for c in range(table.shape[1]):
            left += table[b, c] < u[i]
        if left & 1:
            echo[i] = value


def splat_complex(u: np.ndarray, v: np.ndarray, weights: np.ndarray, width2: int, fine: np.ndarray) -> None:
    """fine (H2·W2, 2) float64 += the complex64 weights (n,) at the half-pixel nodes ⌊2v + ½⌋·W2 + ⌊2u + ½⌋ of the
    points (u, v) (n,) float32 (`usvs.imaging.bmode._splat`), real and imaginary parts summed in float64 in the
    points' order, as two `np.bincount` calls would. A node off the grid raises IndexError (compiled code checks
    no bounds: the caller's box test is what keeps the points on it)."""
    half = np.float32(0.5)
    for i in range(u.shape[0]):
        k = int(v[i] + v[i] + half) * width2 + int(u[i] + u[i] + half)
        if k < 0 or k >= fine.shape[0]:
            raise IndexError("a speckle point off the image's half-pixel grid")
        fine[k, 0] += np.float64(weights[i].real)
        fine[k, 1] += np.float64(weights[i].imag)


def crossing_pairs(A: np.ndarray, B: np.ndarray, lo: np.ndarray, hi: np.ndarray, order: np.ndarray, end: np.ndarray,
                   out_i: np.ndarray, out_j: np.ndarray) -> int:
    """The properly crossing non-adjacent segments A[i] → B[i] (n, 2) float64 of a closed polyline
    (`usvs.imaging.contour_quality.crossings`), in the sweep's order: for each a of `order` (the segments by their
    boxes' lower x, lo / hi (n, 2)), the later ones before end[a]; pairs of overlapping boxes, then the signs of the
    four orientation determinants (the numpy version's products, in float64). Writes out_i, out_j (min, max);
    returns their number."""
    n = A.shape[0]
    count = 0
    for a in range(order.shape[0]):
        for b in range(a + 1, end[a]):
            i, j = order[a], order[b]
            gap = abs(i - j)
            if gap <= 1 or gap == n - 1:
                continue
            if not (lo[i, 0] <= hi[j, 0] and lo[j, 0] <= hi[i, 0] and lo[i, 1] <= hi[j, 1] and lo[j, 1] <= hi[i, 1]):
                continue
            d1 = (B[i, 0] - A[i, 0]) * (A[j, 1] - A[i, 1]) - (B[i, 1] - A[i, 1]) * (A[j, 0] - A[i, 0])
            d2 = (B[i, 0] - A[i, 0]) * (B[j, 1] - A[i, 1]) - (B[i, 1] - A[i, 1]) * (B[j, 0] - A[i, 0])
            d3 = (B[j, 0] - A[j, 0]) * (A[i, 1] - A[j, 1]) - (B[j, 1] - A[j, 1]) * (A[i, 0] - A[j, 0])
            d4 = (B[j, 0] - A[j, 0]) * (B[i, 1] - A[j, 1]) - (B[j, 1] - A[j, 1]) * (B[i, 0] - A[j, 0])
            if d1 * d2 < 0 and d3 * d4 < 0:
                out_i[count], out_j[count] = min(i, j), max(i, j)
                count += 1
    return count


def column_filter(padded: np.ndarray, taps: np.ndarray, out: np.ndarray) -> None:
    """out[i, c] ← Σ_t taps[t]·padded[i + t, c] over the nonzero taps (T,) float32 in order, summed in float32 from
    0 without fused multiply-adds: what `cv2.filter2D` computes with a (T, 1) float32 kernel on an array
    narrower than its SIMD width (its scalar loop; `usvs.imaging.profiles.circular_smooth` uses this for one or
    two columns only, where that holds: tests/test_compiled_bmode.py). padded (n + T − 1, m), out (n, m) float32."""
    zero = np.float32(0.0)
    for c in range(out.shape[1]):
        for i in range(out.shape[0]):
            s = zero
            for t in range(taps.shape[0]):
                if taps[t] != zero:
                    s += taps[t] * padded[i + t, c]
            out[i, c] = s


def near_edge_sums(base_t: np.ndarray, prof_t: np.ndarray, model: np.ndarray, bound2: np.ndarray, first: int,
                   total: np.ndarray) -> None:
    """total (J, n) float32 ← base_t (J, n) + Σ_o min((prof_t[first + j + o, i] − model[i, o])², bound2[i, 0]) over
    the offsets o in order (`usvs.imaging.profiles.near_edge_sse`: the same float32 subtraction, square, minimum
    (a NaN of either kept, as np.minimum) and running sum per element). The points i are the innermost loop (each
    element's sum still runs over o in order), over contiguous rows: the compiler vectorises it across points."""
    J, n = base_t.shape
    width = model.shape[1]
    model_t = np.empty((width, n), np.float32)  # contiguous per offset
    for i in range(n):
        for o in range(width):
            model_t[o, i] = model[i, o]
    bound = np.empty(n, np.float32)
    for i in range(n):
        bound[i] = bound2[i, 0]
    for j in range(J):
        row = total[j]
        row[:] = base_t[j]
        for o in range(width):
            p, mo = prof_t[first + j + o], model_t[o]
            for i in range(n):
                r = p[i] - mo[i]
                q = r * r
                b = bound[i]
                row[i] += q if q <= b or q != q else b  # np.minimum's: a NaN of either side kept


#: Longest sum `pairwise_sum` repeats (numpy's PW_BLOCKSIZE: longer sums split in halves first).
PAIRWISE_BLOCK = 128


@compiled.callable_from_kernels
def pairwise_sum(x: np.ndarray, n: int) -> np.float32:
    """Σ x[:n] (n ≤ PAIRWISE_BLOCK) float32 as numpy's reduction sums a contiguous row (its pairwise_sum, then
    added to the reduction's initial +0): under 8 terms in order from −0, else 8 running sums of every eighth term,
    combined as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the last n mod 8 terms in order."""
    if n < 8:
        s = np.float32(-0.0)
        for i in range(n):
            s += x[i]
        return np.float32(0.0) + s
    r0, r1, r2, r3, r4, r5, r6, r7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    i = 8
    while i < n - n % 8:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += x[i]
        i += 1
    return np.float32(0.0) + s


def echo_excess(sse_t: np.ndarray, js: np.ndarray, prof_t: np.ndarray, model: np.ndarray, core: np.ndarray,
                in_core: np.ndarray, out: np.ndarray) -> None:
    """One round's excess of the profiles over the model about each point's best candidate
    (`usvs.imaging.profiles._with_echo`): per point i, j = argmin_j sse_t[j, i] (np.argmin's: the first minimum,
    or the first NaN), k = js[j], then out[i] (float32) ← (Σ_o of prof_t[k − half + o, i] − model[i, o] where
    core[i, o], else 0) / in_core[i], the float32 sum numpy's (`pairwise_sum`, width ≤ PAIRWISE_BLOCK), divided in
    float64. sse_t (J, n), prof_t (m, n), model (n, 2·half + 1) float32; js (J,), in_core (n,) int64."""
    J, n = sse_t.shape
    width = model.shape[1]
    half = width // 2
    terms = np.empty(width, np.float32)
    zero = np.float32(0.0)
    for i in range(n):
        best = sse_t[0, i]
        arg = 0
        if best == best:
            for j in range(1, J):
                v = sse_t[j, i]
                if not v >= best:
                    best = v
                    arg = j
                    if v != v:
                        break
        k = js[arg] - half
        for o in range(width):
            r = prof_t[k + o, i] - model[i, o]
            terms[o] = r if core[i, o] else zero
        out[i] = np.float32(np.float64(pairwise_sum(terms, width)) / np.float64(in_core[i]))


def band_sums(prof: np.ndarray, d: np.ndarray, edge: np.ndarray, bounds: np.ndarray, out: np.ndarray) -> None:
    """The mean profile level inside and outside each candidate edge (`usvs.imaging.profiles.band_means`): per
    profile i, the samples j with r = d[j] − edge[i] in bounds[0] ≤ r ≤ bounds[1] (inside) or bounds[2] ≤ r ≤
    bounds[3] (outside); out[i, c] (float64) ← Σ_j prof[i, j]·[j in the band] / max(count, 1), the products float32
    (0·x keeps a NaN and a sign), the sum numpy's (`pairwise_sum`, m ≤ PAIRWISE_BLOCK), divided in float64.
    prof (n, m), d (m,), edge (n,), bounds (4,) float32."""
    n, m = prof.shape
    inner, outer = np.empty(m, np.float32), np.empty(m, np.float32)
    one, zero = np.float32(1.0), np.float32(0.0)
    for i in range(n):
        count_in = 0
        count_out = 0
        for j in range(m):
            r = d[j] - edge[i]
            a = r >= bounds[0] and r <= bounds[1]
            b = r >= bounds[2] and r <= bounds[3]
            inner[j] = prof[i, j] * (one if a else zero)
            outer[j] = prof[i, j] * (one if b else zero)
            count_in += a
            count_out += b
        out[i, 0] = np.float64(pairwise_sum(inner, m)) / np.float64(max(count_in, 1))
        out[i, 1] = np.float64(pairwise_sum(outer, m)) / np.float64(max(count_out, 1))


@compiled.callable_from_kernels
def _running_clipped_sums(prof_t: np.ndarray, c: np.ndarray, bound: np.ndarray, start: int, stop: int, step: int,
                          acc: np.ndarray) -> None:
    """acc[j, i] ← acc[j − step, i] + min((prof_t[j, i] − c[i])², bound[i]) for j = start, start + step, … before stop
    (acc[start] the first term alone): `flat_costs`' running sums, from the first sample (step 1) or the last (−1),
    in float32 as np.cumsum adds them (a NaN of either side of the minimum kept, as np.minimum)."""
    for j in range(start, stop, step):
        p, row = prof_t[j], acc[j]
        for i in range(prof_t.shape[1]):
            r = p[i] - c[i]
            q = r * r
            b = bound[i]
            v = q if q <= b or q != q else b
            row[i] = v if j == start else acc[j - step, i] + v


def flat_costs(prof_t: np.ndarray, c_in: np.ndarray, c_out: np.ndarray, bound2: np.ndarray, below: np.ndarray,
               above: np.ndarray, base: np.ndarray) -> None:
    """The flat part of the edge fit's costs (`usvs.imaging.profiles.edge_sse`): base[j, i] (float32) ←
    inside[below[j], i] + outside[above[j], i], inside the running sum from the first sample and outside from the
    last of min((prof_t − c)², bound2) (c = c_in, c_out per point), row after row in float32 as np.cumsum sums
    along axis 0 (the same additions per element; a NaN of either side of the minimum kept, as np.minimum).
    prof_t (m, n), c_in, c_out (n,), bound2 (n, 1) float32; below, above (J,) int64 rows, increasing."""
    m, n = prof_t.shape
    inside, outside = np.empty((m, n), np.float32), np.empty((m, n), np.float32)
    bound = np.empty(n, np.float32)
    for i in range(n):
        bound[i] = bound2[i, 0]
    _running_clipped_sums(prof_t, c_in, bound, 0, below[below.shape[0] - 1] + 1, 1, inside)
    _running_clipped_sums(prof_t, c_out, bound, m - 1, above[0] - 1, -1, outside)
    for j in range(below.shape[0]):
        lo, hi, out = inside[below[j]], outside[above[j]], base[j]
        for i in range(n):
            out[i] = lo[i] + hi[i]


def hashed_uniforms(keys: np.ndarray, draws: int, out: np.ndarray) -> None:
    """out (n, draws) float64 ← the uniforms of `usvs.imaging.speckle._uniform`: counter = key·draws + d (uint64,
    wrapping), its splitmix64 hash (the finaliser of `usvs.imaging.speckle._splitmix64`) shifted to 53 bits, then
    (bits + ½)·2⁻⁵³. Integer arithmetic and exact conversions: numpy's values. keys (n,) uint64."""
    golden, mix1, mix2 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
    s30, s27, s31, s11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
    scale = 1.0 / 2.0**53
    n_draws = np.uint64(draws)
    for i in range(keys.shape[0]):
        first = keys[i] * n_draws
        for d in range(draws):
            z = first + np.uint64(d) + golden
            z = (z ^ (z >> s30)) * mix1
            z = (z ^ (z >> s27)) * mix2
            z = z ^ (z >> s31)
            out[i, d] = (np.float64(z >> s11) + 0.5) * scale
