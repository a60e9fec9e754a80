"""The closed loop's wall time and real-time factor, and where its time goes.

Whole loop: `run_loop` on the default scene (convergence tolerance 1e-9 so it never stops early),
recording off and on (a Recorder writing to a temporary directory), at the scene's rates and at
`SLOW_CONTROL_HZ`; several repeats, interleaved, median. "Where the time goes" puts, per simulated second,
the cost predicted from the isolated stage medians (`usvs.analysis.stage_timing`: calls per simulated second
× median) next to the cost measured inside the loop (`usvs.analysis.instrument`). Times in s unless named
``_us`` (µs) or ``_ms``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from usvs.experiment import Experiment, build_experiment
from usvs.loop import run_loop
from usvs.output.record import Recorder
from usvs.resources import DEFAULT_ARM_PATH, SCENES_DIR
from usvs.scene import load_scene

DEFAULT_SCENE = SCENES_DIR / "ellipsoid_exact.yaml"
EGG_SCENE = SCENES_DIR / "egg_bmode.yaml"
HEART_SCENE = SCENES_DIR / "heart_bmode.yaml"
SLOW_CONTROL_HZ = 125.0


def experiment(path: Path, overrides: dict | None = None) -> Experiment:
    """The experiment of a scene file with dotted-key overrides."""
    return build_experiment(load_scene(path, overrides), path)


def recorder(exp: Experiment, out: Path, bmode_size: tuple[int, int, float] | None = None) -> Recorder:
    """A headless recorder as `usvs.run` makes it (geometric field of view unless bmode_size =
    (depth px, width px, pixel size m))."""
    scene = exp.scene
    width = bmode_size[1] * bmode_size[2] if bmode_size else scene.probe.image_width_m
    depth = bmode_size[0] * bmode_size[2] if bmode_size else scene.probe.image_depth_m
    return Recorder(out, model=exp.world.model, organ_mesh=exp.mesh, image_width_m=width, image_depth_m=depth,
                    contour_star=exp.desired.contour, s_star=exp.s_star, scene_name=scene.name,
                    bmode_image_size=bmode_size, wMs_star=scene.organ.pose_at(0.0) @ exp.oMs_star)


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
            exp = experiment(DEFAULT_SCENE, overrides)
            rec = recorder(exp, tmp / f"loop_{r}_{k}.rrd") if record else None
            result = run_loop(exp, recorder=rec)
            t0 = time.perf_counter()
            if rec is not None:
                rec.close()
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


def physics_floor(repeats: int = 5, steps: int = 2000) -> dict:
    """The physics floor: a bare Python loop of ``mj_step`` on the arm's own MJCF (``models/arm.xml``, its 2 ms
    timestep, nothing else in the model), in wall and CPU seconds per simulated second (best of `repeats`)."""
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_ARM_PATH))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    sim = steps * model.opt.timestep
    return {"wall_s_per_sim_s": min(wall) / sim, "cpu_s_per_sim_s": min(cpu) / sim, "steps": steps,
            "timestep_s": model.opt.timestep, "repeats": repeats}


def timed_run(path: Path, overrides: dict, tmp: Path | None = None) -> dict:
    """One `run_loop` of a scene (recording into `tmp` when given): wall and CPU seconds per simulated second. A
    recorded run's time includes the recorder's close, which sends the frames it still keeps."""
    exp = experiment(path, overrides)
    rec = recorder(exp, tmp / f"timed_{len(list(tmp.iterdir()))}.rrd") if tmp is not None else None
    c0 = time.process_time()
    result = run_loop(exp, recorder=rec)
    w0 = time.perf_counter()
    if rec is not None:
        rec.close()
    close_wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    sim = result.frames[-1].t
    return {"sim_time_s": sim, "status": result.status, "wall_s_per_sim_s": (result.wall_time_s + close_wall) / sim,
            "cpu_s_per_sim_s": cpu / sim}


def best_of(path: Path, overrides: dict, repeats: int, tmp: Path | None = None) -> dict:
    """`timed_run` repeated: the fastest run by CPU time (the machine is shared), with the median wall time."""
    runs = [timed_run(path, overrides, tmp) for _ in range(repeats)]
    best = min(runs, key=lambda r: r["cpu_s_per_sim_s"])
    return best | {"wall_s_per_sim_s_median": float(np.median([r["wall_s_per_sim_s"] for r in runs])),
                   "repeats": repeats}


def time_to_first_frame(tmp: Path, scene: str = "ellipsoid_exact") -> dict:
    """Seconds from the start of ``python -m usvs.run SCENE --no-record`` to its first frame (the summary's
    ``first_frame_s``: frame 0's servo step done, the loop's set-up included), the stages before it (startup,
    scene, imports, build; ``loop_setup_s`` the rest: the loop's set-up, its compiled kernels loaded, and frame 0
    itself), and the whole command's wall time, in a fresh process. The process may write bytecode
    (PYTHONDONTWRITEBYTECODE unset), as a user's installation does: without the cached bytecode every run
    compiles its modules again, some 0.4 s more."""
    out = tmp / f"first_frame_{len(list(tmp.iterdir()))}"
    env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "usvs.run", scene, "--no-record", "--quiet", "--duration", "0.04",
                    "--out", str(out)], check=True, capture_output=True, env=env)
    wall = time.perf_counter() - t0
    timings = json.loads((out / "summary.json").read_text())["timings"]
    stages = {k: timings.get(k) or 0.0 for k in ("startup_s", "scene_s", "imports_s", "build_s")}
    first = timings["first_frame_s"]
    return {"first_frame_s": first, **stages, "loop_setup_s": first - sum(stages.values()), "command_wall_s": wall}


_KERNEL_PROBE = """
import json, time
import numpy as np
import usvs.sim.robot, usvs.sim.monitor
t0 = time.process_time()
import numba
t1 = time.process_time()
from usvs.sim import compiled
compiled.load_all()
print(json.dumps({"numba_import_s": t1 - t0, "kernels_s": time.process_time() - t1}))
"""


def compiled_kernels_one_off(tmp: Path) -> dict:
    """CPU seconds a process pays once for the compiled tick (`usvs.sim.compiled`), in fresh processes: importing
    numba and loading every kernel from numba's cache (warm: the cache next to the sources, as every run after the
    first), and compiling them (cold: an empty ``NUMBA_CACHE_DIR``, as the first run after an install or a change of
    the kernels' source)."""
    out = {}
    for name, env in (("warm", {}), ("cold", {"NUMBA_CACHE_DIR": str(tmp / f"numba_cold_{time.time_ns()}")})):
        proc = subprocess.run([sys.executable, "-c", _KERNEL_PROBE], check=True, capture_output=True, text=True,
                              env=os.environ | env)
        out[name] = json.loads(proc.stdout.splitlines()[-1])
    return out


#: The runs of the floor-ratio table: name → (scene, overrides, recording on).
RATIO_RUNS: dict[str, tuple[Path, dict, bool]] = {
    "default loop, no recording": (DEFAULT_SCENE, {}, False),
    "default loop, recording": (DEFAULT_SCENE, {}, True),
    "egg_bmode, no recording": (EGG_SCENE, {}, False),
    "heart_bmode, no recording": (HEART_SCENE, {}, False),
}


def floor_ratios(tmp: Path, duration: float, bmode_duration: float, repeats: int) -> dict:
    """Each run of `RATIO_RUNS` (convergence tolerance 1e-9, so none stops early; B-mode runs `bmode_duration`
    simulated s) as CPU and wall seconds per simulated second, its ratio to the `physics_floor` measured just
    before it (CPU over CPU), and its real-time factor; plus the `time_to_first_frame`."""
    out: dict = {"physics_floor": physics_floor()}
    floor = out["physics_floor"]["cpu_s_per_sim_s"]
    for name, (path, overrides, record) in RATIO_RUNS.items():
        sim = duration if path == DEFAULT_SCENE else bmode_duration
        run = best_of(path, overrides | {"duration_s": sim, "convergence.tolerance": 1e-9}, repeats,
                      tmp if record else None)
        out[name] = run | {"floor_ratio": run["cpu_s_per_sim_s"] / floor,
                           "realtime_factor": 1.0 / run["wall_s_per_sim_s_median"],
                           "realtime_factor_cpu": 1.0 / run["cpu_s_per_sim_s"]}
    out["time to first frame"] = time_to_first_frame(tmp)
    out["compiled kernels one-off"] = compiled_kernels_one_off(tmp)
    return out
