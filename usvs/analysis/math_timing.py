"""Time of the per-frame servo math: polygon moments (order 4, 500 vertices), features, both interaction
matrices and the control law; the rigid-transform helpers of the loop; and the per-physics-step safety
check. Times are the µs rows of `usvs.analysis.timing.median_time`.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import trimesh

from usvs.analysis.timing import median_time
from usvs.geometry import inverse, pose_error, pose_from_rotvec, twist_exp, twist_log
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.world import build_world, set_joint_positions
from usvs.vision.features import feature_error, features
from usvs.vision.interaction import boundary_interaction, paper_interaction
from usvs.vision.moments import polygon_moments
from usvs.vision.servo import ServoLaw, ServoOutput, control_twist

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


def servo_math_rows(repeats: int) -> dict[str, dict]:
    """`median_time` rows of each per-frame, per-tick and per-step function, on the paper ellipsoid."""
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

    def paper_frame() -> ServoOutput:
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(paper_interaction(M, sMo, axes), e, law)

    def boundary_frame() -> ServoOutput:
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        return control_twist(boundary_interaction(P, normals), e, law)

    def timed(fn: Callable[[], object]) -> dict:
        return median_time(fn, repeats=repeats)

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
    return rows
