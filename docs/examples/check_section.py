"""Check a scene before running it: build it as the run does and print the desired section in the image.

``python docs/examples/check_section.py [SCENE]`` (default: kidney_phantom.yaml beside this script). The
build raises the same one-line `SceneError` as ``python -m usvs.run`` (exit 2) when the desired plane misses
the organ, the section leaves the field of view, or the arm cannot reach the initial pose.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import usvs

DEFAULT = Path(__file__).with_name("kidney_phantom.yaml")


def describe(scene_path: str | Path) -> list[str]:
    """The lines printed for `scene_path`: mesh size, desired section extent against the field of view, s*."""
    scene = usvs.load_scene(scene_path)
    exp = usvs.build_experiment(scene, scene_path)
    lo, hi = exp.desired.contour.min(axis=0) * 1e3, exp.desired.contour.max(axis=0) * 1e3
    width_m, depth_m = scene.field_of_view_m
    return [
        f"mesh: {len(exp.mesh.faces)} faces, extents {np.round(exp.mesh.extents * 1e3, 1).tolist()} mm",
        f"desired section: x {lo[0]:.1f} .. {hi[0]:.1f} mm, depth {lo[1]:.1f} .. {hi[1]:.1f} mm; "
        f"field of view {width_m * 1e3:.0f} x {depth_m * 1e3:.0f} mm",
        "s* = " + str(dict(zip(exp.feature_set.names, np.round(exp.s_star, 5).tolist(), strict=True))),
    ]


if __name__ == "__main__":
    try:
        print("\n".join(describe(sys.argv[1] if len(sys.argv) > 1 else DEFAULT)))
    except usvs.SceneError as exc:
        sys.exit(str(exc))
