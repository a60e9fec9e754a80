"""The B-mode gallery in docs/: for each shipped organ its geometric section, its B-mode image in its preset
and the contour the segmentation extracts (`usvs.analysis.gallery`).

    python benchmarks/gallery.py [--out docs]

Writes docs/gallery/<organ>.png (three panels: section, B-mode, true contour red / extracted green) and
docs/gallery.md, and prints one row per organ (image size, pixel, frequency, render time, segmentation).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2

from usvs.analysis.gallery import entries, panels, sheet

HEADER = """# B-mode gallery

Made by `python benchmarks/gallery.py` (`usvs.analysis.gallery`). For each shipped organ: the geometric
section (left), the simulated B-mode image in its preset (middle: `imaging.bmode.preset`, the probe's field of
view, the scanner defaults for its depth) and the same image with the true section (red) and the contour the
current segmentation extracts (green; `usvs.analysis.gallery.first_contour`, one image, no tracking: from the
image alone, or for the heart in tissue and the kidney from an operator's rough outline of the organ moved onto
it, like the paper's hand-initialised snake).
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"), help="docs folder (default docs)")
    args = parser.parse_args()
    (args.out / "gallery").mkdir(parents=True, exist_ok=True)
    lines = [HEADER]
    print(f"{'organ':<18}{'image px':>12}{'pixel mm':>10}{'MHz':>6}{'render s':>10}  segmentation")
    for entry in entries():
        t0 = time.perf_counter()
        images, outcome, params = panels(entry)
        seconds = time.perf_counter() - t0
        cv2.imwrite(str(args.out / "gallery" / f"{entry.name}.png"), sheet(images), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        size = f"{params.width_px}×{params.depth_px}"
        print(f"{entry.name:<18}{size:>12}{params.pixel_size_m * 1e3:>10.2f}{params.frequency_mhz:>6.1f}"
              f"{seconds:>10.2f}  {outcome}")
        lines += [f"## {entry.name}", "", entry.caption, "",
                  f"{params.width_m * 100:.1f} × {params.depth_m * 100:.1f} cm, {size} px of "
                  f"{params.pixel_size_m * 1e3:.2f} mm, {params.frequency_mhz:g} MHz, focus "
                  f"{params.focus_m * 100:.1f} cm, {params.dynamic_range_db:g} dB; segmentation: {outcome}.", "",
                  f"![{entry.name}](gallery/{entry.name}.png)", ""]
    (args.out / "gallery.md").write_text("\n".join(lines))
    print("wrote", args.out / "gallery.md")


if __name__ == "__main__":
    main()
