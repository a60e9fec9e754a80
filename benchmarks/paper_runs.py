"""The shipped scenes, headless: the paper's runs reproduced (and compared with the exact L̂).

    python benchmarks/paper_runs.py [--only NAME ...] [--results DIR]

Prints one row per run (status, convergence time, error norms and their ratio, the final error as measured on the
last image (unfiltered, `servo.feature_filter`) and the true sections' (ground truth), final feature errors,
final probe pose error, wall time and real-time factor) and writes paper_runs.json in the results folder
(default benchmarks/results here). Each run is `usvs.analysis.runs.run_scene` on a shipped scene.
"""

from __future__ import annotations

import argparse

import numpy as np

from usvs.analysis.runs import run_scene
from usvs.analysis.timing import add_results_option, write_results
from usvs.resources import SCENES_DIR

RUNS = {
    "ellipsoid_exact (paper L̂)": ("ellipsoid_exact.yaml", {}),
    "ellipsoid_exact (exact L̂)": ("ellipsoid_exact.yaml", {"servo.interaction": "boundary"}),
    "ellipsoid_errors (paper L̂)": ("ellipsoid_errors.yaml", {}),
    "egg_bmode (paper L̂)": ("egg_bmode.yaml", {}),
    "egg_bmode (exact L̂)": ("egg_bmode.yaml", {"servo.interaction": "boundary"}),
    "heart_bmode (paper L̂)": ("heart_bmode.yaml", {}),
    "heart_tissue (paper L̂)": ("heart_tissue.yaml", {}),
    "ellipsoid_exact (estimated L̂)": ("ellipsoid_exact.yaml", {"servo.interaction": "estimated"}),
    "heart_estimated (estimated L̂)": ("heart_estimated.yaml", {}),
    "heart_six (6 features)": ("heart_six.yaml", {}),
    "heart_six (5 features)": ("heart_six.yaml", {"servo.features": "paper"}),
    "egg_six (6 features)": ("egg_six.yaml", {}),
    "egg_six (5 features)": ("egg_six.yaml", {"servo.features": "paper"}),
    "ellipsoid_moving (compensated)": ("ellipsoid_moving.yaml", {}),
    "ellipsoid_moving (not compensated)": ("ellipsoid_moving.yaml", {"servo.motion_compensation": False}),
}


def _number(x: float | None) -> str:
    return "—" if x is None else f"{x:.4f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", default=None, help="run names containing these words")
    add_results_option(parser)
    args = parser.parse_args()
    results = {}
    header = (f"{'run':<36}{'status':<11}{'t_conv s':>9}{'e0':>8}{'e_final':>9}{'ratio':>9}{'e_meas':>8}{'e_true':>8}"
              f"{'rms':>7}"
              f"{'pose mm':>8}{'pose °':>7}{'wall s':>8}{'×RT':>6}")
    print(header)
    for name, (file, overrides) in RUNS.items():
        if args.only and not any(word in name for word in args.only):
            continue
        out = run_scene(SCENES_DIR / file, overrides)
        results[name] = out
        ratio = out["error_norm_final"] / out["error_norm_initial"] if out["error_norm_initial"] else float("nan")
        t_conv = out["convergence_time_s"]
        print(f"{name:<36}{out['status']:<11}{'' if t_conv is None else f'{t_conv:.2f}':>9}"
              f"{out['error_norm_initial']:>8.2f}{out['error_norm_final']:>9.4f}{ratio:>9.1e}"
              f"{_number(out['error_norm_final_measured']):>8}{_number(out['error_norm_final_true']):>8}"
              f"{out['error_norm_rms']:>7.2f}"
              f"{out['probe_pose_error_final']['position_m'] * 1e3:>8.2f}"
              f"{np.rad2deg(out['probe_pose_error_final']['angle_rad']):>7.2f}"
              f"{out['wall_time_s']:>8.2f}{out['real_time_factor']:>6.0f}")
    print("wrote", write_results("paper_runs", results, args.results))


if __name__ == "__main__":
    main()
