"""The closed loop: image → contour → moments → features → L̂ → twist → mink IK → MuJoCo, repeated.

The loop keeps time and nothing else. Rates (scene `rates`): at each image frame (25 Hz) the
`usvs.sim.step.ServoStep` computes a twist from the current observation; between images the
`usvs.sim.driver.ArmDriver` holds it: IK at the control rate (250 Hz) on a target probe pose that
integrates the twist, ``wMs_target ← wMs_target·exp(v·dt)``, MuJoCo at the physics rate (2 ms), and
`SafetyMonitor` checks every physics step. With `servo.motion_compensation` (a moving organ) the step adds
the estimated feature drift.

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

from usvs.sim.driver import ArmDriver
from usvs.sim.experiment import Experiment
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.motion_limits import SingularityGuard
from usvs.sim.step import STATUSES, ServoStep, Stop, internal_error, relative_interaction_error
from usvs.sim.trace import FrameRecord

__all__ = ["STATUSES", "RunResult", "relative_interaction_error", "run_loop"]


@dataclass
class RunResult:
    """Outcome of a run.

    status: one of `STATUSES`; message: why it stopped, in words; status_frame: the image frame at
    which it stopped; frames: one `FrameRecord` per image frame; monitor: the safety counters;
    convergence_time_s: simulated time at which the final streak below tolerance began (None if not
    converged); wall_time_s: wall-clock duration of the loop; exception: the unexpected exception (a bug)
    that stopped the run with status ``error``, None otherwise (the command line exits 1 with its traceback).
    """

    status: str
    message: str
    status_frame: int
    frames: list[FrameRecord]
    monitor: SafetyMonitor
    convergence_time_s: float | None
    wall_time_s: float
    first_frame_at: float | None = None
    extras: dict = field(default_factory=dict)
    exception: Exception | None = None


def run_loop(exp: Experiment, *, duration_s: float | None = None, recorder=None, progress: bool = False) -> RunResult:
    """Run the closed loop of an experiment.

    Args:
        exp: the experiment (`usvs.sim.experiment.build_experiment`); its world starts at `q_initial`.
        duration_s: simulated duration; default the scene's.
        recorder: an object with ``log_frame(FrameRecord, MjData)`` (e.g. `usvs.output.record.Recorder`), or None.
        progress: show a tqdm progress bar with the error norm.
    """
    scene = exp.scene
    duration_s = scene.duration_s if duration_s is None else duration_s
    n_frames = int(np.floor(duration_s * scene.rates.image_hz + 1e-9)) + 1
    monitor = SafetyMonitor(exp.world, scene.servo.max_linear_speed_m_s, scene.servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    step = ServoStep(exp, duration_s, n_frames, score_interaction=recorder is not None)
    guard = SingularityGuard(scene.robot.singularity.slow_down, scene.robot.singularity.hard_stop)
    arm = ArmDriver(exp, monitor, guard)
    frames: list[FrameRecord] = []
    first_frame_at: list[float] = []
    stop, stop_frame = Stop("timeout", step.timeout.message), n_frames - 1
    exception: Exception | None = None
    wall_start = time.perf_counter()
    try:
        with tqdm(total=n_frames, disable=not progress, unit="frame", leave=False) as bar:
            for k in range(n_frames):
                try:
                    frame_stop = _frame(k, step, arm, frames, recorder, first_frame_at)
                except Exception as exc:  # a bug: stop here, hold the arm, say which frame and what was raised
                    frame_stop, exception = internal_error(k, k * step.image_dt, exc), exc
                bar.update(1)
                if k % 10 == 0 and frames:
                    bar.set_postfix(error=f"{frames[-1].error_norm:.3g}")
                if frame_stop is not None:
                    stop, stop_frame = frame_stop, k
                    break
    except BaseException:  # an interruption (a signal: KeyboardInterrupt and the CLI's own): hold the arm first
        arm.hold_still()
        raise
    extras: dict = {}
    try:
        arm.hold_still()
        extras = step.final_errors()
    except Exception as exc:
        if exception is None:
            stop, exception = internal_error(stop_frame, stop_frame * step.image_dt, exc), exc
    converged_at = step.convergence_time_s if stop.status == "converged" else None
    return RunResult(stop.status, stop.message, stop_frame, frames, monitor, converged_at,
                     time.perf_counter() - wall_start, first_frame_at=next(iter(first_frame_at), None), extras=extras,
                     exception=exception)


def _frame(k: int, step: ServoStep, arm: ArmDriver, frames: list[FrameRecord], recorder,
           first_frame_at: list[float]) -> Stop | None:
    """Image frame k: the servo step (its record appended to `frames` and logged; the time of frame 0's appended
    to `first_frame_at`), then the arm driven for one image period; the stop if the run ends at this frame."""
    record, frame_stop = step.run(k)
    frames.append(record)
    if recorder is not None:
        recorder.log_frame(record, step.exp.world.data)
    if k == 0:
        first_frame_at.append(time.perf_counter())
    return frame_stop if frame_stop is not None else arm.hold(record.twist)
