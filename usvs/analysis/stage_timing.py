"""Median time of every stage of the closed loop, isolated (µs rows of `usvs.analysis.timing.median_time`).

On the default scene at its initial joint angles (the section at the desired pose of each organ's shipped
scene): mesh section per organ, polygon moments, features, the paper and boundary L̂, the control law
(eq 28), the pose estimate (eq 27, with the flange FK), one IK step, one physics step (mj_step), one safety
check, twist_exp of the held twist, a B-mode image (`egg_bmode`) and its contour extraction, and one
recorded frame (Recorder.log_frame into a temporary .rrd, replaying the frames of a real run so that the
probe path grows as it does in a run); plus the loop's own glue per image frame and per control tick.
The glue copies what the loop does per frame (`usvs.sim.step`) and per tick (`usvs.sim.driver`), so it names
a few of their internals.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from usvs.analysis.instrument import wrapper_overhead_us
from usvs.analysis.loop_timing import DEFAULT_SCENE, EGG_SCENE, HEART_SCENE, experiment, recorder
from usvs.analysis.timing import median_time, timing_stats
from usvs.experiment import Experiment
from usvs.geometry import inverse, twist_exp
from usvs.imaging.bmode import render_bmode
from usvs.imaging.organs import build_organ_mesh
from usvs.imaging.section import Section, section
from usvs.imaging.segment import ContourTracker
from usvs.imaging.sensors import Observation, nearest_segment_normals
from usvs.scene import load_scene
from usvs.sim.driver import RAMP_TIME_S, SURE_MARGIN, ArmDriver, rate_limited
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.motion_limits import SingularityGuard
from usvs.sim.robot import measured_twist, send_joint_targets
from usvs.sim.trace import FrameRecord
from usvs.sim.world import flange_pose, joint_positions, probe_pose
from usvs.vision.moments import polygon_moments


def replay_time(exp: Experiment, frames: list[FrameRecord], tmp: Path, repeats: int,
                bmode_size: tuple[int, int, float] | None = None) -> tuple[dict, dict, dict]:
    """Per-frame log_frame time (µs, mean over the frames of one replay), recorder construction and
    close (µs), each as median/min/max over `repeats` fresh recorders."""
    data = exp.world.data
    per_frame, build, close = [], [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        rec = recorder(exp, tmp / f"replay_{len(frames)}_{r}_{bmode_size is not None}.rrd", bmode_size)
        t1 = time.perf_counter()
        for f in frames:
            rec.log_frame(f, data)
        t2 = time.perf_counter()
        rec.close()
        t3 = time.perf_counter()
        build.append((t1 - t0) * 1e6)
        per_frame.append((t2 - t1) / len(frames) * 1e6)
        close.append((t3 - t2) * 1e6)
    return (timing_stats(per_frame, repeats, len(frames)), timing_stats(build, repeats, 1),
            timing_stats(close, repeats, 1))


@dataclass
class FrameInputs:
    """One frame of the default scene at its initial joints: the inputs of every per-frame stage.

    wMo, wMs, sMo: (4, 4) poses; obs: the observation; M: its moments; s, e: (5,) features and error;
    sMo_hat: (4, 4) the eq-27 estimate; L_hat: (5, 6) the scene's L̂; twist: (6,) the commanded twist;
    q: (6,) joints; wMs_target: (4, 4) the IK target one control period on; control_dt: s.
    """

    wMo: np.ndarray
    wMs: np.ndarray
    sMo: np.ndarray
    obs: Observation
    M: np.ndarray
    s: np.ndarray
    e: np.ndarray
    sMo_hat: np.ndarray
    L_hat: np.ndarray
    twist: np.ndarray
    q: np.ndarray
    wMs_target: np.ndarray
    control_dt: float


def frame_inputs(exp: Experiment) -> FrameInputs:
    """The `FrameInputs` of the experiment's first frame; sends the initial joints as the arm's targets."""
    world = exp.world
    control_dt = 1.0 / exp.scene.rates.control_hz
    wMo = exp.scene.organ.pose_at(0.0)
    wMs = probe_pose(world)
    sMo = inverse(wMs) @ wMo
    fs = exp.feature_set
    obs = exp.imaging.observe(sMo)
    M = polygon_moments(obs.contour, fs.moment_order)
    s = fs.features(M)
    e = fs.error(s, exp.s_star)
    sMo_hat = exp.estimator.sMo(flange_pose(world))
    L_hat = exp.law.interaction(exp.model.interaction(obs, M, sMo_hat), exp.L_star)
    twist = exp.law.twist(L_hat, e, fs.scale).twist
    q = exp.q_initial.copy()
    wMs_target = exp.ik.forward(q) @ twist_exp(twist * control_dt)
    send_joint_targets(world, q)
    return FrameInputs(wMo, wMs, sMo, obs, M, s, e, sMo_hat, L_hat, twist, q, wMs_target, control_dt)


def glue(exp: Experiment, x: FrameInputs) -> tuple[Callable[[], None], Callable[[], None]]:
    """(frame glue, tick glue): the loop's own work per image frame (without the organ pose) and, on the control
    ticks where the held twist changes, besides the IK, the physics and the safety check: the singularity guard's
    scale (`ArmDriver.singularity_scale`) and the twist's rate limit. On the other ticks (most of them) the guard's
    quick test, the target cap's quick look and the actuator targets are all in the fused IK step (`fused_step`);
    the general path, `TwistTracker._capped` and `send_joint_targets`, runs only where a limit is active."""
    scene, world = exp.scene, exp.world
    wMs_prev = x.wMs.copy()
    max_dv = scene.servo.max_linear_speed_m_s * x.control_dt / RAMP_TIME_S
    max_dw = scene.servo.max_angular_speed_rad_s * x.control_dt / RAMP_TIME_S
    held = 0.9 * x.twist
    guard = SingularityGuard(scene.robot.singularity.slow_down, scene.robot.singularity.hard_stop)
    arm = ArmDriver(exp, SafetyMonitor(world, scene.servo.max_linear_speed_m_s, scene.servo.max_angular_speed_rad_s,
                                       exp.ik.max_joint_speed), guard)

    def frame_glue() -> None:
        wMs_now = probe_pose(world)
        inverse(wMs_now) @ x.wMo
        measured_twist(wMs_prev, wMs_now, 1.0 / scene.rates.image_hz)
        err = exp.feature_set.error(x.s, exp.s_star)
        exp.feature_set.error_norm(err)
        exp.law.interaction(x.L_hat, exp.L_star)
        FrameRecord(index=0, t=0.0, wMs=wMs_now, wMo=x.wMo, q=joint_positions(world), contour=x.obs.contour, s=x.s,
                    error=err, error_norm=0.0, twist=x.twist.copy(), measured_twist=x.twist, condition=1.0)

    def tick_glue() -> None:  # (the target cap and the actuator targets are in the fused IK step)
        arm.singularity_scale(x.twist)
        rate_limited(held, x.twist, max_dv, max_dw)

    return frame_glue, tick_glue


def fused_step(exp: Experiment, x: FrameInputs) -> Callable[[], int]:
    """The tick's fused IK step (`usvs.sim.robot.ProbeIK.fused_step`: the singularity guard's quick test, the target
    cap's quick look, the IK step and the actuator targets, here into a scratch ctrl) at the frame's joints and
    target, the last step its own (the fast path, as in most ticks of the loop: no limit active)."""
    ik, world, singularity = exp.ik, exp.world, exp.scene.robot.singularity
    terms = ik.tick_terms(x.control_dt, world.servo_lag, ik.joint_step_bound(x.control_dt), True)
    last_step = ik.step(x.q, x.wMs_target, x.control_dt) - x.q
    last_ctrl, out, scratch_ctrl = x.q.copy(), np.empty((3, 6)), np.empty(world.model.nu)
    sure_bound = SURE_MARGIN * singularity.slow_down  # (`ArmDriver.sure_bound`)
    return lambda: ik.fused_step(x.q, x.wMs_target, last_step, last_ctrl, terms, out, scratch_ctrl,
                                 world.actuator_ids, sure_bound)


def servo_rows(exp: Experiment, x: FrameInputs, repeats: int) -> dict[str, dict]:
    """Rows of the per-frame and per-tick stages of the default scene, in the loop's order."""
    world, fs = exp.world, exp.feature_set
    monitor = SafetyMonitor(world, exp.scene.servo.max_linear_speed_m_s, exp.scene.servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    frame_glue, tick_glue = glue(exp, x)

    def timed(fn: Callable[[], object], number: int) -> dict:
        return median_time(fn, repeats=repeats, number=number)

    return {
        "geometric observe (section + FOV)": timed(lambda: exp.imaging.observe(x.sMo), 300),
        "polygon moments (order 4)": timed(lambda: polygon_moments(x.obs.contour, fs.moment_order), 500),
        "features": timed(lambda: fs.features(x.M), 2000),
        "paper L̂ (eqs 7, 20-23)": timed(lambda: exp.model.interaction(x.obs, x.M, x.sMo_hat), 500),
        "boundary L̂": timed(lambda: fs.boundary_interaction(x.obs.contour, x.obs.normals), 500),
        "control law (eq 28)": timed(lambda: exp.law.twist(x.L_hat, x.e, fs.scale), 1000),
        "pose estimate (FK + eq 27)": timed(lambda: exp.estimator.sMo(flange_pose(world)), 2000),
        "frame glue (step.py, per image)": timed(frame_glue, 1000),
        "IK step (fused tick: ProbeIK.fused_step)": timed(fused_step(exp, x), 1000),
        "IK step, general path (ProbeIK.step)": timed(lambda: exp.ik.step(x.q, x.wMs_target, x.control_dt), 1000),
        "twist_exp (held twist)": timed(lambda: twist_exp(x.twist * x.control_dt), 2000),
        "tick glue (driver.py, per IK tick)": timed(tick_glue, 1000),
        "physics step (mj_step)": timed(lambda: mujoco.mj_step(world.model, world.data), 2000),
        "safety check (SafetyMonitor.check)": timed(monitor.check, 2000),
    }


@dataclass
class BmodeInputs:
    """The egg scene's B-mode stage inputs: experiment, desired pose sMo (4, 4), its mesh section, the
    image (uint8) and a tracker that has seen it."""

    egg: Experiment
    sMo: np.ndarray
    cut: Section
    image: np.ndarray
    tracker: ContourTracker
    rng: np.random.Generator


def bmode_inputs() -> BmodeInputs:
    """The B-mode inputs at the desired pose of `EGG_SCENE`."""
    egg = experiment(EGG_SCENE)
    sMo = inverse(egg.oMs_star)
    cut = section(egg.mesh, sMo)
    rng = np.random.default_rng(0)
    image = render_bmode(cut, sMo, egg.imaging.params, egg.imaging.field, rng)
    tracker = ContourTracker(egg.imaging.params)
    tracker.extract(image)  # tracking state: the previous contour seeds the region and is checked against
    return BmodeInputs(egg, sMo, cut, image, tracker, rng)


def bmode_rows(b: BmodeInputs, repeats: int) -> dict[str, dict]:
    """Rows of the B-mode stages: image, contour extraction, nearest-segment normals, whole observation."""
    params, field = b.egg.imaging.params, b.egg.imaging.field
    rows = {
        f"B-mode image {params.width_px}×{params.depth_px}": median_time(
            lambda: render_bmode(b.cut, b.sMo, params, field, b.rng), repeats=repeats, number=10),
        "B-mode contour extraction": median_time(lambda: b.tracker.extract(b.image), repeats=repeats, number=20),
    }
    contour = b.tracker.extract(b.image)
    rows["B-mode nearest-segment normals"] = median_time(lambda: nearest_segment_normals(contour, b.cut),
                                                         repeats=repeats, number=100)
    b.egg.imaging.observe(b.sMo)  # the tracker's previous contour
    rows["B-mode observe (section+image+contour)"] = median_time(lambda: b.egg.imaging.observe(b.sMo),
                                                                repeats=repeats, number=10)
    return rows


def record_rows(exp: Experiment, frames: list[FrameRecord], b: BmodeInputs, tmp: Path,
                repeats: int) -> dict[str, dict]:
    """Rows of the recorder: one frame (geometric, and with the B-mode image), construction and close."""
    params = b.egg.imaging.params
    log_geo, build_geo, close_geo = replay_time(exp, frames, tmp, repeats)
    with_image = [dataclasses.replace(f, image=b.image) for f in frames[:50]]
    log_img, _, _ = replay_time(exp, with_image, tmp, repeats, (params.depth_px, params.width_px, params.pixel_size_m))
    return {"record one frame (geometric)": log_geo, "record one frame (with B-mode image)": log_img,
            "recorder construction (once)": build_geo, "recorder close (once, 10 s run)": close_geo}


def stage_timings(frames: list[FrameRecord], tmp: Path, repeats: int) -> tuple[dict[str, dict], dict]:
    """Median stage times (µs rows) and facts about the inputs (contour sizes, twist); `frames`: those of a
    real run of the default scene, replayed into the recorder."""
    exp = experiment(DEFAULT_SCENE)
    x = frame_inputs(exp)
    b = bmode_inputs()
    heart_scene = load_scene(HEART_SCENE)
    heart = build_organ_mesh(heart_scene.organ)
    heart_sMo = inverse(heart_scene.desired.pose.matrix())
    ell_sMo_star = inverse(exp.oMs_star)
    sections = {
        f"section: ellipsoid ({len(exp.mesh.faces)} faces)": lambda: section(exp.mesh, ell_sMo_star),
        f"section: egg ({len(b.egg.mesh.faces)} faces)": lambda: section(b.egg.mesh, b.sMo),
        f"section: heart ({len(heart.faces)} faces)": lambda: section(heart, heart_sMo),
    }
    rows = {name: median_time(fn, repeats=repeats, number=300) for name, fn in sections.items()}
    rows |= servo_rows(exp, x, repeats)
    rows |= bmode_rows(b, repeats)
    rows |= record_rows(exp, frames, b, tmp, repeats)
    facts = {
        "ellipsoid_contour_points_initial": len(x.obs.contour),
        "ellipsoid_contour_points_desired": len(section(exp.mesh, ell_sMo_star).contour),
        "egg_section_points": len(b.cut.contour),
        "heart_section_points": len(section(heart, heart_sMo).contour),
        "bmode_contour_points": len(b.tracker.extract(b.image)),
        "timer_wrapper_overhead_us": wrapper_overhead_us(repeats),
        "twist_first_frame": x.twist.tolist(),
        "replayed_frames": len(frames),
        "frame_record_t_mid": frames[len(frames) // 2].t,
    }
    return rows, facts
