"""One image frame of the closed loop: observe → moments → features → L̂ → twist (paper section III).

`ServoStep.run` reads the current MuJoCo state (the true probe and organ poses, to simulate the image),
and returns the frame's `FrameRecord` and, when the run must stop at this frame, a `Stop`. What reaches
the servo: the contour from the sensor, the moments and features of that contour (low-passed by the scene's
``servo.feature_filter``, `usvs.vision.feature_filter`, when it is on), the robot's own pose
estimate (eq 27: flange kinematics × its calibration belief) and the probe's motion between images, measured
on that same estimate (`Experiment.estimated_probe_pose`: a calibration error shows in it). The true probe
motion is only recorded (the achieved twist, `FrameRecord.measured_twist`, of the frame the twist is
commanded for: the probe frame the robot believes in, `usvs.sim.world.control_pose`). The true section reaches the
servo only through an oracle interaction model (``boundary``) or the geometric sensor, and otherwise only
the recorded L̂ error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from usvs.errors import NumericalFault
from usvs.geometry import inverse
from usvs.imaging.section import SectionError, section
from usvs.imaging.sensors import Observation, TargetLost
from usvs.imaging.tracking import TrackEvent
from usvs.sim.experiment import Experiment
from usvs.sim.robot import measured_twist
from usvs.sim.trace import FrameRecord
from usvs.sim.world import control_pose, joint_positions, probe_and_flange_poses
from usvs.vision.compiled_interaction import relative_matrix_error
from usvs.vision.compiled_moments import frame_kernel
from usvs.vision.feature_filter import FeatureFilter
from usvs.vision.moments import polygon_moments
from usvs.vision.servo import FeatureDriftEstimator, ServoOutput, all_finite, saturate

STATUSES = ("converged", "timeout", "target_lost", "error")
"""The run's status (docs/design.md run contract)."""

LOOP_DISCONTINUITIES = (TrackEvent.SPLIT, TrackEvent.MERGE, TrackEvent.SWITCH)
"""Loop events after which the features do not continue the previous image's (`usvs.imaging.tracking`): that
frame commands a zero twist, the convergence streak and the feature drift start afresh, and a model that learns
from successive contours does not learn from that pair; the servo resumes on the followed loop."""


class Stop(NamedTuple):
    """Why the run stops: status (one of `STATUSES`) and a message in words."""

    status: str
    message: str


def internal_error(k: int, t: float, exc: BaseException) -> Stop:
    """The `Stop` of an unexpected exception (a bug) at frame k, time t (s): status error, naming the exception
    in one line: ``internal error at frame 12 (t = 0.480 s): ZeroDivisionError: float division by zero``."""
    detail = " ".join(str(exc).split())
    return Stop("error", f"internal error at frame {k} (t = {t:.3f} s): {type(exc).__name__}: {detail}")


_NO_TWIST = np.zeros(6)
_NO_TWIST.flags.writeable = False  # (shared by the frames that command none: read-only, the record takes a copy)


class _Servoed(NamedTuple):
    s: np.ndarray
    error: np.ndarray
    error_norm: float
    twist: np.ndarray
    condition: float
    interaction_error: float


class _StopFrame(Exception):
    """Raised inside `ServoStep` to end the frame with a `Stop`, with what the frame had computed."""

    def __init__(self, status: str, message: str, servoed: _Servoed | None = None) -> None:
        super().__init__(message)
        self.stop = Stop(status, message)
        self.servoed = servoed


class ConvergenceTest:
    """Converged once the error norm stays below `tolerance` for `frames` consecutive images."""

    def __init__(self, tolerance: float, frames: int) -> None:
        self.tolerance, self.frames = tolerance, frames
        self.streak, self.streak_start = 0, None

    def update(self, t: float, error_norm: float) -> bool:
        """Record the error norm of the image at time t (s); True when the run has converged."""
        self.streak = self.streak + 1 if error_norm < self.tolerance else 0
        self.streak_start = (t if self.streak == 1 else self.streak_start) if self.streak else None
        return self.streak >= self.frames

    def reset(self) -> None:
        """Start the streak afresh (the image no longer continues the previous ones: a loop event)."""
        self.streak, self.streak_start = 0, None


def relative_interaction_error(L_hat: np.ndarray, L: np.ndarray, scale: np.ndarray) -> float:
    """‖(L̂ − L)/scale‖_F / ‖L/scale‖_F: how far an estimated interaction matrix (k, 6) is from the exact one (scale
    (k,); numpy's floats of ``np.sqrt((D * D).sum() / (R * R).sum())``, D and R the scaled rows, bit for bit, in one
    kernel: `usvs.vision.compiled_interaction.relative_matrix_error`)."""
    L_hat, L, scale = np.asarray(L_hat, float), np.asarray(L, float), np.asarray(scale, float)
    if L.ndim != 2 or L.size > 128 or L_hat.shape != L.shape or scale.shape != L.shape[:1]:
        raise ValueError(f"relative_interaction_error: (k, 6) matrices and (k,) scales, got {L_hat.shape}, "
                         f"{L.shape}, {scale.shape}")
    return frame_kernel(relative_matrix_error)(L_hat, L, scale, np.empty((2, L.size)))


class ServoStep:
    """The per-frame work of the loop, with the little state it keeps between frames.

    Args:
        exp: the experiment; its world is read, never stepped, here.
        duration_s: simulated duration, s; n_frames: frames in the run (the last one is a timeout unless the
            run converged there).
        score_interaction: also compute the recorded L̂ error against the exact L (ground truth, for the record).
    """

    def __init__(self, exp: Experiment, duration_s: float, n_frames: int, *, score_interaction: bool = False) -> None:
        scene = exp.scene
        self.exp = exp
        self.n_frames = n_frames
        self.image_dt = 1.0 / scene.rates.image_hz
        self.convergence = ConvergenceTest(scene.convergence.tolerance, scene.convergence.frames)
        self.timeout = Stop("timeout", f"not converged within {duration_s:g} s")
        self.score_interaction = score_interaction and exp.scores_interaction
        self.drift_estimator = FeatureDriftEstimator() if scene.servo.motion_compensation else None
        self.uses_probe_twist = exp.model.uses_probe_twist or self.drift_estimator is not None
        tau = scene.servo.feature_filter.time_constant_s
        self.feature_filter = FeatureFilter(tau, self.image_dt, exp.feature_set.angles) if tau > 0 else None
        self.measured_error_norm = float("nan")
        self.true_section = None
        self.wMo_static = scene.organ.pose_at(0.0)
        self.wMs_previous: np.ndarray | None = None  # the commanded frame's pose at the last frame (`control_pose`)
        self.sMw_previous: np.ndarray | None = None  # its inverse, when the last frame computed it (the true probe)
        self.wMs_estimate_previous: np.ndarray | None = None
        self.s_previous = self.L_previous = None

    def run(self, k: int) -> tuple[FrameRecord, Stop | None]:
        """Frame k: the record (twist zero when it stops) and the stop, if the run ends here."""
        exp, world = self.exp, self.exp.world
        t = k * self.image_dt
        wMs, wMe = probe_and_flange_poses(world)  # one mj_kinematics for both
        organ = exp.scene.organ
        wMo = organ.pose_at(world.data.time) if organ.motion is not None else self.wMo_static
        sMw = inverse(wMs)
        wMs_moved = wMs if world.measures_true_probe else control_pose(world)  # the frame the twist is commanded for
        v_measured = (measured_twist(self.wMs_previous, wMs_moved, self.image_dt, sMw_prev=self.sMw_previous)
                      if k > 0 else np.zeros(6))
        self.wMs_previous, self.sMw_previous = wMs_moved, sMw if world.measures_true_probe else None
        v_robot = None  # the robot's own measure of the probe's motion: only for a model or a drift term that use it
        if self.uses_probe_twist:
            wMs_estimate = exp.estimated_probe_pose(wMe)
            v_robot = (measured_twist(self.wMs_estimate_previous, wMs_estimate, self.image_dt) if k > 0
                       else np.zeros(6))
            self.wMs_estimate_previous = wMs_estimate
        obs = stop = None
        try:
            obs = self._observe(k, t, sMw @ wMo)
            out = self._servo(k, t, obs, v_robot, wMe)
        except _StopFrame as frame_stop:
            stop, out = frame_stop.stop, (frame_stop.servoed or self._nothing_seen())._replace(twist=np.zeros(6))
        seen = obs.contour if obs is not None and all_finite(obs.contour) else None
        record = FrameRecord(
            index=k, t=t, wMs=wMs, wMo=wMo, q=joint_positions(world), contour=seen, s=out.s, error=out.error,
            error_norm=out.error_norm, twist=out.twist.copy(), measured_twist=v_measured, condition=out.condition,
            image=None if obs is None else obs.image, interaction_error=out.interaction_error,
            loop_event=None if obs is None or k == 0 or obs.loop_event is TrackEvent.NONE else obs.loop_event.name,
        )
        return record, stop

    def _nothing_seen(self) -> _Servoed:
        """The frame's outputs when it stops before its features: NaN features and error, no twist."""
        nan = np.full(len(self.exp.s_star), np.nan)
        return _Servoed(nan, nan, float("nan"), _NO_TWIST, float("nan"), float("nan"))

    @property
    def convergence_time_s(self) -> float | None:
        """Simulated time at which the final streak below tolerance began (None unless converged)."""
        return self.convergence.streak_start

    def _observe(self, k: int, t: float, sMo: np.ndarray) -> Observation:
        try:
            obs = self.exp.imaging.observe(sMo)
        except TargetLost as err:
            try:
                self.true_section = section(self.exp.mesh, sMo)  # ground truth, for `final_errors` only
            except SectionError:  # a non-manifold cut: nothing to score; the stop stays the target lost
                self.true_section = None
            raise _StopFrame("target_lost", f"target lost at frame {k} (t = {t:.2f} s): {err}") from None
        self.true_section = obs.true_section  # ground truth, for `final_errors` only
        return obs

    def _servo(self, k: int, t: float, obs: Observation, v_measured: np.ndarray | None, wMe: np.ndarray) -> _Servoed:
        """Features, error and, unless the run stops at this frame, L̂ and the twist; v_measured: the robot's measure
        of the probe's twist (6,) since the last image, None when neither the model nor a drift term reads it."""
        exp, fs = self.exp, self.exp.feature_set
        try:
            M = polygon_moments(obs.contour, fs.moment_order)
            s_measured = fs.features(M)
        except NumericalFault as err:  # NaN/inf or degenerate contour: never let it reach the servo
            raise _StopFrame("error", f"unusable contour at frame {k} (t = {t:.2f} s): {err}") from None
        jumped = k > 0 and obs.loop_event in LOOP_DISCONTINUITIES
        s = self._filtered(s_measured, jumped)
        e = fs.error(s, exp.s_star)
        enorm = fs.error_norm(e)
        self.measured_error_norm = enorm if s is s_measured else fs.error_norm(fs.error(s_measured, exp.s_star))
        partial = _Servoed(s, e, enorm, _NO_TWIST, float("nan"), float("nan"))
        if jumped:
            self.convergence.reset()
        elif self.convergence.update(t, enorm):
            tol = self.convergence.tolerance
            raise _StopFrame("converged", f"converged at t = {self.convergence.streak_start:.2f} s "
                                          f"(error norm {enorm:.3g} < {tol:g})", partial)
        if k == self.n_frames - 1:
            raise _StopFrame(*self.timeout, partial)
        sMo_estimate = exp.estimator.sMo(wMe)  # wMe (4, 4): the flange pose of this frame's state
        if jumped:  # the features jumped with the loop: no twist this frame, nothing learnt from the pair
            self.s_previous = self.L_previous = None
            exp.model.interaction(obs, M, sMo_estimate, None, self.image_dt)
            return partial
        L_current = exp.model.interaction(obs, M, sMo_estimate, v_measured if k > 0 else None, self.image_dt)
        L_hat = exp.law.interaction(L_current, exp.L_star)
        command = self._twist(k, t, L_hat, s_measured, e, v_measured, partial)
        interaction_error = float("nan")
        if self.score_interaction:
            L_exact = exp.exact_interaction(obs)
            if L_exact is not None:
                interaction_error = relative_interaction_error(L_hat, L_exact, fs.scale)
        servoed = _Servoed(s, e, enorm, command.twist, command.condition, interaction_error)
        if not all_finite(command.twist):
            raise _StopFrame("error", f"non-finite twist at frame {k}", servoed)
        return servoed

    def _filtered(self, s_measured: np.ndarray, jumped: bool) -> np.ndarray:
        """The features (k,) the servo acts on: the measured ones through the scene's feature filter (restarted
        when the followed loop jumped), or `s_measured` itself without one."""
        if self.feature_filter is None:
            return s_measured
        if jumped:
            self.feature_filter.reset()
        return self.feature_filter.update(s_measured)

    def final_errors(self) -> dict:
        """Summary keys on the last frame's error, beside ``error_norm_final`` (the error the servo acted on and
        the convergence test read: the filtered one with ``servo.feature_filter``):

        - ``error_norm_final_measured``: the error norm of the features as measured, unfiltered, on the same image as
          ``error_norm_final`` (the last with features);
        - ``error_norm_final_true``: ground truth, for the record only: the features of the true section at the
          final pose against those of the true section at the desired pose (in B-mode both differ from the
          measured ones by the segmentation's error; after a lost target, the mesh section at the final pose);
          None when the plane misses the organ.
        """
        exp, fs = self.exp, self.exp.feature_set
        true_norm = None
        desired = exp.desired.true_section
        if self.true_section is not None and desired is not None:
            try:
                s_true = fs.features(polygon_moments(self.true_section.contour, fs.moment_order))
                s_star_true = fs.features(polygon_moments(desired.contour, fs.moment_order))
                true_norm = float(fs.error_norm(fs.error(s_true, s_star_true)))
            except NumericalFault:  # a degenerate true section: nothing to score
                true_norm = None
        measured = self.measured_error_norm
        return {"error_norm_final_measured": float(measured) if np.isfinite(measured) else None,
                "error_norm_final_true": true_norm}

    def _twist(self, k: int, t: float, L_hat: np.ndarray, s: np.ndarray, e: np.ndarray,
               v_measured: np.ndarray, partial: _Servoed) -> ServoOutput:
        """The law's twist on the error e, with the drift of a moving organ and the model's excitation added. s: the
        measured features, unfiltered: the drift estimator differences them against L̂·v of the same images (it
        has its own low-pass); filtered features would lag L̂·v and show as drift."""
        exp = self.exp
        drift = None
        if self.drift_estimator is not None and self.L_previous is not None:
            ds_dt = exp.feature_set.error(s, self.s_previous) / self.image_dt  # angles defined modulo π
            drift = self.drift_estimator.update(ds_dt, self.L_previous, v_measured)
        self.s_previous, self.L_previous = s, L_hat
        try:
            out = exp.law.twist(L_hat, e, exp.feature_set.scale, drift)
        except (NumericalFault, np.linalg.LinAlgError) as err:
            raise _StopFrame("error", f"servo fault at frame {k}: {err}", partial) from None
        excitation = exp.model.excitation(t)
        if excitation is not None:
            twist, _ = saturate(out.twist + excitation, exp.law.max_linear_speed, exp.law.max_angular_speed)
            out = out._replace(twist=twist)
        return out
