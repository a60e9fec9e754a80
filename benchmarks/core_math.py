"""Per-frame servo math: polygon moments (order 4, 500 vertices), features, both interaction matrices
and the control law; the rigid-transform helpers of the loop; and the per-physics-step safety check.
Goal (issue 2): the whole per-frame math under 0.2 ms median.

Rows (median over repeats of the mean of many calls, µs):
- per image frame (25 Hz): polygon_moments, features, paper_interaction, boundary_interaction, the control
  law, whole frames (moments → features → error → L̂ → twist) with either L̂; twist_log and inverse (the
  measured twist `usvs.sim.robot.measured_twist`), pose_error;
- per control tick (250 Hz): twist_exp of the held twist;
- per physics step (500 Hz): SafetyMonitor.check (a small world: the arm and an 80-face organ, at the
  home keyframe after a few steps).

The machine is shared: compare ratios from one run, not absolute times across runs.

    python benchmarks/core_math.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time, print_table, write_results  # noqa: E402

from usvs.geometry import inverse, pose_error, pose_from_rotvec, twist_exp, twist_log  # noqa: E402
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals  # noqa: E402
from usvs.sim.monitor import SafetyMonitor  # noqa: E402
from usvs.sim.world import build_world, set_joint_positions  # noqa: E402
from usvs.vision.features import feature_error, features  # noqa: E402
from usvs.vision.interaction import boundary_interaction, paper_interaction  # noqa: E402
from usvs.vision.moments import polygon_moments  # noqa: E402
from usvs.vision.servo import ServoLaw, control_twist  # noqa: E402

#: Per-frame budget of the whole servo math, µs (issue 2).
FRAME_BUDGET_US = 200.0


def small_world_monitor() -> SafetyMonitor:
    """A SafetyMonitor on the arm with a tiny organ, at the home keyframe after 50 physics steps."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    mesh.apply_scale([0.01, 0.025, 0.04])
    world = build_world(mesh, pose_from_rotvec([0.45, 0.0, 0.2], [0.0, 0.0, 0.0]))
    set_joint_positions(world, world.home_q)
    for _ in range(50):
        mujoco.mj_step(world.model, world.data)
    return SafetyMonitor(world, 0.05, 0.5, np.full(6, 1.0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per row (median reported)")
    args = parser.parse_args()

    axes = np.array([0.01, 0.025, 0.04])
    sMo = inverse(pose_from_rotvec([0.004, -0.03, 0.006], [1.9, 0.35, 0.25]))
    P = ellipse_polygon(exact_section(axes, sMo), 500)
    normals = section_normals(axes, sMo, P)
    M = polygon_moments(P)
    s = features(M)
    s_star = s + np.array([1e-3, -1e-3, 0.05, 1e-3, 2e-5])
    law = ServoLaw(gain=1.5)
    L = paper_interaction(M, sMo, axes)

    # Two probe poses one image period apart (≈ 1 cm/s, 0.2 rad/s), a held twist over one 4 ms tick.
    wMs_prev = pose_from_rotvec([0.45, 0.01, 0.25], [2.0, 0.3, -0.4])
    wMs = wMs_prev @ twist_exp(np.array([0.006, -0.004, 0.007, 0.1, -0.15, 0.08]) * 0.04)
    held = np.array([0.01, -0.02, 0.005, 0.1, 0.05, -0.2]) * 0.004
    monitor = small_world_monitor()

    def paper_frame():
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(paper_interaction(M, sMo, axes), e, law)

    def boundary_frame():
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(boundary_interaction(P, normals), e, law)

    def timed(fn):
        return median_time(fn, repeats=args.repeats)

    rows = {
        "polygon_moments (order 4, N=500)": timed(lambda: polygon_moments(P)),
        "features": timed(lambda: features(M)),
        "paper_interaction": timed(lambda: paper_interaction(M, sMo, axes)),
        "boundary_interaction (N=500)": timed(lambda: boundary_interaction(P, normals)),
        "control law (eq 28, damped)": timed(lambda: control_twist(L, s - s_star, law)),
        "whole frame, paper L": timed(paper_frame),
        "whole frame, boundary L": timed(boundary_frame),
        "twist_exp (per control tick)": timed(lambda: twist_exp(held)),
        "twist_log (measured twist)": timed(lambda: twist_log(inverse(wMs_prev) @ wMs)),
        "inverse": timed(lambda: inverse(wMs)),
        "pose_error": timed(lambda: pose_error(wMs_prev, wMs)),
        "SafetyMonitor.check (per step)": timed(monitor.check),
    }
    print_table(rows, f"Per-frame servo math (goal: whole frame < {FRAME_BUDGET_US:.0f} µs median)")
    for name in ("whole frame, paper L", "whole frame, boundary L"):
        verdict = "meets" if rows[name]["median_us"] < FRAME_BUDGET_US else "MISSES"
        print(f"  {name}: {verdict} the {FRAME_BUDGET_US:.0f} µs goal")
    print("wrote", write_results("core_math", rows))


if __name__ == "__main__":
    main()
