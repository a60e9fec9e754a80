"""The arm between two images: the servo's twist held, rate limited, through mink IK into MuJoCo.

`ArmDriver.hold` runs the control ticks of one image period with `usvs.sim.robot.TwistTracker`: IK at the
control rate on a target probe pose that integrates the held twist, MuJoCo at the physics rate, the
safety monitor after every physics step (and the organ moved before it, if it moves). The twist held by
the tracker follows the servo's through an acceleration limit (per control tick): a step in the twist
would make the arm lag, then overshoot the speed limits while it catches up with its target. Linear and
angular parts are limited separately; each stays a convex combination of saturated twists, so the speed
limits hold.

Near a singularity of the arm the held twist is first scaled down, whole, by the
`usvs.sim.motion_limits.SingularityGuard` (condition number of the probe Jacobian, MoveIt Servo's slow-down
and hard-stop thresholds); the IK bounds the probe's twist and the joint steps, the tracker rate-limits the
actuator targets, and the monitor stops the run (a protective stop) if a measured speed still exceeds a limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from usvs.errors import NumericalFault
from usvs.sim.experiment import Experiment
from usvs.sim.monitor import SafetyMonitor, UnsafeState
from usvs.sim.motion_limits import SingularityGuard
from usvs.sim.robot import IKFailure, TwistTracker, send_joint_targets
from usvs.sim.step import Stop
from usvs.sim.world import joint_positions, set_organ_pose

#: The twist sent to the IK may go from rest to the speed limits in no less than this (s): its
#: acceleration limits are (max linear speed, max angular speed) / RAMP_TIME_S.
RAMP_TIME_S = 0.2
#: The singularity guard is skipped where κ is surely below this fraction of its slow-down threshold (a margin far
#: above the rounding of the sufficient test, so the guard's answer, 1, is never changed).
SURE_MARGIN = 0.95


def rate_limited(current: np.ndarray, target: np.ndarray, max_dv: float, max_dw: float) -> np.ndarray:
    """Move the twist (6,) from `current` towards `target` by at most max_dv (linear part, m/s) and
    max_dw (angular part, rad/s) in norm."""
    step = target - current
    linear, angular = step[:3], step[3:]
    dv, dw = math.sqrt(linear @ linear), math.sqrt(angular @ angular)  # = np.linalg.norm, bit for bit
    if dv > max_dv:
        step[:3] *= max_dv / dv
    if dw > max_dw:
        step[3:] *= max_dw / dw
    return current + step


class ArmDriver:
    """Turns the servo's twist into arm motion between two images.

    Args:
        exp: the experiment; its world starts at `exp.q_initial`; its IK holds the scene's probe speed limits
            (`usvs.sim.experiment.build_experiment`).
        monitor: the safety monitor checked after every physics step.
        guard: the singularity slow-down (default `SingularityGuard()`).
    """

    def __init__(self, exp: Experiment, monitor: SafetyMonitor, guard: SingularityGuard | None = None) -> None:
        servo = exp.scene.servo
        self.world = exp.world
        self.monitor = monitor
        self.guard = SingularityGuard() if guard is None else guard
        self.ik = exp.ik
        control_dt = 1.0 / exp.scene.rates.control_hz
        self.ticks_per_image = round(exp.scene.rates.control_hz / exp.scene.rates.image_hz)
        world, organ = exp.world, exp.scene.organ
        self.move_organ = (lambda: set_organ_pose(world, organ.pose_at(world.data.time))) if organ.motion else None
        # Each tick's last state checked by the next tick's mj_step1 (`TwistTracker.check_ahead`): nothing but the
        # ticks changes the world's state between them here, unless the organ moves (before every step).
        self.tracker = TwistTracker(exp.world, exp.ik, control_dt, q_target=exp.q_initial,
                                    check_ahead=self.move_organ is None)
        self.max_dv = servo.max_linear_speed_m_s * control_dt / RAMP_TIME_S
        self.max_dw = servo.max_angular_speed_rad_s * control_dt / RAMP_TIME_S
        self.sure_bound = SURE_MARGIN * self.guard.slow_down  # κ surely below it: the guard's answer is 1

    def hold(self, twist: np.ndarray) -> Stop | None:
        """Run one image period of control ticks towards `twist` (6,) (v, ω) of the probe frame the robot
        believes in ({ŝ}: flange × its calibration, eq 27), expressed in {ŝ}; a `Stop` on an IK or physics fault.

        The IK moves that frame (``world.control_site``): with a calibration error (scene
        ``probe.calibration_error`` = sMŝ) the true probe then moves with Ad(sMŝ) @ twist, the same flange motion.
        The speed limits of the IK and the monitor hold on the frame the robot measures, {ŝ}, as a real robot's
        would; the true probe's speed is only reported (`SafetyMonitor`)."""
        tracker, data, move_organ = self.tracker, self.world.data, self.move_organ
        check, check_computed = self.monitor.check, self.monitor.check_computed
        wanted, sure_bound = twist.tolist(), self.sure_bound
        try:
            for _ in range(self.ticks_per_image):
                # The held twist at the wanted one and κ surely below the guard's threshold: one tick, the guard's
                # quick test in its fused step; else the guard's scale and the rate limit first.
                if tracker.twist_values != wanted or \
                        not tracker.tick_if_conditioned(sure_bound, move_organ, check, check_computed):
                    self._scaled_tick(twist, wanted, check, check_computed)
        except IKFailure as err:
            return Stop("error", f"IK has no solution at t = {data.time:.3f} s: {err}")
        except NumericalFault as err:
            return Stop("error", f"{err} at t = {data.time:.3f} s")
        except UnsafeState as err:
            return Stop("error", str(err))
        return None

    def _scaled_tick(self, twist: np.ndarray, wanted: list[float], check: Callable[[], None],
                     check_computed: Callable[[], None]) -> None:
        """One control tick towards twist (6,) (wanted: its floats), scaled by the singularity guard and through the
        rate limit; check, check_computed: the monitor's checks after every physics step (`TwistTracker.tick`)."""
        tracker = self.tracker
        scale = self.singularity_scale(twist)
        target = twist if scale == 1.0 else twist * scale
        held = tracker.twist_values
        if (wanted if scale == 1.0 else target.tolist()) != held:  # (equal: the rate limit leaves it as it is)
            limited = rate_limited(tracker.twist, target, self.max_dv, self.max_dw)
            if limited.tolist() != held:
                tracker.hold(limited)
        tracker.tick(self.move_organ, check, check_computed)

    def singularity_scale(self, twist: np.ndarray) -> float:
        """The guard's factor in [0, 1] for the twist (6,) at the current joint target: 1 at once where the probe
        Jacobian's κ is surely below the guard's slow-down threshold (`usvs.sim.compiled.condition_surely_at_most`
        at `SURE_MARGIN` of it, ~0.3 µs; the guard's own κ is a Jacobi SVD, ~4 µs), else the guard's answer."""
        q, ik = self.tracker.q_target, self.ik
        if ik.surely_conditioned(q, self.sure_bound):
            return 1.0
        return self.guard.scale(ik.probe_jacobian(q), twist, lambda dq: ik.probe_jacobian(q + dq))

    def hold_still(self) -> None:
        """Stop the arm where it is: position targets at the measured joints, no velocity feed-forward."""
        send_joint_targets(self.world, joint_positions(self.world))
