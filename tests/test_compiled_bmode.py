"""The compiled B-mode kernels (usvs.imaging.compiled_bmode): the same echoes and contours as the numpy paths the
first frames of a process use, bit for bit, in water, in tissue with an inclusion, and along a tracked sequence."""

from __future__ import annotations

import numpy as np
import pytest
from test_bmode import AXES, SMALL, TISSUE, cut, pose, translated

from usvs.imaging import compiled_bmode
from usvs.imaging.bmode import BmodeParams, _reflectivity, render_bmode, tissue_speckle
from usvs.imaging.contour_quality import crossings
from usvs.imaging.medium import CALCIFICATION
from usvs.imaging.segment import ContourTracker
from usvs.sim import compiled


@pytest.fixture
def numpy_only(monkeypatch):
    """Switch the kernels off (None: the callers' numpy versions) or on (compiled) for the next calls."""

    asked: set = set()

    def use(on: bool) -> set:
        monkeypatch.setattr(compiled_bmode, "kernel", lambda fn: asked.add(fn.__name__) or (compiled.jitted(fn) if on
                                                                                            else None))
        return asked

    return use


def _echoes(params: BmodeParams, sections, poses, seed: int, inclusions=()) -> list[np.ndarray]:
    """The echoes before the PSF (`_reflectivity`: the stage the kernels serve) of a sequence of frames. (The PSF's
    `cv2.sepFilter2D` rounds the last bit of a few pixels differently from call to call on equal inputs, numpy
    paths or not: the whole envelope is not a bit-for-bit reference.)"""
    field = tissue_speckle(params, seed)  # a fresh pool: the same blocks generated in the same order
    return [_reflectivity(s, sMo, params, field, inclusions)[1] for s, sMo in zip(sections, poses, strict=True)]


def test_water_and_tissue_echoes_are_the_numpy_paths_bit_for_bit(numpy_only):
    poses = [translated(pose((0.2, -0.1, 0.3 + 0.05 * k)), (0.0004 * k, 0.0002 * k, 0.0003 * k)) for k in range(3)]
    organ = [cut(AXES, sMo) for sMo in poses]
    shadowed = BmodeParams(**{**TISSUE.__dict__, "shadowing": True, "medium_attenuation_db_cm_mhz": 0.5})
    stone = cut(np.array([0.002, 0.002, 0.002]), translated(poses[0], (0.004, -0.006, 0.0)))
    runs = {}
    for on in (False, True):
        numpy_only(on)
        runs[on] = _echoes(SMALL, organ, poses, 3) + _echoes(shadowed, organ, poses, 4, [(stone, CALCIFICATION)])
    for a, b in zip(runs[False], runs[True], strict=True):
        assert np.array_equal(a, b)
    assert all(np.count_nonzero(a) > 0.3 * a.size for a in runs[True])  # echoes, not blanks
    assert numpy_only(True) >= {"gather_near", "select_slab", "inside_layer", "splat_complex"}  # the kernels were used


def test_a_tracked_sequence_is_the_numpy_paths_bit_for_bit(numpy_only):
    """The snake following a sequence of images (the optimal smooth boundary's programme compiled or not)."""
    poses = [translated(pose((0.1, 0.0, 0.2 + 0.02 * k)), (0.0003 * k, 0.0, 0.0)) for k in range(4)]
    field, rng = tissue_speckle(SMALL, 5), np.random.default_rng(2)
    images = [render_bmode(cut(AXES, sMo), sMo, SMALL, field, rng) for sMo in poses]
    contours = {}
    for on in (False, True):
        numpy_only(on)
        tracker = ContourTracker(SMALL)
        contours[on] = [tracker.extract(image) for image in images]
    for a, b in zip(contours[False], contours[True], strict=True):
        assert np.array_equal(a, b)
    assert "smooth_path" in numpy_only(True)


def test_compiled_crossings_are_the_numpy_pairs_in_the_same_order(numpy_only):
    """The self-intersection sweep (`usvs.imaging.contour_quality.crossings`, whose order `_remove_loops` reads) on
    random wiggly loops and on pixel lattices (collinear and touching segments, ties of the sweep)."""
    rng = np.random.default_rng(4)
    polylines = []
    for trial in range(40):
        n = int(rng.integers(4, 80))
        if trial % 2:
            t = np.sort(rng.random(n)) * 2 * np.pi
            polylines.append(np.stack([np.cos(t), np.sin(t)], axis=1) * (5.0 + 3.0 * rng.random((n, 1))))
        else:
            polylines.append(np.round(rng.random((n, 2)) * 4.0))
    found = {}
    for on in (False, True):
        numpy_only(on)
        found[on] = [crossings(P) for P in polylines]
    for (i0, j0), (i1, j1) in zip(found[False], found[True], strict=True):
        assert np.array_equal(i0, i1) and np.array_equal(j0, j1)
    assert sum(len(i) > 0 for i, _ in found[True]) > 10  # crossings found, not only empty answers
    assert "crossing_pairs" in numpy_only(True)


@pytest.mark.parametrize("sigma", [0.7, 3.3, 10.0, 21.3, 22.0, 64.0])
@pytest.mark.parametrize("columns", [1, 2])
def test_compiled_circular_smooth_is_opencvs_filter_bit_for_bit(numpy_only, sigma, columns):
    """One or two columns (the contour's offsets, its region levels): the compiled sums are cv2.filter2D's, for short
    and long kernels, and for a contour shorter than the kernel; from OpenCV's DFT threshold on (σ 22 and 64: the
    region levels of a low-contrast contour, up to 385 taps) OpenCV filters, compiled or not."""
    from usvs.imaging.profiles import _DFT_TAPS, _gauss_column, circular_smooth

    rng = np.random.default_rng(7)
    for n in (37, 300):
        a = (40.0 + 10.0 * rng.standard_normal((n, columns))).astype(np.float32)
        numpy_only(False)
        reference = circular_smooth(a, sigma)
        asked = numpy_only(True)
        assert ("column_filter" in asked) == (len(_gauss_column(sigma)) < _DFT_TAPS)
        assert np.array_equal(circular_smooth(a, sigma), reference)
        assert np.array_equal(circular_smooth(a[:, 0], sigma), circular_smooth(a[:, :1], sigma)[:, 0])


def test_compiled_near_edge_costs_are_the_numpy_floats(numpy_only):
    """The edge fit's costs near each candidate (`near_edge_sse`) on random profiles with outliers clipped and a few
    NaNs: the compiled sums (vectorised across points) are the numpy version's bit for bit."""
    from usvs.imaging.profiles import near_edge_sse

    rng = np.random.default_rng(3)
    m, n, width, J = 40, 150, 9, 13
    prof_t = (40.0 + 8.0 * rng.standard_normal((m, n))).astype(np.float32)
    model = (38.0 + 6.0 * rng.standard_normal((n, width))).astype(np.float32)
    bound2 = np.square(2.0 + 10.0 * rng.random((n, 1))).astype(np.float32)
    base_t = (100.0 * rng.random((J, n))).astype(np.float32)
    prof_t[7, 3], model[11, 4], bound2[20, 0] = np.nan, np.nan, np.nan  # np.minimum keeps a NaN of either side
    numpy_only(False)
    reference = near_edge_sse(base_t, prof_t, model, bound2, 5)
    asked = numpy_only(True)
    assert "near_edge_sums" in asked
    assert np.isnan(reference).any()
    assert np.array_equal(near_edge_sse(base_t, prof_t, model, bound2, 5), reference, equal_nan=True)


@pytest.mark.parametrize("width", [5, 11, 27])
def test_compiled_echo_excess_is_the_numpy_floats(numpy_only, width):
    """The echo term's excess about each point's best candidate (`_echo_excess`: np.argmin's first minimum or first
    NaN, numpy's pairwise float32 sum over the core, the float64 division) on random costs with ties and NaNs: the
    compiled values are the numpy version's bit for bit."""
    from usvs.imaging.profiles import _echo_excess

    rng = np.random.default_rng(width)
    n, J, m = 120, 17, 60
    half = width // 2
    js = np.arange(half + 3, half + 3 + J)
    sse = np.round(10.0 * rng.random((J, n)), 1).astype(np.float32).T  # ties; a transposed view, as edge_sse's
    sse[5, 3], sse[6, 0], sse[7, [2, 9]] = np.nan, np.nan, np.nan
    prof_t = (40.0 + 8.0 * rng.standard_normal((m, n))).astype(np.float32)
    model = (38.0 + 6.0 * rng.standard_normal((n, width))).astype(np.float32)
    core = rng.random((n, width)) < 0.6
    core[4] = False
    in_core = np.maximum(core.sum(axis=1), 1)
    numpy_only(False)
    reference = _echo_excess(sse, js, prof_t, model, core, in_core)
    asked = numpy_only(True)
    assert "echo_excess" in asked
    assert np.array_equal(_echo_excess(sse, js, prof_t, model, core, in_core).view(np.int32), reference.view(np.int32))


def test_compiled_pairwise_sum_is_numpys_row_sum_for_every_length():
    """`pairwise_sum` (what numpy's float32 reduction does along a contiguous row) over 1 … PAIRWISE_BLOCK terms of
    mixed magnitudes and signs (zeros included): bit for bit."""
    pairwise = compiled.jitted(compiled_bmode.pairwise_sum)
    rng = np.random.default_rng(0)
    for n in range(1, compiled_bmode.PAIRWISE_BLOCK + 1):
        rows = (rng.standard_normal((20, n)) * 10.0 ** rng.uniform(-3, 3, (20, n))).astype(np.float32)
        rows[rng.random(rows.shape) < 0.2] = 0.0
        sums = np.array([pairwise(row, n) for row in rows], np.float32)
        assert np.array_equal(sums.view(np.int32), rows.sum(axis=1).view(np.int32)), n


@pytest.mark.parametrize("reach", [3.0, 6.0, 20.0])
def test_compiled_band_means_are_the_numpy_floats(numpy_only, reach):
    """The region statistics inside and outside candidate edges (`band_means`) on random profiles with negative
    levels, NaNs and edges on the sample grid (band limits hit exactly): the compiled means are numpy's bit for
    bit, smoothed or not."""
    from usvs.imaging.profiles import BAND_GAP_PX, BAND_WIDTH_PX, band_means, profile_offsets

    rng = np.random.default_rng(int(reach))
    d = profile_offsets(reach)
    n = 90
    prof = (20.0 * rng.standard_normal((n, len(d)))).astype(np.float32)
    prof[3, 10], prof[8, len(d) // 2] = np.nan, np.nan
    edge = np.where(rng.random(n) < 0.5, np.round(rng.uniform(-reach, reach, n) * 2.0) / 2.0,
                    rng.uniform(-reach, reach, n)).astype(np.float32)
    for sigma in (0.0, 4.0):
        numpy_only(False)
        reference = band_means(prof, d, edge, BAND_GAP_PX, BAND_WIDTH_PX, sigma)
        asked = numpy_only(True)
        assert "band_sums" in asked
        for got, want in zip(band_means(prof, d, edge, BAND_GAP_PX, BAND_WIDTH_PX, sigma), reference, strict=True):
            assert np.array_equal(np.ascontiguousarray(got).view(np.int32), np.ascontiguousarray(want).view(np.int32))


def test_compiled_flat_costs_are_numpys_cumulative_sums(numpy_only):
    """The edge fit's flat costs (`_flat_costs`: clipped squared residuals summed from either end of the profiles,
    np.cumsum's float32 additions) on random profiles with outliers and NaNs: the compiled sums are numpy's bit for
    bit."""
    from usvs.imaging.profiles import _flat_costs

    rng = np.random.default_rng(5)
    m, n, half = 51, 140, 4
    prof_t = (40.0 + 8.0 * rng.standard_normal((m, n))).astype(np.float32)
    prof_t[rng.random((m, n)) < 0.05] += np.float32(60.0)  # outliers: clipped
    prof_t[30, 7], prof_t[2, 9] = np.nan, np.nan
    c_in = (45.0 + rng.standard_normal(n)).astype(np.float32)
    c_out = (35.0 + rng.standard_normal(n)).astype(np.float32)
    bound2 = np.square(np.abs(c_in - c_out) + np.float32(2.0))[:, None]
    bound2[11, 0] = np.nan
    js = np.arange(half + 1, m - half - 1)
    numpy_only(False)
    reference = _flat_costs(prof_t, c_in, c_out, bound2, js - half - 1, js + half + 1)
    asked = numpy_only(True)
    assert "flat_costs" in asked
    assert np.isnan(reference).any()
    got = _flat_costs(prof_t, c_in, c_out, bound2, js - half - 1, js + half + 1)
    assert np.array_equal(got.view(np.int32), reference.view(np.int32))


def test_compiled_hashed_uniforms_are_numpys(numpy_only):
    """The tissue blocks' uniforms (`usvs.imaging.speckle._uniform`: splitmix64 of key·draws + d, 53 bits) on random
    and extreme keys (0, 2⁶⁴ − 1: the wrapping arithmetic): the compiled values are numpy's, exactly."""
    from usvs.imaging.speckle import _uniform

    keys = np.random.default_rng(7).integers(0, 2**63, 500, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    keys[:3] = [0, 2**64 - 1, 2**63]
    numpy_only(False)
    reference = _uniform(keys, 45)
    asked = numpy_only(True)
    assert "hashed_uniforms" in asked
    assert np.array_equal(_uniform(keys, 45), reference)
