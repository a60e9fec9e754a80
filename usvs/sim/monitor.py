"""Safety checks run on every physics step: numerical faults, MuJoCo warnings, joint and speed limits.

A servo that drives a probe against a patient must fail safe and say why. `SafetyMonitor.check`
reads the state after each physics step (the probe's velocity recomputed for that state; `check_computed` where
``mj_step1`` has just computed it, as the control ticks do) and raises
`UnsafeState` on faults after which the simulation cannot be trusted (NaN/inf state, MuJoCo warnings
such as a bad QACC, which MuJoCo otherwise answers by silently resetting the state), and
`ProtectiveStop` (an `UnsafeState`) on the first step where a limit is exceeded: a joint outside its
range, a joint faster than its speed limit, the probe faster than its linear or angular limit
(measured: the velocity of the probe frame the robot believes in, the world's control site, in that
frame; the true probe {s} itself with an exact calibration). Under a calibration error the true probe's
largest linear speed is kept beside it as ground truth, for the report only (the rigid probe's angular
speed is the same in both frames). The message names the limit, the value and the time; the
loop then holds the arm and the run ends with status ``error``. The counters (the maxima, the
violations: at most one, the step that stopped the run) go into the summary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from usvs.errors import UsvsError
from usvs.sim import compiled
from usvs.sim.world import World

#: Relative slack on the speed limits before a step counts as a violation (none: the servo saturates its
#: twist below the limits, `usvs.vision.servo.SPEED_HEADROOM`, and the IK commands the probe and the joints
#: below them, `usvs.sim.robot.IK_HEADROOM` and `JOINT_HEADROOM`).
SPEED_SLACK = 0.0
#: Slack on joint position limits, radians (MuJoCo's soft limits let a joint sink this far in).
JOINT_LIMIT_SLACK = 1e-3


class UnsafeState(UsvsError, RuntimeError):
    """The simulated state is no longer trustworthy (non-finite values or a MuJoCo warning)."""


class ProtectiveStop(UnsafeState):
    """A measured joint position, joint speed or probe speed exceeded its limit: the arm must stop."""


@dataclass
class SafetyMonitor:
    """Stops on limit violations and faults, one physics step at a time, and keeps the maxima.

    Attributes:
        max_linear_speed: probe speed limit, m/s; max_angular_speed: rad/s.
        max_joint_speed: (6,) joint speed limits, rad/s.
        steps: physics steps checked so far.
        max_probe_speed, max_probe_angular_speed: largest probe speeds measured (m/s, rad/s; properties).
        max_true_probe_speed: largest linear speed of the true probe site (m/s; a property, ground truth).
        max_joint_speed_seen: largest |q̇| over the joints (rad/s; a property).
        speed_limit_violations: steps where the probe exceeded a speed limit (with `SPEED_SLACK`).
        joint_limit_violations: steps where a joint left its range (with `JOINT_LIMIT_SLACK`).
        joint_speed_limit_violations: steps where a joint exceeded its speed limit (with `SPEED_SLACK`).
    """

    world: World
    max_linear_speed: float
    max_angular_speed: float
    max_joint_speed: np.ndarray
    steps: int = 0
    speed_limit_violations: int = 0
    joint_limit_violations: int = 0
    joint_speed_limit_violations: int = 0

    def __post_init__(self) -> None:
        self.max_joint_speed = np.broadcast_to(np.asarray(self.max_joint_speed, float), (6,)).copy()
        data, w = self.world.data, self.world
        # Everything `check` reads is prepared once (attribute access on MjData builds a new view every time) and
        # checked by one compiled kernel (`usvs.sim.compiled.check_state`, on the first check).
        self._model, self._data = w.model, data
        self._warning_view = data.warning.number  # (mjNWARNING,) counters, a live view
        self._warnings = self._warning_view.copy()
        self._qpos, self._qvel, self._ctrl = data.qpos, data.qvel, data.ctrl
        self._q_idx, self._v_idx = np.asarray(w.qpos_adr, np.int64), np.asarray(w.dof_adr, np.int64)
        site = int(w.control_site_id)
        body = int(w.model.site_bodyid[site])
        # The kernel's index rows: qpos and dof addresses, (site, body, root) of the probe frame checked.
        self._index = np.zeros((3, 6), np.int64)
        self._index[0], self._index[1] = self._q_idx, self._v_idx
        self._index[2, :3] = site, body, int(w.model.body_rootid[body])
        # Rows: the probe's velocity (ω, v) in its frame (the kernel writes it), lower, upper, joint speed limit,
        # (‖v‖² limit, ‖ω‖² limit), the maxima (largest |q̇|, ‖v‖², ‖ω‖²).
        self._buffer = np.zeros((6, 6))
        self._velocity, self._limits, self._maxima = self._buffer[0], self._buffer[1:5], self._buffer[5, :3]  # views
        self._lower, self._upper, self._joint_speed_limit = self._limits[0], self._limits[1], self._limits[2]  # views
        self._lower[:] = w.joint_limits[:, 0] - JOINT_LIMIT_SLACK
        self._upper[:] = w.joint_limits[:, 1] + JOINT_LIMIT_SLACK
        self._joint_speed_limit[:] = self.max_joint_speed * (1.0 + SPEED_SLACK)
        self._limits[3, :2] = (self.max_linear_speed * (1.0 + SPEED_SLACK)) ** 2, \
            (self.max_angular_speed * (1.0 + SPEED_SLACK)) ** 2
        self._kernel = None
        self._true_velocity, self._true_max_linear_sq = np.zeros(6), 0.0  # the true probe's, if not the measured one
        self._true_velocity_args = None if w.measures_true_probe else \
            (self._model, data, int(mujoco.mjtObj.mjOBJ_SITE), int(w.probe_site_id), self._true_velocity, 1)
        # The kernel's arguments bound once (attribute loads cost more than its work): live views of MjData.
        self._state_args = (self._warning_view, self._warnings, self._qpos, self._qvel, self._ctrl, self._index,
                            data.cvel, data.subtree_com, data.site_xpos, data.site_xmat, self._buffer)

    @property
    def max_joint_speed_seen(self) -> float:
        """rad/s: the largest |q̇| over the joints and the steps checked."""
        return float(self._maxima[0])

    @property
    def max_probe_speed(self) -> float:
        """m/s: the largest probe linear speed seen."""
        return math.sqrt(self._maxima[1])

    @property
    def max_true_probe_speed(self) -> float:
        """m/s: the largest linear speed of the true probe site seen (ground truth; = `max_probe_speed` when the
        robot measures the true probe, without a calibration error)."""
        if self._true_velocity_args is None:
            return self.max_probe_speed
        return math.sqrt(self._true_max_linear_sq)

    @property
    def max_probe_angular_speed(self) -> float:
        """rad/s: the largest probe angular speed seen."""
        return math.sqrt(self._maxima[2])

    def check(self) -> None:
        """Check the state after one physics step; raise `UnsafeState` on a fault, `ProtectiveStop` on a limit.

        In order: MuJoCo warnings, non-finite joint state or actuator command, joint range (each lower and
        upper limit), joint speed (record the maximum), probe linear and angular speed, measured on the world's
        control site in its own frame (record the maxima). A limit exceeded is counted, then raised.

        The probe's velocity is that of the state after the step: mj_step leaves the positions and velocities
        of the bodies at the state before it, so they are recomputed first (derived quantities only: the next
        mj_step recomputes them anyway, the trajectory is unchanged).
        """
        model, data = self._model, self._data
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        self._check_state()

    def _check_state(self) -> None:
        """`check` for a state whose positions and velocities MuJoCo has computed already (``mj_step1`` of the
        next step: `usvs.sim.robot.TwistTracker.tick`), without computing them again: `check_computed`."""
        self.steps += 1
        kernel = self._kernel
        if kernel is None:  # (its arguments are the same objects on every call: the kernel's entry point bound once)
            self._kernel = kernel = compiled.bound_entry_point(compiled.check_state, self._state_args)
        state = kernel(*self._state_args)
        if self._true_velocity_args is not None:
            self._record_true_speed()
        if state != compiled.STATE_OK:
            self._raise(state)

    def _record_true_speed(self) -> None:
        """The true probe site's linear speed into its maximum (ground truth: reported, never checked)."""
        mujoco.mj_objectVelocity(*self._true_velocity_args)
        vx, vy, vz = self._true_velocity[3:].tolist()
        self._true_max_linear_sq = max(self._true_max_linear_sq, vx * vx + vy * vy + vz * vz)

    check_computed = _check_state  # (one name for the tracker, one for `check`: each may be wrapped apart)

    @property
    def check_arguments(self) -> tuple:
        """The arguments (11,) of `usvs.sim.compiled.check_state` for this monitor's checks, the same objects on every
        call (live views of MjData, the limits, the maxima): a kernel that checks steps itself passes them
        (`usvs.sim.compiled.fused_tick`) and reports its checks to `count_checks`. Not for a world with a calibration
        error, whose true probe speed `check_computed` records too."""
        return self._state_args

    def count_checks(self, checks: int, state: int) -> None:
        """Count `checks` checks made by a kernel on `check_arguments` (as `check_computed` counts each of its own),
        the last of which answered `state` (a ``STATE_*``); for a fault, raise as `check_computed` would."""
        self.steps += checks
        if state != compiled.STATE_OK:
            self._raise(state)

    def _raise(self, state: int) -> None:
        """Raise for the fault `state` (a `usvs.sim.compiled.check_state` answer), counting a limit exceeded."""
        if state == compiled.STATE_WARNING:
            changed = np.flatnonzero(self._warning_view != self._warnings)
            names = ", ".join(mujoco.mjtWarning(int(i)).name for i in changed)
            raise UnsafeState(f"MuJoCo warning {names} at t = {self._data.time:.3f} s")
        if state == compiled.STATE_NON_FINITE:
            raise UnsafeState(f"non-finite joint state or actuator command at t = {self._data.time:.3f} s")
        if state == compiled.STATE_JOINT_RANGE:
            self._joint_range_stop(self._qpos[self._q_idx].tolist())
        if state == compiled.STATE_JOINT_SPEED:
            self._joint_speed_stop(np.abs(self._qvel[self._v_idx]).tolist())
        wx, wy, wz, vx, vy, vz = self._velocity.tolist()
        angular_sq, linear_sq = wx * wx + wy * wy + wz * wz, vx * vx + vy * vy + vz * vz
        self.speed_limit_violations += 1
        if linear_sq > self._limits[3, 0]:
            self._stop(f"probe linear speed {math.sqrt(linear_sq):.4g} m/s exceeds the limit "
                       f"{self.max_linear_speed:.4g} m/s")
        self._stop(f"probe angular speed {math.sqrt(angular_sq):.4g} rad/s exceeds the limit "
                   f"{self.max_angular_speed:.4g} rad/s")

    def _joint_range_stop(self, q: list[float]) -> None:
        """Count and raise for the first joint of q (6,) rad outside its range (lower or upper limit)."""
        self.joint_limit_violations += 1
        i = next(i for i, (x, lo, hi) in enumerate(zip(q, self._lower, self._upper, strict=True)) if x < lo or x > hi)
        side, bound = ("lower", self._lower[i] + JOINT_LIMIT_SLACK) if q[i] < self._lower[i] else \
            ("upper", self._upper[i] - JOINT_LIMIT_SLACK)
        self._stop(f"joint {self.world.joint_names[i]} at {q[i]:.4f} rad is beyond its {side} limit {bound:.4f} rad")

    def _joint_speed_stop(self, speed: list[float]) -> None:
        """Count and raise for the first joint whose speed (6,) rad/s exceeds its limit."""
        self.joint_speed_limit_violations += 1
        i = next(i for i, (x, limit) in enumerate(zip(speed, self._joint_speed_limit, strict=True)) if x > limit)
        self._stop(f"joint {self.world.joint_names[i]} speed {speed[i]:.4g} rad/s exceeds its limit "
                   f"{self.max_joint_speed[i]:.4g} rad/s")

    def _stop(self, what: str) -> None:
        raise ProtectiveStop(f"protective stop: {what} at t = {self._data.time:.3f} s")

    def summary(self) -> dict:
        """The counters, for summary.json."""
        return {
            "physics_steps_checked": self.steps,
            "max_probe_speed_m_s": self.max_probe_speed,
            "max_probe_angular_speed_rad_s": self.max_probe_angular_speed,
            "max_true_probe_speed_m_s": self.max_true_probe_speed,
            "max_joint_speed_rad_s": float(self.max_joint_speed_seen),
            "speed_limit_violations": self.speed_limit_violations,
            "joint_limit_violations": self.joint_limit_violations,
            "joint_speed_limit_violations": self.joint_speed_limit_violations,
        }

