"""Tissue-fixed speckle generated on demand: the scatterers of an unbounded medium, block by block.

Space in the tissue frame (the organ frame {o}: the organ and the tissue around it move together) is cut
into cubic blocks of side `TissueSpeckle.block_m`, indexed by integers (i, j, k). The scatterers of a block
are a pure function of (seed, i, j, k): `per_block` points at uniform positions inside the block with
circular complex Gaussian amplitudes of unit mean power, drawn from a counter-based hash (splitmix64 of the
seed, the block index and the draw's number). So the same tissue point always carries the same scatterers,
whatever the probe pose, the order of the requests or what is cached: the speckle is fixed to the tissue,
and memory is bounded by the blocks near the image plane, not by the size of the body.

Generated blocks are kept in a pool of at most `max_elements` scatterers (least recently used blocks are
dropped first), so a probe that moves a little between frames only generates the blocks it newly reaches.
Each request is checked against the budget (`usvs.limits.SPECKLE_ELEMENTS`) before anything is allocated.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d

from usvs import limits
from usvs.imaging import compiled_bmode

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
#: Block indices are packed in 21 bits each (± 2^20 blocks from the origin).
_INDEX_BITS = 21
_INDEX_OFFSET = 1 << (_INDEX_BITS - 1)
#: Uniform and normal draws per scatterer: three coordinates, two amplitude components (Box–Muller).
_DRAWS = 5


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on uint64 arrays (wrapping arithmetic): a bijective 64-bit hash."""
    with np.errstate(over="ignore"):
        z = x + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * _MIX1
        z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _uniform(keys: np.ndarray, draws: int) -> np.ndarray:
    """(n, draws) uniforms in (0, 1) from the block keys (n,) uint64: hash of key·draws + draw number. Compiled
    (`usvs.imaging.compiled_bmode.hashed_uniforms`) once numba is loaded: the same values."""
    compiled = compiled_bmode.kernel(compiled_bmode.hashed_uniforms)
    if compiled is not None:
        out = np.empty((len(keys), draws))
        if keys.dtype != np.uint64:  # (the numpy path's arithmetic is uint64's: other keys would not wrap alike)
            raise TypeError(f"block keys must be uint64, got {keys.dtype}")
        compiled(np.ascontiguousarray(keys), int(draws), out)
        return out
    with np.errstate(over="ignore"):
        counters = keys[:, None] * np.uint64(draws) + np.arange(draws, dtype=np.uint64)
    bits = _splitmix64(counters) >> np.uint64(11)  # 53 random bits
    return (bits.astype(np.float64) + 0.5) * (1.0 / 2**53)


def block_keys(seed: int, ijk: np.ndarray) -> np.ndarray:
    """(n,) uint64 hash keys of the blocks ijk (n, 3) int for the tissue `seed`."""
    packed = np.zeros(len(ijk), np.uint64)
    for axis in range(3):
        packed = (packed << np.uint64(_INDEX_BITS)) | (ijk[:, axis] + _INDEX_OFFSET).astype(np.uint64)
    return _splitmix64(packed ^ _splitmix64(np.full(len(ijk), seed, np.uint64)))


def value_noise(seed: int, q: np.ndarray, spacing_m: float) -> np.ndarray:
    """A smooth random field fixed in space: trilinear interpolation of unit normals hashed from the nodes
    of a lattice of `spacing_m` (seed, node index), at points q (n, 3) metres; returns (n,) float32 of
    unit variance on average (trilinear mixing divides the variance by ≈ (3/2)³, undone here). The nodes of
    the points' bounding box are hashed once (at most `limits.SPECKLE_ELEMENTS` of them)."""
    x = np.asarray(q, float) / spacing_m
    base = np.floor(x).astype(np.int64)
    t = x - base
    columns = np.ascontiguousarray(base.T)  # a reduction over axis 0 of (n, 3) is ~30x slower than per column
    lo = np.array([c.min() for c in columns])
    shape = np.array([c.max() for c in columns]) - lo + 2
    limits.check(float(np.prod(shape.astype(float))), "speckle_elements", what="texture lattice nodes",
                 hint="use a larger imaging.bmode.texture_scale_m", field="imaging.bmode.texture_scale_m")
    nodes = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(-1, 3) + lo
    u = _uniform(block_keys(seed, nodes), 2)
    values = np.sqrt(-2.0 * np.log(u[:, 0])) * np.cos(2.0 * np.pi * u[:, 1])
    strides = (int(shape[1] * shape[2]), int(shape[2]), 1)
    index = (columns[0] - lo[0]) * strides[0] + (columns[1] - lo[1]) * strides[1] + (columns[2] - lo[2])
    t = np.ascontiguousarray(t.T)
    weights = (1.0 - t, t)  # per axis (rows), for the corner offsets 0 and 1
    out = np.zeros(len(x))
    for i in (0, 1):
        for j in (0, 1):
            wij = weights[i][0] * weights[j][1]
            for k in (0, 1):
                out += np.take(values, index + (i * strides[0] + j * strides[1] + k)) * (wij * weights[k][2])
    return (out * (1.5**1.5)).astype(np.float32)


#: Columns per matrix product of `affine_map`: 3·3·n below OpenBLAS's threading threshold (3·3·n < 2^18).
_MAP_COLUMNS = 16384


def affine_map(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(3, n) float32 affine(points) = affine[:, :3] @ points + affine[:, 3:], the map (3, 4) applied to points
    (3, n) float32 in float32, in blocks of `_MAP_COLUMNS` columns.

    The blocks keep each product single-threaded: a 3 × 3 × n product threaded by OpenBLAS costs several
    times the CPU of one thread (the threads wait for each other on a shared machine). Each column of a
    3 × 3 matrix product (gemm) is the same dot product whatever the blocking or the threads, so the result
    is bit for bit the single product's (tests/test_bmode.py); not so for a single row (gemv's rounding
    depends on n), hence (3, 4) maps only."""
    R, t = np.asarray(affine[:, :3], np.float32), np.asarray(affine[:, 3:], np.float32)
    out = np.empty((R.shape[0], points.shape[1]), np.float32)
    for start in range(0, points.shape[1], _MAP_COLUMNS):
        block = slice(start, start + _MAP_COLUMNS)
        np.matmul(R, points[:, block], out=out[:, block])
    out += t
    return out


def _member_counts(fraction_rows: np.ndarray, per_block: int) -> np.ndarray:
    """(n,) float32 ⌈f·M⌉ (at least 1): the members of a block of M a row of thinning fraction f keeps."""
    return np.maximum(np.ceil(fraction_rows * per_block), 1.0).astype(np.float32)


def _window_max(table: np.ndarray, reach: int) -> np.ndarray:
    """Running maximum of a 1D table over ±reach entries (edges repeated)."""
    return maximum_filter1d(np.asarray(table), 2 * reach + 1, mode="nearest")


class TissueSpeckle:
    """The scatterers of an unbounded tissue medium, fixed in {o}, generated per block on demand.

    Args:
        seed: tissue seed (the same seed, density and block size give the same tissue everywhere).
        density_per_m3: scatterer number density.
        block_m: block side in metres (None: about 256 scatterers a block, between 0.5 and 8 mm).
        max_elements: most scatterers one request may visit (`usvs.limits.SPECKLE_ELEMENTS`).
        pool_elements: most scatterers kept between requests (None: max_elements); a request needing more
            grows the pool to its size (≤ max_elements).

    Raises:
        ValueError: density or block not > 0; `usvs.limits.BudgetError` (from `slab`): a frame needing more
        scatterers than `max_elements`.
    """

    def __init__(self, seed: int, density_per_m3: float, block_m: float | None = None,
                 max_elements: int = limits.SPECKLE_ELEMENTS, pool_elements: int | None = None) -> None:
        if not density_per_m3 > 0.0 or (block_m is not None and not block_m > 0.0):
            raise ValueError("density_per_m3 and block_m must be > 0")
        if block_m is None:
            block_m = float(np.clip((256.0 / density_per_m3) ** (1.0 / 3.0), 5e-4, 8e-3))
        self.seed = int(seed) & 0xFFFFFFFFFFFFFFFF
        self.block_m = float(block_m)
        self.per_block = max(1, int(round(density_per_m3 * block_m**3)))
        self.density_per_m3 = self.per_block / block_m**3
        self.max_elements = int(max_elements)
        self._keys = np.zeros(0, np.uint64)  # sorted keys of the cached blocks
        self._slots = np.zeros(0, np.intp)  # their pool slots
        pool = self.max_elements if pool_elements is None else min(int(pool_elements), self.max_elements)
        self._capacity = max(1, pool // self.per_block)
        # Pool, grown on demand up to the capacity: slot s holds scatterers s·M … s·M + M − 1, coordinates first
        # (structure of arrays: the (3, 3) @ (3, n) map to the image is BLAS-fast).
        self._positions = np.zeros((3, 0), np.float32)
        self._amplitudes = np.zeros(0, np.complex64)
        self._last_use = np.zeros(0, np.int64)
        self._clock = 0

    @property
    def cell_m(self) -> float:
        """The block side (the culling cell, as `usvs.imaging.bmode.SpeckleField.cell_m`)."""
        return self.block_m

    @property
    def n_cached(self) -> int:
        """Scatterers held in the pool."""
        return int(len(self._keys) * self.per_block)

    def generate(self, ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scatterers of the blocks ijk (n, 3) int, computed afresh (no cache).

        Returns:
            positions (n, per_block, 3) float32 in {o} (metres) and amplitudes (n, per_block) complex64.
        """
        ijk = np.asarray(ijk, np.int64).reshape(-1, 3)
        M = self.per_block
        u = _uniform(block_keys(self.seed, ijk), M * _DRAWS).reshape(len(ijk), M, _DRAWS)
        corner = ijk.astype(np.float64) * self.block_m
        positions = (corner[:, None, :] + u[..., :3] * self.block_m).astype(np.float32)
        radius = np.sqrt(-np.log(u[..., 3]))  # Box–Muller: E|a|² = 1
        angle = 2.0 * np.pi * u[..., 4]
        return positions, (radius * np.exp(1j * angle)).astype(np.complex64)

    def _fetch(self, ijk: np.ndarray) -> np.ndarray:
        """Pool slots (n,) of the blocks ijk (n, 3), generating the missing ones (evicting the oldest)."""
        keys = block_keys(self.seed, ijk)
        self._clock += 1
        where = np.searchsorted(self._keys, keys)
        hit = where < len(self._keys)
        hit[hit] = self._keys[where[hit]] == keys[hit]
        slots = np.empty(len(keys), np.intp)
        slots[hit] = self._slots[where[hit]]
        missing = np.flatnonzero(~hit)
        if len(missing):
            new = self._free_slots(len(missing), protect=slots[hit])
            positions, amplitudes = self.generate(ijk[missing])
            flat = (new[:, None] * self.per_block + np.arange(self.per_block)).ravel()
            self._positions[:, flat] = positions.reshape(-1, 3).T
            self._amplitudes[flat] = amplitudes.ravel()
            slots[missing] = new
            keys_all = np.concatenate([self._keys, keys[missing]])
            slots_all = np.concatenate([self._slots, new])
            order = np.argsort(keys_all, kind="stable")
            self._keys, self._slots = keys_all[order], slots_all[order]
        self._last_use[slots] = self._clock
        return slots

    def _free_slots(self, n: int, protect: np.ndarray) -> np.ndarray:
        """n pool slots for new blocks: unused ones, else those of the least recently used blocks."""
        used = len(self._keys)
        self._capacity = max(self._capacity, len(protect) + n)  # one request always fits (budget-checked)
        size = len(self._last_use)
        if min(self._capacity, used + n) > size:  # grown geometrically (within the capacity): few copies of the pool
            self._grow(min(self._capacity, max(used + n, 2 * size)) - size)
        taken = np.zeros(len(self._last_use), bool)
        taken[self._slots] = True
        free = np.flatnonzero(~taken)  # the unused slots, ascending: the lowest ones are taken first
        if len(free) >= n:
            return free[:n]
        age = self._last_use.copy()
        age[protect] = np.iinfo(np.int64).max  # blocks of this request stay
        age[free] = -1
        victims = np.argsort(age, kind="stable")[:n]
        keep = ~np.isin(self._slots, victims)
        self._keys, self._slots = self._keys[keep], self._slots[keep]
        return victims

    def _grow(self, slots: int) -> None:
        """`slots` more (unused) pool slots. Slots beyond those a request needs are never read before they are
        assigned, and the lowest free ones are assigned first, so the growth step does not change the pool's
        contents or the slots the blocks get."""
        extra = slots * self.per_block
        self._positions = np.concatenate([self._positions, np.zeros((3, extra), np.float32)], axis=1)
        self._amplitudes = np.concatenate([self._amplitudes, np.zeros(extra, np.complex64)])
        self._last_use = np.concatenate([self._last_use, np.zeros(slots, np.int64)])

    def slab(self, affine: np.ndarray, half_thickness: float, box: tuple[float, float, float, float],
             region: np.ndarray | None = None, fraction_rows: np.ndarray | None = None,
             half_rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scatterers q with |c(q)| < half_thickness, c = affine(q)[2], inside the box, mapped by `affine`.

        The interface of `usvs.imaging.bmode.SpeckleField.slab`.

        Args:
            affine: (3, 4) map from {o} (metres) to output coordinates (a, b, c); the rows may be scaled
                (pixels), c must be the distance to the plane.
            half_thickness: slab half-thickness in the units of c.
            box: (a0, a1, b0, b1): only blocks that may hold points of this box are visited; the points
                returned may lie slightly outside it.
            region: optional (rows, cols) boolean grid over the box, node (i, j) at (a, b) = (j, i): blocks
                whose centre falls on a False node are skipped (pass a mask dilated by a block's reach).
            fraction_rows: optional (n,) thinning table over b (row r covers r − ½ ≤ b < r + ½): a scatterer
                at b, member m of its block's M, is kept when m < ⌈f·M⌉ (a fixed random subset: the draws
                are independent), its amplitude × √(M/⌈f·M⌉), so the mean intensity is unchanged where a
                coarser PSF needs fewer scatterers.
            half_rows: optional (n,) slab half-thickness over b (rows as fraction_rows), each ≤ half_thickness.

        Returns:
            coordinates (3, n) float32 (a, b, c) and amplitudes (n,) complex64.

        Raises:
            usvs.limits.BudgetError: the blocks to visit hold more than `max_elements` scatterers.
        """
        affine = np.asarray(affine, float)
        ijk, row, reach = self._visited_blocks(affine, half_thickness, box, region, fraction_rows, half_rows)
        M = self.per_block
        slots = self._fetch(ijk)
        kept = np.full(len(slots), M, np.intp)
        if fraction_rows is not None:  # the members any row of the block may keep
            kept = np.clip(np.ceil(_window_max(fraction_rows, reach)[row] * M).astype(np.intp), 1, M)
        if fraction_rows is not None and half_rows is not None:
            gather = compiled_bmode.kernel(compiled_bmode.gather_near)
            select = compiled_bmode.kernel(compiled_bmode.select_slab)
            if gather is not None and select is not None:
                return self._slab_compiled(gather, select, affine, ijk, slots, kept, box, fraction_rows, half_rows)
        member = np.arange(int(kept.sum())) - np.repeat(np.cumsum(kept) - kept, kept)
        flat = np.repeat(slots * M, kept) + member
        A = np.take(self._amplitudes, flat)  # np.take / np.compress: several times faster than fancy indexing
        P = affine_map(affine, np.take(self._positions, flat, axis=1))
        a0, a1, b0, b1 = box
        keep = (P[0] > a0) & (P[0] < a1) & (P[1] > b0) & (P[1] < b1)
        if half_rows is None:
            keep &= np.abs(P[2]) < half_thickness
        else:
            keep &= np.abs(P[2]) < np.take(half_rows, P[1].astype(np.intp), mode="clip")
        if fraction_rows is None:
            return np.compress(keep, P, axis=1), np.compress(keep, A)
        # Thinning by each scatterer's own row: member m of M is kept where m < ⌈f·M⌉, its amplitude
        # × √(M / ⌈f·M⌉): a tissue point keeps its scatterers as long as f at its depth allows them.
        own = np.take(_member_counts(fraction_rows, M), (P[1] + np.float32(0.5)).astype(np.intp), mode="clip")
        keep &= member < own
        return np.compress(keep, P, axis=1), np.compress(keep, A) * np.sqrt(np.float32(M) / np.compress(keep, own))

    def _slab_compiled(self, gather, select, affine: np.ndarray, ijk: np.ndarray, slots: np.ndarray,
                       kept: np.ndarray, box, fraction_rows: np.ndarray, half_rows: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """`slab` by the compiled kernels (`usvs.imaging.compiled_bmode`): the scatterers surely outside the slab
        dropped first (a float64 distance with a margin of 10⁻⁵ of the coordinates' magnitude, ~100× the float32
        map's rounding), then the float32 map (`affine_map`, each column its own product: the same floats
        for fewer columns) and `slab`'s float32 tests: the same scatterers in the same order, the same floats."""
        n = int(kept.sum())
        index = np.int32 if len(self._amplitudes) < 2**31 else np.int64  # pool indices: 4 bytes where they fit
        positions, flat = np.empty((3, n), np.float32), np.empty(n, index)
        reach = (np.abs(ijk).max(axis=0) + 1.0) * self.block_m  # |q| per {o} axis over the visited blocks
        margin = 1e-5 * (np.abs(affine[2, :3]) @ reach + abs(affine[2, 3])) + 1e-12
        n = gather(slots.astype(np.int64), kept.astype(np.int64), self.per_block, self._positions, affine[2],
                   float(np.max(half_rows)) + margin, positions, flat)
        P = affine_map(affine, positions[:, :n])
        out, A, own = np.empty((3, n), np.float32), np.empty(n, np.complex64), np.empty(n, np.float32)
        counts = _member_counts(fraction_rows, self.per_block)
        m = select(P, flat, self.per_block, np.asarray(box, np.float32), half_rows, counts, self._amplitudes, out, A,
                   own)
        return out[:, :m], A[:m] * np.sqrt(np.float32(self.per_block) / own[:m])

    def _visited_blocks(self, affine: np.ndarray, half_thickness: float, box, region, fraction_rows,
                        half_rows) -> tuple[np.ndarray, np.ndarray | None, int]:
        """The blocks `slab` visits (arguments as there): block indices ijk (n, 3), each block's row over b
        (n,) (None without row tables) and a block's reach along b in rows; blocks beyond the local slab
        (`half_rows`) and away from `region` are dropped."""
        ijk, centres = self._blocks(affine, half_thickness, box)
        r = 0.5 * self.block_m * np.abs(affine[:, :3]).sum(axis=1)  # reach of a block along a, b, c
        reach = int(np.ceil(r[1])) + 1
        row = None
        if half_rows is not None or fraction_rows is not None:
            n_rows = len(half_rows if half_rows is not None else fraction_rows)
            row = np.clip(np.round(centres[:, 1]).astype(np.intp), 0, n_rows - 1)
        if half_rows is not None:  # blocks beyond the local slab
            near = np.abs(centres[:, 2]) < _window_max(half_rows, reach)[row] + r[2]
            ijk, centres, row = ijk[near], centres[near], row[near]
        if region is not None:  # blocks away from where points are wanted
            i = np.clip(np.round(centres[:, 1]).astype(np.intp), 0, region.shape[0] - 1)
            j = np.clip(np.round(centres[:, 0]).astype(np.intp), 0, region.shape[1] - 1)
            wanted = region[i, j]
            ijk = ijk[wanted]
            row = None if row is None else row[wanted]
        return ijk, row, reach

    def _blocks(self, affine: np.ndarray, half_thickness: float, box) -> np.ndarray:
        """(n, 3) indices of the blocks whose cube may meet the slab and box, budget-checked, and their centres
        (n, 3) in output coordinates.

        Columns of blocks along the {o} axis k closest to the plane normal: for each (i, j) column over the
        box's extent, the k range where the slab passes (so an oblique plane visits only its blocks)."""
        R, t = affine[:, :3], affine[:, 3]
        a0, a1, b0, b1 = box
        corners = np.array([[a, b, c] for a in (a0, a1) for b in (b0, b1)
                            for c in (-half_thickness, half_thickness)], float)
        q = np.linalg.solve(R, (corners - t).T).T  # box corners in {o}
        lo = np.floor(q.min(axis=0) / self.block_m).astype(np.int64)
        hi = np.floor(q.max(axis=0) / self.block_m).astype(np.int64)
        k = int(np.argmax(np.abs(R[2])))
        i, j = [axis for axis in range(3) if axis != k]
        n_columns = float(hi[i] - lo[i] + 1) * float(hi[j] - lo[j] + 1)
        limits.check(n_columns * self.per_block, "speckle_elements", self.max_elements,
                     what="speckle scatterers over the image", hint="use a smaller image or a lower frequency",
                     field="imaging.bmode.frequency_mhz")
        I, J = np.meshgrid(np.arange(lo[i], hi[i] + 1), np.arange(lo[j], hi[j] + 1), indexing="ij")
        I, J = I.ravel(), J.ravel()
        b, r = self.block_m, 0.5 * self.block_m * np.abs(R).sum(axis=1)
        # Slab |R2·q + t2| < h + r2 at the column centre, solved for q_k, widened by the column's cross-section.
        base = R[2, i] * (I + 0.5) * b + R[2, j] * (J + 0.5) * b + t[2]
        spread = 0.5 * b * (abs(R[2, i]) + abs(R[2, j]))
        ends = np.stack([(-(half_thickness + r[2]) - base), (half_thickness + r[2] - base)]) / R[2, k]
        k0 = np.floor((ends.min(axis=0) - spread / abs(R[2, k])) / b).astype(np.int64)
        k1 = np.floor((ends.max(axis=0) + spread / abs(R[2, k])) / b).astype(np.int64)
        k0, k1 = np.maximum(k0, lo[k]), np.minimum(k1, hi[k])
        count = np.maximum(k1 - k0 + 1, 0)
        limits.check(float(count.sum() * self.per_block), "speckle_elements", self.max_elements,
                     what="speckle scatterers near the image plane",
                     hint="use a smaller image or a lower frequency", field="imaging.bmode.frequency_mhz")
        column = np.repeat(np.arange(len(I)), count)
        ijk = np.empty((len(column), 3), np.int64)
        ijk[:, i], ijk[:, j] = I[column], J[column]
        ijk[:, k] = np.repeat(k0, count) + np.arange(len(column)) - np.repeat(np.cumsum(count) - count, count)
        c = (ijk + 0.5) * b @ R.T + t
        near = (np.abs(c[:, 2]) < half_thickness + r[2]) & (c[:, 0] > a0 - r[0]) & (c[:, 0] < a1 + r[0]) & (
            c[:, 1] > b0 - r[1]) & (c[:, 1] < b1 + r[1])
        return ijk[near], c[near]
