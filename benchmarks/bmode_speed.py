"""B-mode image synthesis and contour extraction at 180 × 210 px (the paper's section IV-B images):
speed on one core, and contour accuracy against the exact ellipse section of an ellipsoid.

    python benchmarks/bmode_speed.py

One core: OpenCV runs with cv2.setNumThreads(1) and BLAS/OpenMP with one thread. Goal: synthesis
plus extraction under 5 ms median per frame. Accuracy goals (random poses whose section fits in the
image, semi-axes (0.56, 0.8, 1.65) cm): centroid within 0.5 px, α within 1.5°, area within 5%.
Writes benchmarks/results/bmode_speed.json and an example image (bmode_example.png) with the
extracted contour drawn over it (bmode_example_contour.png: green extracted, red exact).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import NamedTuple  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import RESULTS, median_time, print_table, write_results  # noqa: E402

from usvs.geometry import make_pose, twist_exp  # noqa: E402
from usvs.imaging.bmode import BmodeParams, SpeckleField, probe_to_pixel, render_bmode  # noqa: E402
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals, wrap_half_pi  # noqa: E402
from usvs.imaging.segment import ContourTracker, SegmentationLost, extract_contour  # noqa: E402
from usvs.vision.features import features  # noqa: E402
from usvs.vision.moments import polygon_moments  # noqa: E402

cv2.setNumThreads(1)
AXES = np.array([0.0056, 0.008, 0.0165])
PARAMS = BmodeParams()


class Cut(NamedTuple):
    contour: np.ndarray
    normals: np.ndarray


def section_of(sMo: np.ndarray):
    ell = exact_section(AXES, sMo)
    if ell is None:
        return None, None
    P = ellipse_polygon(ell, 400)
    return Cut(P, section_normals(AXES, sMo, P)), ell


def fits(ell, margin_px: float = 4.0) -> bool:
    if ell is None or ell.area < 2e-5:
        return False
    uv = probe_to_pixel(ellipse_polygon(ell, 100), PARAMS)
    return bool(uv.min() > margin_px and uv[:, 0].max() < PARAMS.width_px - 1 - margin_px
                and uv[:, 1].max() < PARAMS.depth_px - 1 - margin_px)


def random_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    poses = []
    while len(poses) < n:
        centre = [rng.uniform(-0.004, 0.004), rng.uniform(0.017, 0.025), rng.uniform(-0.003, 0.003)]
        sMo = make_pose(Rotation.random(random_state=rng).as_matrix(), centre)
        if fits(section_of(sMo)[1]):
            poses.append(sMo)
    return poses


def feature_errors(contour: np.ndarray, ell) -> np.ndarray:
    """(xg px, yg px, α deg, area %, l1 %) errors of the contour against the exact ellipse."""
    s = features(polygon_moments(contour))
    p = PARAMS.pixel_size_m
    return np.array([(s[0] - ell.center[0]) / p, (s[1] - ell.center[1]) / p,
                     np.degrees(wrap_half_pi(s[2] - ell.angle)), 100 * (s[4] / ell.area - 1),
                     100 * (s[3] / ell.semi_axes[0] - 1)])


def summary(E: np.ndarray) -> dict:
    return {"bias": float(np.mean(E)), "std": float(np.std(E)), "rms": float(np.sqrt(np.mean(E**2))),
            "max_abs": float(np.max(np.abs(E))), "n": int(E.size)}


NAMES = ("xg_px", "yg_px", "alpha_deg", "area_pct", "l1_pct")


def accuracy(field: SpeckleField, n: int, seed: int) -> dict:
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
    out = {name: summary(E[:, k]) for k, name in enumerate(NAMES)}
    out["alpha_deg"] = summary(E[ecc, 2])
    out["alpha_deg_all_sections"] = summary(E[:, 2])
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


def cpu_time(fn, repeats: int = 5, number: int = 20) -> float:
    """Median CPU time per call in µs (`_timing.median_time` with the process clock)."""
    return median_time(fn, repeats=repeats, number=number, clock=time.process_time)["median_us"]


def save_example(field: SpeckleField) -> None:
    sMo = make_pose(Rotation.from_rotvec([0.5, -0.6, 0.7]).as_matrix(), (0.001, 0.021, 0.0))
    cut, ell = section_of(sMo)
    image = render_bmode(cut, sMo, PARAMS, field)
    contour = extract_contour(image, PARAMS)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "bmode_example.png"), image)
    big = cv2.cvtColor(cv2.resize(image, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
    for pts, colour in ((ellipse_polygon(ell, 200), (0, 0, 255)), (contour, (0, 255, 0))):
        uv = (probe_to_pixel(pts, PARAMS) * 3 + 1) * 16
        cv2.polylines(big, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA, 4)
    cv2.imwrite(str(RESULTS / "bmode_example_contour.png"), big)


def main() -> None:
    field = SpeckleField.for_ellipsoid(AXES, seed=0)
    poses = random_poses(np.random.default_rng(1), 12)
    render_t, extract_t, render_cpu, extract_cpu = [], [], [], []
    for sMo in poses:
        cut, _ = section_of(sMo)
        image = render_bmode(cut, sMo, PARAMS, field)
        render_t.append(median_time(lambda c=cut, m=sMo: render_bmode(c, m, PARAMS, field), repeats=5, number=20))
        extract_t.append(median_time(lambda i=image: extract_contour(i, PARAMS), repeats=5, number=20))
        render_cpu.append(cpu_time(lambda c=cut, m=sMo: render_bmode(c, m, PARAMS, field)))
        extract_cpu.append(cpu_time(lambda i=image: extract_contour(i, PARAMS)))

    def over_poses(med: list[float]) -> dict:
        return {"median_us": float(np.median(med)), "min_us": float(np.min(med)), "max_us": float(np.max(med)),
                "poses": len(med)}

    wall = {"render_bmode 180x210": [t["median_us"] for t in render_t],
            "extract_contour": [t["median_us"] for t in extract_t]}
    wall["render + extract"] = [a + b for a, b in zip(*wall.values(), strict=True)]
    cpu = {"render_bmode 180x210": render_cpu, "extract_contour": extract_cpu,
           "render + extract": [a + b for a, b in zip(render_cpu, extract_cpu, strict=True)]}
    rows = {name: over_poses(v) for name, v in wall.items()}
    cpu_rows = {name: over_poses(v) for name, v in cpu.items()}
    title = f"(medians per pose; median/min/max over {len(poses)} poses; goal: render + extract < 5000 µs)"
    print_table(rows, "B-mode synthesis and contour extraction, one core, wall time " + title)
    print_table(cpu_rows, "Same, process CPU time (not counting waits for a core on a shared machine)")
    print(f"  load average while measuring: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    acc = accuracy(field, 200, seed=2)
    f2f = frame_to_frame(field, 5, 40, seed=3)
    print("\nContour accuracy against the exact ellipse, 200 random sections (α: A/B ≥ 1.3 only):")
    print(f"  {'feature':<24}{'bias':>9}{'std':>9}{'rms':>9}{'max|e|':>9}   frame-to-frame noise")
    for name in (*NAMES, "alpha_deg_all_sections"):
        a = acc[name]
        noise = f2f.get(name, {}).get("frame_to_frame_noise", float("nan"))
        print(f"  {name:<24}{a['bias']:>9.3f}{a['std']:>9.3f}{a['rms']:>9.3f}{a['max_abs']:>9.3f}   {noise:.3f}")
    print(f"  lost: {acc['lost']} of 200 single images, {f2f['lost']} of {f2f['frames']} tracked frames")

    save_example(field)
    results = {"one_core": "cv2.setNumThreads(1); OPENBLAS/OMP/MKL_NUM_THREADS=1",
               "image_px": [PARAMS.width_px, PARAMS.depth_px], "scatterers": field.n_scatterers,
               "timing_wall": rows, "timing_cpu": cpu_rows, "load_average": os.getloadavg()[0],
               "accuracy": acc, "tracking": f2f,
               "example_images": ["bmode_example.png", "bmode_example_contour.png"]}
    print("wrote", write_results("bmode_speed", results))


if __name__ == "__main__":
    main()
