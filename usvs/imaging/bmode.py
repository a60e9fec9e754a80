"""Simulated B-mode images of a linear ultrasound probe: an organ in its medium (the paper's section IV-B
images, and organs inside tissue).

The image is the envelope of a complex baseband (IQ) echo signal, log-compressed to 8 bits. The
physics is the linear convolution model of pulse–echo imaging:

    IQ(x, y) = Σ_j a_j·e_j·L(x_j, y_j)·h_z(z_j; y_j)·e^{2i k0 y_j}·g(x − x_j, y − y_j; y)  +  walls  +  noise

- Tissue: point scatterers fixed in the organ frame {o}, circular complex Gaussian amplitudes a_j, either
  organ-only (`SpeckleField`, a pre-drawn box) or everywhere (`usvs.imaging.speckle.TissueSpeckle`, generated
  per block on demand, `tissue_speckle`): `scatterers_per_cell` in the resolution cell, thinned by a fixed
  subset where the cell is larger. Each frame takes those within ±ELEVATION_CUTOFF·σ_e(y) of the plane;
  e_j is the backscatter amplitude of the tissue the scatterer lies in: the organ's (`organ_echo_db`)
  inside the section (exact even–odd test over all its loops), the medium's (`medium_echo_db`) outside, or
  none (water, ``medium_speckle`` false), times a slowly varying tissue-fixed texture (`medium_texture_db`,
  `organ_texture_db`). h_z(z; y) = exp(−z²/2σ_e(y)²) is the elevation profile of the lens; e^{2i k0 y_j}
  (k0 = 2π f/c) the carrier's two-way phase. The speckle is Rayleigh, moves with the tissue and
  decorrelates out of plane as the slab of scatterers changes (≈ exp(−Δz²/2σ_e²) in intensity). Amplitudes
  are normalised row by row so that unit-backscatter tissue has unit rms at every depth before losses.
- PSF: g = exp(−x²/2σ_l(y)² − y²/2σ_a²), σ from the pulse (bandwidth), the aperture and transmit focus
  (lateral, depth-dependent) and the lens (elevation) as `usvs.imaging.beam` models them (fitted to PyMUST),
  with the display's pixel added in quadrature: one axial pass, then lateral passes per band of rows. The
  RF carrier is carried by the scatterer phase: only its baseband equivalent can be sampled on the pixels.
  Scatterers are splatted bilinearly at positions rounded to half a pixel (`_splat`).
- Inclusions (`render_bmode`'s ``inclusions``, `usvs.imaging.medium.Inclusion`): other structures cut by the
  plane (a vessel, a cyst, a calcification), each with its own backscatter (or none), attenuation and
  impedance; inside them their material replaces the organ's or the medium's.
- Walls: the organ surface is a specular reflector of pressure reflection coefficient
  R = (Z_organ − Z_medium)/(Z_organ + Z_medium): coherent line reflectors along every loop of the section
  with amplitude |R|·`specular_scale`·|n_y|^`specular_exponent` (unit speckle rms), n the outward normal in
  {s}: strongest where the surface faces the beam, vanishing at grazing incidence.
- Losses along each beam line (image column): two-way attenuation 2·α·f·path, α the medium's above and
  around the organ and the organ's along the path inside it (dB/cm/MHz); with `shadowing` each wall crossing
  removes R² + `shadow_strength` of the intensity from everything deeper (shadows behind strong reflectors,
  enhancement behind a less attenuating organ follow).
- Electronic noise: complex white Gaussian noise filtered by the PSF, rms `noise_std` (unit speckle rms),
  added before the TGC, so it rises at depth like a scanner's. Noise frames are crops of a fixed noise bank.
- TGC (`depth_gain_db`): a depth-only gain computed from the image itself, like a scanner's automatic
  gain (the lateral mean of the above-noise pixels per depth, smoothed, monotone), or a fixed slope; it never
  sees the section. Then `gain_db`.
- Log compression: 255 (white) is the unit speckle rms + WHITE_DB dB, 0 is `dynamic_range_db` below.

Pixels exist only here (and in `usvs.imaging.segment`). Image column u (0 … W−1) and row v (0 … H−1) are
pixel centres at x = (u − (W − 1)/2)·p, y = (v + 1/2)·p in {s} (`pixel_to_plane`, `plane_to_pixel`;
on (..., 2) arrays `pixel_to_probe`, `probe_to_pixel`): the image is centred laterally on the probe
axis and row 0 covers depths [0, p] below the transducer face.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from usvs import limits
from usvs.imaging import compiled_bmode
from usvs.imaging.beam import axial_sigma_m, display_sigma, elevation_sigma_m, lateral_sigma_m
from usvs.imaging.bmode_params import BmodeParams, pixel_to_plane, probe_to_pixel
from usvs.imaging.bmode_params import pixel_to_probe as pixel_to_probe  # re-exported
from usvs.imaging.bmode_params import plane_to_pixel as plane_to_pixel  # re-exported
from usvs.imaging.medium import reflection_coefficient
from usvs.imaging.speckle import TissueSpeckle, affine_map, value_noise

#: White level of the log compression, in dB above the tissue speckle rms at gain_db = 0.
WHITE_DB = 20.0
#: Tissue scatterers are taken within ±ELEVATION_CUTOFF·σ_e(y) of the image plane (σ_e: the elevation PSF at
#: depth y, `usvs.imaging.beam.elevation_sigma_m`).
ELEVATION_CUTOFF = 2.0
#: Boundary echo sampling step along the contour, in pixels.
_BOUNDARY_STEP_PX = 0.5


class _Loops(NamedTuple):
    """Closed polygons (the loops of a section, holes included) as one vertex array: vertex k's edge goes to
    vertex nxt[k] of the same loop."""

    uv: np.ndarray  # (N, 2) float, pixel coordinates
    nxt: np.ndarray  # (N,) intp

    @classmethod
    def of(cls, contours) -> _Loops:
        """The loops of a list of (n_i, 2) contours."""
        sizes = [len(c) for c in contours]
        start = np.repeat(np.cumsum([0, *sizes[:-1]]), sizes)
        k = np.arange(sum(sizes))
        last = np.repeat(np.cumsum(sizes) - 1, sizes)
        return cls(np.concatenate([np.asarray(c, float) for c in contours]), np.where(k == last, start, k + 1))

    def shifted(self, offset) -> _Loops:
        return _Loops(self.uv - offset, self.nxt)


def _row_crossings(loops: _Loops, rows: int, scale: float = 1.0,
                   origin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Where the closed polygons (pixel coordinates) cross the horizontal lines v = origin + r/scale,
    r = 0 … rows−1: row indices r and crossing abscissae u (half-open rule: an edge from v_a to v_b
    crosses the lines with min ≤ v < max, so every vertex is counted once)."""
    q = loops.uv
    x0, y0 = q[:, 0], (q[:, 1] - origin) * scale
    x1, y1 = x0[loops.nxt], y0[loops.nxt]
    r0 = np.clip(np.ceil(np.minimum(y0, y1)), 0, rows).astype(np.intp)
    r1 = np.clip(np.ceil(np.maximum(y0, y1)), 0, rows).astype(np.intp)
    count = r1 - r0
    e = np.repeat(np.arange(len(q)), count)
    r = np.repeat(r0, count) + (np.arange(len(e)) - np.repeat(np.cumsum(count) - count, count))
    return r, x0[e] + (r - y0[e]) * (x1[e] - x0[e]) / (y1[e] - y0[e])


def _fill(loops: _Loops, shape: tuple[int, int]) -> np.ndarray:
    """uint8 raster (1 inside) of closed polygons in pixel coordinates: pixel centre (u, v) = (j, i)
    is inside by the even–odd rule (exact, unlike `cv2.fillPoly`, which also takes the pixels the
    edges touch). Each crossing of a pixel row toggles the pixels to its right."""
    h, w = shape
    r, xc = _row_crossings(loops, h)
    col = np.clip(np.ceil(xc), 0, w).astype(np.intp)
    toggles = np.bincount(r * (w + 1) + col, minlength=h * (w + 1)).reshape(h, w + 1)[:, :w]
    return (np.cumsum(toggles, axis=1, dtype=np.int16) & 1).astype(np.uint8)


def _crossing_table(loops: _Loops, bands: int = 16) -> tuple[np.ndarray, np.float32]:
    """The crossings of the closed polygons (pixel coordinates) with the centre lines of bands 1/`bands` pixel
    high, v = v_min + (b + ½)/bands: (rows + 2, k) float32, each band's crossings sorted, +inf padded, with a
    band of +inf above and below (no crossing: outside); and v_start (float32), the v where the padded table's
    band 0 starts (a point's band is ⌊clip((v − v_start)·bands, 0, rows + 1)⌋)."""
    v_min = float(np.min(loops.uv[:, 1]))
    rows = int(np.ceil((float(np.max(loops.uv[:, 1])) - v_min) * bands)) + 1
    r, xc = _row_crossings(loops, rows, bands, v_min + 0.5 / bands)  # band b: v = v_min + (b + ½)/bands
    order = np.lexsort((xc, r))
    r, xc = r[order], xc[order]
    per_row = np.bincount(r, minlength=rows)
    k = int(per_row.max()) if len(r) else 0
    table = np.full((rows + 2, max(k, 1)), np.inf, np.float32)  # the crossings of each band, sorted
    table[1 + r, np.arange(len(r)) - np.repeat(np.cumsum(per_row) - per_row, per_row)] = xc
    return table, np.float32(v_min - 1.0 / bands)


def _inside_points(loops: _Loops, u: np.ndarray, v: np.ndarray, bands: int = 16) -> np.ndarray:
    """Boolean (n,): points (u, v) (pixel coordinates) inside the closed polygons, even–odd rule,
    exact in u and to 1/`bands` pixel in v (each point is tested on its band's centre line)."""
    table, v_start = _crossing_table(loops, bands)
    b = np.clip((v - v_start) * np.float32(bands), 0, len(table) - 1).astype(np.intp)
    if table.shape[1] == 2:  # one span per row (convex-like rows): inside between the two crossings
        return (table[b, 0] < u) & (u <= table[b, 1])
    left = np.zeros(len(u), np.uint8)
    for c in range(table.shape[1]):
        left += table[b, c] < u
    return (left & 1).astype(bool)


def inside_mask(contour: np.ndarray | None, params: BmodeParams) -> np.ndarray:
    """Boolean (H, W) mask of the pixels whose centre lies inside the section.

    contour: (N, 2) section contour in metres in {s} (either winding), or None (all False).
    Exact even–odd rule on the pixel centres.
    """
    if contour is None or len(contour) < 3:
        return np.zeros(params.shape, bool)
    return _fill(_Loops.of([probe_to_pixel(contour, params)]), params.shape).astype(bool)


# ----------------------------------------------------------------------------------------------
# Tissue scatterers


def speckle_elements(bounds_m, density_per_m3: float = 4e10, cell_m: float = 1e-3) -> float:
    """Scatterers a `SpeckleField` over the box `bounds_m` (2, 3) would hold, computed without allocating
    (a float: inf when the box is absurdly large).

    Raises:
        ValueError: bounds not (2, 3) finite with upper > lower corner, or density or cell not > 0.
    """
    bounds = np.asarray(bounds_m, float)
    if bounds.shape != (2, 3) or not np.all(np.isfinite(bounds)) or not np.all(bounds[1] > bounds[0]):
        raise ValueError(f"bounds_m must be (2, 3) finite with upper > lower corner, got {bounds.tolist()}")
    if not (density_per_m3 > 0.0 and cell_m > 0.0):
        raise ValueError("density_per_m3 and cell_m must be > 0")
    n_cells = np.maximum(np.ceil((bounds[1] - bounds[0]) / cell_m), 1.0)
    return float(np.prod(n_cells) * max(1, round(density_per_m3 * cell_m**3)))


class SpeckleField:
    """Random point scatterers fixed in the organ frame {o}: the tissue's acoustic texture.

    The box `bounds_m` is divided into cubic cells of side `cell_m`; each cell holds the same number
    M = round(density·cell³) of scatterers at uniform random positions, with circular complex
    Gaussian amplitudes of unit mean power. Everything is drawn once from `seed`: the same seed
    gives the same tissue. Per frame only the cells near the image plane are visited
    (`near_plane`). Memory ≈ 20 bytes per scatterer.

    Args:
        seed: random seed.
        bounds_m: (2, 3) lower and upper corners of the box in {o}, metres (e.g. trimesh
            ``mesh.bounds`` with a margin). The organ must lie inside: there is no tissue texture
            outside the box.
        density_per_m3: scatterer number density (default 40 per mm³).
        cell_m: cell side in metres (only a speed trade-off: cells are culled against the slab).
        max_elements: budget of scatterers (`usvs.limits.SPECKLE_ELEMENTS`), checked before allocating.

    Raises:
        ValueError: bad bounds, density or cell; `usvs.limits.BudgetError`: more scatterers than `max_elements`.
    """

    def __init__(self, seed: int, bounds_m, density_per_m3: float = 4e10, cell_m: float = 1e-3,
                 max_elements: int = limits.SPECKLE_ELEMENTS) -> None:
        bounds = np.asarray(bounds_m, float)
        limits.check(speckle_elements(bounds, density_per_m3, cell_m), "speckle_elements", max_elements,
                     what="speckle scatterers", hint="use a smaller organ (organ.semi_axes_m, organ.scale)",
                     field="limits.speckle_elements")
        self.seed = int(seed)
        self.cell_m = float(cell_m)
        n_cells = np.maximum(np.ceil((bounds[1] - bounds[0]) / cell_m).astype(int), 1)
        self.bounds_m = np.array([bounds[0], bounds[0] + n_cells * cell_m])
        self.per_cell = max(1, round(density_per_m3 * cell_m**3))
        self.density_per_m3 = self.per_cell / cell_m**3
        idx = np.stack(np.meshgrid(*[np.arange(n) for n in n_cells], indexing="ij")).reshape(3, -1)
        centres = self.bounds_m[0][:, None] + (idx + 0.5) * cell_m  # (3, C)
        rng = np.random.default_rng(self.seed)
        jitter = rng.uniform(-0.5, 0.5, (3, centres.shape[1], self.per_cell)) * cell_m
        # Coordinates first (structure of arrays): (3, 3) @ (3, n) products are BLAS-fast.
        self._centres = centres.astype(np.float32)
        self._positions = (centres[:, :, None] + jitter).astype(np.float32)  # (3, C, M) in {o}
        amp = rng.standard_normal((centres.shape[1], self.per_cell, 2), dtype=np.float32)
        self._amplitudes = (amp * np.float32(0.5**0.5)).view(np.complex64)[..., 0]  # (C, M)

    @classmethod
    def for_ellipsoid(cls, axes, seed: int, margin_m: float = 3e-3, **kwargs) -> SpeckleField:
        """A field covering the ellipsoid of semi-axes `axes` (3,) centred in {o}, plus a margin."""
        half = np.asarray(axes, float) + margin_m
        return cls(seed, np.array([-half, half]), **kwargs)

    @classmethod
    def around(cls, bounds_m, seed: int, margin_m: float = 3e-3, **kwargs) -> SpeckleField:
        """A field covering the box `bounds_m` (2, 3) in {o} (e.g. trimesh ``mesh.bounds``) plus a margin."""
        b = np.asarray(bounds_m, float)
        return cls(seed, np.array([b[0] - margin_m, b[1] + margin_m]), **kwargs)

    @property
    def n_scatterers(self) -> int:
        return int(self._amplitudes.size)

    def near_plane(self, sMo: np.ndarray, half_thickness_m: float,
                   box_xy_m: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Scatterers within the slab |z| < half_thickness of the image plane and the box in {s}.

        Args:
            sMo: (4, 4) pose of {o} in {s}.
            half_thickness_m: slab half-thickness in metres.
            box_xy_m: (x0, x1, y0, y1) in-plane box in {s}, metres.

        Returns:
            positions (3, n) float32 in {s} (metres, coordinates first) and amplitudes (n,) complex64.
        """
        P, A = self.slab(sMo[:3], half_thickness_m, box_xy_m)
        x0, x1, y0, y1 = box_xy_m
        m = (P[0] > x0) & (P[0] < x1) & (P[1] > y0) & (P[1] < y1)
        return P[:, m], A[m]

    def slab(self, affine: np.ndarray, half_thickness: float, box: tuple[float, float, float, float],
             region: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scatterers q with |c(q)| < half_thickness, c = affine(q)[2], mapped by `affine`.

        Args:
            affine: (3, 4) map from {o} (metres) to output coordinates (a, b, c), e.g. sMo[:3] for
                {s}; c must be the distance to the image plane.
            half_thickness: slab half-thickness in the units of c.
            box: (a0, a1, b0, b1): only the cells that may hold points of this box are visited; the
                points returned may lie slightly outside it.
            region: optional (rows, cols) boolean grid over the box, node (i, j) at (a, b) = (j, i)
                (a0 = b0 = −½): cells whose centre falls on a False node are skipped (pass a mask
                dilated by the cell half extent).

        Returns:
            coordinates (3, n) float32 (a, b, c) and amplitudes (n,) complex64.
        """
        M = np.asarray(affine, np.float32)
        R, t = M[:, :3], M[:, 3:]
        a0, a1, b0, b1 = box
        r = 0.5 * self.cell_m * np.abs(R).sum(axis=1)  # half extent of a cell along each output axis
        near = np.flatnonzero(np.abs(R[2] @ self._centres + t[2]) < half_thickness + r[2])
        c = R[:2] @ self._centres[:, near] + t[:2]
        ok = (c[0] > a0 - r[0]) & (c[0] < a1 + r[0]) & (c[1] > b0 - r[1]) & (c[1] < b1 + r[1])
        cells, c = near[ok], c[:, ok]
        if region is not None:
            i = np.clip((c[1] + np.float32(0.5)).astype(np.intp), 0, region.shape[0] - 1)
            j = np.clip((c[0] + np.float32(0.5)).astype(np.intp), 0, region.shape[1] - 1)
            cells = cells[region[i, j]]
        P = affine_map(M, self._positions[:, cells].reshape(3, -1))
        m = np.abs(P[2]) < half_thickness
        return P[:, m], self._amplitudes[cells].reshape(-1)[m]


# ----------------------------------------------------------------------------------------------
# Image formation


def scatterer_density(params: BmodeParams) -> float:
    """Tissue scatterer density (per m³) for `params.scatterers_per_cell` in the smallest resolution cell
    2.355³·σ_l·σ_a·σ_e of the image (display σ: the pixels bound the cell from below); rows with larger cells
    use a fixed subset of them (`TissueSpeckle.slab` thinning)."""
    return params.scatterers_per_cell / float(np.min(_cell_volume(params, _row_depths(params))))


def _row_depths(params: BmodeParams) -> np.ndarray:
    """Depths y (H,) of the pixel rows' centres, metres."""
    return (np.arange(params.depth_px) + 0.5) * params.pixel_size_m


@lru_cache(maxsize=16)
def _rows_need(params: BmodeParams) -> np.ndarray:
    """(H,) scatterer density (per m³) each row needs for `scatterers_per_cell` in its resolution cell (read-only)."""
    need = params.scatterers_per_cell / _cell_volume(params, _row_depths(params))
    need.flags.writeable = False
    return need


def _cell_volume(params: BmodeParams, y) -> np.ndarray:
    """Resolution cell 2.355³·σ_l·σ_a·σ_e (m³) at depths y (display σ in the image plane)."""
    p = params.pixel_size_m
    sl = display_sigma(lateral_sigma_m(params, y), p)
    return 2.355**3 * sl * float(display_sigma(axial_sigma_m(params), p)) * elevation_sigma_m(params, y)


@lru_cache(maxsize=16)
def _thinning(params: BmodeParams, density_per_m3: float) -> np.ndarray:
    """(H,) fraction of the tissue scatterers each row needs for `scatterers_per_cell` in its cell (≤ 1)."""
    return np.minimum(_rows_need(params) / density_per_m3, 1.0).astype(np.float32)


def tissue_speckle(params: BmodeParams, seed: int, max_elements: int = limits.SPECKLE_ELEMENTS) -> TissueSpeckle:
    """The tissue of a scene: scatterers fixed in {o} at `scatterer_density`, generated per block on demand;
    the pool keeps about four images' worth of blocks (a probe moving between frames regenerates little)."""
    density = scatterer_density(params)
    block = TissueSpeckle(seed, density).block_m
    slab = 2.0 * ELEVATION_CUTOFF * float(np.max(_elevation_rows(params))) + 2.0 * block
    pool = 4.0 * density * (params.width_m + 2.0 * block) * (params.depth_m + 2.0 * block) * slab
    return TissueSpeckle(seed, density, max_elements=max_elements, pool_elements=int(min(pool, max_elements)))


def frame_scatterers(params: BmodeParams) -> float:
    """Scatterers one image of tissue takes (density × field of view × slab), computed without allocating."""
    need = _rows_need(params)  # per row, after thinning
    slab = 2.0 * ELEVATION_CUTOFF * _elevation_rows(params)
    return float(np.sum(need * slab) * params.pixel_size_m * params.width_m)


def _elevation_rows(params: BmodeParams) -> np.ndarray:
    """σ_e (H,) at the pixel rows' depths, metres."""
    return elevation_sigma_m(params, _row_depths(params))


class _Psf(NamedTuple):
    """The sampled PSF of an image: axial kernel, lateral kernels per band of rows, per-row tables."""

    axial: np.ndarray  # (ka,) float32, peak 1
    bands: tuple[tuple[slice, np.ndarray], ...]  # (rows, lateral kernel (kl,) float32)
    lateral_px: np.ndarray  # (H,) float32 display σ_l in pixels
    elevation_m: np.ndarray  # (H,) float32 σ_e
    energy: np.ndarray  # (H,) p²·E[Σ k²] of one scatterer's kernel (m²), splat included
    noise_energy: np.ndarray  # (H,) Σ k² of the sampled kernel (pixels)


def _gauss(sigma_px: float) -> np.ndarray:
    r = max(1, int(np.ceil(3.0 * sigma_px)))
    return np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2).astype(np.float32)


def _mean_square(g: np.ndarray) -> float:
    """E[Σ k²] of a kernel applied to a point rounded to half a pixel (with probability ½ per axis the mean of
    two neighbouring samples, `_splat`)."""
    g = g.astype(float)
    return 0.5 * float((g**2).sum() + ((0.5 * (g[1:] + g[:-1])) ** 2).sum() + 0.5 * g[0] ** 2)


#: Most bands of rows with their own lateral kernel (the lateral PSF varies with depth).
_LATERAL_BANDS = 24


@lru_cache(maxsize=8)
def _psf(params: BmodeParams) -> _Psf:
    H, p = params.depth_px, params.pixel_size_m
    y = _row_depths(params)
    axial = _gauss(float(display_sigma(axial_sigma_m(params), p)) / p)
    lateral = display_sigma(lateral_sigma_m(params, y), p) / p
    edges = np.linspace(0, H, min(H, _LATERAL_BANDS) + 1).round().astype(int)
    bands, energy, noise = [], np.empty(H), np.empty(H)
    for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
        kx = _gauss(float(np.mean(lateral[r0:r1])))
        bands.append((slice(r0, r1), kx))
        energy[r0:r1] = p**2 * _mean_square(kx) * _mean_square(axial)
        noise[r0:r1] = float((kx.astype(float) ** 2).sum() * (axial.astype(float) ** 2).sum())
    return _Psf(axial, tuple(bands), lateral.astype(np.float32), _elevation_rows(params).astype(np.float32),
                energy.astype(np.float32), noise.astype(np.float32))


@lru_cache(maxsize=4)
def _noise_bank(H: int, W: int) -> np.ndarray:
    """(2H, 2W) circular complex white Gaussian noise of unit power, drawn once per image size (fixed seed; cached,
    read-only); each frame crops an (H, W) window at a random offset and turns it by a random phase, ~20x cheaper
    than drawing fresh normals."""
    noise = np.random.default_rng(0x5EED).standard_normal((2 * H, 2 * W, 2), dtype=np.float32)
    bank = (noise * np.float32(0.5**0.5)).view(np.complex64)[..., 0]
    bank.flags.writeable = False
    return bank


def _splat(h: int, w: int, u: np.ndarray, v: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(h, w) image of weights (n,) (real or complex) splatted at sub-pixel positions (u, v) (pixel
    units) bilinearly, positions quantised to half a pixel: each weight goes to the nearest node of
    the half-pixel grid, which a tent filter ([½, 1, ½] per axis) brings back to pixels. That is
    bilinear interpolation of positions rounded to ½ px, at the cost of one bincount (complex weights: compiled,
    `usvs.imaging.compiled_bmode.splat_complex`, once numba is loaded). Points must satisfy −0.25 < u < w − 0.75
    and −0.25 < v < h − 0.75."""
    H2, W2 = 2 * h, 2 * w
    half = np.float32(0.5)
    splat = compiled_bmode.kernel(compiled_bmode.splat_complex) if np.iscomplexobj(weights) else None
    if splat is not None:  # compiled: the same float64 sums in the same order
        sums = np.zeros((H2 * W2, 2))
        splat(u, v, weights, W2, sums)
        fine = sums.astype(np.float32).reshape(H2, W2, 2)
    else:
        idx = ((v + v + half).astype(np.intp)) * W2 + (u + u + half).astype(np.intp)
        if np.iscomplexobj(weights):
            fine = np.empty((H2, W2, 2), np.float32)
            fine[..., 0] = np.bincount(idx, weights.real, minlength=H2 * W2).reshape(H2, W2)
            fine[..., 1] = np.bincount(idx, weights.imag, minlength=H2 * W2).reshape(H2, W2)
        else:
            fine = np.bincount(idx, weights, minlength=H2 * W2).astype(np.float32).reshape(H2, W2)
    fine = cv2.sepFilter2D(fine, -1, _TENT, _TENT, borderType=cv2.BORDER_CONSTANT)[::2, ::2]
    return np.ascontiguousarray(fine).view(np.complex64)[..., 0] if np.iscomplexobj(weights) else fine


_TENT = np.array([0.5, 1.0, 0.5], np.float32)


def _boundary_samples(loops: _Loops, normals: np.ndarray, q: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (u, v) every ≤ _BOUNDARY_STEP_PX along the loops (pixel coordinates) and their
    reflector weights length·|n_y|^q (length in pixels); normals (N, 3), one per edge."""
    d = loops.uv[loops.nxt] - loops.uv
    length = np.hypot(d[:, 0], d[:, 1])
    n = np.maximum(1, np.ceil(length / _BOUNDARY_STEP_PX).astype(np.intp))
    seg = np.repeat(np.arange(len(loops.uv)), n)
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n) + 0.5) / n[seg]
    pts = loops.uv[seg] + d[seg] * frac[:, None]
    weight = (length / n * np.abs(normals[:, 1]) ** q)[seg]
    return pts[:, 0], pts[:, 1], weight


class _Layer(NamedTuple):
    """One material cut by the image plane, in region pixels: the organ, or an inclusion inside the world."""

    loops: _Loops  # its loops (holes included)
    mask: np.ndarray  # (h, w) uint8 inside
    normals: np.ndarray  # (N, 3) unit outward normals of the loops' edges in {s}
    echo: float  # backscatter amplitude (0: anechoic)
    texture_db: float  # rms of the tissue texture inside
    alpha: float  # attenuation, dB/cm/MHz
    reflection: float  # pressure reflection coefficient of its wall against what surrounds it


class _Region(NamedTuple):
    """The part of the image that holds echoes: rows × cols, and the materials cut in it (organ first)."""

    rows: slice
    cols: slice
    layers: tuple[_Layer, ...]
    organ: _Layer | None  # layers[0] when the plane cuts the organ


def _loops(section) -> list:
    """The loops of `section`: None, one section (``contour`` (N, 2) m, ``normals`` (N, 3)) or a sequence of
    them (every loop of the plane's cut, `usvs.imaging.section.section_loops`); loops of < 3 points dropped."""
    if section is None:
        return []
    loops = [section] if hasattr(section, "contour") else list(section)
    return [loop for loop in loops if loop is not None and len(loop.contour) >= 3]


def _materials(section, params: BmodeParams, inclusions) -> list[tuple[list, float, float, float, float]]:
    """(loops, echo amplitude, texture rms dB, α, impedance) of the organ and of each inclusion cut."""
    out = []
    if _loops(section):
        out.append((_loops(section), 10.0 ** (params.organ_echo_db / 20.0), params.organ_texture_db,
                    params.attenuation_db_cm_mhz, params.organ_impedance_mrayl))
    for cut, inclusion in inclusions:
        if _loops(cut):
            echo = 0.0 if inclusion.echo_db is None else 10.0 ** (inclusion.echo_db / 20.0)
            out.append((_loops(cut), echo, 0.0, inclusion.attenuation_db_cm_mhz, inclusion.impedance_mrayl))
    return out


def _region(section, params: BmodeParams, inclusions=()) -> _Region | None:
    """The whole image for a scattering medium, else the bounding box of what is cut (None: nothing to image).
    An inclusion's wall reflects against the organ when its first loop starts inside the organ, else the medium."""
    H, W = params.shape
    materials = _materials(section, params, inclusions)
    if not materials:
        return _Region(slice(0, H), slice(0, W), (), None) if params.medium_speckle else None
    uv = probe_to_pixel(np.concatenate([loop.contour for m in materials for loop in m[0]]), params)
    lo = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
    hi = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 1, [W - 1, H - 1])
    if params.medium_speckle:
        lo, hi = np.array([0, 0]), np.array([W - 1, H - 1])
    elif np.any(hi - lo < 2):
        return None  # the section is outside the image
    shape = (hi[1] - lo[1] + 1, hi[0] - lo[0] + 1)
    has_organ = bool(_loops(section))
    layers: list[_Layer] = []
    for k, (loops, echo, texture, alpha, impedance) in enumerate(materials):
        local = _Loops.of([probe_to_pixel(loop.contour, params) for loop in loops]).shifted(lo)
        around = params.medium_impedance_mrayl
        if k and has_organ and _inside_points(layers[0].loops, local.uv[:1, 0], local.uv[:1, 1])[0]:
            around = params.organ_impedance_mrayl
        normals = np.concatenate([np.asarray(loop.normals, float) for loop in loops])
        layers.append(_Layer(local, _fill(local, shape), normals, echo, texture, alpha,
                             reflection_coefficient(around, impedance)))
    return _Region(slice(lo[1], hi[1] + 1), slice(lo[0], hi[0] + 1), tuple(layers), layers[0] if has_organ else None)


def _slab(region: _Region, sMo: np.ndarray, params: BmodeParams, field) -> tuple[np.ndarray, np.ndarray]:
    """The tissue scatterers near the image plane in the region: (3, n) float32 (u, v) region pixels and z
    metres, and their amplitudes (n,) complex64; within ±ELEVATION_CUTOFF·σ_e(v) of the plane. In water only
    the cells or blocks near what is cut are visited."""
    p, psf = params.pixel_size_m, _psf(params)
    v_lo, u_lo = region.rows.start, region.cols.start
    h, w = region.rows.stop - v_lo, region.cols.stop - u_lo
    to_roi = np.diag([1.0 / p, 1.0 / p, 1.0]) @ np.asarray(sMo, float)[:3]
    to_roi[:2, 3] += [0.5 * (params.width_px - 1) - u_lo, -0.5 - v_lo]
    half_rows = ELEVATION_CUTOFF * psf.elevation_m[v_lo:v_lo + h]
    box = (-0.25, w - 0.75, -0.25, h - 0.75)
    near = None
    if region.layers and not params.medium_speckle:
        reach = int(np.ceil(0.5 * field.cell_m * np.abs(to_roi[:2, :3]).sum(axis=1).max())) + 1
        cut = np.bitwise_or.reduce([layer.mask for layer in region.layers if layer.echo > 0] or [region.layers[0].mask])
        near = cv2.dilate(cut, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * reach + 1,) * 2)).view(bool)
    if isinstance(field, TissueSpeckle):  # thinned where the resolution cell is larger than at the focus
        fraction = _thinning(params, field.density_per_m3)[v_lo:v_lo + h]
        return field.slab(to_roi, float(half_rows.max()), box, near, fraction_rows=fraction, half_rows=half_rows)
    P, A = field.slab(to_roi, float(half_rows.max()), box, near)
    keep = (P[0] > -0.25) & (P[0] < w - 0.75) & (P[1] > -0.25) & (P[1] < h - 0.75)
    keep &= np.abs(P[2]) < half_rows[np.clip(P[1].astype(np.intp), 0, h - 1)]
    return P[:, keep], A[keep]


def _echo(region: _Region, P: np.ndarray, params: BmodeParams) -> np.ndarray:
    """(n,) float32 backscatter amplitude of the scatterers at P (region pixels): the medium's (0 for water),
    the organ's inside the section, an inclusion's inside it (later layers win). Compiled
    (`usvs.imaging.compiled_bmode.inside_layer`) once numba is loaded: the same comparisons."""
    echo = np.full(P.shape[1], 10.0 ** (params.medium_echo_db / 20.0) if params.medium_speckle else 0.0, np.float32)
    inside = compiled_bmode.kernel(compiled_bmode.inside_layer)
    for layer in region.layers:
        lo, hi = layer.loops.uv.min(axis=0), layer.loops.uv.max(axis=0)
        if inside is not None:
            table, v_start = _crossing_table(layer.loops)
            inside(P[0], P[1], lo, hi, table, v_start, np.float32(16), np.float32(layer.echo), echo)
            continue
        box = np.flatnonzero((P[0] >= lo[0]) & (P[0] <= hi[0]) & (P[1] >= lo[1]) & (P[1] <= hi[1]))
        echo[box[_inside_points(layer.loops, P[0, box], P[1, box])]] = layer.echo
    return echo


def _scatterers(region: _Region, sMo: np.ndarray, params: BmodeParams, field) -> np.ndarray:
    """The tissue scatterers of the region, weighted and splatted: (h, w) complex64 reflectivity in units of
    the unit-backscatter speckle rms, before attenuation and PSF. Weight of a scatterer at depth y, distance z
    from the plane: echo·exp(−z²/2σ_e(y)²)·e^{2i k0 y} / rms(y)."""
    p, psf = params.pixel_size_m, _psf(params)
    v_lo = region.rows.start
    h, w = region.rows.stop - v_lo, region.cols.stop - region.cols.start
    P, A = _slab(region, sMo, params, field)
    echo = _echo(region, P, params)
    if not params.medium_speckle:
        keep = echo > 0
        P, A, echo = np.compress(keep, P, axis=1), np.compress(keep, A), np.compress(keep, echo)
    row = P[1].astype(np.intp)  # P[1] > −¼: row of the pixel centre below (clipped)
    se = psf.elevation_m[v_lo:v_lo + h]
    norm = (1.0 / np.sqrt(field.density_per_m3 * np.sqrt(np.pi) * se * psf.energy[v_lo:v_lo + h])).astype(np.float32)
    amp = echo * np.take(norm, row, mode="clip")
    amp *= np.exp(P[2] * P[2] * np.take(np.float32(-0.5) / (se * se), row, mode="clip"))
    phase = (P[1] + np.float32(0.5 + v_lo)) * np.float32(2.0 * params.wavenumber * p)  # 2·k0·y
    weights = np.empty(len(amp), np.complex64)
    weights.real = amp * np.cos(phase)
    weights.imag = amp * np.sin(phase)
    weights *= A
    return _splat(h, w, P[0], P[1], weights)


def _walls(region: _Region, params: BmodeParams) -> list[np.ndarray]:
    """Per layer, (h, w) float32 normal-incidence-equivalent wall crossings splatted on the region."""
    h, w = region.rows.stop - region.rows.start, region.cols.stop - region.cols.start
    out = []
    for layer in region.layers:
        bu, bv, bw = _boundary_samples(layer.loops, layer.normals, params.specular_exponent)
        ok = (bu > -0.25) & (bu < w - 0.75) & (bv > -0.25) & (bv < h - 0.75)
        out.append(_splat(h, w, bu[ok].astype(np.float32), bv[ok].astype(np.float32), bw[ok]))
    return out


def _losses(region: _Region, walls: list[np.ndarray], params: BmodeParams) -> np.ndarray:
    """(h, w) float32 two-way amplitude factor along each beam line (image column) down to each pixel:
    attenuation 2·f·∫α dy over the materials above (the medium's, the organ's, an inclusion's) and the
    intensity each wall crossing reflects or scatters away (R² + shadow_strength, shadowing)."""
    p = params.pixel_size_m
    h, w = region.rows.stop - region.rows.start, region.cols.stop - region.cols.start
    neper = np.float32(-2.0 * params.frequency_mhz / 20.0 * np.log(10.0) * p * 100.0)  # per pixel and dB/cm/MHz
    alpha = np.full((h, w), np.float32(params.medium_attenuation_db_cm_mhz))
    for layer in region.layers:
        alpha[layer.mask.view(bool)] = layer.alpha
    above = region.rows.start * np.float32(params.medium_attenuation_db_cm_mhz)  # rows above the region
    exponent = np.cumsum(alpha, axis=0) - np.float32(0.5) * alpha + above
    if params.shadowing:
        for layer, crossings in zip(region.layers, walls, strict=True):
            transmitted = max(1.0 - layer.reflection**2 - params.shadow_strength, 1e-6)
            exponent += (np.cumsum(crossings, axis=0) - crossings) * np.float32(0.5 * np.log(transmitted) / neper)
    return np.exp(exponent * neper)


def _texture(region: _Region, sMo: np.ndarray, params: BmodeParams, seed: int) -> np.ndarray | None:
    """(h, w) float32 amplitude factor of the tissue texture at the region's pixel centres: 10^(T/20),
    T = rms·(N(q) + N(2q)/2)/√1.25 dB, N the unit `usvs.imaging.speckle.value_noise` of lattice
    texture_scale_m at the tissue point q (in {o}) under each pixel, rms the medium's or the organ's; None
    when both are 0. T is smooth: it is evaluated every ~fifth of the scale and interpolated bilinearly."""
    if params.medium_texture_db == 0.0 and params.organ_texture_db == 0.0:
        return None
    h, w = region.rows.stop - region.rows.start, region.cols.stop - region.cols.start
    step = max(1, int(0.1 * params.texture_scale_m / params.pixel_size_m))
    v, u = np.mgrid[region.rows.start:region.rows.stop + step:step, region.cols.start:region.cols.stop + step:step]
    x, y = pixel_to_plane(u, v, params.width_px, params.pixel_size_m)
    oMs = np.linalg.inv(np.asarray(sMo, float))
    q = (x[..., None] * oMs[:3, 0] + y[..., None] * oMs[:3, 1] + oMs[:3, 3]).reshape(-1, 3)  # in {o}
    s = params.texture_scale_m
    noise = (value_noise(seed ^ 0x7E47, q, s) + 0.5 * value_noise(seed ^ 0x7E48, q, 0.5 * s)) / np.sqrt(1.25)
    coarse = noise.reshape(v.shape)
    t = cv2.resize(coarse, (coarse.shape[1] * step, coarse.shape[0] * step), interpolation=cv2.INTER_LINEAR)
    t = t[(step - 1) // 2:, (step - 1) // 2:][:h, :w]  # coarse node j sits at fine pixel j·step
    rms = np.full((h, w), np.float32(params.medium_texture_db))
    for layer in region.layers:
        rms[layer.mask.view(bool)] = layer.texture_db
    return np.exp(rms * t * np.float32(np.log(10.0) / 20.0))


def _reflectivity(section, sMo: np.ndarray, params: BmodeParams, field,
                  inclusions=()) -> tuple[_Region, np.ndarray] | None:
    """The echoes before the PSF: tissue, walls, attenuation and shadowing, on the region of the image."""
    region = _region(section, params, inclusions)
    if region is None:
        return None
    R = _scatterers(region, sMo, params, field)
    texture = _texture(region, sMo, params, field.seed)
    if texture is not None:
        R *= texture
    walls = _walls(region, params)
    line = np.sqrt(2.0 * np.pi) * _psf(params).lateral_px[region.rows]
    for layer, crossings in zip(region.layers, walls, strict=True):
        if abs(layer.reflection) * params.specular_scale > 0.0:
            # Line density giving a peak of |R|·specular_scale (unit speckle rms) for a wall facing the beam.
            R += crossings * (np.float32(abs(layer.reflection) * params.specular_scale) / line)[:, None]
    R *= _losses(region, walls, params)
    return region, R


def _iq(section, sMo: np.ndarray, params: BmodeParams, field, rng: np.random.Generator | None,
        inclusions=()) -> np.ndarray:
    """The IQ image (H, W, 2) float32 (real, imaginary) before TGC: echoes and electronic noise through the PSF."""
    H, W = params.shape
    psf = _psf(params)
    if rng is None:
        rng = np.random.default_rng([field.seed, 1])
    if params.noise_std > 0.0:
        oy, ox = rng.integers(0, H), rng.integers(0, W)
        scale = (params.noise_std / np.sqrt(psf.noise_energy)).astype(np.complex64)[:, None]
        S = _noise_bank(H, W)[oy:oy + H, ox:ox + W] * (scale * np.complex64(np.exp(1j * rng.uniform(0, 2 * np.pi))))
    else:
        S = np.zeros((H, W), np.complex64)
    echoes = _reflectivity(section, sMo, params, field, inclusions)
    if echoes is not None:
        S[echoes[0].rows, echoes[0].cols] += echoes[1]
    iq = cv2.sepFilter2D(S.view(np.float32).reshape(H, W, 2), -1, _ONE, psf.axial, borderType=cv2.BORDER_CONSTANT)
    for rows, kx in psf.bands:
        iq[rows] = cv2.sepFilter2D(iq[rows], -1, kx, _ONE, borderType=cv2.BORDER_CONSTANT)
    return iq


_ONE = np.ones(1, np.float32)


def raw_envelope(section, sMo: np.ndarray, params: BmodeParams, field,
                 rng: np.random.Generator | None = None, inclusions=()) -> np.ndarray:
    """Envelope |IQ| (H, W) float32 before TGC and gain, in units of the unit-backscatter speckle rms.

    Args:
        section: the organ section by the image plane, an object with ``contour`` (N, 2) metres in
            {s} and ``normals`` (N, 3) unit outward surface normals in {s} (`usvs.imaging.section.Section`),
            or None when the plane misses the organ (the medium only). The section simulates the world (which
            tissue is organ); the gain never sees it (`depth_gain_db`).
        sMo: (4, 4) pose of the organ frame {o} in the probe frame {s} (places the scatterers).
        params: imaging parameters.
        field: the tissue's scatterers fixed in {o} (`TissueSpeckle`, or an organ-only `SpeckleField`).
        rng: source of the electronic noise; None draws it from a generator seeded by
            ``field.seed`` (deterministic images; pass a running generator for frame-to-frame noise).
        inclusions: other structures, a sequence of (their section loops by the image plane as for
            `section`, `usvs.imaging.medium.Inclusion`): a vessel, a cyst (anechoic), a calcification.
    """
    iq = _iq(section, sMo, params, field, rng, inclusions)
    return cv2.magnitude(iq[..., 0], iq[..., 1])


#: Automatic TGC: target mean amplitude of the tissue (dB re the unit speckle rms: E|A| = √(π/4)·rms).
TGC_TARGET_DB = float(20.0 * np.log10(np.sqrt(np.pi / 4.0)))
#: A pixel is signal when its envelope exceeds the noise rms by this factor (12 dB); a row is signal when
#: at least _SIGNAL_ROW_FRACTION of its pixels are.
_SIGNAL_OVER_NOISE = 4.0
_SIGNAL_ROW_FRACTION = 0.05


def depth_gain_db(env: np.ndarray, params: BmodeParams) -> np.ndarray:
    """The TGC (H,) float32 in dB, a function of the raw envelope `env` (H, W) only (like a scanner's):

    - tgc_auto: per depth row, the mean envelope of the pixels above the receiver's noise (12 dB over its
      rms, known to the scanner), smoothed over depth (σ = max(2 mm, 4 % of the depth)); the gain brings it
      to `TGC_TARGET_DB`; rows without signal keep the gain of the signal rows nearest above (or below); the
      curve never decreases with depth (TGC compensates losses that only grow).
    - else: the fixed slope tgc_db_cm × depth; tgc false: zero.
    """
    H, p = env.shape[0], params.pixel_size_m
    if not params.tgc:
        return np.zeros(H, np.float32)
    if not params.tgc_auto:
        return ((np.arange(H) + 0.5) * (p * 100.0 * params.tgc_db_cm)).astype(np.float32)
    signal = env > np.float32(_SIGNAL_OVER_NOISE * max(params.noise_std, 1e-6))
    count = signal.sum(axis=1)
    total = np.where(signal, env, np.float32(0)).sum(axis=1, dtype=np.float64)
    sigma = max(0.002, 0.04 * H * p) / p
    smooth = gaussian_filter1d(np.stack([total, count.astype(float)], axis=1), sigma, axis=0, mode="nearest")
    good = smooth[:, 1] >= _SIGNAL_ROW_FRACTION * env.shape[1]
    if not good.any():
        return np.zeros(H, np.float32)
    level = 20.0 * np.log10(np.maximum(smooth[:, 0], 1e-30) / np.maximum(smooth[:, 1], 1e-30))
    gain = TGC_TARGET_DB - level
    index = np.where(good, np.arange(H), -1)
    index = np.maximum.accumulate(index)
    index[index < 0] = np.flatnonzero(good)[0]
    gain = np.maximum.accumulate(gain[index])
    return np.clip(gain, -60.0, 100.0).astype(np.float32)


def envelope(section, sMo: np.ndarray, params: BmodeParams, field,
             rng: np.random.Generator | None = None, inclusions=()) -> np.ndarray:
    """Envelope (H, W) float32 after TGC (`depth_gain_db`) and gain, in units of the unit speckle rms (see
    `raw_envelope` for the arguments)."""
    env = raw_envelope(section, sMo, params, field, rng, inclusions)
    env *= (10.0 ** ((depth_gain_db(env, params) + np.float32(params.gain_db)) / 20.0)).astype(np.float32)[:, None]
    return env


def log_compress(env: np.ndarray, params: BmodeParams) -> np.ndarray:
    """uint8 image (H, W) from an envelope in tissue-rms units: 255 at +WHITE_DB dB, 0 at
    WHITE_DB − dynamic_range_db dB (the gain is already in the envelope)."""
    return _compress(env, np.zeros(env.shape[0], np.float32), params)


def _compress(env: np.ndarray, row_db: np.ndarray, params: BmodeParams) -> np.ndarray:
    """uint8 of 20·log10(env) + row_db[:, None] (dB) mapped linearly from [WHITE_DB − DR, WHITE_DB]."""
    scale = np.float32(255.0 / params.dynamic_range_db)
    offset = (row_db - np.float32(WHITE_DB - params.dynamic_range_db)) * scale
    out = cv2.log(cv2.max(env, 1e-6))  # natural log
    out *= np.float32(20.0 / np.log(10.0)) * scale
    out += offset[:, None]
    return np.clip(out, 0.0, 255.0, out=out).astype(np.uint8)


def render_bmode(section, sMo: np.ndarray, params: BmodeParams, field,
                 rng: np.random.Generator | None = None, inclusions=()) -> np.ndarray:
    """The B-mode image (H, W) = (depth_px, width_px) uint8 of the organ in its medium (see `raw_envelope`):
    log compression of the envelope with the image's own TGC (`depth_gain_db`) and the gain, 255 at
    +WHITE_DB dB re the unit speckle rms."""
    env = raw_envelope(section, sMo, params, field, rng, inclusions)
    return _compress(env, depth_gain_db(env, params) + np.float32(params.gain_db), params)


def gray_to_db(gray: np.ndarray, params: BmodeParams) -> np.ndarray:
    """Inverse of the log compression: gray levels → dB relative to the tissue speckle rms (at
    gain 0), float32; values clipped at 0 or 255 map to the ends of the dynamic range."""
    g = np.asarray(gray, np.float32)
    return g * np.float32(params.dynamic_range_db / 255.0) + np.float32(WHITE_DB - params.dynamic_range_db)
