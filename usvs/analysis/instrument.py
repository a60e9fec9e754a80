"""One closed-loop run with every stage wrapped by a timer, in place: the stages' in-loop cost and call
counts, to compare with their isolated medians (`usvs.analysis.stage_timing`).

This is the one place that reaches into the loop's internals: it replaces, for the duration of one run,
the module-level names that `usvs.sim.step`, `usvs.sim.driver` and `usvs.sim.robot` call (`PATCHED_NAMES`,
``mujoco.mj_step``), the loop's ``SafetyMonitor``, and the experiment's IK, imaging, interaction model,
estimator, feature-set and control-law methods; names a module does not have are skipped. Times in s
unless named ``_us`` (µs).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import mujoco

import usvs.sim.driver
import usvs.sim.loop
import usvs.sim.robot
import usvs.sim.step
from usvs.analysis.loop_timing import DEFAULT_SCENE, experiment, recorder
from usvs.analysis.timing import median_time
from usvs.experiment import Experiment
from usvs.loop import run_loop
from usvs.sim.trace import FrameRecord


class Timers:
    """Call counts and total wall time (s) of wrapped callables, by name."""

    def __init__(self) -> None:
        self.calls: dict[str, int] = {}
        self.seconds: dict[str, float] = {}

    def wrap(self, name: str, fn: Callable) -> Callable:
        """`fn` with its calls counted and timed under `name`."""
        calls, seconds, clock = self.calls, self.seconds, time.perf_counter
        calls.setdefault(name, 0)
        seconds.setdefault(name, 0.0)

        def timed(*args: object, **kwargs: object) -> object:
            t0 = clock()
            out = fn(*args, **kwargs)
            seconds[name] += clock() - t0
            calls[name] += 1
            return out

        return timed


def wrapper_overhead_us(repeats: int) -> float:
    """Extra time per call (µs) that a `Timers` wrapper adds to a no-op."""
    def noop() -> None:
        return None

    wrapped = Timers().wrap("noop", noop)
    return (median_time(wrapped, repeats=repeats, number=20000)["median_us"]
            - median_time(noop, repeats=repeats, number=20000)["median_us"])


class MujocoShim:
    """Stands in for the `mujoco` module inside usvs.sim.robot: mj_step (and its halves) timed, everything
    else forwarded."""

    def __init__(self, mj_step: Callable, mj_step1: Callable, mj_step2: Callable) -> None:
        self.mj_step, self.mj_step1, self.mj_step2 = mj_step, mj_step1, mj_step2

    def __getattr__(self, name: str) -> object:
        return getattr(mujoco, name)


#: Module-level names the loop's parts call, by module (and two methods, by class), timed in the instrumented
#: run: the per-frame step, the arm driver and its singularity guard, the twist tracker (whose ``mujoco`` is
#: replaced by `MujocoShim`) and its target cap.
PATCHED_NAMES: dict[ModuleType | type, tuple[str, ...]] = {
    usvs.sim.step: ("polygon_moments", "probe_pose", "flange_pose", "probe_and_flange_poses", "measured_twist",
                    "joint_positions", "inverse", "FrameRecord"),
    usvs.sim.driver: ("rate_limited",),
    usvs.sim.driver.ArmDriver: ("singularity_scale",),
    usvs.sim.robot: ("send_joint_targets", "twist_exp"),
    usvs.sim.robot.TwistTracker: ("_capped",),
}


def _wrap_experiment(exp: Experiment, timers: Timers) -> None:
    """Time the experiment's own parts, on this experiment only: IK, imaging, L̂ model, pose estimate,
    features and their error, and the control law."""
    fs, law = exp.feature_set, exp.law
    exp.ik.step = timers.wrap("ik.step", exp.ik.step)
    exp.ik.fused_step = timers.wrap("ik.fused_step", exp.ik.fused_step)
    exp.imaging.observe = timers.wrap("imaging.observe", exp.imaging.observe)
    exp.model.interaction = timers.wrap("interaction", exp.model.interaction)
    exp.estimator.sMo = timers.wrap("estimator.sMo", exp.estimator.sMo)
    fs.features = timers.wrap("features", fs.features)
    fs.error = timers.wrap("feature_error", fs.error)
    fs.error_norm = timers.wrap("error_norm", fs.error_norm)
    law.twist = timers.wrap("law.twist", law.twist)
    law.interaction = timers.wrap("law.interaction", law.interaction)


@contextlib.contextmanager
def _patched(timers: Timers) -> Iterator[None]:
    """Replace the `PATCHED_NAMES` (names a module lacks are skipped), ``mujoco`` in the tracker and the
    loop's `SafetyMonitor` by timed versions; restore them on exit."""
    timed = {(m, n): getattr(m, n) for m, names in PATCHED_NAMES.items() for n in names if hasattr(m, n)}
    saved = {**timed, (usvs.sim.robot, "mujoco"): usvs.sim.robot.mujoco,
             (usvs.sim.loop, "SafetyMonitor"): usvs.sim.loop.SafetyMonitor}

    class TimedMonitor(usvs.sim.loop.SafetyMonitor):
        def __post_init__(self) -> None:
            super().__post_init__()
            self.check = timers.wrap("safety check", super().check)
            self.check_computed = timers.wrap("safety check (computed)", super().check_computed)

    for (module, name), value in timed.items():
        setattr(module, name, timers.wrap(name, value))
    usvs.sim.robot.mujoco = MujocoShim(timers.wrap("mj_step", mujoco.mj_step), timers.wrap("mj_step1", mujoco.mj_step1),
                                       timers.wrap("mj_step2", mujoco.mj_step2))
    usvs.sim.loop.SafetyMonitor = TimedMonitor
    try:
        yield
    finally:
        for (module, name), value in saved.items():
            setattr(module, name, value)


def instrumented_run(overrides: dict, record: bool, tmp: Path) -> tuple[list[FrameRecord], Timers, float]:
    """One run with every stage wrapped by a timer, in place (the wrappers add ~0.3 µs per call):
    the stages' in-loop cost and call counts, to compare with their isolated medians. Returns the
    frames, the timers and the run's wall time (s)."""
    timers = Timers()
    exp = experiment(DEFAULT_SCENE, overrides)
    _wrap_experiment(exp, timers)
    rec = recorder(exp, tmp / f"instrumented_{len(list(tmp.iterdir()))}.rrd") if record else None
    if rec is not None:
        rec.log_frame = timers.wrap("record frame", rec.log_frame)
    try:
        with _patched(timers):
            result = run_loop(exp, recorder=rec)
    finally:
        if rec is not None:
            rec.close()
    return result.frames, timers, result.wall_time_s


#: Budget items → the names timed in the instrumented run that make them up.
IN_LOOP = {
    "geometric observe (section + FOV)": ("imaging.observe",),
    "polygon moments (order 4)": ("polygon_moments",),
    "features": ("features",),
    "paper L̂ (eqs 7, 20-23)": ("interaction",),
    "control law (eq 28)": ("law.twist",),
    "pose estimate (FK + eq 27)": ("flange_pose", "estimator.sMo"),
    "frame glue (step.py, per image)": ("probe_pose", "probe_and_flange_poses", "inverse", "measured_twist",
                                        "feature_error", "error_norm",
                                        "law.interaction", "joint_positions", "FrameRecord"),
    "IK step (fused tick: ProbeIK.fused_step)": ("ik.step", "ik.fused_step"),
    "tick glue (driver.py, per IK tick)": ("rate_limited", "send_joint_targets", "singularity_scale", "_capped"),
    "twist_exp (held twist)": ("twist_exp",),
    "physics step (mj_step)": ("mj_step", "mj_step1", "mj_step2"),
    "safety check (SafetyMonitor.check)": ("safety check", "safety check (computed)"),
    "record one frame (geometric)": ("record frame",),
}


#: Budget items whose calls are the sum of several names' (a physics step is one mj_step or one mj_step2; a safety
#: check one check or one check_computed); the others count the most frequent of their names.
COUNTED_BY = {
    "physics step (mj_step)": ("mj_step", "mj_step2"),
    "safety check (SafetyMonitor.check)": ("safety check", "safety check (computed)"),
}


def where_the_time_goes(rows: dict[str, dict], timers: Timers, sim_s: float, instrumented_wall_s: float,
                        loop: dict, record: bool) -> dict:
    """Per budget item: calls per simulated second (counted in the instrumented run), the cost
    predicted from the isolated median, and the cost measured in the loop (µs per simulated second)."""
    items = {}
    for name, parts in IN_LOOP.items():
        if name == "record one frame (geometric)" and not record:
            continue
        counted = COUNTED_BY.get(name)
        calls = (sum(timers.calls.get(p, 0) for p in counted) if counted
                 else max(timers.calls.get(p, 0) for p in parts)) / sim_s
        items[name] = {
            "calls_per_sim_s": calls,
            "isolated_us_per_sim_s": calls * rows[name]["median_us"],
            "in_loop_us_per_sim_s": sum(timers.seconds.get(p, 0.0) for p in parts) / sim_s * 1e6,
        }
    instrumented = instrumented_wall_s / sim_s * 1e6
    for v in items.values():
        v["percent_of_instrumented_run"] = 100.0 * v["in_loop_us_per_sim_s"] / instrumented
    return {
        "items": items,
        "isolated_sum_us_per_sim_s": sum(v["isolated_us_per_sim_s"] for v in items.values()),
        "in_loop_sum_us_per_sim_s": sum(v["in_loop_us_per_sim_s"] for v in items.values()),
        "instrumented_run_us_per_sim_s": instrumented,
        "measured_median_us_per_sim_s": 1e6 * loop["wall_s_median"] / loop["sim_time_s"],
        "measured_best_us_per_sim_s": 1e6 * loop["wall_s_min"] / loop["sim_time_s"],
    }


