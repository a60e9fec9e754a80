"""Segmentation accuracy on the realistic B-mode images: random cuts near the desired pose, one image each.

For an organ of the gallery (`usvs.analysis.gallery.entries`: its desired pose, probe field of view and
``imaging.bmode`` section, resolved like a scene's), each cut moves the probe from the desired pose by a random
motion (uniform within ±`shift_m` along each axis and ±`tilt_deg` about each axis, in {s}), renders the image
of every loop of the section (`usvs.imaging.bmode.render_bmode`, tissue `tissue_speckle`) and extracts the
contour from it as the servo would near its goal: the snake starts from the contour of the desired image
(`desired_contour`: the image at the desired pose, segmented from the operator's rough outline of the entry
when it has one, `usvs.analysis.gallery.Entry.outline_px`, else from that image alone), moved as a whole onto
the organ and refined (`usvs.imaging.segment.segment` with ``align``; `usvs.imaging.align`), then its own
quality check. Nothing of the true section reaches the contour.
Scored against the true section's largest outer loop (ground truth, for the score only): centroid error in
pixels, relative area error in per cent; a cut whose section leaves the image with a margin, or is cut in several
outer loops, is redrawn. A lost image (the segmentation refuses it) counts as lost, not in the errors.
Two more figures split that error by where it comes from: the desired image's contour against the true section at
the desired pose (every cut inherits it), and, a diagnostic the servo never runs, each cut segmented from its true
loop itself (`from_true_contour`: the edge model's own accuracy, apart from where the snake starts).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from usvs.analysis.gallery import Entry, entries, first_contour
from usvs.geometry import twist_exp
from usvs.imaging.bmode import BmodeParams, probe_to_pixel, render_bmode, tissue_speckle
from usvs.imaging.organs import build_organ_mesh
from usvs.imaging.section import Section, section_loops
from usvs.imaging.segment import SegmentationLost, SegmentParams, check_quality, segment
from usvs.vision.moments import centroid, signed_area

ORGANS = ("egg", "heart", "heart_tissue", "kidney")
"""The organs of the study: the paper's phantom and heart in water, the heart in soft tissue, a large CT-like organ."""
DEFAULT_SEGMENTATION = SegmentParams()
"""The extraction parameters a run uses (`usvs.imaging.segment.SegmentParams`' defaults)."""


class Cut(NamedTuple):
    """One scored image: centroid error (px), area error (fraction), the segmentation's confidence; lost: refused;
    shift_px: the signed centroid error (2,) (u, v) px (extracted − true), whose mean over cuts is the bias."""

    centroid_px: float
    area_error: float
    confidence: float
    lost: bool
    shift_px: tuple[float, float] = (float("nan"), float("nan"))


def _fits(loop: Section, params: BmodeParams, margin_px: float = 4.0) -> bool:
    uv = probe_to_pixel(loop.contour, params)
    H, W = params.shape
    return bool(uv.min() > margin_px and uv[:, 0].max() < W - 1 - margin_px and uv[:, 1].max() < H - 1 - margin_px)


def random_cuts(entry: Entry, mesh, params: BmodeParams, n: int, rng: np.random.Generator, shift_m: float,
                tilt_deg: float) -> list[tuple[np.ndarray, list[Section]]]:
    """n (sMo (4, 4), loops) near the entry's pose whose one outer loop lies in the image with a margin."""
    cuts: list[tuple[np.ndarray, list[Section]]] = []
    for _ in range(50 * n):
        if len(cuts) == n:
            break
        motion = np.concatenate([rng.uniform(-shift_m, shift_m, 3), np.radians(rng.uniform(-tilt_deg, tilt_deg, 3))])
        sMo = np.linalg.inv(twist_exp(motion)) @ entry.sMo
        loops = section_loops(mesh, sMo)
        outer = [loop for loop in loops if loop.area > 0]
        if len(outer) == 1 and _fits(outer[0], params):
            cuts.append((sMo, loops))
    return cuts


def desired_contour(entry: Entry, mesh, params: BmodeParams, field, rng: np.random.Generator,
                    segmentation: SegmentParams = DEFAULT_SEGMENTATION) -> np.ndarray:
    """The contour (N, 2) m in {s} extracted from the image at the entry's desired pose, as a run's teaching
    step does (`usvs.analysis.gallery.first_contour`: from the operator's outline when the entry has one)."""
    image = render_bmode(section_loops(mesh, entry.sMo), entry.sMo, params, field, rng)
    return first_contour(entry, image, params, segmentation)


def _scored(image: np.ndarray, truth: Section, params: BmodeParams, segmentation: SegmentParams, **start) -> Cut:
    """`segment` of one image from `start` (its keyword arguments), checked (`check_quality`), against the true
    loop: centroid error (px), relative area error; lost when refused."""
    try:
        result = segment(image, params, segmentation, **start)
        check_quality(result.quality, segmentation)
    except SegmentationLost:
        return Cut(float("nan"), float("nan"), 0.0, True)
    shift = _pixel_shift(result.contour, truth.contour, params)
    return Cut(float(np.hypot(*shift)), signed_area(result.contour) / signed_area(truth.contour) - 1.0,
               result.quality.confidence, False, (float(shift[0]), float(shift[1])))


def _pixel_shift(contour: np.ndarray, truth: np.ndarray, params: BmodeParams) -> np.ndarray:
    """The centroid of contour (N, 2) m in {s} less that of truth (M, 2) m, in pixels (u, v) (2,): {s}'s x is
    the image's u, y its v, one pixel_size_m per pixel (`usvs.imaging.bmode.probe_to_pixel`)."""
    return (centroid(contour) - centroid(truth)) / params.pixel_size_m


def score(image: np.ndarray, truth: Section, params: BmodeParams, prior: np.ndarray,
          segmentation: SegmentParams = DEFAULT_SEGMENTATION) -> Cut:
    """The segmentation of one image, started from the desired image's contour `prior` (N, 2) m in {s}
    (moved onto the organ, then refined: `segment` with ``align``), against the true loop."""
    return _scored(image, truth, params, segmentation, initial_xy=prior, align=True, prior_is_outline=False)


def from_true_contour(image: np.ndarray, truth: Section, params: BmodeParams,
                      segmentation: SegmentParams = DEFAULT_SEGMENTATION) -> Cut:
    """A diagnostic, not what the servo does: the segmentation of one image started from its true loop itself (the
    snake's `SegmentParams.iterations` rounds, no alignment), against that loop: the edge model's own accuracy, apart
    from where the snake starts."""
    return _scored(image, truth, params, segmentation, initial_xy=truth.contour)


def _errors(cuts: list[Cut]) -> dict:
    """cuts, lost, centroid rms and signed mean (u, v) (px), area rms / mean / worst (%), lowest confidence, over
    the cuts not lost."""
    kept = [c for c in cuts if not c.lost]
    out = {"cuts": len(cuts), "lost": len(cuts) - len(kept)}
    if not kept:
        return out | dict.fromkeys(("centroid_rms_px", "centroid_mean_u_px", "centroid_mean_v_px", "area_rms_pct",
                                    "area_mean_pct", "area_worst_pct", "confidence_min"), float("nan"))
    cen = np.array([c.centroid_px for c in kept])
    mean_u, mean_v = np.mean([c.shift_px for c in kept], axis=0)
    area = np.array([c.area_error for c in kept]) * 100.0
    return out | {"centroid_rms_px": float(np.sqrt(np.mean(cen**2))), "centroid_mean_u_px": float(mean_u),
                  "centroid_mean_v_px": float(mean_v), "area_rms_pct": float(np.sqrt(np.mean(area**2))),
                  "area_mean_pct": float(np.mean(area)), "area_worst_pct": float(np.max(np.abs(area))),
                  "confidence_min": float(min(c.confidence for c in kept))}


def _desired_error(entry: Entry, mesh, prior: np.ndarray, params: BmodeParams) -> dict:
    """The desired image's contour `prior` (N, 2) m against the true loop at the desired pose: centroid error (px),
    its signed (u, v) components (px), area error (%): what every cut started from it inherits."""
    truth = next((loop for loop in section_loops(mesh, entry.sMo) if loop.area > 0), None)
    if truth is None:
        raise ValueError(f"{entry.name}: the desired image plane cuts no outer loop of the organ")
    shift = _pixel_shift(prior, truth.contour, params)
    area = 100.0 * (signed_area(prior) / signed_area(truth.contour) - 1.0)
    return {"desired_centroid_px": float(np.hypot(*shift)), "desired_u_px": float(shift[0]),
            "desired_v_px": float(shift[1]), "desired_area_pct": area}


#: The figures of the diagnostic from the true loops kept in a row (``from_truth``).
_FROM_TRUTH_KEYS = ("lost", "centroid_rms_px", "centroid_mean_u_px", "centroid_mean_v_px", "area_rms_pct",
                    "area_mean_pct")


def _lost_row(n: int, why: str) -> dict:
    """The row of an organ whose desired image the segmentation refused (why): its n cuts all lost, no errors."""
    nan = float("nan")
    none = _errors([])
    return none | {"cuts": n, "lost": n, "desired_centroid_px": nan, "desired_u_px": nan, "desired_v_px": nan,
                   "desired_area_pct": nan, "desired_lost": why, "segment_ms_median": nan,
                   "from_truth": {"lost": n} | dict.fromkeys(_FROM_TRUTH_KEYS[1:], nan)}


def organ_accuracy(entry: Entry, n: int, seed: int, shift_m: float = 0.003, tilt_deg: float = 5.0,
                   segmentation: SegmentParams = DEFAULT_SEGMENTATION) -> dict:
    """The study's row for one organ: cuts, lost, centroid rms (px), area rms / mean / worst (%), lowest confidence
    (each cut started from the desired image's contour, as the servo does); the desired contour's own error
    (``desired_*``); and, as a diagnostic, the same cuts started from their true loops (``from_truth``), and
    the segmentation time per cut (ms, wall clock: a ratio between methods measured in one run is what counts).
    segmentation: the extraction parameters (e.g. ``refinement``)."""
    params = entry.bmode.resolved(entry.width_m, entry.depth_m)
    mesh = build_organ_mesh(entry.organ)
    field = tissue_speckle(params, seed)
    rng = np.random.default_rng(seed)
    head = {"organ": entry.name, "image_px": list(params.shape), "pixel_mm": params.pixel_size_m * 1e3}
    try:
        prior = desired_contour(entry, mesh, params, field, rng, segmentation)
    except SegmentationLost as lost:  # a run would refuse its teaching step: every cut lost, and why
        return head | _lost_row(n, str(lost))
    cuts, from_truth, seconds = [], [], []
    for sMo, loops in random_cuts(entry, mesh, params, n, rng, shift_m, tilt_deg):
        image = render_bmode(loops, sMo, params, field, rng)
        start = time.perf_counter()
        cuts.append(score(image, loops[0], params, prior, segmentation))
        seconds.append(time.perf_counter() - start)
        from_truth.append(from_true_contour(image, loops[0], params, segmentation))
    truth_row = _errors(from_truth)
    return {**head, **_errors(cuts), **_desired_error(entry, mesh, prior, params),
            "segment_ms_median": 1e3 * float(np.median(seconds)) if seconds else float("nan"),
            "from_truth": {k: truth_row[k] for k in _FROM_TRUTH_KEYS}}


def study(n: int = 20, seed: int = 0, organs: tuple[str, ...] = ORGANS,
          segmentation: SegmentParams = DEFAULT_SEGMENTATION) -> list[dict]:
    """One row (`organ_accuracy`) per organ of `organs`, segmented with `segmentation`."""
    return [organ_accuracy(entry, n, seed, segmentation=segmentation) for entry in entries() if entry.name in organs]
