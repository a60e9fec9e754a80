"""Segmentation accuracy on the realistic B-mode images (`usvs.analysis.segmentation_accuracy`): random cuts near
the desired pose of the egg and the heart in water, the heart and the kidney in soft tissue, one image each.

Each cut is initialised as the servo would near its goal: the snake starts from the contour of the desired
image, moved as a whole onto the organ (`usvs.imaging.align`) and refined; the desired image itself is segmented
from the image alone (egg, heart in water) or from an operator's rough outline drawn by hand on it (heart in
tissue, kidney: `usvs.analysis.gallery.Entry.outline_px`, like a scene's ``imaging.outline_m``).

    python benchmarks/segmentation.py [--cuts N] [--seed S] [--refinement anchored|snake] [--results DIR]

Prints one row per organ (cuts, lost, centroid rms px and its signed mean in u and v (the bias), area rms / mean /
worst %, lowest confidence; then where the error comes from: the desired image's contour against the true section
at the desired pose, px, signed u and v px, and %, and the same cuts segmented from their true loops, a diagnostic
the servo never runs: centroid rms px, mean u and v px, area rms %; the median segmentation time per cut, ms) and
writes segmentation.json. --refinement picks the refinement after the prior is moved onto the organ
(`usvs.imaging.segment.SegmentParams.refinement`: the anchored one the run uses, or the free snake, for
comparison). Goals (the imaging issue): centroid rms ≤ 0.5 px, area rms ≤ 3 %, worst area error ≤ 10 %.
"""

from __future__ import annotations

import argparse
import dataclasses

from usvs.analysis.segmentation_accuracy import study
from usvs.analysis.timing import add_results_option, write_results
from usvs.imaging.segment import SegmentParams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cuts", type=int, default=20, help="random cuts per organ (default 20)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--refinement", choices=("anchored", "snake"), default=SegmentParams().refinement)
    add_results_option(parser)
    args = parser.parse_args()
    segmentation = dataclasses.replace(SegmentParams(), refinement=args.refinement)
    rows = study(args.cuts, args.seed, segmentation=segmentation)
    print(f"{'organ':<13}{'image px':>11}{'pixel mm':>9}{'cuts':>6}{'lost':>6}{'centroid px':>12}{'mean u':>7}"
          f"{'mean v':>7}{'area rms %':>11}{'mean %':>8}{'worst %':>8}{'conf min':>9}{'desired px':>11}{'u':>6}{'v':>6}"
          f"{'desired %':>10}{'truth px':>9}{'u':>6}{'v':>6}{'truth %':>8}{'ms':>6}")
    for r in rows:
        size = "x".join(map(str, r["image_px"]))
        t = r["from_truth"]
        print(f"{r['organ']:<13}{size:>11}{r['pixel_mm']:>9.2f}{r['cuts']:>6}{r['lost']:>6}"
              f"{r['centroid_rms_px']:>12.2f}{r['centroid_mean_u_px']:>+7.2f}{r['centroid_mean_v_px']:>+7.2f}"
              f"{r['area_rms_pct']:>11.2f}{r['area_mean_pct']:>8.2f}{r['area_worst_pct']:>8.2f}"
              f"{r['confidence_min']:>9.2f}{r['desired_centroid_px']:>11.2f}{r['desired_u_px']:>+6.2f}"
              f"{r['desired_v_px']:>+6.2f}{r['desired_area_pct']:>10.2f}{t['centroid_rms_px']:>9.2f}"
              f"{t['centroid_mean_u_px']:>+6.2f}{t['centroid_mean_v_px']:>+6.2f}{t['area_rms_pct']:>8.2f}"
              f"{r['segment_ms_median']:>6.0f}")
    print("wrote", write_results("segmentation", {"rows": rows, "cuts": args.cuts, "seed": args.seed,
                                                  "refinement": args.refinement}, args.results))


if __name__ == "__main__":
    main()
