"""B-mode image synthesis and contour extraction at 180 × 210 px (the paper's section IV-B images):
speed on one core, and contour accuracy against the exact ellipse section of an ellipsoid; then the image
chain at each shipped B-mode scene's own size and preset (egg_bmode: water phantom; heart_bmode: heart in
tissue; the default 12 × 12 cm probe in tissue) and the egg_bmode loop as a ratio to the physics floor
(`usvs.analysis.bmode_scenes`; the performance issue's budget is 28×).

    python benchmarks/bmode_speed.py [--poses 12] [--sections 200] [--loop-s 4] [--results DIR]

The 180 × 210 rows image an ellipsoid in water with the organ-only `SpeckleField` (40 per mm³, as before the
tissue world: about 3 scatterers per resolution cell of the PyMUST-fitted PSF); the scene rows use each
scene's own on-demand tissue (`tissue_speckle`). One core: OpenCV runs with cv2.setNumThreads(1) and
BLAS/OpenMP with one thread. Goal: synthesis
plus extraction under 5 ms median per frame. Accuracy goals (random poses whose section fits in the
image, semi-axes (0.56, 0.8, 1.65) cm): centroid within 0.5 px, α within 1.5°, area within 5%.
Writes bmode_speed.json in the results folder and an example image (bmode_example.png) with the
extracted contour drawn over it (bmode_example_contour.png: green extracted, red exact). The measurements
are `usvs.analysis.bmode_study`.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402

import cv2  # noqa: E402

from usvs.analysis.bmode_scenes import image_chain, loop_ratio  # noqa: E402
from usvs.analysis.bmode_study import AXES, NAMES, PARAMS, accuracy, example_images, frame_to_frame, timing  # noqa: E402
from usvs.analysis.timing import add_results_option, print_table, results_dir, write_results  # noqa: E402
from usvs.imaging.bmode import SpeckleField  # noqa: E402
from usvs.resources import SCENES_DIR  # noqa: E402

#: The image chain timed at these scenes' sizes: (scene file, overrides). heart_tissue: the heart in soft
#: tissue; kidney_12cm: the kidney in tissue with the default 12 × 12 cm probe (0.3 mm pixels, 4 MHz).
SCENES = {
    "egg_bmode": (SCENES_DIR / "egg_bmode.yaml", {}),
    "heart_bmode": (SCENES_DIR / "heart_bmode.yaml", {}),
    "heart_tissue": (SCENES_DIR / "heart_bmode.yaml", {"imaging.bmode.preset": "soft_tissue"}),
    "kidney_12cm": (SCENES_DIR / "heart_bmode.yaml", {
        "organ.type": "kidney", "imaging.bmode.preset": "soft_tissue", "imaging.bmode.pixel_size_m": 0.0003,
        "probe.image_width_m": 0.12, "probe.image_depth_m": 0.12}),
}


def print_scenes(rows: dict) -> None:
    print("\nImage chain at the shipped scenes' sizes (median process CPU µs per frame, small random probe motions):")
    print(f"  {'scene':<14}{'image px':>10}{'pixel mm':>9}{'MHz':>6}{'tissue':>7}{'render':>9}{'extract':>9}  lost")
    for name, r in rows.items():
        size = f"{r['image_px'][0]}×{r['image_px'][1]}"
        print(f"  {name:<14}{size:>10}{r['pixel_mm']:>9.2f}{r['frequency_mhz']:>6.1f}{str(r['medium_speckle']):>7}"
              f"{r['render_us']:>9.0f}{r['extract_us']:>9.0f}  {r['lost']}/{r['frames']}")


def print_accuracy(acc: dict, f2f: dict, sections: int) -> None:
    print(f"\nContour accuracy against the exact ellipse, {sections} random sections (α: A/B ≥ 1.3 only):")
    print(f"  {'feature':<24}{'bias':>9}{'std':>9}{'rms':>9}{'max|e|':>9}   frame-to-frame noise")
    for name in (*NAMES, "alpha_deg_all_sections"):
        a = acc[name]
        noise = f2f.get(name, {}).get("frame_to_frame_noise", float("nan"))
        print(f"  {name:<24}{a['bias']:>9.3f}{a['std']:>9.3f}{a['rms']:>9.3f}{a['max_abs']:>9.3f}   {noise:.3f}")
    print(f"  lost: {acc['lost']} of {sections} single images, {f2f['lost']} of {f2f['frames']} tracked frames")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=12, help="random poses timed (default 12)")
    parser.add_argument("--sections", type=int, default=200, help="random sections of the accuracy (default 200)")
    parser.add_argument("--loop-s", type=float, default=4.0, help="simulated seconds of the egg_bmode loop (4)")
    add_results_option(parser)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    field = SpeckleField.for_ellipsoid(AXES, seed=0)
    rows, cpu_rows = timing(field, args.poses)
    title = f"(medians per pose; median/min/max over {args.poses} poses; goal: render + extract < 5000 µs)"
    print_table(rows, "B-mode synthesis and contour extraction, one core, wall time " + title)
    print_table(cpu_rows, "Same, process CPU time (not counting waits for a core on a shared machine)")
    print(f"  load average while measuring: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    acc = accuracy(field, args.sections, seed=2)
    f2f = frame_to_frame(field, 5, 40, seed=3)
    print_accuracy(acc, f2f, args.sections)

    scenes = {name: image_chain(path, overrides=overrides) for name, (path, overrides) in SCENES.items()}
    print_scenes(scenes)
    loop = loop_ratio(SCENES["egg_bmode"][0], args.loop_s)
    print(f"\negg_bmode loop: {loop['loop_ms_per_sim_s']:.0f} ms per simulated s, physics floor "
          f"{loop['floor_ms_per_sim_s']:.1f} ms: {loop['ratio_to_floor']:.1f}× the floor (budget 28×), "
          f"{loop['real_time_factor']:.1f}× real time ({loop['status']})")

    out = results_dir(args.results)
    for name, image in zip(("bmode_example.png", "bmode_example_contour.png"), example_images(field), strict=True):
        cv2.imwrite(str(out / name), image)
    results = {"one_core": "cv2.setNumThreads(1); OPENBLAS/OMP/MKL_NUM_THREADS=1",
               "image_px": [PARAMS.width_px, PARAMS.depth_px], "scatterers": field.n_scatterers,
               "timing_wall": rows, "timing_cpu": cpu_rows, "load_average": os.getloadavg()[0],
               "accuracy": acc, "tracking": f2f, "scenes": scenes, "egg_bmode_loop": loop,
               "example_images": ["bmode_example.png", "bmode_example_contour.png"]}
    print("wrote", write_results("bmode_speed", results, args.results))


if __name__ == "__main__":
    main()
