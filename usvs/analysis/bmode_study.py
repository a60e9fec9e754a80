"""B-mode image synthesis and contour extraction at 180 × 210 px (the paper's section IV-B images): speed,
and contour accuracy against the exact ellipse section of an ellipsoid of semi-axes `AXES`.

Poses sMo (4, 4): the organ in the probe frame {s}; features (xg, yg, α, l1, a) as `usvs.vision.features`;
errors in pixels (centroid), degrees (α) and per cent (area, l1).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usvs.analysis.timing import median_time
from usvs.geometry import make_pose, twist_exp
from usvs.imaging.bmode import BmodeParams, SpeckleField, probe_to_pixel, render_bmode
from usvs.imaging.ellipsoid import EllipseSection, ellipse_polygon, exact_section, section_normals, wrap_half_pi
from usvs.imaging.segment import ContourTracker, SegmentationLost, extract_contour
from usvs.vision.features import features
from usvs.vision.moments import polygon_moments

AXES = np.array([0.0056, 0.008, 0.0165])
PARAMS = BmodeParams()
NAMES = ("xg_px", "yg_px", "alpha_deg", "area_pct", "l1_pct")


class Cut(NamedTuple):
    """A section as `render_bmode` takes it: contour (N, 2) m in {s}, unit normals (N, 3)."""

    contour: np.ndarray
    normals: np.ndarray


def section_of(sMo: np.ndarray) -> tuple[Cut | None, EllipseSection | None]:
    """(the exact section as a 400-vertex `Cut`, the exact ellipse), or (None, None) when the plane misses."""
    ell = exact_section(AXES, sMo)
    if ell is None:
        return None, None
    P = ellipse_polygon(ell, 400)
    return Cut(P, section_normals(AXES, sMo, P)), ell


def fits(ell: EllipseSection | None, margin_px: float = 4.0) -> bool:
    """True when the ellipse exists, has at least 0.2 cm² and lies `margin_px` inside the image."""
    if ell is None or ell.area < 2e-5:
        return False
    uv = probe_to_pixel(ellipse_polygon(ell, 100), PARAMS)
    return bool(uv.min() > margin_px and uv[:, 0].max() < PARAMS.width_px - 1 - margin_px
                and uv[:, 1].max() < PARAMS.depth_px - 1 - margin_px)


def random_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """n random poses whose section `fits` the image (centre 1.7–2.5 cm deep, random orientation)."""
    poses = []
    while len(poses) < n:
        centre = [rng.uniform(-0.004, 0.004), rng.uniform(0.017, 0.025), rng.uniform(-0.003, 0.003)]
        sMo = make_pose(Rotation.random(random_state=rng).as_matrix(), centre)
        if fits(section_of(sMo)[1]):
            poses.append(sMo)
    return poses


def feature_errors(contour: np.ndarray, ell: EllipseSection) -> np.ndarray:
    """(xg px, yg px, α deg, area %, l1 %) errors of the contour against the exact ellipse."""
    s = features(polygon_moments(contour))
    p = PARAMS.pixel_size_m
    return np.array([(s[0] - ell.center[0]) / p, (s[1] - ell.center[1]) / p,
                     np.degrees(wrap_half_pi(s[2] - ell.angle)), 100 * (s[4] / ell.area - 1),
                     100 * (s[3] / ell.semi_axes[0] - 1)])


def error_summary(E: np.ndarray) -> dict:
    """Bias, std, rms, max |e| and count of errors E (any shape)."""
    return {"bias": float(np.mean(E)), "std": float(np.std(E)), "rms": float(np.sqrt(np.mean(E**2))),
            "max_abs": float(np.max(np.abs(E))), "n": int(E.size)}


def accuracy(field: SpeckleField, n: int, seed: int) -> dict:
    """Feature errors of the contour extracted from one image at each of n random poses: `error_summary`
    per feature (α over the sections with A/B ≥ 1.3 only, and over all), and the count of lost images."""
    rng = np.random.default_rng(seed)
    rows, eccentric, lost = [], [], 0
    for sMo in random_poses(rng, n):
        cut, ell = section_of(sMo)
        try:
            contour = extract_contour(render_bmode(cut, sMo, PARAMS, field, rng), PARAMS)
        except SegmentationLost:
            lost += 1
            continue
        rows.append(feature_errors(contour, ell))
        eccentric.append(ell.semi_axes[0] >= 1.3 * ell.semi_axes[1])
    E, ecc = np.array(rows), np.array(eccentric)
    out = {name: error_summary(E[:, k]) for k, name in enumerate(NAMES)}
    out["alpha_deg"] = error_summary(E[ecc, 2])
    out["alpha_deg_all_sections"] = error_summary(E[:, 2])
    out["lost"] = lost
    return out


def frame_to_frame(field: SpeckleField, trajectories: int, frames: int, seed: int) -> dict:
    """Errors along smooth probe motions (0.1 mm and 0.3° per frame): bias and frame-to-frame noise
    (std of the first differences of the error over √2)."""
    rng = np.random.default_rng(seed)
    diffs, errs, lost = [], [], 0
    for sMo in random_poses(rng, trajectories):
        twist = np.concatenate([rng.normal(size=3), rng.normal(size=3)])
        twist = np.concatenate([twist[:3] / np.linalg.norm(twist[:3]) * 1e-4,
                                twist[3:] / np.linalg.norm(twist[3:]) * np.radians(0.3)])
        tracker = ContourTracker(PARAMS)
        previous = None
        for _ in range(frames):
            cut, ell = section_of(sMo)
            if not fits(ell):
                break
            try:
                e = feature_errors(tracker.extract(render_bmode(cut, sMo, PARAMS, field, rng)), ell)
            except SegmentationLost:
                lost += 1
                tracker.reset()
                previous = None
                continue
            errs.append(e)
            if previous is not None:
                diffs.append(e - previous)
            previous = e
            sMo = twist_exp(-twist) @ sMo
    E, D = np.array(errs), np.array(diffs)
    out = {name: {"bias": float(E[:, k].mean()), "frame_to_frame_noise": float(D[:, k].std() / np.sqrt(2))}
           for k, name in enumerate(NAMES)}
    out["frames"], out["lost"] = len(E), lost
    return out


def cpu_time(fn: Callable[[], object], repeats: int = 5, number: int = 20) -> float:
    """Median CPU time per call in µs (`median_time` with the process clock)."""
    return median_time(fn, repeats=repeats, number=number, clock=time.process_time)["median_us"]


def _over_poses(med: list[float]) -> dict:
    return {"median_us": float(np.median(med)), "min_us": float(np.min(med)), "max_us": float(np.max(med)),
            "poses": len(med)}


def timing(field: SpeckleField, n_poses: int = 12) -> tuple[dict[str, dict], dict[str, dict]]:
    """(wall, CPU) rows of render_bmode, extract_contour and their sum: per pose the median of 5 × 20
    calls (µs), then median/min/max over `n_poses` random poses."""
    poses = random_poses(np.random.default_rng(1), n_poses)
    render_t, extract_t, render_cpu, extract_cpu = [], [], [], []
    for sMo in poses:
        cut, _ = section_of(sMo)
        image = render_bmode(cut, sMo, PARAMS, field)
        render_t.append(median_time(lambda c=cut, m=sMo: render_bmode(c, m, PARAMS, field), repeats=5, number=20))
        extract_t.append(median_time(lambda i=image: extract_contour(i, PARAMS), repeats=5, number=20))
        render_cpu.append(cpu_time(lambda c=cut, m=sMo: render_bmode(c, m, PARAMS, field)))
        extract_cpu.append(cpu_time(lambda i=image: extract_contour(i, PARAMS)))
    wall = {"render_bmode 180x210": [t["median_us"] for t in render_t],
            "extract_contour": [t["median_us"] for t in extract_t]}
    wall["render + extract"] = [a + b for a, b in zip(*wall.values(), strict=True)]
    cpu = {"render_bmode 180x210": render_cpu, "extract_contour": extract_cpu,
           "render + extract": [a + b for a, b in zip(render_cpu, extract_cpu, strict=True)]}
    return {name: _over_poses(v) for name, v in wall.items()}, {name: _over_poses(v) for name, v in cpu.items()}


def example_images(field: SpeckleField) -> tuple[np.ndarray, np.ndarray]:
    """(a B-mode image (uint8), the same ×3 in colour with the extracted contour in green and the exact one
    in red)."""
    sMo = make_pose(Rotation.from_rotvec([0.5, -0.6, 0.7]).as_matrix(), (0.001, 0.021, 0.0))
    cut, ell = section_of(sMo)
    image = render_bmode(cut, sMo, PARAMS, field)
    contour = extract_contour(image, PARAMS)
    big = cv2.cvtColor(cv2.resize(image, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
    for pts, colour in ((ellipse_polygon(ell, 200), (0, 0, 255)), (contour, (0, 255, 0))):
        uv = (probe_to_pixel(pts, PARAMS) * 3 + 1) * 16
        cv2.polylines(big, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA, 4)
    return image, big
