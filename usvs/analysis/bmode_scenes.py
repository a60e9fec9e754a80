"""The B-mode image chain at the shipped scenes' sizes: per-frame cost of the image and its contour, and the
closed loop's cost as a ratio to the physics floor measured in the same process.

- `image_chain`: for a scene file, its B-mode parameters (`usvs.scene.Scene.bmode_params`), its tissue
  (`usvs.imaging.bmode.tissue_speckle`) and the organ section at the desired pose moved by small random
  probe motions (≤ 0.5 mm, ≤ 1°, like consecutive frames); median per-frame process CPU time of the
  render (`render_bmode`) and of the extraction (`extract_contour`), in µs, and how often it was lost.
- `loop_ratio`: wall time per simulated second of `run_loop` on the scene (tolerance 1e-9: it never stops
  early) over the physics floor, a Python loop of `mujoco.mj_step` on the same world for the same simulated
  time (the performance issue's ratio).
"""

from __future__ import annotations

import time
from pathlib import Path

import mujoco
import numpy as np

from usvs.experiment import build_experiment
from usvs.geometry import inverse, twist_exp
from usvs.imaging.bmode import render_bmode, tissue_speckle
from usvs.imaging.organs import build_organ_mesh
from usvs.imaging.section import section
from usvs.imaging.segment import SegmentationLost, extract_contour
from usvs.scene import load_scene
from usvs.sim.loop import run_loop


def _frames(sMo_star: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    """n poses of the organ in {s}, a random walk of small probe motions from sMo_star."""
    rng = np.random.default_rng(seed)
    poses, sMo = [], sMo_star
    for _ in range(n):
        step = np.concatenate([rng.uniform(-5e-4, 5e-4, 3), np.radians(rng.uniform(-1.0, 1.0, 3))])
        sMo = inverse(twist_exp(step)) @ sMo
        poses.append(sMo)
    return poses


def image_chain(scene_file: Path, frames: int = 20, seed: int = 0, overrides: dict | None = None) -> dict:
    """Median CPU µs per frame of the render and the extraction, image size, scatterers, lost count, for the
    scene file with dotted-key overrides."""
    scene = load_scene(scene_file, overrides)
    params = scene.bmode_params()
    mesh = build_organ_mesh(scene.organ)
    field = tissue_speckle(params, scene.seed)
    rng = np.random.default_rng(seed)
    render_us, extract_us, lost = [], [], 0
    poses = _frames(inverse(scene.desired.pose.matrix()), frames + 1, seed)
    for k, sMo in enumerate(poses):
        cut = section(mesh, sMo)
        t0 = time.process_time()
        image = render_bmode(cut, sMo, params, field, rng)
        t1 = time.process_time()
        try:
            extract_contour(image, params)
        except SegmentationLost:
            lost += k > 0
        t2 = time.process_time()
        if k:  # the first frame generates the tissue blocks: not counted
            render_us.append(1e6 * (t1 - t0))
            extract_us.append(1e6 * (t2 - t1))
    return {"image_px": [params.width_px, params.depth_px], "pixel_mm": params.pixel_size_m * 1e3,
            "frequency_mhz": params.frequency_mhz, "medium_speckle": params.medium_speckle,
            "render_us": float(np.median(render_us)), "extract_us": float(np.median(extract_us)),
            "lost": lost, "frames": frames, "pool_scatterers": field.n_cached}


def loop_ratio(scene_file: Path, duration_s: float = 4.0) -> dict:
    """Loop wall time per simulated second over the physics floor, both measured here."""
    scene = load_scene(scene_file, {"duration_s": duration_s, "convergence.tolerance": 1e-9,
                                    "record.enabled": False})
    exp = build_experiment(scene, scene_file)
    result = run_loop(exp)
    simulated = result.frames[-1].t
    world = build_experiment(scene, scene_file).world
    steps = int(round(simulated / world.model.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(world.model, world.data)
    floor = (time.perf_counter() - t0) / simulated
    loop = result.wall_time_s / simulated
    return {"sim_time_s": simulated, "status": result.status, "loop_ms_per_sim_s": 1e3 * loop,
            "floor_ms_per_sim_s": 1e3 * floor, "ratio_to_floor": loop / floor, "real_time_factor": 1.0 / loop}
