"""Where the closed loop's time goes: the median time of every stage and the loop's real-time factor.

Stages (median over repeats of the mean of many calls, µs), on the default scene
`scenes/ellipsoid_exact.yaml` at its initial joint angles (the section at the desired pose of each
organ's shipped scene): mesh section per organ, polygon moments, features, the paper and boundary L̂,
the control law (eq 28), the pose estimate (eq 27, with the flange FK), one IK step, one physics step
(mj_step), one safety check, twist_exp of the held twist, a B-mode image (180 × 210, `scenes/egg_bmode.yaml`)
and its contour extraction, and one recorded frame (Recorder.log_frame into a temporary .rrd, replaying
the frames of a real run so that the probe path grows as it does in a run); plus the loop's own glue
per image frame and per control tick.

Whole loop: `run_loop` on the default scene for 10 simulated seconds (convergence tolerance 1e-9 so
it never stops early), recording off and on (a Recorder writing to a temporary directory), at the
scene's rates (25 Hz images, 250 Hz IK, 2 ms physics) and at control_hz 125; several repeats,
interleaved, median. "Where the time goes" then puts, per simulated second, the cost predicted from
the isolated stage medians (calls per simulated second × median) next to the cost measured inside
the loop: one more run per configuration with every stage wrapped by a timer in place (usvs.sim.loop's
module-level names, the experiment's IK, imaging, interaction and estimator, the recorder), which also
counts the calls; what the timers do not cover is the loop's own overhead.

OpenCV runs single-threaded (`cv2.setNumThreads(1)`). The machine is shared: compare ratios from one
run, not absolute times across runs.

    python benchmarks/speed.py [--repeats 5] [--loop-repeats 9] [--duration 10]

Prints the tables and writes benchmarks/results/speed.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import cv2
import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time, print_table, write_results  # noqa: E402

import usvs.sim.loop  # noqa: E402
import usvs.sim.robot  # noqa: E402
from usvs.geometry import inverse, twist_exp  # noqa: E402
from usvs.imaging.bmode import render_bmode  # noqa: E402
from usvs.imaging.section import section  # noqa: E402
from usvs.imaging.segment import ContourTracker  # noqa: E402
from usvs.imaging.sensors import nearest_segment_normals  # noqa: E402
from usvs.output.record import Recorder  # noqa: E402
from usvs.scene import REPO_ROOT, load_scene  # noqa: E402
from usvs.sim.experiment import Experiment, build_experiment, organ_mesh  # noqa: E402
from usvs.sim.loop import _rate_limited, run_loop  # noqa: E402
from usvs.sim.monitor import SafetyMonitor  # noqa: E402
from usvs.sim.robot import measured_twist, send_joint_targets  # noqa: E402
from usvs.sim.trace import FrameRecord  # noqa: E402
from usvs.sim.world import flange_pose, joint_positions, probe_pose  # noqa: E402
from usvs.vision.features import error_norm, feature_error, features  # noqa: E402
from usvs.vision.interaction import boundary_interaction  # noqa: E402
from usvs.vision.moments import polygon_moments  # noqa: E402
from usvs.vision.servo import combine_interaction, control_twist  # noqa: E402

DEFAULT_SCENE = REPO_ROOT / "scenes" / "ellipsoid_exact.yaml"
EGG_SCENE = REPO_ROOT / "scenes" / "egg_bmode.yaml"
HEART_SCENE = REPO_ROOT / "scenes" / "heart_bmode.yaml"
SLOW_CONTROL_HZ = 125.0


def _experiment(path: Path, overrides: dict | None = None) -> Experiment:
    return build_experiment(load_scene(path, overrides), path)


def _recorder(exp: Experiment, out: Path, bmode_size: tuple[int, int, float] | None = None) -> Recorder:
    """A headless recorder as `usvs.run` makes it (geometric field of view unless bmode_size)."""
    scene = exp.scene
    width = bmode_size[1] * bmode_size[2] if bmode_size else scene.probe.image_width_m
    depth = bmode_size[0] * bmode_size[2] if bmode_size else scene.probe.image_depth_m
    return Recorder(out, model=exp.world.model, organ_mesh=exp.mesh, image_width_m=width, image_depth_m=depth,
                    contour_star=exp.desired.contour, s_star=exp.s_star, scene_name=scene.name,
                    bmode_image_size=bmode_size, wMs_star=scene.organ.pose_at(0.0) @ exp.oMs_star)


def _replay_time(exp: Experiment, frames: list[FrameRecord], tmp: Path, repeats: int,
                 bmode_size: tuple[int, int, float] | None = None) -> tuple[dict, dict, dict]:
    """Per-frame log_frame time (µs, mean over the frames of one replay), recorder construction and
    close (µs), each as median/min/max over `repeats` fresh recorders."""
    data = exp.world.data
    per_frame, build, close = [], [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        rec = _recorder(exp, tmp / f"replay_{len(frames)}_{r}_{bmode_size is not None}.rrd", bmode_size)
        t1 = time.perf_counter()
        for f in frames:
            rec.log_frame(f, data)
        t2 = time.perf_counter()
        rec.close()
        t3 = time.perf_counter()
        build.append((t1 - t0) * 1e6)
        per_frame.append((t2 - t1) / len(frames) * 1e6)
        close.append((t3 - t2) * 1e6)

    def stats(values: list[float], number: int) -> dict:
        return {"median_us": float(np.median(values)), "min_us": float(min(values)), "max_us": float(max(values)),
                "repeats": repeats, "number": number}

    return stats(per_frame, len(frames)), stats(build, 1), stats(close, 1)


def stage_timings(frames: list[FrameRecord], tmp: Path, repeats: int) -> tuple[dict[str, dict], dict]:
    """Median stage times (µs) and facts about the inputs (contour sizes, twist)."""
    exp = _experiment(DEFAULT_SCENE)
    scene, world = exp.scene, exp.world
    rates = scene.rates
    control_dt = 1.0 / rates.control_hz
    wMo = scene.organ.pose_at(0.0)
    wMs = probe_pose(world)
    sMo = inverse(wMs) @ wMo
    obs = exp.imaging.observe(sMo)
    M = polygon_moments(obs.contour)
    s = features(M)
    e = feature_error(s, exp.s_star)
    sMo_hat = exp.estimator.sMo(flange_pose(world))
    L_hat = exp.interaction(obs, sMo_hat, M)
    twist = control_twist(L_hat, e, exp.law).twist
    q = exp.q_initial.copy()
    wMs_target = exp.ik.forward(q) @ twist_exp(twist * control_dt)
    send_joint_targets(world, q)
    monitor = SafetyMonitor(world, scene.servo.max_linear_speed_m_s, scene.servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    frame = frames[len(frames) // 2]

    egg = _experiment(EGG_SCENE)
    egg_sMo = inverse(egg.oMs_star)
    egg_cut = section(egg.mesh, egg_sMo)
    params, field = egg.imaging.params, egg.imaging.field
    rng = np.random.default_rng(0)
    image = render_bmode(egg_cut, egg_sMo, params, field, rng)
    tracker = ContourTracker(params)
    tracker.extract(image)  # tracking state: the previous contour seeds the region and is checked against
    heart_scene = load_scene(HEART_SCENE)
    heart = organ_mesh(heart_scene)
    heart_sMo = inverse(heart_scene.desired.pose.matrix())
    ell_sMo_star = inverse(exp.oMs_star)

    # Loop glue, as in run_loop (usvs/loop.py), per image frame and per control tick.
    wMs_prev = wMs.copy()
    ramp_s = 0.2  # loop.RAMP_TIME_S at the time of writing; only the cost of the limiter matters here
    max_dv = scene.servo.max_linear_speed_m_s * control_dt / ramp_s
    max_dw = scene.servo.max_angular_speed_rad_s * control_dt / ramp_s
    held = 0.9 * twist

    def frame_glue() -> None:  # as in the instrumented run, without the organ pose (scene.organ.pose_at)
        wMs_now = probe_pose(world)
        sMo_now = inverse(wMs_now) @ wMo
        measured_twist(wMs_prev, wMs_now, 1.0 / rates.image_hz)
        err = feature_error(s, exp.s_star)
        error_norm(err)
        combine_interaction(L_hat, exp.L_star, scene.servo.estimate_at)
        FrameRecord(0, 0.0, wMs_now, sMo_now, joint_positions(world), obs.contour, s, err, 0.0, twist.copy(),
                    twist, 1.0, None)

    def tick_glue() -> None:  # the two calls the instrumented run times; the rest is "loop overhead" there
        _rate_limited(held, twist, max_dv, max_dw)
        send_joint_targets(world, q, (q - q) / control_dt)

    sections = {
        f"section: ellipsoid ({len(exp.mesh.faces)} faces)": lambda: section(exp.mesh, ell_sMo_star),
        f"section: egg ({len(egg.mesh.faces)} faces)": lambda: section(egg.mesh, egg_sMo),
        f"section: heart ({len(heart.faces)} faces)": lambda: section(heart, heart_sMo),
    }
    rows = {name: median_time(fn, repeats=repeats, number=300) for name, fn in sections.items()}
    rows |= {
        "geometric observe (section + FOV)": median_time(lambda: exp.imaging.observe(sMo), repeats=repeats, number=300),
        "polygon moments (order 4)": median_time(lambda: polygon_moments(obs.contour), repeats=repeats, number=500),
        "features": median_time(lambda: features(M), repeats=repeats, number=2000),
        "paper L̂ (eqs 7, 20-23)": median_time(lambda: exp.interaction(obs, sMo_hat, M), repeats=repeats,
                                              number=500),
        "boundary L̂": median_time(lambda: boundary_interaction(obs.contour, obs.normals), repeats=repeats,
                                   number=500),
        "control law (eq 28)": median_time(lambda: control_twist(L_hat, e, exp.law), repeats=repeats, number=1000),
        "pose estimate (FK + eq 27)": median_time(lambda: exp.estimator.sMo(flange_pose(world)), repeats=repeats,
                                                  number=2000),
        "frame glue (loop.py, per image)": median_time(frame_glue, repeats=repeats, number=1000),
        "IK step (ProbeIK.step)": median_time(lambda: exp.ik.step(q, wMs_target, control_dt), repeats=repeats,
                                              number=1000),
        "twist_exp (held twist)": median_time(lambda: twist_exp(twist * control_dt), repeats=repeats, number=2000),
        "tick glue (loop.py, per IK tick)": median_time(tick_glue, repeats=repeats, number=2000),
        "physics step (mj_step)": median_time(lambda: mujoco.mj_step(world.model, world.data), repeats=repeats,
                                              number=2000),
        "safety check (SafetyMonitor.check)": median_time(monitor.check, repeats=repeats, number=2000),
        f"B-mode image {params.width_px}×{params.depth_px}": median_time(
            lambda: render_bmode(egg_cut, egg_sMo, params, field, rng), repeats=repeats, number=10),
        "B-mode contour extraction": median_time(lambda: tracker.extract(image), repeats=repeats, number=20),
    }
    bmode_contour = tracker.extract(image)
    rows["B-mode nearest-segment normals"] = median_time(lambda: nearest_segment_normals(bmode_contour, egg_cut),
                                                         repeats=repeats, number=100)
    egg.imaging.observe(egg_sMo)  # the tracker's previous contour
    rows["B-mode observe (section+image+contour)"] = median_time(lambda: egg.imaging.observe(egg_sMo),
                                                                repeats=repeats, number=10)
    log_geo, build_geo, close_geo = _replay_time(exp, frames, tmp, repeats)
    with_image = [dataclasses.replace(f, image=image) for f in frames[:50]]
    log_img, _, _ = _replay_time(exp, with_image, tmp, repeats, (params.depth_px, params.width_px, params.pixel_size_m))
    rows["record one frame (geometric)"] = log_geo
    rows["record one frame (with B-mode image)"] = log_img
    rows["recorder construction (once)"] = build_geo
    rows["recorder close (once, 10 s run)"] = close_geo
    facts = {
        "ellipsoid_contour_points_initial": len(obs.contour),
        "ellipsoid_contour_points_desired": len(section(exp.mesh, ell_sMo_star).contour),
        "egg_section_points": len(egg_cut.contour),
        "heart_section_points": len(section(heart, heart_sMo).contour),
        "bmode_contour_points": len(bmode_contour),
        "timer_wrapper_overhead_us": _wrapper_overhead_us(repeats),
        "twist_first_frame": twist.tolist(),
        "replayed_frames": len(frames),
        "frame_record_t_mid": frame.t,
    }
    return rows, facts


class _Timers:
    """Call counts and total wall time (s) of wrapped callables, by name."""

    def __init__(self) -> None:
        self.calls: dict[str, int] = {}
        self.seconds: dict[str, float] = {}

    def wrap(self, name: str, fn):
        calls, seconds, clock = self.calls, self.seconds, time.perf_counter
        calls.setdefault(name, 0)
        seconds.setdefault(name, 0.0)

        def timed(*args, **kwargs):
            t0 = clock()
            out = fn(*args, **kwargs)
            seconds[name] += clock() - t0
            calls[name] += 1
            return out

        return timed


def _wrapper_overhead_us(repeats: int) -> float:
    """Extra time per call (µs) that a `_Timers` wrapper adds to a no-op."""
    def noop() -> None:
        return None

    wrapped = _Timers().wrap("noop", noop)
    return (median_time(wrapped, repeats=repeats, number=20000)["median_us"]
            - median_time(noop, repeats=repeats, number=20000)["median_us"])


class _MujocoShim:
    """Stands in for the `mujoco` module inside usvs.sim.robot: mj_step timed, everything else forwarded."""

    def __init__(self, mj_step) -> None:
        self.mj_step = mj_step

    def __getattr__(self, name: str):
        return getattr(mujoco, name)


#: Functions that usvs.sim.loop calls by its own module-level names, timed in the instrumented run.
_LOOP_NAMES = ("polygon_moments", "control_twist", "combine_interaction", "_rate_limited", "probe_pose",
               "flange_pose", "measured_twist", "joint_positions", "inverse", "FrameRecord")
#: The same for usvs.sim.robot, whose TwistTracker drives the arm between images.
_ROBOT_NAMES = ("send_joint_targets", "twist_exp")


def instrumented_run(overrides: dict, record: bool, tmp: Path) -> tuple[list[FrameRecord], _Timers, float]:
    """One run with every stage wrapped by a timer, in place (the wrappers add ~0.3 µs per call):
    the stages' in-loop cost and call counts, to compare with their isolated medians. Returns the
    frames, the timers and the run's wall time (s)."""
    timers = _Timers()
    exp = _experiment(DEFAULT_SCENE, overrides)
    loop = usvs.sim.loop
    saved = {name: getattr(loop, name) for name in (*_LOOP_NAMES, "SafetyMonitor") if hasattr(loop, name)}
    saved_robot = {name: getattr(usvs.sim.robot, name) for name in (*_ROBOT_NAMES, "mujoco")}

    class TimedMonitor(saved["SafetyMonitor"]):
        def __post_init__(self) -> None:
            super().__post_init__()
            self.check = timers.wrap("safety check", super().check)

    recorder = _recorder(exp, tmp / f"instrumented_{len(list(tmp.iterdir()))}.rrd") if record else None
    if recorder is not None:
        recorder.log_frame = timers.wrap("record frame", recorder.log_frame)
    exp.ik.step = timers.wrap("ik.step", exp.ik.step)
    exp.imaging.observe = timers.wrap("imaging.observe", exp.imaging.observe)
    exp.interaction = timers.wrap("interaction", exp.interaction)
    exp.estimator.sMo = timers.wrap("estimator.sMo", exp.estimator.sMo)
    exp.features = timers.wrap("features", exp.features)
    exp.feature_error = timers.wrap("feature_error", exp.feature_error)
    exp.error_norm = timers.wrap("error_norm", exp.error_norm)
    for name in _LOOP_NAMES:
        if name in saved:
            setattr(usvs.sim.loop, name, timers.wrap(name, saved[name]))
    for name in _ROBOT_NAMES:
        setattr(usvs.sim.robot, name, timers.wrap(name, saved_robot[name]))
    usvs.sim.robot.mujoco = _MujocoShim(timers.wrap("mj_step", mujoco.mj_step))
    usvs.sim.loop.SafetyMonitor = TimedMonitor
    try:
        result = run_loop(exp, recorder=recorder)
    finally:
        for name, value in saved.items():
            setattr(usvs.sim.loop, name, value)
        for name, value in saved_robot.items():
            setattr(usvs.sim.robot, name, value)
        if recorder is not None:
            recorder.close()
    return result.frames, timers, result.wall_time_s


#: Budget items → the names timed in the instrumented run that make them up.
_IN_LOOP = {
    "geometric observe (section + FOV)": ("imaging.observe",),
    "polygon moments (order 4)": ("polygon_moments",),
    "features": ("features",),
    "paper L̂ (eqs 7, 20-23)": ("interaction",),
    "control law (eq 28)": ("control_twist",),
    "pose estimate (FK + eq 27)": ("flange_pose", "estimator.sMo"),
    "frame glue (loop.py, per image)": ("probe_pose", "inverse", "measured_twist", "feature_error", "error_norm",
                                        "combine_interaction", "joint_positions", "FrameRecord"),
    "IK step (ProbeIK.step)": ("ik.step",),
    "tick glue (loop.py, per IK tick)": ("_rate_limited", "send_joint_targets"),
    "twist_exp (held twist)": ("twist_exp",),
    "physics step (mj_step)": ("mj_step",),
    "safety check (SafetyMonitor.check)": ("safety check",),
    "record one frame (geometric)": ("record frame",),
}


def loop_configs(duration: float) -> dict[str, tuple[dict, bool]]:
    """Loop configurations: name → (scene overrides, recording on)."""
    base = {"duration_s": duration, "convergence.tolerance": 1e-9}
    slow = base | {"rates.control_hz": SLOW_CONTROL_HZ}
    return {
        "250 Hz IK, no recording": (base, False),
        "250 Hz IK, recording": (base, True),
        f"{SLOW_CONTROL_HZ:g} Hz IK, no recording": (slow, False),
        f"{SLOW_CONTROL_HZ:g} Hz IK, recording": (slow, True),
    }


def loop_timings(configs: dict[str, tuple[dict, bool]], repeats: int, tmp: Path) -> dict[str, dict]:
    """Median loop wall time and real-time factor per configuration (runs interleaved)."""
    runs: dict[str, list[tuple[float, float, float, str]]] = {name: [] for name in configs}
    for r in range(repeats):
        for k, (name, (overrides, record)) in enumerate(configs.items()):
            exp = _experiment(DEFAULT_SCENE, overrides)
            recorder = _recorder(exp, tmp / f"loop_{r}_{k}.rrd") if record else None
            result = run_loop(exp, recorder=recorder)
            t0 = time.perf_counter()
            if recorder is not None:
                recorder.close()
            close_s = time.perf_counter() - t0
            runs[name].append((result.wall_time_s, close_s, result.frames[-1].t, result.status))
    out = {}
    for name, values in runs.items():
        wall = np.array([v[0] for v in values])
        close = np.array([v[1] for v in values])
        sim = values[0][2]
        overrides, record = configs[name]
        out[name] = {
            "sim_time_s": sim,
            "status": values[0][3],
            "control_hz": float(overrides.get("rates.control_hz", 250.0)),
            "recording": record,
            "wall_s_median": float(np.median(wall)),
            "wall_s_min": float(wall.min()),
            "wall_s_max": float(wall.max()),
            "close_s_median": float(np.median(close)),
            "realtime_factor": float(sim / np.median(wall)),
            "realtime_factor_best": float(sim / wall.min()),
            "realtime_factor_with_close": float(sim / np.median(wall + close)),
            "ms_per_sim_second": float(1e3 * np.median(wall) / sim),
            "repeats": repeats,
        }
    return out


def where_the_time_goes(rows: dict[str, dict], timers: _Timers, sim_s: float, instrumented_wall_s: float,
                        loop: dict, record: bool) -> dict:
    """Per budget item: calls per simulated second (counted in the instrumented run), the cost
    predicted from the isolated median, and the cost measured in the loop (µs per simulated second)."""
    items = {}
    for name, parts in _IN_LOOP.items():
        if name == "record one frame (geometric)" and not record:
            continue
        calls = timers.calls.get(parts[0], 0) / sim_s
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


def print_budget(title: str, b: dict) -> None:
    instrumented = b["instrumented_run_us_per_sim_s"]

    def row(name: str, calls: str, isolated: float | None, in_loop: float | None) -> None:
        iso = f"{isolated / 1e3:>10.2f}" if isolated is not None else f"{'':>10}"
        inl = f"{in_loop / 1e3:>9.2f}{100 * in_loop / instrumented:>8.1f}%" if in_loop is not None else ""
        print(f"  {name:<38}{calls:>8}{iso}{inl}")

    print(title)
    print(f"  {'item':<38}{'calls/s':>8}{'isolated':>10}{'in loop':>9}{'share':>9}   (ms per simulated s)")
    for name, v in sorted(b["items"].items(), key=lambda kv: -kv[1]["in_loop_us_per_sim_s"]):
        row(name, f"{v['calls_per_sim_s']:.0f}", v["isolated_us_per_sim_s"], v["in_loop_us_per_sim_s"])
    iso, inl = b["isolated_sum_us_per_sim_s"], b["in_loop_sum_us_per_sim_s"]
    row("sum of the stages", "", iso, inl)
    row("loop overhead (not in any stage)", "", None, instrumented - inl)
    row("instrumented run (timers on)", "", None, instrumented)
    best, median = b["measured_best_us_per_sim_s"], b["measured_median_us_per_sim_s"]
    print(f"  {'measured loop, no timers: best / median':<38}{'':>8}{best / 1e3:>10.2f}{median / 1e3:>9.2f}")
    print(f"  isolated medians predict {100 * iso / best:.0f}% of the best loop time ({100 * iso / median:.0f}% of "
          f"the median); in-loop stage times are {inl / iso:.2f}× their isolated medians")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="repeats of each stage timing")
    parser.add_argument("--loop-repeats", type=int, default=9, help="repeats of each whole-loop run")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per loop run")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    t_start = time.perf_counter()
    print("OpenCV threads: 1 (cv2.setNumThreads(1)). Shared machine: compare ratios within one run.\n")
    scene_name = load_scene(DEFAULT_SCENE).name
    configs = loop_configs(args.duration)
    with tempfile.TemporaryDirectory(prefix="usvs_speed_") as tmpdir:
        tmp = Path(tmpdir)
        instrumented = {name: instrumented_run(overrides, record, tmp)
                        for name, (overrides, record) in configs.items()}
        frames = instrumented["250 Hz IK, no recording"][0]
        rows, facts = stage_timings(frames, tmp, args.repeats)
        loop = loop_timings(configs, args.loop_repeats, tmp)

    print_table(rows, f"Stage medians, isolated (default scene {scene_name}; B-mode: egg_bmode)")
    print("  contour points: ellipsoid {ellipsoid_contour_points_initial} (initial) / "
          "{ellipsoid_contour_points_desired} (desired), egg {egg_section_points}, heart {heart_section_points}, "
          "B-mode extracted {bmode_contour_points}".format(**facts))
    print(f"  timer wrapper of the instrumented runs: +{facts['timer_wrapper_overhead_us']:.2f} µs per call")
    print()
    sim = frames[-1].t
    print(f"Whole loop, {sim:g} simulated s of {scene_name} (median of {args.loop_repeats}, interleaved):")
    print(f"  {'configuration':<28}{'wall s':>8}{'(min':>7}{'max)':>7}{'ms/sim s':>10}{'× real time':>13}"
          f"{'best':>8}{'incl. close':>13}")
    for name, r in loop.items():
        print(f"  {name:<28}{r['wall_s_median']:>8.3f}{r['wall_s_min']:>7.3f}{r['wall_s_max']:>7.3f}"
              f"{r['ms_per_sim_second']:>10.1f}{r['realtime_factor']:>12.1f}×{r['realtime_factor_best']:>7.1f}×"
              f"{r['realtime_factor_with_close']:>12.1f}×")
    print()

    budgets = {}
    for name, (run_frames, timers, wall_s) in instrumented.items():
        budgets[name] = where_the_time_goes(rows, timers, run_frames[-1].t, wall_s, loop[name], configs[name][1])
        print_budget(f"Where the time goes per simulated second: {name}", budgets[name])
        print()
    elapsed = time.perf_counter() - t_start
    print(f"benchmark wall time {elapsed:.0f} s")
    results = {"stages": rows, "facts": facts, "loop": loop, "where_the_time_goes": budgets,
               "opencv_threads": 1, "duration_s": args.duration, "loop_repeats": args.loop_repeats,
               "benchmark_wall_s": elapsed}
    print("wrote", write_results("speed", results))


if __name__ == "__main__":
    main()
