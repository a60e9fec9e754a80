"""The closed loop's wall time and real-time factor, and where its time goes.

Whole loop: `run_loop` on the default scene (convergence tolerance 1e-9 so it never stops early),
recording off and on (a Recorder writing to a temporary directory), at the scene's rates and at
`SLOW_CONTROL_HZ`; several repeats, interleaved, median. "Where the time goes" puts, per simulated second,
the cost predicted from the isolated stage medians (`usvs.analysis.stage_timing`: calls per simulated second
× median) next to the cost measured inside the loop (`usvs.analysis.instrument`). Times in s unless named
``_us`` (µs) or ``_ms``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from usvs.experiment import Experiment, build_experiment
from usvs.loop import run_loop
from usvs.output.record import Recorder
from usvs.resources import SCENES_DIR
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
