"""The model-free L̂ on noisy contours: where the learnt normals go wrong, and how much the robust options help.

Two measurements, both against ground truth:

- `ellipsoid_noise_case`: exact sections of an ellipsoid with Gaussian contour noise, the probe moving by the
  estimated model's dither (`usvs.vision.interaction_model.DITHER_AMPLITUDE`) plus a slow servo-like drift; the
  median angle (degrees) between the estimated and the analytic normals on the last exact section.
- `bmode_run`: one closed-loop run of a B-mode scene with ``servo.interaction: estimated`` and given
  `NormalEstimator` options; its status, final / initial error norm, the median relative L̂ error against the
  exact L (`usvs.sim.step.relative_interaction_error`, frames after `settle_s`), and per learning frame the
  diagnostics of `_frame_diagnostics` (out-of-plane motion h and the error of the learnt k against the true k).
"""

from __future__ import annotations

import math

import numpy as np

from usvs.analysis.accuracy import angles_deg
from usvs.analysis.normals_study import random_case
from usvs.geometry import twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.vision.interaction_model import DITHER_AMPLITUDE, DITHER_FREQUENCY
from usvs.vision.normal_estimation import MAX_SLOPE, NormalEstimator, probing_twist

DT = 1.0 / 25.0  # image period, s
#: The paper's simulation ellipsoid, semi-axes in metres.
ELLIPSOID_AXES = np.array([0.01, 0.025, 0.04])


def ellipsoid_noise_case(options: dict, noise_m: float, seed: int, frames: int = 150, n_points: int = 200,
                         drift: float = 0.05) -> float:
    """Median angle (degrees) between the estimated and the analytic normals after `frames` noisy sections.

    The twist is the model's dither (amplitude `DITHER_AMPLITUDE`, unscaled) plus `drift` × the varied twist of
    `usvs.analysis.normals_study.random_case(seed)`; contours get Gaussian noise of std noise_m (m) per coordinate.
    options: `NormalEstimator` keyword arguments (smoothing defaults to 3, as for the loop's noisy contours).
    """
    sMo, twist = random_case(seed)
    rng = np.random.default_rng(seed + 10)
    est = NormalEstimator(**{"smoothing": 3, **options})
    v = last = None
    for k in range(frames):
        P = ellipse_polygon(exact_section(ELLIPSOID_AXES, sMo), n_points)
        if noise_m:
            P = P + rng.normal(0.0, noise_m, P.shape)
        est.observe(P, v, None if v is None else DT)
        v = probing_twist(k * DT, DITHER_AMPLITUDE, DITHER_FREQUENCY) + drift * twist(k * DT)
        last, sMo = sMo, twist_exp(-v * DT) @ sMo
    P = ellipse_polygon(exact_section(ELLIPSOID_AXES, last), n_points)
    return float(np.median(angles_deg(est.normals(P), section_normals(ELLIPSOID_AXES, last, P))))


def _true_k(normals: np.ndarray) -> np.ndarray:
    return np.clip(normals[:, 2] / np.maximum(np.hypot(normals[:, 0], normals[:, 1]), 1e-12), -MAX_SLOPE, MAX_SLOPE)


def _frame_diagnostics(exp, log: list) -> None:
    """Wrap the model's `interaction` to log, per frame with a measured twist: max |h| = max |vpz|·dt over the
    contour (m), the median |k̂ − k| against the true normals, the model's confidence and the contour's, whether
    it dithers, and the relative error of L̂ against the exact L (`relative_interaction_error`)."""
    from usvs.sim.step import relative_interaction_error

    model = exp.model
    inner = model.interaction

    def interaction(obs, M, sMo_estimate, probe_twist=None, dt=None):
        L = inner(obs, M, sMo_estimate, probe_twist, dt)
        if probe_twist is not None and dt and obs.normals is not None:
            v = np.asarray(probe_twist)
            P = obs.contour
            h = np.abs(v[2] + P[:, 1] * v[3] - P[:, 0] * v[4]) * dt
            k_hat = model.estimator.estimate(P).k
            ie = relative_interaction_error(L, exp.exact_interaction(obs), exp.feature_set.scale)
            log.append((float(h.max()), float(np.median(np.abs(k_hat - _true_k(obs.normals)))),
                        model.confidence, float(obs.confidence), bool(model.dithering), ie))
        return L

    model.interaction = interaction


def bmode_run(scene: str = "heart_bmode", options: dict | None = None, duration_s: float | None = None,
              settle_s: float = 5.0, overrides: dict | None = None, confidence_weighting: bool | None = None) -> dict:
    """One estimated-L̂ run of a B-mode scene with `NormalEstimator` options (None: the model's own) and
    `EstimatedModel.confidence_weighting` (None: the model's own).

    Returns a dict: status, convergence_time_s (None unless converged), error_ratio (final / initial error norm:
    the error the servo acted on, filtered with ``servo.feature_filter``), error_ratio_measured (the last image's
    unfiltered error / initial), error_ratio_true (ground truth: the true sections' error at the final pose /
    initial measured error norm, `usvs.sim.step.ServoStep.final_errors`), median_interaction_error (frames with
    t ≥ settle_s), median_k_error (median over frames of the median |k̂ − k|), dither_off_s (time the dither
    first stopped, None if never), final_confidence, median_h_m (median over frames of max |h|), residual_sd_m
    (σ̂_τ of the displacement residuals, with prior_sd), rejected (measurements, with outlier_sigma), wall_time_s.
    """
    import time

    from usvs.loop import run_loop
    from usvs.resources import shipped_scene
    from usvs.scene import load_scene
    from usvs.sim.experiment import build_experiment

    path = shipped_scene(scene) or scene
    sc = load_scene(path, {**(overrides or {}), "servo.interaction": "estimated", "record.enabled": False})
    t0 = time.perf_counter()
    exp = build_experiment(sc, path)
    if options is not None:
        exp.model.estimator = NormalEstimator(**{**_model_options(exp.model.estimator), **options})
        exp.model.estimator.observe(exp.desired.contour)
    if confidence_weighting is not None:
        exp.model.confidence_weighting = confidence_weighting
    log: list = []
    _frame_diagnostics(exp, log)
    result = run_loop(exp, duration_s=duration_s)
    frames = result.frames
    skip = int(settle_s / DT)
    ie = [row[5] for row in log[skip:] if math.isfinite(row[5])]
    off = next((i for i, row in enumerate(log) if not row[4]), None)
    e0 = frames[0].error_norm
    true_final = result.extras.get("error_norm_final_true")
    return {
        "status": result.status,
        "convergence_time_s": result.convergence_time_s,
        "error_ratio": float(frames[-1].error_norm / e0),
        "error_ratio_measured": float(result.extras["error_norm_final_measured"] / e0),
        "error_ratio_true": None if true_final is None else float(true_final / e0),
        "median_interaction_error": float(np.median(ie)) if ie else float("nan"),
        "median_k_error": float(np.median([row[1] for row in log])) if log else float("nan"),
        "dither_off_s": None if off is None else (off + 1) * DT,
        "final_confidence": float(log[-1][2]) if log else float("nan"),
        "median_h_m": float(np.median([row[0] for row in log])) if log else float("nan"),
        "residual_sd_m": math.sqrt(exp.model.estimator.noise_var),
        "rejected": exp.model.estimator.rejected,
        "wall_time_s": time.perf_counter() - t0,
    }


def _model_options(est: NormalEstimator) -> dict:
    """The options of an estimator that `EstimatedModel.from_scene` sets (to keep them when adding others)."""
    return {"parametrisation": est.parametrisation, "smoothing": est.smoothing}


#: The estimator before the robust options (what `EstimatedModel.from_scene` built for noisy contours).
PLAIN_NOISY = {"smoothing": 3, "prior_sd": None, "min_motion": 0.0}


def noise_table(configs: dict[str, dict], noises_m=(0.0, 3e-4), seeds=range(4)) -> list[dict]:
    """Rows {config, noise_mm, median_deg (per seed), mean_deg} of `ellipsoid_noise_case` for named options."""
    rows = []
    for name, options in configs.items():
        for noise in noises_m:
            med = [ellipsoid_noise_case(options, noise, s) for s in seeds]
            rows.append({"config": name, "noise_mm": noise * 1e3, "median_deg": med, "mean_deg": float(np.mean(med))})
    return rows


def bmode_table(scene: str = "heart_bmode", duration_s: float | None = None) -> list[dict]:
    """`bmode_run` of the scene with the plain noisy-contour estimator and with the model's own (robust) one."""
    return [{"config": name, **bmode_run(scene, options, duration_s)}
            for name, options in (("plain", PLAIN_NOISY), ("robust (model default)", None))]


def bmode_seeds(scene: str = "heart_bmode", seeds=range(1, 6), duration_s: float | None = None) -> list[dict]:
    """`bmode_run` of the scene with the model's own estimator for each seed (``seed``: the speckle, the image
    noise and the contour noise): rows {seed, ...}, one closed-loop run each (minutes of wall time each)."""
    return [{"seed": seed, **bmode_run(scene, None, duration_s, overrides={"seed": seed})} for seed in seeds]
