"""Per-frame servo math: polygon moments (order 4, 500 vertices), features, both interaction matrices
and the control law. Goal (issue 2): the whole per-frame math under 0.2 ms median.

    python benchmarks/core_math.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time, print_table, write_results  # noqa: E402

from usvs.ellipsoid import ellipse_polygon, exact_section, section_normals  # noqa: E402
from usvs.features import feature_error, features  # noqa: E402
from usvs.geometry import inverse, pose_from_rotvec  # noqa: E402
from usvs.interaction import boundary_interaction, paper_interaction  # noqa: E402
from usvs.moments import polygon_moments  # noqa: E402
from usvs.servo import ServoLaw, control_twist  # noqa: E402


def main() -> None:
    axes = np.array([0.01, 0.025, 0.04])
    sMo = inverse(pose_from_rotvec([0.004, -0.03, 0.006], [1.9, 0.35, 0.25]))
    P = ellipse_polygon(exact_section(axes, sMo), 500)
    normals = section_normals(axes, sMo, P)
    M = polygon_moments(P)
    s = features(M)
    s_star = s + np.array([1e-3, -1e-3, 0.05, 1e-3, 2e-5])
    law = ServoLaw(gain=1.5)
    L = paper_interaction(M, sMo, axes)

    def paper_frame():
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(paper_interaction(M, sMo, axes), e, law)

    def boundary_frame():
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(boundary_interaction(P, normals), e, law)

    rows = {
        "polygon_moments (order 4, N=500)": median_time(lambda: polygon_moments(P)),
        "features": median_time(lambda: features(M)),
        "paper_interaction": median_time(lambda: paper_interaction(M, sMo, axes)),
        "boundary_interaction (N=500)": median_time(lambda: boundary_interaction(P, normals)),
        "control law (eq 28, damped)": median_time(lambda: control_twist(L, s - s_star, law)),
        "whole frame, paper L": median_time(paper_frame),
        "whole frame, boundary L": median_time(boundary_frame),
    }
    print_table(rows, "Per-frame servo math (goal: whole frame < 200 µs median)")
    print("wrote", write_results("core_math", rows))


if __name__ == "__main__":
    main()
