"""Robot side of the loop: the time of one differential IK step, one physics step and one control tick,
where the IK time goes, and a reachability sweep of the organ region.

World: the arm with a small spherical organ at `ORGAN_CENTRE` (m, world frame); control period
`CONTROL_DT` (s); twists in m/s and rad/s.
"""

from __future__ import annotations

import time

import daqp
import mink
import mujoco
import numpy as np
import trimesh
from mink.lie import _lie_ops_c as mink_lie

from usvs.analysis.timing import median_time
from usvs.geometry import make_pose, pose_error, pose_from_rotvec, twist_exp
from usvs.sim.motion_limits import BALL_DIRECTIONS
from usvs.sim.robot import ProbeIK, TwistTracker, _wxyz_xyz, measured_twist
from usvs.sim.world import World, build_world, probe_pose, set_joint_positions

ORGAN_CENTRE = np.array([0.45, 0.0, 0.2])
CONTROL_DT = 0.004


def timings() -> dict[str, dict]:
    """`median_time` rows (µs): IK step (direct daqp and mink), its parts, mj_step, a control tick, the
    per-image hold and the measured twist."""
    world = build_world(trimesh.creation.icosphere(2, radius=0.03), make_pose(None, ORGAN_CENTRE))
    ik = ProbeIK(world)
    ik_mink = ProbeIK(world, backend="mink")
    q = world.home_q.copy()
    v = np.array([0.006, -0.006, 0.006, -0.06, 0.06, 0.06])
    target = ik.forward(q) @ twist_exp(v * CONTROL_DT)
    tracker = TwistTracker(world, ik, CONTROL_DT)
    tracker.hold(v)
    ik.step(q, target, CONTROL_DT)  # compiles or loads the tick's kernels (once per process); q stays as it is
    wMs_prev = probe_pose(world)
    rows = {
        "ik.step (direct, compiled kernels)": median_time(lambda: ik.step(q, target, CONTROL_DT), number=500),
        "ik.step (mink.solve_ik)": median_time(lambda: ik_mink.step(q, target, CONTROL_DT), number=500),
        **_step_parts(world, ik, q, target),
        "mj_step (one 2 ms physics step)": median_time(lambda: mujoco.mj_step(world.model, world.data), number=2000),
        "control tick (IK, ctrl, 2 mj_step)": median_time(tracker.tick, number=500),
        "tracker.hold (twist_exp, per image)": median_time(lambda: tracker.hold(v), number=2000),
        "probe_pose + measured_twist": median_time(
            lambda: measured_twist(wMs_prev, probe_pose(world), CONTROL_DT), number=2000
        ),
    }
    return rows


def _step_parts(world: World, ik: ProbeIK, q: np.ndarray, target: np.ndarray) -> dict[str, dict]:
    """`median_time` rows (µs) of the parts of one IK step from q (6,) rad to target (4, 4): the calls of
    ProbeIK.step (direct backend), its kernels compiled; and daqp on a box-bounded QP of the same size."""
    kernels = ik._kernels_compiled()
    data, site = ik.configuration.data, world.probe_site_id
    raw, J = np.empty((6, 6)), np.empty((6, 6))
    wxyz_xyz = _wxyz_xyz(target)
    frame = mink_lie.xmat_xpos_to_wxyz_xyz(data.site_xmat[site], data.site_xpos[site])
    error = mink_lie.se3_rminus(wxyz_xyz, frame)
    jlog = mink_lie.se3_jlog(mink_lie.se3_inverse_multiply(wxyz_xyz, frame))
    box, H, vectors, x = ik._box, np.empty((6, 6)), np.empty((3, 6)), np.empty(6)
    box[2] = ik.joint_step_bound(CONTROL_DT)
    ft, pt = ik.frame_task, ik.posture_task

    def qp_terms() -> int:
        return kernels.qp_terms(q, J, jlog, error, ft.cost, ft.gain, ft.lm_damping, pt.cost, pt.target_q, pt.gain,
                                pt.lm_damping, ik.configuration_limit.gain, box, H, vectors)

    mujoco.mj_jacSite(world.model, data, raw[:3], raw[3:], site)
    kernels.body_jacobian(raw, data.site_xmat[site], J)
    qp_terms()
    ik.frame_task.set_target(mink.SE3(wxyz_xyz=wxyz_xyz))  # (the direct backend reads the target it is given)
    W, e, _ = ik.frame_task.compute_qp_residual(ik.configuration)
    bound = np.full(6, np.pi * CONTROL_DT)
    empty = np.zeros((0, 6))

    return {
        "  configuration.update (FK)": median_time(lambda: ik.configuration.update(q), number=2000),
        "  mj_jacSite + body Jacobian kernel": median_time(
            lambda: (mujoco.mj_jacSite(world.model, data, raw[:3], raw[3:], site),
                     kernels.body_jacobian(raw, data.site_xmat[site], J)), number=2000),
        "  mink Lie ops (frame, error, jlog)": median_time(
            lambda: mink_lie.se3_jlog(mink_lie.se3_inverse_multiply(
                wxyz_xyz, mink_lie.xmat_xpos_to_wxyz_xyz(data.site_xmat[site], data.site_xpos[site]))), number=2000),
        "  qp_terms kernel": median_time(qp_terms, number=2000),
        "  Cholesky fast-path kernel": median_time(
            lambda: kernels.unconstrained_if_feasible(H, vectors, J, BALL_DIRECTIONS, np.inf, np.inf, x), number=2000),
        "  daqp.solve (6 vars, 6 bounds)": median_time(
            lambda: daqp.solve(W.T @ W + 1e-8 * np.eye(6), -(e @ W), empty, bound, -bound), number=2000),
    }


def reachability() -> dict:
    """solve_pose over the organ region: centre ± 3 cm, face 3–6 cm from it, tilts to 40°, spins ± 90°."""
    world = build_world(trimesh.creation.icosphere(1, radius=0.03), make_pose(None, ORGAN_CENTRE))
    ik = ProbeIK(world)
    R_home = ik.forward(world.home_q)[:3, :3]
    lo, hi = world.joint_limits.T
    n = failures = 0
    worst_margin, worst_sv, worst_err, worst_time = np.inf, np.inf, 0.0, 0.0
    jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
    for offset in [np.zeros(3), *0.03 * np.vstack([np.eye(3), -np.eye(3)])]:
        for distance in (0.03, 0.06):
            for tilt in np.radians([0.0, 20.0, 40.0]):
                for azimuth in np.radians(np.arange(0.0, 360.0, 45.0)) if tilt > 0 else [0.0]:
                    for spin in np.radians([-90.0, 0.0, 90.0]):
                        axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
                        R = pose_from_rotvec([0, 0, 0], tilt * axis)[:3, :3] @ R_home
                        R = R @ pose_from_rotvec([0, 0, 0], [0.0, spin, 0.0])[:3, :3]
                        target = make_pose(R, ORGAN_CENTRE + offset - distance * R[:, 1])
                        n += 1
                        t0 = time.perf_counter()
                        try:
                            q = ik.solve_pose(target)
                        except Exception:  # noqa: BLE001 - counted and reported
                            failures += 1
                            continue
                        worst_time = max(worst_time, time.perf_counter() - t0)
                        worst_err = max(worst_err, pose_error(ik.forward(q), target)[0])
                        worst_margin = min(worst_margin, float(np.min(np.minimum(q - lo, hi - q))))
                        set_joint_positions(world, q)
                        mujoco.mj_jacSite(world.model, world.data, jacp, jacr, world.probe_site_id)
                        J = np.vstack([jacp, 0.1 * jacr])
                        worst_sv = min(worst_sv, float(np.linalg.svd(J, compute_uv=False).min()))
    return {
        "poses": n,
        "failures": failures,
        "worst_position_error_m": worst_err,
        "min_joint_limit_margin_rad": worst_margin,
        "min_singular_value_scaled_jacobian": worst_sv,
        "home_min_singular_value_scaled_jacobian": _home_sv(world),
        "worst_solve_time_ms": worst_time * 1e3,
    }


def _home_sv(world: World) -> float:
    """Smallest singular value of the probe Jacobian (rotation rows × 0.1 m) at the home keyframe."""
    set_joint_positions(world, world.home_q)
    jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
    mujoco.mj_jacSite(world.model, world.data, jacp, jacr, world.probe_site_id)
    return float(np.linalg.svd(np.vstack([jacp, 0.1 * jacr]), compute_uv=False).min())


