"""Robot side of the loop: mink differential IK on the probe frame, and the joint actuators.

The servo outputs a probe body twist v (6,) in {s} (docs/design.md), at the image rate. The robot side
turns it into joint targets at the control rate (250 Hz) and lets MuJoCo's position actuators track
them (physics at 2 ms):

.. code-block:: python

    ik = ProbeIK(world)
    q0 = ik.solve_pose(wMs_start)                  # static IK, once (IKError if unreachable)
    set_joint_positions(world, q0)                 # usvs.sim.world: teleport the arm there, at rest
    tracker = TwistTracker(world, ik, control_dt=0.004)
    for each image:                                # 25 Hz
        wMs = probe_pose(world)                    # true probe pose → section → features → v
        tracker.hold(v)                            # v held until the next image
        for _ in range(10):                        # 250 Hz
            tracker.tick()                         # target · exp(v dt) → IK → ctrl → 2 × mj_step
        v_measured = measured_twist(wMs, probe_pose(world), 0.04)

``TwistTracker.tick`` is the whole per-tick recipe: ``wMs_target ← wMs_target · exp(v·dt)``,
``q_target ← ik.step(q_target, wMs_target, dt)``, ``data.ctrl ← q_target`` (+ velocity
feedforward), ``mj_step`` × n. ``exp(v·dt)`` is computed once per ``hold``, not per tick.

Why the IK starts from the previous joint *target*, not from the measured q: the commanded probe
trajectory then lives entirely in the IK (a smooth, exact integration of the commanded twist through
the kinematics), and the position actuators track that smooth joint trajectory with a small constant
lag. Starting from the measured q instead would feed the actuator tracking error back into the IK:
the joint targets would then depend on the physics transient (the lag re-enters every tick), and the
velocity limit would bound the distance to the *measured* q rather than the commanded joint speed.
With no contacts (the probe images through water) the measured q stays within the PD lag of the
target, so nothing is lost; re-synchronise (``TwistTracker.resync``: q_target = measured q,
wMs_target = its probe pose) only after a teleport or an ``IKFailure``.

Differential IK (one tick): the QP of mink,
``min_Δq ½‖W_f(J Δq + e)‖² + ½‖W_p(Δq + q − q_home)‖²``
s.t. joint position limits (mink ``ConfigurationLimit``) and joint speed limits (mink
``VelocityLimit``), with ``e = log(wMs(q)⁻¹ · wMs_target)`` the body-frame pose error of the
``FrameTask`` (gain 1: dead-beat) and ``PostureTask`` towards the home keyframe (low cost, a
regulariser: the arm has no redundancy for a 6-D probe task). All limits are boxes on Δq, so the
default ``backend="direct"`` hands the same H, c and bounds straight to daqp as simple bounds,
skipping qpsolvers' generic problem assembly; ``backend="mink"`` calls ``mink.solve_ik``.
Both solve the same QP with the same solver (the tests check they agree). The direct backend first tries
the QP's unconstrained minimiser (a 6 × 6 Cholesky solve): when it satisfies every bound and polytope row
it is the QP's solution, and daqp runs only when a limit is active. The frame task's error and Jacobian
are mink's own (its Lie operations), computed from the one probe Jacobian per q that the tick's singularity
guard, target cap and IK step share.

With probe speed limits (``max_linear_speed``, ``max_angular_speed`` or `ProbeIK.limit_twist`) the QP also
bounds the probe's twist step J·Δq by polytopes inscribed in the speed balls
(`usvs.sim.motion_limits.twist_rows`: general constraints of daqp in the direct backend, the mink limit
`ProbeTwistLimit` in the mink one). Every speed limit the IK enforces is taken at a headroom below its value
(``IK_HEADROOM`` for the probe, ``JOINT_HEADROOM`` for the joints):
the position actuators track the joint targets with a small transient, and the measured speeds must stay
within the limits themselves.

Motion without jumps: the actuator targets move at most (joint speed bound)·dt per control period
(`TwistTracker.tick` rate-limits ``ctrl``, velocity feed-forward included), and the tracker starts at
rest: its target pose is the IK's fixed point at the start joints (`ProbeIK.rest_target`: the posture
task's pull, balanced), so a zero twist leaves the arm exactly where it is.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import daqp
import mink
import mujoco
import numpy as np
import numpy.typing as npt
from mink.lie import _lie_ops_c as mink_lie

from usvs.errors import NumericalFault, UsvsError
from usvs.geometry import inverse, make_pose, pose_error, twist_exp, twist_log
from usvs.sim import compiled, compiled_mujoco
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.motion_limits import (
    BALL_DIRECTIONS,
    BALL_INSCRIBED_RATIO,
    JointAccelerationLimit,
    ProbeTwistLimit,
    twist_rows,
)
from usvs.sim.world import World, WorldError, joint_positions

UR5E_MAX_JOINT_SPEED = np.pi
"""rad/s, the UR5e data-sheet joint speed limit (180°/s, all six joints)."""

IK_HEADROOM = 0.97
"""The IK commands probe speeds up to this fraction of their limits (the rest is for tracking)."""
JOINT_HEADROOM = 0.9
"""The IK commands joint speeds up to this fraction of their limits: coupled joints (a wrist near alignment)
overshoot a speed target by up to about 7 % while their servos settle."""
JOINT_RAMP_TIME_S = 0.25
"""s: the IK's joint acceleration limit takes a joint from rest to its speed limit in no less than this."""
LEAD_TIME_S = 0.04
"""s: the tracker's target pose leads the IK's pose by at most this much motion at the probe speed limits."""
LEAD_CHECK_MARGIN = 1e-6
"""The target cap's quick look (mink's log, `ProbeIK.lead_norms`) passes a target as it is only this far (relative)
inside the cap; nearer, the cap's own log (`usvs.geometry.twist_log`) decides, so the two logs' rounding never
changes a decision."""
POSTURE_TIME_S = 2.0
"""s: time constant of the posture task (its gain is dt / POSTURE_TIME_S per step). The arm has no redundancy
for the probe task, so the posture only pulls where the frame task is blind: in the null directions of a
singular arm, where a dead-beat pull (gain 1) would spin the joints at their speed limit."""

_DAQP_OPTIMAL = (1, 2)  # daqp exitflags: 1 optimal, 2 soft-optimal


class IKError(UsvsError, RuntimeError):
    """Static IK (``ProbeIK.solve_pose``) did not reach the requested probe pose."""


class IKFailure(UsvsError, RuntimeError):
    """One differential IK step (``ProbeIK.step``) had no QP solution (e.g. infeasible limits)."""


class ProbeIK:
    """Differential IK of the world's control site with mink, solver daqp: the probe frame the robot believes in
    (``world.control_site``: the probe site {s}, or {ŝ} = flange × the calibration it believes in when the scene
    has a calibration error). Its poses, twists and speed limits are those of that frame.

    Args:
        world: the world whose model the IK uses (the IK keeps its own ``mink.Configuration``,
            hence its own MjData: it never touches ``world.data``); its model's only joints must be
            the 6 arm joints ``world.joint_names``, in that qpos order.
        max_joint_speed: joint speed limit in rad/s, a scalar or (6,) for the joints ``world.joint_names``;
            the IK bounds each joint step by ``JOINT_HEADROOM`` · max_joint_speed · dt.
        max_joint_acceleration: rad/s², scalar or (6,), the bound on the change of the joint speed targets
            between ticks when `step` is given the last step (default max_joint_speed / JOINT_RAMP_TIME_S).
        max_linear_speed, max_angular_speed: probe speed limits, m/s and rad/s, both or neither (None: the
            probe twist is not bounded here); the IK bounds J·Δq by the polytopes of ``IK_HEADROOM`` times
            them (see `limit_twist`).
        position_cost: FrameTask cost on the position error (per metre).
        orientation_cost: FrameTask cost on the orientation error (per radian).
        posture_cost: PostureTask cost towards the home keyframe (per radian), small.
        limit_gain: mink ``ConfigurationLimit`` gain in (0, 1]: fraction of the distance to a
            joint limit allowed per step.
        backend: ``"direct"`` (same QP passed straight to daqp, fast) or ``"mink"``
            (``mink.solve_ik`` through qpsolvers).
    """

    def __init__(
        self,
        world: World,
        *,
        max_joint_speed: float | npt.ArrayLike = UR5E_MAX_JOINT_SPEED,
        position_cost: float = 1.0,
        orientation_cost: float = 1.0,
        posture_cost: float = 1e-4,
        limit_gain: float = 0.95,
        backend: Literal["direct", "mink"] = "direct",
        max_joint_acceleration: float | npt.ArrayLike | None = None,
        max_linear_speed: float | None = None,
        max_angular_speed: float | None = None,
    ) -> None:
        speed = _checked_arguments(world, backend, max_joint_speed)
        model = world.model
        names, probe_site = world.joint_names, world.control_site
        self.world = world
        self.model = model
        self.backend = backend
        self.max_joint_speed = speed
        self.home_q = world.home_q.copy()
        self.configuration = mink.Configuration(model, self.home_q)
        self.frame_task = mink.FrameTask(
            probe_site, "site", position_cost=position_cost, orientation_cost=orientation_cost, gain=1.0
        )
        self.posture_task = mink.PostureTask(model, cost=posture_cost)
        self.posture_task.set_target(self.home_q)
        self.configuration_limit = mink.ConfigurationLimit(model, gain=limit_gain)
        self.velocity_limit = mink.VelocityLimit(
            model, {name: JOINT_HEADROOM * float(s) for name, s in zip(names, speed, strict=True)}
        )
        self.limits: list[mink.Limit] = [self.configuration_limit, self.velocity_limit]
        self.twist_limit: ProbeTwistLimit | None = None
        accel = speed / JOINT_RAMP_TIME_S if max_joint_acceleration is None else max_joint_acceleration
        self.acceleration_limit = JointAccelerationLimit(np.broadcast_to(np.asarray(accel, float), (6,)).copy())
        if max_linear_speed is not None or max_angular_speed is not None:
            self.limit_twist(max_linear_speed, max_angular_speed)
        # Static IK: same frame task, Levenberg-Marquardt damping instead of the posture pull (which
        # would bias the fixed point of a non-redundant arm), and only the position limits.
        self._pose_task = mink.FrameTask(
            probe_site, "site", position_cost=1.0, orientation_cost=1.0, gain=1.0, lm_damping=1.0
        )
        self._init_tick_state(limit_gain)

    def limit_twist(self, max_linear_speed: float | None, max_angular_speed: float | None) -> None:
        """Bound the probe twist step of every `step`: ‖J_v Δq‖ ≤ v·dt and ‖J_ω Δq‖ ≤ ω·dt by inscribed
        polytopes (`usvs.sim.motion_limits.twist_rows`), v, ω = ``IK_HEADROOM`` × the limits (m/s, rad/s)."""
        if max_linear_speed is None or max_angular_speed is None:
            raise ValueError("give both max_linear_speed and max_angular_speed")
        limit = ProbeTwistLimit(self.world.control_site, IK_HEADROOM * max_linear_speed,
                                IK_HEADROOM * max_angular_speed)
        self.limits = [lim for lim in self.limits if not isinstance(lim, ProbeTwistLimit)] + [limit]
        self.twist_limit = limit

    def _init_tick_state(self, limit_gain: float) -> None:
        """The buffers and caches of the control tick: the direct backend's QP, the kinematics' and the target's."""
        site = self.world.control_site_id
        # The direct backend's QP (`usvs.sim.compiled.qp_terms`): box rows g·q_min, g·q_max (all limited dofs are
        # the 6 hinges), the step bound v_max·dt, the acceleration limit's centre and half-width (inf: inactive).
        self._v_max = np.empty(6)
        self._v_max[self.velocity_limit.indices] = self.velocity_limit.limit  # JOINT_HEADROOM · max_joint_speed
        self._box = np.full((5, 6), np.inf)
        self._box[0] = limit_gain * self.configuration_limit.lower
        self._box[1] = limit_gain * self.configuration_limit.upper
        self._box[3] = 0.0
        self._box_dt: float | None = None  # the dt of the step bound in `_box`
        self._qp_H, self._qp_vectors, self._qp_x = np.empty((6, 6)), np.empty((3, 6)), np.empty(6)
        self._no_posture = np.zeros(6)
        self._no_rows = np.zeros((0, 6))
        self._world_jacobian = np.empty((6, 6))  # mj_jacSite's rows (linear, angular), world-aligned
        self._world_jacobian_rows = self._world_jacobian[:3], self._world_jacobian[3:]
        self._bare_kinematics = self.model.neq == 0  # (mink's update adds mj_makeConstraint for equalities)
        self._kernels: _Kernels | None = None  # compiled on the first `step` (`_Kernels`)
        self._probe_jacobian = np.zeros((6, 6))
        self._q_key: bytes | None = None  # the q (bytes) the configuration's kinematics are at, by `_update`
        self._jacobian_at_key: np.ndarray | None = None
        self._lead_at_key: tuple | None = None  # (target key, frame, error) of `_frame_error`
        data = self.configuration.data  # live views of what the tick reads (MjData builds a new view per access)
        self._qpos = data.qpos
        self._probe_xmat, self._probe_xpos = data.site_xmat[site], data.site_xpos[site]
        self._target_key: bytes | None = None  # the last target pose (bytes) and its mink vector (`_target_vector`)
        self._tick_entry: Callable | None = None  # tick_step's entry point (`fused_step` with typed_inputs)
        self._target = np.zeros(7)
        self._fused_jacobian = np.empty((6, 6))  # the body Jacobian a fused tick writes (`fused_tick_inputs`)

    # ------------------------------------------------------------------ kinematics
    def _update(self, q: np.ndarray) -> None:
        """The configuration's forward kinematics at q (6,) rad float, unless they are there already: the tick
        asks for the pose, the Jacobian and the IK step at one q (the guard, the target cap, the step)."""
        key = q.tobytes()
        if key == self._q_key and self._qpos.tobytes() == key:
            return
        if self._bare_kinematics:  # mink's ``Configuration.update``, its calls made directly
            data = self.configuration.data
            self._qpos[:] = q
            mujoco.mj_kinematics(self.model, data)
            mujoco.mj_comPos(self.model, data)
        else:
            self.configuration.update(q)
        self._q_key, self._jacobian_at_key, self._lead_at_key = key, None, None

    def _jacobian(self, body_jacobian: Callable = compiled.body_jacobian) -> np.ndarray:
        """(6, 6) the body Jacobian of the probe site at the configuration's q, mink's (``get_frame_jacobian``:
        MuJoCo's site Jacobian rotated into the site frame, `usvs.sim.compiled.body_jacobian`, compiled or not);
        computed once per q."""
        jacobian, known = self._jacobian_slot()
        if not known:
            body_jacobian(self._world_jacobian, self._probe_xmat, jacobian)
        return jacobian

    def _jacobian_slot(self) -> tuple[np.ndarray, bool]:
        """(the body Jacobian's array (6, 6) at the configuration's q, whether it holds it already). When it does not,
        MuJoCo's probe site Jacobian (rows linear, angular, world-aligned) at q has just been written to
        ``_world_jacobian`` (`mj_jacSite`), and the caller fills the array from it (`usvs.sim.compiled.body_jacobian`,
        alone or inside a fused kernel); either way ``_world_jacobian`` holds the site Jacobian at q."""
        jacobian = self._jacobian_at_key
        if jacobian is not None:
            return jacobian, True
        linear, angular = self._world_jacobian_rows
        mujoco.mj_jacSite(self.model, self.configuration.data, linear, angular, self.world.control_site_id)
        self._jacobian_at_key = jacobian = np.empty((6, 6))
        return jacobian, False

    def surely_conditioned(self, q: np.ndarray, bound: float) -> bool:
        """Whether κ of the probe Jacobian at q (6,) rad is surely ≤ bound (`usvs.sim.compiled`'s
        ``condition_surely_at_most``, compiled; False: undecided). The Jacobian is kept for `probe_jacobian`
        and the tick's step at this q (one compiled call for both: `probe_jacobian_surely_conditioned`)."""
        self._update(q)
        jacobian, known = self._jacobian_slot()
        self._probe_jacobian = jacobian
        if known:
            return compiled.jitted(compiled.condition_surely_at_most)(jacobian, bound)
        return compiled.jitted(compiled.probe_jacobian_surely_conditioned)(self._world_jacobian, self._probe_xmat,
                                                                           jacobian, bound)

    def _kernels_compiled(self) -> _Kernels:
        """The tick's kernels compiled (`usvs.sim.compiled.jitted`; numba is imported on the first call)."""
        if self._kernels is None:
            self._kernels = _compiled_kernels()
        return self._kernels

    def forward(self, q: np.ndarray) -> np.ndarray:
        """wMs (4, 4): the pose of the IK's site (the probe frame the robot believes in, ``world.control_site``) at
        joint angles q (6,) rad, by the IK's own forward kinematics."""
        self._update(np.asarray(q, dtype=float))
        data = self.configuration.data
        sid = self.world.control_site_id
        return make_pose(data.site_xmat[sid].reshape(3, 3), data.site_xpos[sid])

    def lead_norms(self, q: np.ndarray, wMs_target: np.ndarray) -> tuple[float, float]:
        """(m, rad): the norms of the linear and angular parts of log(wMs(q)⁻¹ · wMs_target), the twist (6,) from
        the probe pose at q (6,) rad to the target (4, 4), by mink's Lie operations (its frame task's error)."""
        self._update(np.asarray(q, dtype=float))
        self._target_vector(wMs_target)
        vx, vy, vz, wx, wy, wz = self._frame_error()[1].tolist()  # (floats: the cap's margin absorbs the rounding)
        return math.sqrt(vx * vx + vy * vy + vz * vz), math.sqrt(wx * wx + wy * wy + wz * wz)

    def _frame_error(self) -> tuple[np.ndarray, np.ndarray]:
        """(7,) the probe frame at the configuration's q (mink's wxyz_xyz) and (6,) the frame task's error
        ``se3_rminus(target, frame)`` to the last `_target_vector`, by mink's Lie operations; computed once per q and
        target (the target cap looks, the step solves)."""
        cached = self._lead_at_key
        if cached is None or cached[0] is not self._target_key:
            frame = mink_lie.xmat_xpos_to_wxyz_xyz(self._probe_xmat, self._probe_xpos)
            self._lead_at_key = cached = (self._target_key, frame, mink_lie.se3_rminus(self._target, frame))
        return cached[1], cached[2]

    def _target_vector(self, wMs_target: np.ndarray) -> np.ndarray:
        """(7,) mink's wxyz_xyz of the target pose (4, 4), converted once per target (the cap looks, the step
        solves)."""
        key = wMs_target.tobytes()
        if key != self._target_key:
            self._target_key, self._target = key, _wxyz_xyz(wMs_target)
        return self._target

    def probe_jacobian(self, q: np.ndarray | None = None) -> np.ndarray:
        """(6, 6) body Jacobian of the probe site in {s} (rows v, ω) at q (6,) rad; None: at the q of the
        last `step` or `probe_jacobian` call (a copy)."""
        if q is not None:
            self._update(np.asarray(q, dtype=float))
            self._probe_jacobian = self._jacobian(self._kernels_compiled().body_jacobian)
        return self._probe_jacobian.copy()

    # ------------------------------------------------------------------ control rate
    def step(self, q: np.ndarray, wMs_target: np.ndarray, dt: float, last_step: np.ndarray | None = None) -> np.ndarray:
        """One differential IK step: joint target q_next (6,) rad moving the probe towards wMs_target.

        Args:
            q: (6,) joint angles to start from, rad: the previous joint target (see module doc).
            wMs_target: (4, 4) target probe pose in the world.
            dt: control period in s; joint displacements obey |Δq_i| ≤ JOINT_HEADROOM · max_joint_speed_i · dt,
                and with probe speed limits the twist step J·Δq stays in their polytopes.
            last_step: (6,) rad, the previous tick's Δq: when given, |Δq − last_step| ≤ a_max·dt² as well
                (`JointAccelerationLimit`), dropped if that makes the QP infeasible (e.g. braking before a
                joint limit: the position limits come first).

        Returns:
            q_next = q + Δq, with Δq the QP solution (dead-beat towards the target, within limits).

        Raises:
            IKFailure: the QP has no solution (e.g. q outside its limits by more than one step).
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        q = np.asarray(q, dtype=float)
        self._update(q)
        target = self._target_vector(np.asarray(wMs_target, dtype=float)).copy()
        if self.backend == "mink":
            self.frame_task.transform_target_to_world = mink.SE3(wxyz_xyz=target)
        self.posture_task.gain = min(1.0, dt / POSTURE_TIME_S)
        self._probe_jacobian = jacobian = self._jacobian(self._kernels_compiled().body_jacobian)
        self.acceleration_limit.last_step = None if last_step is None else np.asarray(last_step, dtype=float)
        solve = self._solve_mink if self.backend == "mink" else self._solve_direct
        delta_q = solve(q, jacobian, dt, target)
        if delta_q is None and last_step is not None:
            self.acceleration_limit.last_step = None
            delta_q = solve(q, jacobian, dt, target)
        if delta_q is None:
            raise IKFailure(_failure_message(q, wMs_target, dt, "daqp found no solution"))
        return q + delta_q

    def tick_terms(self, dt: float, servo_lag: np.ndarray, max_step: np.ndarray,
                   feedforward: bool) -> tuple[np.ndarray, np.ndarray]:
        """(rows (6, 6), settings (11,)): the constant inputs of `fused_step` (``usvs.sim.compiled.tick_step``) for
        ticks of dt s, actuators of servo_lag (6,) s and ctrl step bound max_step (6,) rad, with or without velocity
        feed-forward: this IK's task costs, gains and limits as `step` reads them now (rebuild them after a change).
        """
        limit, ratio, margin = self.twist_limit, BALL_INSCRIBED_RATIO, 1.0 - LEAD_CHECK_MARGIN
        rows = np.vstack([self.frame_task.cost, self.posture_task.cost, self.posture_task.target_q, servo_lag,
                          max_step, self.acceleration_limit.max_acceleration * dt * dt])
        lead = (math.inf, math.inf) if limit is None else \
            (margin * (limit.max_linear * LEAD_TIME_S), margin * (limit.max_angular * LEAD_TIME_S))
        bounds = (math.inf, math.inf) if limit is None else \
            (ratio * limit.max_linear * dt, ratio * limit.max_angular * dt)
        settings = np.array([self.frame_task.gain, self.frame_task.lm_damping, min(1.0, dt / POSTURE_TIME_S),
                             self.posture_task.lm_damping, self.configuration_limit.gain, dt, *lead, *bounds,
                             1.0 if feedforward else 0.0])
        return rows, settings

    def fused_step(self, q: np.ndarray, wMs_target: np.ndarray, last_step: np.ndarray, last_ctrl: np.ndarray,
                   terms: tuple[np.ndarray, np.ndarray], out: np.ndarray, data_ctrl: np.ndarray,
                   actuator_ids: np.ndarray, sure_bound: float = math.inf, *, typed_inputs: bool = False) -> int:
        """The tick's fast path in one compiled call (``usvs.sim.compiled.tick_step``, direct backend): the probe
        Jacobian at q (6,) rad and, unless sure_bound is inf, the singularity guard's quick test of it
        (`surely_conditioned` at sure_bound), the target cap's quick look at wMs_target (4, 4), `step` from q with
        last_step (6,) rad on the QP's unconstrained minimiser, and the actuator targets from last_ctrl (6,) rad,
        written to out (3, 6) (q_next, Δq, ctrl) and data_ctrl[actuator_ids]; terms: `tick_terms`. Returns its
        ``TICK_*`` answer: anything but ``TICK_DONE`` wrote nothing but the Jacobian (kept for this q, as
        `probe_jacobian` and `step` read it), and the tick takes its general path (`TwistTracker.tick`).
        typed_inputs: the caller vouches that q, last_step, last_ctrl, out and wMs_target are C-ordered float64
        arrays, writable, and terms, data_ctrl and actuator_ids those of the first such call's types: the kernel is
        then called through its entry point (`usvs.sim.compiled.bound_entry_point`, bound on the first such call),
        without numba's dispatch (~0.6 µs of ~3.5 µs); the same machine code, the same floats."""
        self._update(q)
        rows, settings = terms
        dt = settings[5]
        if dt != self._box_dt:
            self._box[2], self._box_dt = self._v_max * dt, dt
        kernels = self._kernels or self._kernels_compiled()
        self._probe_jacobian = jacobian = self._jacobian_slot()[0]  # (tick_step writes it from `_world_jacobian`)
        self.acceleration_limit.last_step = last_step
        if typed_inputs:
            args = (wMs_target, self._world_jacobian, self._probe_xmat, self._probe_xpos, jacobian, q, last_step, rows,
                    settings, self._box, BALL_DIRECTIONS, last_ctrl, out, data_ctrl, actuator_ids, float(sure_bound))
            entry = self._tick_entry
            if entry is None:
                self._tick_entry = entry = compiled.bound_entry_point(compiled.tick_step, args)
            return entry(*args)
        return kernels.tick_step(wMs_target, self._world_jacobian, self._probe_xmat, self._probe_xpos, jacobian, q,
                                 last_step, rows, settings, self._box, BALL_DIRECTIONS, last_ctrl, out, data_ctrl,
                                 actuator_ids, sure_bound)

    def fused_tick_inputs(self) -> tuple[tuple[int, int, int], tuple, np.ndarray]:
        """The IK's part of the fused tick's arguments (``usvs.sim.compiled.fused_tick``, direct backend): (its
        mjModel* and mjData* (`usvs.sim.compiled_mujoco`), its site id), (qpos (6,), the site's MuJoCo Jacobian
        (6, 6), xmat (9,), xpos (3,), the body Jacobian (6, 6)): live views of the IK's own MjData and its buffers,
        and its QP's bounds (5, 6) (`prepare_fused_tick` sets them before each tick)."""
        data = self.configuration.data
        views = (self._qpos, self._world_jacobian, self._probe_xmat, self._probe_xpos, self._fused_jacobian)
        return (self.model._address, data._address, self.world.control_site_id), views, self._box

    def prepare_fused_tick(self, dt: float) -> None:
        """The QP's step bound for a fused tick of dt s, as `fused_step` sets it (another dt's step may have left its
        own)."""
        if dt != self._box_dt:
            self._box[2], self._box_dt = self._v_max * dt, dt

    def fused_tick_done(self, last_step: np.ndarray) -> None:
        """Note a fused tick's work (``usvs.sim.compiled.fused_tick``): the IK's kinematics moved to its q by the
        kernel (the caches of `_update` dropped: the next call computes them again, the same floats), the body
        Jacobian there kept for `probe_jacobian`, last_step (6,) rad as `fused_step` keeps it."""
        self._q_key = self._jacobian_at_key = self._lead_at_key = None
        self._probe_jacobian = self._fused_jacobian
        self.acceleration_limit.last_step = last_step

    def _solve_mink(self, q: np.ndarray, jacobian: np.ndarray, dt: float, target: np.ndarray) -> np.ndarray | None:
        """Δq (6,) by ``mink.solve_ik`` with every limit (the acceleration limit while active); None: infeasible."""
        del q, jacobian, target  # in the configuration and the frame task already
        try:
            velocity = mink.solve_ik(self.configuration, [self.frame_task, self.posture_task], dt, solver="daqp",
                                     limits=[*self.limits, self.acceleration_limit])
        except mink.NoSolutionFound:
            return None
        return velocity * dt

    def _solve_direct(self, q: np.ndarray, jacobian: np.ndarray, dt: float, target: np.ndarray) -> np.ndarray | None:
        """Δq (6,) by the same QP solved directly (`_solve_qp`, compiled kernels); None: infeasible. target: (7,) the
        frame task's target pose, mink's wxyz_xyz (the last `_target_vector`)."""
        box = self._box
        if dt != self._box_dt:
            box[2], self._box_dt = self._v_max * dt, dt
        last_step = self.acceleration_limit.last_step
        if last_step is None:
            box[4] = np.inf
        else:
            box[3], box[4] = last_step, self.acceleration_limit.max_acceleration * dt * dt
        frame, error = self._frame_error()
        jlog = mink_lie.se3_jlog(mink_lie.se3_inverse_multiply(target, frame))
        return self._solve_qp(self._kernels_compiled(), q, jacobian, jlog, error, self.frame_task, True, box,
                              self.twist_limit, dt)

    def _solve_qp(
        self, kernels: _Kernels, q: np.ndarray, jacobian: np.ndarray, jlog: np.ndarray, error: np.ndarray,
        frame_task: mink.FrameTask, posture: bool, box: np.ndarray, twist: ProbeTwistLimit | None = None,
        dt: float = 0.0,
    ) -> np.ndarray | None:
        """mink's IK QP with box limits (and the probe twist rows), solved; None when infeasible.

        The terms ``mink.solve_ik`` stacks for the frame task (its error, its Jacobian −jlog·J from J (6, 6), jlog
        (6, 6), error (6,)), the posture task when `posture`, and box limits (5, 6) (`usvs.sim.compiled.qp_terms`:
        mink's ConfigurationLimit and VelocityLimit rows, the JointAccelerationLimit's), by `kernels`; twist: the
        probe twist polytopes −b ≤ A·Δq ≤ b of that limit (`usvs.sim.motion_limits.twist_rows` at J and dt).

        Fast path of the differential step (posture on), the same QP: H is positive definite, so when the
        unconstrained minimiser −H⁻¹c (Cholesky, `usvs.sim.compiled.unconstrained_if_feasible`) satisfies every
        bound and row it is the QP's solution; daqp is called only when one would be violated (the two agree to
        ~1e-11 rad). The static IK (posture off) keeps daqp alone.
        """
        H, vectors = self._qp_H, self._qp_vectors
        posture_task = self.posture_task
        posture_cost = posture_task.cost if posture else self._no_posture
        if kernels.qp_terms(q, jacobian, jlog, error, frame_task.cost, frame_task.gain, frame_task.lm_damping,
                            posture_cost, posture_task.target_q, posture_task.gain, posture_task.lm_damping,
                            self.configuration_limit.gain, box, H, vectors) == compiled.QP_INFEASIBLE:
            return None
        if posture:
            bounds = (math.inf, math.inf) if twist is None else \
                (BALL_INSCRIBED_RATIO * twist.max_linear * dt, BALL_INSCRIBED_RATIO * twist.max_angular * dt)
            x = self._qp_x
            if kernels.unconstrained_if_feasible(H, vectors, jacobian, BALL_DIRECTIONS, *bounds, x):
                return x.copy()
        c, lower, upper = vectors
        if twist is None:
            x, _, exitflag, _ = daqp.solve(H, c, self._no_rows, upper, lower)
        else:
            A, b = twist_rows(jacobian, dt, twist.max_linear, twist.max_angular)
            x, _, exitflag, _ = daqp.solve(H, c, A, np.concatenate([upper, b]), np.concatenate([lower, -b]))
        if exitflag not in _DAQP_OPTIMAL:
            return None
        return x

    def joint_step_bound(self, dt: float) -> np.ndarray:
        """(6,) rad: the largest joint step of one control period dt, ``JOINT_HEADROOM`` · max_joint_speed · dt."""
        return self._v_max * dt

    def rest_target(self, q: np.ndarray, dt: float, *, iters: int = 8, tol_rad: float = 1e-12) -> np.ndarray:
        """wMs_target (4, 4) at which `step` from q (6,) rad leaves q where it is: the IK's fixed point.

        The posture task pulls the QP's solution slightly off the frame target (the arm has no redundancy),
        so the target must lead the probe pose at q by that pull, b = J·Δq with e = b (a few µm at the default
        costs). Iterated from wMs(q): e ← e − log(wMs(q)⁻¹·wMs(q + Δq)) until |Δq| ≤ tol_rad. Where no such
        target exists nearby (at a singularity the posture pull moves joints the probe does not see), or the
        step fails (q outside its limits), the best target tried (at worst wMs(q)).
        """
        q = np.asarray(q, dtype=float)
        wMs = self.forward(q)
        error, best, best_moved = np.zeros(6), wMs, np.inf
        for _ in range(iters):
            target = wMs @ twist_exp(error)
            try:
                q_next = self.step(q, target, dt)
            except IKFailure:
                break
            moved = float(np.max(np.abs(q_next - q)))
            if moved < best_moved:
                best, best_moved = target, moved
            if moved <= tol_rad:
                break
            error = error - twist_log(inverse(wMs) @ self.forward(q_next))
        return best

    # ------------------------------------------------------------------ static IK
    def solve_pose(
        self,
        wMs_target: np.ndarray,
        q0: np.ndarray | None = None,
        *,
        tol_m: float = 1e-5,
        tol_rad: float = 1e-4,
        max_iters: int = 200,
        max_step_rad: float = 0.5,
    ) -> np.ndarray:
        """Joint angles q (6,) rad placing the IK's site (``world.control_site``) at wMs_target (4, 4), by iterated IK.

        Damped Gauss-Newton steps on the same frame task (Levenberg-Marquardt damping
        μ = ‖e‖², trust region |Δq_i| ≤ max_step_rad per iteration, joint limits enforced),
        starting from q0 (default: the home keyframe, which selects the elbow-up, wrist-down
        branch). Stops when the position error ≤ tol_m (m) and the rotation error ≤ tol_rad.

        Raises:
            IKError: not reached within max_iters (unreachable pose, joint limits, or a
                singularity on the way), with the remaining error in the message.
        """
        wMs_target = np.asarray(wMs_target, dtype=float)
        q = (self.home_q if q0 is None else np.asarray(q0, dtype=float)).copy()
        self._pose_task.set_target(_se3(wMs_target))
        box = self._box.copy()  # the position limits, the trust region |Δq_i| ≤ max_step_rad, nothing else
        box[2], box[4] = float(max_step_rad), np.inf
        err_m, err_rad = np.inf, np.inf
        for _ in range(max_iters + 1):
            err_m, err_rad = pose_error(self.forward(q), wMs_target)
            if err_m <= tol_m and err_rad <= tol_rad:
                return self._polish(q, wMs_target, box, err_m, err_rad)
            delta_q = self._pose_step(q, box)
            if delta_q is None:
                break
            q = q + delta_q
        raise IKError(
            f"probe pose not reached after {max_iters} IK iterations: remaining error "
            f"{err_m * 1e3:.3g} mm, {np.degrees(err_rad):.3g} deg (tolerance {tol_m * 1e3:.3g} mm, "
            f"{np.degrees(tol_rad):.3g} deg); target position {np.round(wMs_target[:3, 3], 4)} m "
            f"in the world — out of reach, beyond the joint limits, or across a singularity"
        )

    def _polish(
        self, q: np.ndarray, wMs_target: np.ndarray, box: np.ndarray, err_m: float, err_rad: float
    ) -> np.ndarray:
        """One more Gauss-Newton step once within tolerance (quadratic convergence: far below it)."""
        delta_q = self._pose_step(q, box)
        if delta_q is None:
            return q
        q_next = q + delta_q
        next_m, next_rad = pose_error(self.forward(q_next), wMs_target)
        return q_next if next_m <= err_m and next_rad <= err_rad else q

    def _pose_step(self, q: np.ndarray, box: np.ndarray) -> np.ndarray | None:
        """Δq (6,) of one static IK iteration from q (6,) rad: the pose task's QP (its LM damping, no posture) under the
        bounds box (5, 6) (`_solve_qp`), by the kernels uncompiled unless numba is loaded already (a few solves at
        build time: not worth numba's import before the first frame, but ~0.3 ms each interpreted in a process that
        runs many, a sweep's worker; the same floats either way); None: no solution."""
        self._update(q)
        jacobian = self._jacobian(compiled.body_jacobian)
        target = self._pose_task.transform_target_to_world.wxyz_xyz
        frame = mink_lie.xmat_xpos_to_wxyz_xyz(self._probe_xmat, self._probe_xpos)
        error = mink_lie.se3_rminus(target, frame)
        jlog = mink_lie.se3_jlog(mink_lie.se3_inverse_multiply(target, frame))
        kernels = _compiled_kernels() if compiled.numba_loaded() else _PLAIN_KERNELS
        return self._solve_qp(kernels, q, jacobian, jlog, error, self._pose_task, False, box)


def _checked_arguments(world: World, backend: str, max_joint_speed: float | npt.ArrayLike) -> np.ndarray:
    """The joint speed limits (6,) rad/s, after checking the backend name, the limits and the world's joints."""
    if backend not in ("direct", "mink"):
        raise ValueError(f"backend must be 'direct' or 'mink', got {backend!r}")
    speed = np.broadcast_to(np.asarray(max_joint_speed, dtype=float), (6,)).copy()
    if not np.all(speed > 0.0):
        raise ValueError(f"max_joint_speed must be > 0 rad/s, got {speed}")
    model = world.model
    if model.nq != 6 or model.nv != 6 or not np.array_equal(world.qpos_adr, np.arange(6)):
        raise WorldError(
            f"{world.arm.model_path}: ProbeIK needs a model whose only joints are {', '.join(world.joint_names)}, "
            f"in this qpos order (nq = {model.nq}, nv = {model.nv}, qpos addresses {world.qpos_adr.tolist()})"
        )
    return speed


def _se3(T: np.ndarray) -> mink.SE3:
    """mink SE3 from a 4x4 pose (MuJoCo's fast matrix → wxyz quaternion)."""
    return mink.SE3(wxyz_xyz=_wxyz_xyz(T))


def _wxyz_xyz(T: np.ndarray) -> np.ndarray:
    """(7,) mink's pose vector (wxyz quaternion, position) of a 4x4 pose, by MuJoCo's matrix → quaternion."""
    wxyz_xyz = np.empty(7)
    mujoco.mju_mat2Quat(wxyz_xyz[:4], T[:3, :3].flatten())
    wxyz_xyz[4:] = T[:3, 3]
    return wxyz_xyz


@dataclass(frozen=True)
class _Kernels:
    """The IK's kernels (`usvs.sim.compiled`), all compiled or all not."""

    body_jacobian: Callable
    qp_terms: Callable
    unconstrained_if_feasible: Callable
    tick_step: Callable


_PLAIN_KERNELS = _Kernels(compiled.body_jacobian, compiled.qp_terms, compiled.unconstrained_if_feasible,
                          compiled.tick_step)


@functools.cache
def _compiled_kernels() -> _Kernels:
    """`_PLAIN_KERNELS` compiled (numba's import and the cached machine code's load: once per process)."""
    return _Kernels(*(compiled.jitted(getattr(_PLAIN_KERNELS, f.name)) for f in dataclasses.fields(_Kernels)))


def _failure_message(q: np.ndarray, wMs_target: np.ndarray, dt: float, why: str) -> str:
    return (
        f"differential IK found no joint step ({why}) at q = {np.round(q, 4)} rad, dt = {dt} s, "
        f"target probe position {np.round(wMs_target[:3, 3], 4)} m: the joint angles are probably "
        f"outside their limits by more than one speed-limited step"
    )


# ---------------------------------------------------------------------- actuation and the loop tick
def send_joint_targets(
    world: World,
    q_target: np.ndarray,
    qdot_target: np.ndarray | None = None,
    *,
    last_ctrl: np.ndarray | None = None,
    max_step: np.ndarray | None = None,
) -> np.ndarray:
    """Set the position actuators' targets (``data.ctrl``) for joint targets q_target (6,) rad; returns them.

    With qdot_target (6,) rad/s, the target is fed forward by ``world.servo_lag · qdot_target``:
    a MuJoCo position servo applies kp(ctrl − q) − kv q̇ (and the joint damping −d q̇), so with
    ctrl = q* + (kv + d)/kp · q̇* the force is kp(q* − q) + (kv + d)(q̇* − q̇), a PD on the
    tracking error with no steady lag at constant joint speed. Without it, ctrl = q_target.

    With last_ctrl (6,) and max_step (6,) rad, the targets move at most max_step from last_ctrl: the
    servos never see a jump (a change of q̇* would step the feed-forward term), and since the servo is a
    low-pass filter of ctrl, the joints follow a target that moves no faster than max_step per period.
    The arithmetic is `usvs.sim.compiled.joint_targets`, compiled on the control tick's path (both bounds, or once
    numba is loaded), else interpreted (a few calls per run).
    """
    ctrl = np.empty(6)
    qdot = np.zeros(6) if qdot_target is None else np.asarray(qdot_target, dtype=float)
    bounded = last_ctrl is not None and max_step is not None
    kernel = compiled.jitted(compiled.joint_targets) if bounded else compiled.compiled_if_loaded(compiled.joint_targets)
    kernel(np.asarray(q_target, dtype=float), qdot, world.servo_lag, last_ctrl if bounded else np.zeros(6),
           max_step if bounded else np.full(6, np.inf), ctrl)
    world.data.ctrl[world.actuator_ids] = ctrl
    return ctrl


def physics_steps_per_control(world: World, control_dt: float) -> int:
    """Number of physics steps per control period; control_dt must be a multiple of the timestep."""
    n = round(control_dt / world.model.opt.timestep)
    if n < 1 or abs(n * world.model.opt.timestep - control_dt) > 1e-9 * max(control_dt, 1.0):
        raise ValueError(
            f"control period {control_dt} s is not a whole multiple of the physics timestep "
            f"{world.model.opt.timestep} s"
        )
    return n


class TwistTracker:
    """The joint-target state of the control loop: follows a held probe twist at the control rate.

    State: ``q_target`` (6,) rad, the last joint target of the IK, ``wMs_target`` (4, 4), the target
    probe pose it was solved for (the commanded twist integrated from the start), and ``ctrl`` (6,) rad,
    the actuator targets last sent (``q_target`` fed forward, moving at most the IK's joint step bound per
    tick). Starts from the measured joint angles (or ``q_target``), at rest, with a zero twist.

    Args:
        world: the simulated world (its ``data`` is stepped by ``tick``).
        ik: the differential IK.
        control_dt: control period in s, a whole multiple of the physics timestep.
        velocity_feedforward: feed the IK joint speed (q_next − q_target)/dt forward to the servos
            (``send_joint_targets``), removing their steady lag behind the target.
        q_target: (6,) initial joint target in rad (default: the measured joint angles).
        check_ahead: end each tick checked by ``mj_step1`` (`_step_physics`; never under RK4: `whole_steps`): only
            for a caller that changes the world's state between ticks by ticks alone (or calls `resync` after any
            other change).
    """

    def __init__(
        self,
        world: World,
        ik: ProbeIK,
        control_dt: float,
        *,
        velocity_feedforward: bool = True,
        q_target: np.ndarray | None = None,
        check_ahead: bool = False,
    ) -> None:
        self.world = world
        # RK4 steps only as a whole: its mj_step2 integrates by Euler, so the split steps below would change the
        # trajectory; a world integrated by RK4 is stepped by mj_step and checked after it.
        self.whole_steps = world.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        self.check_ahead = check_ahead and not self.whole_steps
        self.ik = ik
        self.control_dt = float(control_dt)
        self.n_physics = physics_steps_per_control(world, control_dt)
        self.velocity_feedforward = velocity_feedforward
        self._max_step = ik.joint_step_bound(self.control_dt)
        self._data_ctrl = world.data.ctrl  # (a live view: MjData builds a new one per access)
        self.twist = np.zeros(6)
        self.twist_values = self.twist.tolist()  # the held twist as 6 floats (compared per tick by the driver)
        self._displacement = np.eye(4)
        self.q_target = np.empty(6)
        self.wMs_target = np.eye(4)
        self.resync(q_target)

    def resync(self, q_target: np.ndarray | None = None) -> None:
        """Restart the targets from q_target (default: the measured joint angles), e.g. after a
        teleport or an ``IKFailure``: ``wMs_target`` becomes the IK's rest target at q_target (the probe
        pose there, offset by the posture pull: `ProbeIK.rest_target`), so a zero twist holds the arm still;
        ``ctrl`` restarts from the actuators' current targets; the fused tick reads the IK's costs and gains again
        (`ProbeIK.tick_terms`; a new probe twist limit is noticed without it)."""
        q = joint_positions(self.world) if q_target is None else np.asarray(q_target, dtype=float)
        self.q_target = q.copy()
        self.wMs_target = self.ik.rest_target(q, self.control_dt)
        self.ctrl = self.world.data.ctrl[self.world.actuator_ids].copy()
        self.last_step = np.zeros(6)
        self._terms, self._terms_limit = None, None  # `ProbeIK.tick_terms`, read again from the IK
        self._step1_at: float | None = None  # the time at which `_step_physics` left an ``mj_step1`` done
        self._fast_rows: tuple = (None, None, None)  # (q_target, last_step, ctrl) as the last fused step wrote them
        self._fused: _FusedTick | None = None  # the fused tick's binding (`_fused_binding`) for these checks, terms
        self._fused_check, self._fused_terms = None, None

    def hold(self, v: np.ndarray) -> None:
        """Command the probe body twist v (6,) in {s} (m/s, rad/s) until the next ``hold``."""
        self.twist = np.array(v, dtype=float)
        self.twist_values = self.twist.tolist()
        self._displacement = twist_exp(self.twist * self.control_dt)

    def tick(self, before_step: Callable[[], None] | None = None,
             after_step: Callable[[], None] | None = None,
             after_step_computed: Callable[[], None] | None = None) -> None:
        """One control period: advance the target pose, IK step, actuate, step the physics.

        Args:
            before_step, after_step: optional calls around every physics step (e.g. moving the organ,
                a safety check); without them the physics is stepped in one ``mj_step`` call.
            after_step_computed: the same check as after_step for a state whose positions and velocities
                MuJoCo has just computed (`usvs.sim.monitor.SafetyMonitor.check_computed`): then every physics
                step but the first runs as ``mj_step1`` (the last step's result computed), that check,
                before_step, ``mj_step2`` — the same trajectory, bit for bit, without computing the kinematics
                twice — and after_step checks the last step's result (with `check_ahead`, after_step_computed
                checks it too, after the next tick's ``mj_step1``). Not for a world integrated by RK4, whose
                ``mj_step2`` would integrate by Euler (`whole_steps`): there after_step runs after every
                ``mj_step``.

        The IK step and the actuator targets take one compiled call where nothing is in the way
        (`_fast_targets`: the target within the cap's quick look, no limit active), else the general path
        (`_capped`, ``ik.step``, `send_joint_targets`): the same floats either way. Checked ahead by a
        `SafetyMonitor`'s own ``check_computed`` (the loop's ticks), the physics steps and their checks join that
        call (`_fused_tick`: MuJoCo's C functions called from the kernel, in the same order, where they cannot
        raise: `_fused_binding`), ~15 % of the default loop's time; the same floats, the same faults at the same
        steps.

        Raises:
            IKFailure: from ``ik.step``; NumericalFault: a non-finite joint target (never sent to the
                actuators). Either way the state is left as before the tick.
        """
        self.tick_if_conditioned(math.inf, before_step, after_step, after_step_computed)

    def tick_if_conditioned(self, sure_bound: float, before_step: Callable[[], None] | None = None,
                            after_step: Callable[[], None] | None = None,
                            after_step_computed: Callable[[], None] | None = None) -> bool:
        """`tick`, once the singularity guard's quick test passes at ``q_target``: the probe Jacobian's κ there
        surely ≤ sure_bound (`ProbeIK.surely_conditioned`; inf: no test), tested in the fused step's compiled call.
        False: undecided, nothing done (the guard must look first: `usvs.sim.driver.ArmDriver.hold`)."""
        # (np.dot: the same BLAS product as @ for these two C-ordered 4 × 4 float arrays, bit for bit, ~0.5 µs sooner)
        wMs_target = np.dot(self.wMs_target, self._displacement)
        if before_step is None and after_step is not None and self._fused_ready(after_step_computed):
            answer = self._fused_tick(wMs_target, sure_bound)
            if answer == compiled.TICK_DONE:
                return True
            if answer == compiled.TICK_HOOKED:  # (a MuJoCo callback set since: the bindings' path, from its start)
                answer = self._fast_targets(wMs_target, sure_bound)
        else:
            answer = self._fast_targets(wMs_target, sure_bound)
        if answer == compiled.TICK_GUARD_UNDECIDED:
            return False
        if answer != compiled.TICK_DONE:
            self._targets(self._capped(wMs_target))
        self._step_physics(before_step, after_step, after_step_computed)
        return True

    def _fast_targets(self, wMs_target: np.ndarray, sure_bound: float = math.inf) -> int:
        """The tick's IK step and actuator targets in one compiled call (`ProbeIK.fused_step`) towards the
        uncapped wMs_target (4, 4), after the guard's quick test at sure_bound; its ``TICK_*`` answer (anything but
        ``TICK_DONE``: nothing changed; the cap must look closer, a limit is active, the target is not finite, or
        the IK's backend is mink: the general path (`_targets`) then decides)."""
        ik = self.ik
        if ik.backend != "direct":
            if sure_bound != math.inf and not ik.surely_conditioned(self.q_target, sure_bound):
                return compiled.TICK_GUARD_UNDECIDED
            return compiled.TICK_NEEDS_SOLVER
        if self._terms_limit is not ik.twist_limit or self._terms is None:
            self._terms_limit = ik.twist_limit
            self._terms = ik.tick_terms(self.control_dt, self.world.servo_lag, self._max_step,
                                        self.velocity_feedforward)
        out = np.empty((3, 6))
        q, last_step, ctrl = rows = self.q_target, self.last_step, self.ctrl
        typed = rows[0] is self._fast_rows[0] and rows[1] is self._fast_rows[1] and rows[2] is self._fast_rows[2]
        answer = ik.fused_step(q, wMs_target, last_step, ctrl, self._terms, out, self._data_ctrl,
                               self.world.actuator_ids, sure_bound, typed_inputs=typed)
        if answer == compiled.TICK_DONE:
            # (rows of `out`: C-ordered float64, the next fused step's typed inputs while nothing else replaces them)
            self._fast_rows = self.q_target, self.last_step, self.ctrl = out[0], out[1], out[2]
            self.wMs_target = wMs_target
        return answer

    def _fused_ready(self, check_computed: Callable[[], None] | None) -> bool:
        """Whether this tick may run as one compiled call with its physics (`_fused_tick`), its checks being
        check_computed (`_fused_binding` decides once per check and IK terms), the rows of the last fused step in
        place (its typed inputs) and the IK's terms current."""
        if self._fused_terms is not self._terms or check_computed != self._fused_check:
            self._fused = self._fused_binding(check_computed)
            self._fused_check, self._fused_terms = check_computed, self._terms
        rows = self._fast_rows
        return self._fused is not None and self._terms_limit is self.ik.twist_limit and \
            self.q_target is rows[0] and self.last_step is rows[1] and self.ctrl is rows[2]

    def _fused_binding(self, check_computed: Callable[[], None] | None) -> _FusedTick | None:
        """The fused tick's bound kernel for checks by check_computed, or None where it must not run: unless
        `FUSED_TICK`, the ticks checked ahead (`check_ahead`) by a `SafetyMonitor`'s own ``check_computed`` (not
        wrapped) of this world measuring the true probe (no ground truth to record), the IK's direct backend with
        its terms built and its steps and the tracker's MuJoCo calls not replaced, and physics that cannot raise
        a MuJoCo error (`_physics_cannot_fail`): anything else takes the bindings' path, whose behaviour the
        fused tick repeats bit for bit."""
        monitor, ik = getattr(check_computed, "__self__", None), self.ik
        if not (FUSED_TICK and self.check_ahead and isinstance(monitor, SafetyMonitor)
                and getattr(check_computed, "__func__", None) is _MONITOR_CHECK
                and type(monitor)._check_state is _MONITOR_CHECK and type(monitor).check_computed is _MONITOR_CHECK
                and monitor.world is self.world and self.world.measures_true_probe and ik.backend == "direct"
                and self._terms is not None and "fused_step" not in vars(ik) and mujoco is _MUJOCO
                and _physics_cannot_fail(self.world, ik)):
            return None
        ik_handles, ik_views, box = ik.fused_tick_inputs()
        world = self.world
        if world.model.nv != 6 or ik.configuration.model.nv != 6:  # (the kernel's Jacobian rows: 6 columns)
            return None
        status = np.zeros(2, np.int64)
        hooks = compiled_mujoco.global_addresses(compiled.MUJOCO_HOOKS)
        arrays = dict(zip([name for name, _ in compiled.FUSED_TABLE_ARRAYS], (
            *ik_views, *self._terms, box, BALL_DIRECTIONS, self._data_ctrl, world.actuator_ids,
            *monitor.check_arguments, status, hooks, compiled_mujoco.global_values(hooks)), strict=True))
        table = compiled.fused_tick_table(ik_handles, (world.model._address, world.data._address, self.n_physics),
                                          arrays)
        if table is None:
            return None
        args = (table, np.dot(self.wMs_target, self._displacement), self.q_target, self.last_step, self.ctrl,
                np.empty((3, 6)), math.inf, True)
        owners = (world.model, world.data, ik.configuration.model, ik.configuration.data)
        return _FusedTick(compiled.bound_entry_point(compiled.fused_tick, args), table, arrays, monitor, status, owners)

    def _fused_tick(self, wMs_target: np.ndarray, sure_bound: float) -> int:
        """The whole tick towards the uncapped wMs_target (4, 4) in one compiled call (``usvs.sim.compiled.fused_tick``:
        `_fast_targets`, then `_step_checked_ahead`'s physics and checks): its ``TICK_*`` answer; anything but
        ``TICK_DONE`` changed nothing but the IK's kinematics (the tick's general path follows). A failed check
        raises the monitor's error after the same steps, with the same counters, as `_step_checked_ahead`."""
        fused, ik, data = self._fused, self.ik, self.world.data
        ik.prepare_fused_tick(self.control_dt)
        last_step, out = self.last_step, np.empty((3, 6))
        answer = fused.entry(fused.table, wMs_target, self.q_target, last_step, self.ctrl, out, float(sure_bound),
                             self._step1_at != data.time)
        ik.fused_tick_done(last_step)
        if answer != compiled.TICK_DONE and answer != compiled.TICK_FAULT:
            return answer
        self._fast_rows = self.q_target, self.last_step, self.ctrl = out[0], out[1], out[2]
        self.wMs_target = wMs_target
        if answer == compiled.TICK_DONE:  # (every check passed)
            fused.monitor.steps += self.n_physics
            self._step1_at = data.time
            return answer
        checks, state = fused.status.tolist()
        self._step1_at = data.time if checks == self.n_physics else None
        fused.monitor.count_checks(checks, state)  # (raises for the failed check)
        return answer

    def _targets(self, wMs_target: np.ndarray) -> None:
        """The tick's IK step towards wMs_target (4, 4) (capped), its finite check and the actuator targets."""
        q_next = self.ik.step(self.q_target, wMs_target, self.control_dt, self.last_step)
        if not math.isfinite(sum(q_next.tolist())):  # NaN and inf propagate into the sum
            raise NumericalFault(f"non-finite joint target {q_next}")
        step = q_next - self.q_target
        qdot = step / self.control_dt if self.velocity_feedforward else None
        self.ctrl = send_joint_targets(self.world, q_next, qdot, last_ctrl=self.ctrl, max_step=self._max_step)
        self.q_target, self.wMs_target, self.last_step = q_next, wMs_target, step

    def _step_physics(self, before_step: Callable[[], None] | None, after_step: Callable[[], None] | None,
                      after_step_computed: Callable[[], None] | None) -> None:
        """The tick's physics steps with their hooks (`tick`)."""
        model, data = self.world.model, self.world.data
        if self.whole_steps:
            after_step_computed = None
        if before_step is None and after_step is None:
            mujoco.mj_step(model, data, nstep=self.n_physics)
            return
        if before_step is None and after_step_computed is not None and self.check_ahead:
            self._step_checked_ahead(after_step_computed)
            return
        for k in range(self.n_physics):
            if k > 0 and after_step_computed is not None:
                mujoco.mj_step1(model, data)
                after_step_computed()
                if before_step is not None:
                    before_step()
                mujoco.mj_step2(model, data)
                continue
            if k > 0 and after_step is not None:
                after_step()
            if before_step is not None:
                before_step()
            mujoco.mj_step(model, data)
        if after_step is not None:
            after_step()

    def _step_checked_ahead(self, check_computed: Callable[[], None]) -> None:
        """The tick's physics steps with every result checked by check_computed after ``mj_step1``, the last one's
        too (`check_ahead`): that ``mj_step1`` is the next tick's first, which then runs ``mj_step2`` alone. The
        same trajectory, bit for bit, as ``mj_step`` per step (``mj_step1`` reads no ``ctrl``: the IK of the next
        tick may write it in between), and the same checks at the same times as a check after every ``mj_step``,
        without the positions and velocities computed twice (``mj_kinematics``, ``mj_comPos``, ``mj_comVel`` of
        `usvs.sim.monitor.SafetyMonitor.check`) at the end of every tick. Left at another time than its own (the
        state was changed otherwise), the pending ``mj_step1`` is done again."""
        model, data = self.world.model, self.world.data
        if self._step1_at != data.time:
            mujoco.mj_step1(model, data)
        self._step1_at = None
        mujoco.mj_step2(model, data)
        for _ in range(1, self.n_physics):
            mujoco.mj_step1(model, data)
            check_computed()
            mujoco.mj_step2(model, data)
        mujoco.mj_step1(model, data)
        self._step1_at = data.time
        check_computed()

    def _capped(self, wMs_target: np.ndarray) -> np.ndarray:
        """The target pose, pulled back to at most LEAD_TIME_S of motion at the probe speed limits ahead of the
        pose at ``q_target``: where the IK cannot follow (a singular direction, a saturated limit) the target
        would otherwise run away with the held twist, and the IK would chase it at full speed afterwards."""
        limit = self.ik.twist_limit
        if limit is None:
            return wMs_target
        v_cap, w_cap = limit.max_linear * LEAD_TIME_S, limit.max_angular * LEAD_TIME_S
        v, w = self.ik.lead_norms(self.q_target, wMs_target)  # quick look, by mink's Lie operations
        if v <= (1.0 - LEAD_CHECK_MARGIN) * v_cap and w <= (1.0 - LEAD_CHECK_MARGIN) * w_cap:
            return wMs_target
        wMs = self.ik.forward(self.q_target)
        lead = twist_log(inverse(wMs) @ wMs_target)
        linear, angular = lead[:3], lead[3:]
        v, w = math.sqrt(linear @ linear), math.sqrt(angular @ angular)  # = np.linalg.norm, bit for bit
        if v <= v_cap and w <= w_cap:
            return wMs_target
        lead[:3] *= min(1.0, v_cap / v) if v > 0.0 else 1.0
        lead[3:] *= min(1.0, w_cap / w) if w > 0.0 else 1.0
        return wMs @ twist_exp(lead)

    def target_lead(self) -> tuple[float, float]:
        """(m, rad) by which the target pose leads the IK's achieved pose at ``q_target``.

        Near zero while the joint speed limits are not hit; it grows when they saturate (the
        target keeps integrating the twist) and shrinks back once they release.
        """
        return pose_error(self.ik.forward(self.q_target), self.wMs_target)


@dataclass(frozen=True)
class _FusedTick:
    """The fused tick's kernel (``usvs.sim.compiled.fused_tick``, its entry point bound: `compiled.bound_entry_point`),
    its table (`usvs.sim.compiled.fused_tick_table`) and the arrays the table points into (kept alive here), the
    monitor whose checks it makes, its status (2,) int64 (checks made, the last check's state), and the MuJoCo
    objects whose addresses and memory the table holds (the world's and the IK's model and data: kept alive here)."""

    entry: Callable
    table: np.ndarray
    arrays: dict[str, np.ndarray]
    monitor: SafetyMonitor
    status: np.ndarray
    owners: tuple


FUSED_TICK = True
"""Whether `TwistTracker` may run a tick as one compiled call with its physics where nothing is in the way
(`TwistTracker._fused_binding`); False: the bindings' path (the same floats; for A/B timing). Read when a tracker
binds its fused tick (its first checked tick, and again after its checks or IK terms change): set it before."""
_MONITOR_CHECK = SafetyMonitor._check_state
"""The monitor's own check (``check_computed``), as defined: a subclass or a patch that replaces it keeps the
bindings' path (the fused kernel makes this check itself)."""
_MUJOCO = mujoco  # (the module itself: a timed replacement of this module's ``mujoco`` turns the fused tick off)
_CALLBACKS = ("act_bias", "act_dyn", "act_gain", "contactfilter", "control", "passive", "sensor", "time")
_STACK_FRACTION = 16
"""The fused tick is bound only while MuJoCo's arena and stack have used at most 1/_STACK_FRACTION of its memory."""
_MIN_ARENA_BYTES = 1 << 20
"""The fused tick needs at least this arena (stack included) in the world's and the IK's MjData: ~300 times what a
step of the arm uses with every joint beyond a limit (6 constraint rows: 984 bytes of stack, 2,592 of arena; the
default arena is 13 MB)."""


def _physics_cannot_fail(world: World, ik: ProbeIK) -> bool:
    """Whether the fused tick's MuJoCo calls cannot reach ``mju_error`` (which from a kernel ends the process:
    `usvs.sim.compiled_mujoco`): the shared library found; no contacts (``mjDSBL_CONTACT``: nothing can collide,
    `usvs.sim.world`), equality constraints, tendons, flexes or plugins, so the constraint rows are at most the joint
    limits and the memory a step needs is small and bounded (its only ``mju_error`` for these models: the stack
    exhausted); an arena of at least `_MIN_ARENA_BYTES` in the world's and the IK's MjData, at most
    1/`_STACK_FRACTION` of it used so far; no MuJoCo callback or user handler installed (a Python one could raise)."""
    model = world.model
    if compiled_mujoco.library_path() is None or not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT:
        return False
    if model.neq or model.ntendon or model.nflex or model.nplugin:
        return False
    for data in (world.data, ik.configuration.data):
        if data.narena < _MIN_ARENA_BYTES or (data.maxuse_stack + data.maxuse_arena) * _STACK_FRACTION > data.narena:
            return False
    hooks = [getattr(mujoco, f"get_mjcb_{name}")() for name in _CALLBACKS]
    hooks += [mujoco.get_mju_user_warning(), mujoco.get_mju_user_malloc(), mujoco.get_mju_user_free()]
    return all(hook is None for hook in hooks)


def measured_twist(wMs_prev: np.ndarray, wMs: np.ndarray, dt: float, *,
                   sMw_prev: np.ndarray | None = None) -> np.ndarray:
    """Probe body twist (6,) in {s} (m/s, rad/s) from two poses dt apart: log(wMs_prev⁻¹ · wMs) / dt.

    The exact constant twist that carries wMs_prev to wMs in dt (DESIGN: oMs ← oMs · exp(v dt));
    for a static organ it is also the twist relative to the organ. sMw_prev: ``inverse(wMs_prev)`` when the
    caller has it already (the same floats; it saves computing it again).
    """
    return twist_log((inverse(wMs_prev) if sMw_prev is None else sMw_prev) @ wMs, dt)
