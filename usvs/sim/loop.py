"""The closed loop: image → contour → moments → features → L̂ → twist → mink IK → MuJoCo, repeated.

Rates (scene `rates`): at each image frame (25 Hz) the servo computes a twist from the current
observation; the IK runs at the control rate (250 Hz) on a target probe pose that integrates the
twist held since the last image, ``wMs_target ← wMs_target·exp(v·dt)``; MuJoCo steps the arm at the
physics rate (2 ms), and `SafetyMonitor` checks every physics step. With `servo.motion_compensation`
(a moving organ) the law adds the estimated feature drift (`FeatureDriftEstimator`).

The run stops on convergence (error norm below the scene tolerance for several frames), timeout,
target lost (the section disappears or leaves the field of view: the twist is zero from that frame
on), or an error (IK without solution, a non-finite value on its way to the actuators, a MuJoCo
warning). On every stop the arm is held where it is and the reason goes into the result.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from usvs.geometry import inverse, pose_error
from usvs.imaging.ellipsoid import wrap_half_pi
from usvs.imaging.sensors import Observation, TargetLost
from usvs.sim.experiment import Experiment
from usvs.sim.monitor import SafetyMonitor, UnsafeState
from usvs.sim.robot import IKFailure, TwistTracker, measured_twist, send_joint_targets
from usvs.sim.trace import FrameRecord
from usvs.sim.world import flange_pose, joint_positions, probe_pose, set_organ_pose
from usvs.vision.features import SCALE
from usvs.vision.moments import polygon_moments
from usvs.vision.normal_estimation import probing_twist
from usvs.vision.servo import FeatureDriftEstimator, combine_interaction, control_twist, saturate

STATUSES = ("converged", "timeout", "target_lost", "error")

#: The twist sent to the IK may go from rest to the speed limits in no less than this (s): its
#: acceleration limits are (max linear speed, max angular speed) / RAMP_TIME_S.
RAMP_TIME_S = 0.2

#: Out-of-plane dither added (scaled by 1 − confidence) while the estimated normals are not learnt.
DITHER_AMPLITUDE = 2e-3  # m/s
DITHER_FREQUENCY = 1.0  # Hz

#: Commanded speeds below these are too small for a meaningful relative tracking error.
_TRACKING_MIN_LINEAR = 1e-3  # m/s
_TRACKING_MIN_ANGULAR = 1e-2  # rad/s


@dataclass
class RunResult:
    """Outcome of a run.

    status: one of `STATUSES`; message: why it stopped, in words; status_frame: the image frame at
    which it stopped; frames: one `FrameRecord` per image frame; monitor: the safety counters;
    convergence_time_s: simulated time at which the final streak below tolerance began (None if not
    converged); wall_time_s: wall-clock duration of the loop.
    """

    status: str
    message: str
    status_frame: int
    frames: list[FrameRecord]
    monitor: SafetyMonitor
    convergence_time_s: float | None
    wall_time_s: float
    extras: dict = field(default_factory=dict)


class _Stop(Exception):
    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def _hold_still(exp: Experiment) -> None:
    """Stop the arm where it is: position targets at the measured joints, no velocity feed-forward."""
    send_joint_targets(exp.world, joint_positions(exp.world))


class _ArmDriver:
    """Turns the servo's twist into arm motion between two images, with `usvs.sim.robot.TwistTracker`.

    The twist is held over the image period: IK at the control rate on a target probe pose that
    integrates it, and MuJoCo at the physics rate with the safety monitor after every step (and the
    organ moved before it, if it moves). The twist held by the tracker follows the servo's through an
    acceleration limit (per control tick): a step in the twist would make the arm lag, then overshoot
    the speed limits while it catches up with its target. Linear and angular parts are limited
    separately; each stays a convex combination of saturated twists, so the speed limits hold.
    """

    def __init__(self, exp: Experiment, monitor: SafetyMonitor) -> None:
        servo = exp.scene.servo
        self.monitor = monitor
        control_dt = 1.0 / exp.scene.rates.control_hz
        self.tracker = TwistTracker(exp.world, exp.ik, control_dt, q_target=exp.q_initial)
        self.max_dv = servo.max_linear_speed_m_s * control_dt / RAMP_TIME_S
        self.max_dw = servo.max_angular_speed_rad_s * control_dt / RAMP_TIME_S
        world, organ = exp.world, exp.scene.organ
        self.move_organ = (lambda: set_organ_pose(world, organ.pose_at(world.data.time))) if organ.motion else None

    def hold(self, twist: np.ndarray, ticks: int) -> None:
        """Run `ticks` control ticks towards `twist` (6,); raises `_Stop` on an IK or physics fault."""
        tracker = self.tracker
        data = tracker.world.data
        for _ in range(ticks):
            limited = _rate_limited(tracker.twist, twist, self.max_dv, self.max_dw)
            if not np.array_equal(limited, tracker.twist):
                tracker.hold(limited)
            try:
                tracker.tick(self.move_organ, self.monitor.check)
            except IKFailure as err:
                raise _Stop("error", f"IK has no solution at t = {data.time:.3f} s: {err}") from None
            except ValueError as err:
                raise _Stop("error", f"{err} at t = {data.time:.3f} s") from None
            except UnsafeState as err:
                raise _Stop("error", str(err)) from None


def run_loop(exp: Experiment, *, duration_s: float | None = None, recorder=None, progress: bool = False) -> RunResult:
    """Run the closed loop of an experiment.

    Args:
        exp: the experiment (`usvs.sim.experiment.build_experiment`); its world starts at `q_initial`.
        duration_s: simulated duration; default the scene's.
        recorder: an object with ``log_frame(FrameRecord, MjData)`` (e.g. `usvs.output.record.Recorder`), or None.
        progress: show a tqdm progress bar with the error norm.
    """
    scene, world = exp.scene, exp.world
    data = world.data
    rates = scene.rates
    duration_s = scene.duration_s if duration_s is None else duration_s
    image_dt = 1.0 / rates.image_hz
    ticks_per_image = round(rates.control_hz / rates.image_hz)
    n_frames = int(np.floor(duration_s * rates.image_hz + 1e-9)) + 1
    tol, needed = scene.convergence.tolerance, scene.convergence.frames
    monitor = SafetyMonitor(world, scene.servo.max_linear_speed_m_s, scene.servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    moving = scene.organ.motion is not None
    wMo_static = scene.organ.pose_at(0.0)

    arm = _ArmDriver(exp, monitor)
    wMs_prev = probe_pose(world)
    frames: list[FrameRecord] = []
    streak, streak_start = 0, None
    twist = np.zeros(6)
    drift_estimator = FeatureDriftEstimator() if scene.servo.motion_compensation else None
    s_previous = L_previous = None
    status, message, status_frame = "timeout", f"not converged within {duration_s:g} s", n_frames - 1
    bar = tqdm(total=n_frames, disable=not progress, unit="frame", leave=False)
    wall_start = time.perf_counter()

    for k in range(n_frames):
        t = k * image_dt
        wMs = probe_pose(world)
        wMo = scene.organ.pose_at(data.time) if moving else wMo_static
        sMo = inverse(wMs) @ wMo
        v_measured = measured_twist(wMs_prev, wMs, image_dt) if k > 0 else np.zeros(6)
        wMs_prev = wMs
        obs: Observation | None = None
        s = e = np.full(len(exp.s_star), np.nan)
        enorm = condition = interaction_error = float("nan")
        try:
            try:
                obs = exp.imaging.observe(sMo)
            except TargetLost as err:
                raise _Stop("target_lost", f"target lost at frame {k} (t = {t:.2f} s): {err}") from None
            try:
                M = polygon_moments(obs.contour)
                s = exp.features(M)
            except ValueError as err:  # NaN/inf or degenerate contour: never let it reach the servo
                raise _Stop("error", f"unusable contour at frame {k} (t = {t:.2f} s): {err}") from None
            e = exp.feature_error(s)
            enorm = exp.error_norm(e)
            streak = streak + 1 if enorm < tol else 0
            streak_start = (t if streak == 1 else streak_start) if streak else None
            if streak >= needed:
                raise _Stop("converged", f"converged at t = {streak_start:.2f} s (error norm {enorm:.3g} < {tol:g})")
            if k == n_frames - 1:
                raise _Stop("timeout", message)
            L_current = exp.interaction(obs, exp.estimator.sMo(flange_pose(world)), M,
                                        v_measured if k > 0 else None, image_dt)
            L_hat = combine_interaction(L_current, exp.L_star, scene.servo.estimate_at)
            drift = None
            if drift_estimator is not None and L_previous is not None:
                ds = s - s_previous
                ds[2] = wrap_half_pi(ds[2])  # α is defined modulo π
                ds_dt = ds / image_dt
                drift = drift_estimator.update(ds_dt, L_previous, v_measured)
            s_previous, L_previous = s, L_hat
            try:
                out = control_twist(L_hat, e, exp.law, drift=drift, scale=exp.scale)
            except ValueError as err:
                raise _Stop("error", f"servo fault at frame {k}: {err}") from None
            twist, condition = out.twist, out.condition
            if exp.normal_estimator is not None:
                # Out-of-plane dither while the normals are not learnt: without excitation nothing is.
                dither = (1.0 - exp.normal_confidence) * probing_twist(t, DITHER_AMPLITUDE, DITHER_FREQUENCY)
                twist, _ = saturate(twist + dither, exp.law.max_linear_speed, exp.law.max_angular_speed)
            if recorder is not None and scene.servo.interaction != "boundary":
                L_exact = exp.exact_interaction(obs)
                if L_exact is not None:
                    interaction_error = relative_interaction_error(L_hat, L_exact, exp.scale)
            if not np.all(np.isfinite(twist)):
                raise _Stop("error", f"non-finite twist at frame {k}")
        except _Stop as stop:
            status, message, status_frame = stop.status, stop.message, k
            twist = np.zeros(6)
        seen = obs.contour if obs is not None and np.isfinite(obs.contour).all() else None
        frames.append(FrameRecord(k, t, wMs, wMo, joint_positions(world), seen, s[:5], e[:5], enorm, twist.copy(),
                                  v_measured, condition, None if obs is None else obs.image, interaction_error,
                                  float(e[5]) if len(e) > 5 else float("nan")))
        if recorder is not None:
            recorder.log_frame(frames[-1], data)
        bar.update(1)
        if k % 10 == 0:
            bar.set_postfix(error=f"{enorm:.3g}")
        if status_frame == k:
            break
        try:
            arm.hold(twist, ticks_per_image)
        except _Stop as stop:
            status, message, status_frame = stop.status, stop.message, k
            break
    bar.close()
    _hold_still(exp)
    convergence_time = streak_start if status == "converged" else None
    return RunResult(status, message, status_frame, frames, monitor, convergence_time,
                     time.perf_counter() - wall_start)


def relative_interaction_error(L_hat: np.ndarray, L: np.ndarray, scale: np.ndarray = SCALE) -> float:
    """‖(L̂ − L)/scale‖_F / ‖L/scale‖_F: how far an estimated interaction matrix is from the exact one."""
    D = (L_hat - L) / scale[:, None]
    R = L / scale[:, None]
    return float(np.sqrt((D * D).sum() / (R * R).sum()))


def _rate_limited(current: np.ndarray, target: np.ndarray, max_dv: float, max_dw: float) -> np.ndarray:
    """Move the twist (6,) from `current` towards `target` by at most max_dv (linear part) and
    max_dw (angular part) in norm."""
    step = target - current
    dv, dw = np.linalg.norm(step[:3]), np.linalg.norm(step[3:])
    if dv > max_dv:
        step[:3] *= max_dv / dv
    if dw > max_dw:
        step[3:] *= max_dw / dw
    return current + step


def tracking_error(frames: list[FrameRecord]) -> dict:
    """Relative error between the achieved probe twist over each image interval and the twist
    commanded for it, separately for the linear and angular parts: median and 90th percentile over
    the intervals where the commanded speed was significant (≥ 1 mm/s, ≥ 0.01 rad/s)."""
    lin, ang = [], []
    for prev, cur in zip(frames[:-1], frames[1:], strict=False):
        cmd, got = prev.twist, cur.measured_twist
        if np.linalg.norm(cmd[:3]) >= _TRACKING_MIN_LINEAR:
            lin.append(np.linalg.norm(got[:3] - cmd[:3]) / np.linalg.norm(cmd[:3]))
        if np.linalg.norm(cmd[3:]) >= _TRACKING_MIN_ANGULAR:
            ang.append(np.linalg.norm(got[3:] - cmd[3:]) / np.linalg.norm(cmd[3:]))

    def stats(values):
        return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                "intervals": len(values)} if values else {"median": None, "p90": None, "intervals": 0}

    return {"linear": stats(lin), "angular": stats(ang)}


def summary(exp: Experiment, result: RunResult, wall_time_s: float | None = None) -> dict:
    """summary.json content: every key of the run contract (DESIGN.md) and a few more."""
    frames = result.frames
    seen = [f for f in frames if np.all(np.isfinite(f.s))]
    first, last = (seen[0], seen[-1]) if seen else (None, None)
    final = frames[-1]
    oMs_final = inverse(final.wMo) @ final.wMs
    position_error, angle_error = pose_error(oMs_final, exp.oMs_star)

    def listed(x):
        return None if x is None else [float(v) if np.isfinite(v) else None for v in x]

    out = {
        "scene": exp.scene.name,
        "status": result.status,
        "message": result.message,
        "status_frame": result.status_frame,
        "frames": len(frames),
        "sim_time_s": float(final.t),
        "wall_time_s": float(result.wall_time_s if wall_time_s is None else wall_time_s),
        "s_star": listed(exp.s_star[:5]),
        "s_initial": listed(None if first is None else first.s),
        "s_final": listed(None if last is None else last.s),
        "error_final": listed(None if last is None else last.error),
        "error_norm_initial": None if first is None else float(first.error_norm),
        "error_norm_final": None if last is None else float(last.error_norm),
        "convergence_time_s": result.convergence_time_s,
        "probe_pose_error_final": {"position_m": position_error, "angle_rad": angle_error},
        "error_norm_rms": float(np.sqrt(np.mean([f.error_norm**2 for f in seen]))) if seen else None,
        "interaction": exp.scene.servo.interaction,
        "imaging": exp.scene.imaging.mode,
        "twist_tracking_error": tracking_error(frames),
    }
    if exp.six:
        out["sixth_feature"] = {"name": "chi", "star": float(exp.s_star[5]),
                                "error_final": None if last is None else last.sixth_error}
    out.update(result.monitor.summary())
    out.update(result.extras)
    return out
