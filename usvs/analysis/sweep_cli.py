"""Monte-Carlo sweep of the closed loop: how often and how fast the servo converges, on Dask.

A trial is one closed-loop run of one organ with one interaction model from a random initial probe pose
(an offset of the desired pose) and, for ``paper_errors``, random errors of the paper's model; the draws of
trial j of an organ are shared by every model (paired trials). The draws and the records are described in
`usvs.analysis.sweep`.

Models: ``paper_exact`` (the paper's L̂, eqs 7, 20–23, with the base semi-axes and the true organ pose;
for the egg and the heart the base semi-axes are already only an ellipsoid approximation),
``paper_errors`` (the same with the random model errors), ``boundary`` (the exact L̂ from the contour
and the true mesh normals) and ``estimated`` (the same contour integral with normals learnt online from
the images and the probe's motion: no shape model, no organ pose).
Organs: the scenes ``ellipsoid_exact``, ``egg_bmode`` and ``heart_bmode``
turned into geometric scenes by overrides (``imaging.mode: geometric``, no contour noise, a 20 × 20 cm
field of view so that only a plane missing the organ, or a section partly behind the probe face (y < 0:
the probe inside the organ), loses it),
with one common gain and convergence tolerance (the B-mode scenes' low gains and loose tolerances are
for their noisy contours; override with ``--gain``/``--tolerance``). Trials, draws and records:
`usvs.analysis.sweep`; aggregates: `usvs.analysis.sweep_stats`; running them: `usvs.analysis.sweep_dask`.

A trial whose initial pose the arm cannot reach (`SceneError` from `build_experiment`) or whose first
image has no usable section (``target_lost`` at frame 0) is *invalid*: counted apart, not as a failure
of the servo. Success rate = converged / valid trials.

Rates: the scenes' (image 25 Hz, IK 250 Hz, physics 2 ms) by default; ``--fast`` uses image 25 Hz,
IK 125 Hz, physics 4 ms (two MuJoCo steps per IK step): half the IK and physics work per simulated
second. ``--rates IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S`` sets any other consistent combination.

Dask (an optional extra): a `distributed.LocalCluster` of ``--workers`` processes (default: the usable
cores), one thread each, BLAS/OpenMP limited to one thread before the workers import numpy, scheduler and
workers on 127.0.0.1 and no dashboard (``--dashboard PORT``: on 127.0.0.1 too); or an existing scheduler with
``--scheduler ADDRESS`` (its workers need ``usvs`` installed). ``--workers 0`` runs the trials in this process
without Dask. Trials are submitted in batches of one organ (``--batch`` trials per task); each worker process
keeps the organ meshes it has built (and so their section precomputation) for later tasks.

Every trial's record is appended to ``NAME.jsonl`` in the results folder as its batch finishes (``--stream``
another file; `usvs.analysis.sweep_dask.ResultStream`): a crash or an interruption (Ctrl-C) loses none of the
trials done, and ``--resume`` (same options) runs only the trials the file does not have yet.

    usvs sweep --trials 10                                  # (or python benchmarks/sweep.py) 10 trials per cell
    python benchmarks/sweep.py --total 1000 --fast          # ≥ 1000 runs in all: 112 per cell, 1008
    python benchmarks/sweep.py --organs ellipsoid --models boundary paper_exact --trials 40
    python benchmarks/sweep.py --organs kidney liver --models estimated --features paper paper_chi  # 5 vs 6

Writes sweep.json (configuration, timings, every trial, aggregates per organ × model and per offset bin)
and sweep.png (success rate against the initial position and angle offsets, one line per model, one panel
per organ, grey bars for the invalid trials) in the results folder (``--results``, default
benchmarks/results here), and prints a summary table (column ``<1``: valid runs whose final scaled error
norm is below 1, i.e. about 1 mm and 1°, converged or not; ``e/e0``: median ratio of the final to the
initial error norm); ``--out NAME`` changes the file names. Timings: per run the wall clock of the build
and of the loop, and the CPU time of the worker process; in ``timing``, runs/s, the real-time factor per
worker and per CPU second, and ``cpu_bound_wall_estimate_s`` = CPU seconds / workers, what the trials take
when the cores are not shared with other processes (which slow the wall clock, not the CPU time).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from datetime import datetime
from pathlib import Path

import numpy as np

from usvs.analysis.sweep import (
    DEFAULT_RATES,
    FAST_RATES,
    FEATURE_SETS,
    FIELD_OF_VIEW_M,
    FIVE_FEATURES,
    MODELS,
    ORGANS,
    SweepConfig,
    check_scenes,
    make_specs,
)
from usvs.analysis.sweep_dask import ResultStream, StreamMismatch, cores, run_all, trial_key
from usvs.analysis.sweep_stats import aggregate, timing_summary
from usvs.analysis.timing import add_results_option, results_dir
from usvs.scene import SceneError


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def _cells_of(agg: dict, organ: str) -> list[dict]:
    """The cells of one organ, in the aggregate's order (model-major, then feature set)."""
    return [c for c in agg["cells"].values() if c["organ"] == organ]


def _label(cell: dict, several_feature_sets: bool) -> str:
    return f"{cell['model']} {cell['features']}" if several_feature_sets else cell["model"]


def print_table(agg: dict) -> None:
    """One line per organ × model (× feature set when the sweep has several)."""
    several = len({c["features"] for c in agg["cells"].values()}) > 1
    width = 24 if several else 14
    head = (f"{'organ':<10}{'model':<{width}}{'runs':>5}{'inval':>6}{'valid':>6}{'conv':>6}{'success':>9}"
            f"{'95% CI':>14}{'<1':>5}{'t50 s':>7}{'t90 s':>7}{'e/e0':>9}{'tmout':>6}{'lost':>5}{'err':>5}{'wall s':>8}")
    print(head)
    print("-" * len(head))
    for c in agg["cells"].values():
        lo, hi = c["success_ci95"]
        ci = f"[{_fmt(lo, '.0%')}, {_fmt(hi, '.0%')}]" if lo is not None else "—"
        st = c["statuses"]
        print(f"{c['organ']:<10}{_label(c, several):<{width}}{c['trials']:>5}{c['invalid']:>6}{c['valid']:>6}"
              f"{c['converged']:>6}{_fmt(c['success_rate'], '.1%'):>9}{ci:>14}{c['final_below_1']:>5}"
              f"{_fmt(c['convergence_time_median_s'], '.2f'):>7}{_fmt(c['convergence_time_p90_s'], '.2f'):>7}"
              f"{_fmt(c['error_ratio_median'], '.1e'):>9}"
              f"{st['timeout']:>6}{st['target_lost']:>5}{st['error'] + st['exception']:>5}"
              f"{_fmt(c['wall_median_s'], '.2f'):>8}")


def plot(agg: dict, organs: Sequence[str], path: Path, title: str) -> None:
    """Success rate (with 95 % Wilson intervals) against the initial position offset (top row) and angle
    offset (bottom row), one panel per organ, one line per model (× feature set); grey bars: invalid trials
    per bin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(organs), figsize=(4.2 * len(organs), 6.4), squeeze=False, sharey=True)
    several = len({c["features"] for c in agg["cells"].values()}) > 1
    for col, organ in enumerate(organs):
        cells = _cells_of(agg, organ)
        for row, (key, label) in enumerate((("by_position_offset_mm", "initial position offset (mm)"),
                                            ("by_angle_offset_deg", "initial angle offset (deg)"))):
            ax = axes[row, col]
            # invalid trials per bin (the same draws for every model): grey bars
            first = cells[0][key]
            width = first[0]["bin"][1] - first[0]["bin"][0]
            invalid = [100 * b["invalid"] / b["trials"] if b["trials"] else 0.0 for b in first]
            ax.bar([0.5 * (b["bin"][0] + b["bin"][1]) for b in first], invalid, width=0.9 * width, color="0.85",
                   zorder=0, label="invalid (% of trials)")
            for k, cell in enumerate(cells):
                bins = cell[key]
                shift = (k - (len(cells) - 1) / 2) * 0.06 * width  # side by side error bars
                x = np.array([0.5 * (b["bin"][0] + b["bin"][1]) for b in bins]) + shift
                y = np.array([np.nan if b["success_rate"] is None else b["success_rate"] for b in bins])
                lo = np.array([np.nan if b["success_ci95"][0] is None else b["success_ci95"][0] for b in bins])
                hi = np.array([np.nan if b["success_ci95"][1] is None else b["success_ci95"][1] for b in bins])
                yerr = 100 * np.clip([y - lo, hi - y], 0.0, None)  # Wilson bounds bracket y (up to rounding)
                ax.errorbar(x, 100 * y, yerr=yerr, marker="o", capsize=3, label=_label(cell, several))
            ax.set_ylim(-3, 103)
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel("success rate (% of valid trials)")
            if row == 0:
                ax.set_title(organ)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)

def _parse_rates(text: str) -> tuple[float, float, float]:
    try:
        image_hz, control_hz, dt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S (got {text!r})") from None
    return (image_hz, control_hz, dt)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    n = p.add_mutually_exclusive_group()
    n.add_argument("--trials", type=int, default=None,
                   help="trials per organ × model (× feature set) cell (the same starts for every model); "
                        "default 10")
    n.add_argument("--total", type=int, default=None,
                   help="or: runs in all, split evenly over the cells (rounded up)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    p.add_argument("--organs", nargs="+", choices=list(ORGANS), default=list(ORGANS))
    p.add_argument("--models", nargs="+", choices=list(MODELS), default=list(MODELS))
    p.add_argument("--features", nargs="+", choices=list(FEATURE_SETS), default=[FIVE_FEATURES],
                   help="feature sets (servo.features; the same starts for each: paired); paper_chi runs an organ's "
                        "six-feature scene where it has one")
    p.add_argument("--max-position-mm", type=float, default=15.0, help="largest initial position offset")
    p.add_argument("--max-angle-deg", type=float, default=20.0, help="largest initial rotation offset")
    p.add_argument("--axes-error", type=float, default=0.5, help="paper_errors: semi-axes × (1 ± up to this)")
    p.add_argument("--orientation-error-deg", type=float, default=30.0, help="paper_errors: organ orientation")
    p.add_argument("--position-error-mm", type=float, default=10.0, help="paper_errors: per organ position axis")
    p.add_argument("--gain", type=float, default=1.5, help="servo gain λ (1/s) for every organ; 0 = the scene's")
    p.add_argument("--tolerance", type=float, default=0.1,
                   help="convergence tolerance on the scaled error norm for every organ; 0 = the scene's")
    p.add_argument("--convergence-frames", type=int, default=5, help="frames below the tolerance; 0 = scene's")
    rates = p.add_mutually_exclusive_group()
    rates.add_argument("--fast", action="store_true",
                       help=f"rates image/IK/physics = {FAST_RATES[0]:g} Hz/{FAST_RATES[1]:g} Hz/{FAST_RATES[2]:g} s "
                            f"instead of {DEFAULT_RATES[0]:g}/{DEFAULT_RATES[1]:g}/{DEFAULT_RATES[2]:g}")
    rates.add_argument("--rates", type=_parse_rates, default=None, metavar="IMAGE_HZ,CONTROL_HZ,PHYSICS_DT_S")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: usable cores); 0 = no Dask, run here")
    p.add_argument("--batch", type=int, default=None, help="runs per Dask task (default: about 4 tasks per worker"
                                                             ", at most 8)")
    p.add_argument("--dashboard", type=int, default=None, metavar="PORT",
                   help="serve the Dask dashboard on 127.0.0.1:PORT (0: any free port); default none")
    p.add_argument("--out", default="sweep", help="name of the outputs NAME.{json,png,jsonl} in the results folder")
    p.add_argument("--stream", type=Path, default=None,
                   help="JSON-lines file the trial records are appended to as they finish (default: NAME.jsonl "
                        "in the results folder)")
    p.add_argument("--resume", action="store_true",
                   help="keep the trials already in the stream file (same configuration) and run the others")
    add_results_option(p)
    p.add_argument("--bins", type=int, default=5, help="offset bins in the aggregates and the figure")
    args = p.parse_args(argv)
    if args.trials is not None and args.trials < 1 or args.total is not None and args.total < 1:
        p.error("--trials and --total must be >= 1")
    if args.duration <= 0 or args.max_position_mm < 0 or args.max_angle_deg < 0 or args.bins < 1:
        p.error("--duration must be > 0, offsets >= 0, --bins >= 1")
    if args.workers is not None and args.workers < 0 or args.batch is not None and args.batch < 1:
        p.error("--workers must be >= 0 and --batch >= 1")
    paper_models = [m for m in args.models if m.startswith("paper")]
    if paper_models and any(f != FIVE_FEATURES for f in args.features):
        six = " ".join(f for f in args.features if f != FIVE_FEATURES)
        p.error(f"the paper's model has no rows for the sixth feature: with --features {six} leave out --models "
                f"{' '.join(paper_models)}")
    if args.dashboard is not None and not 0 <= args.dashboard <= 65535:
        p.error("--dashboard must be a port number (0 for any free one)")
    return args


def config_from_args(args: argparse.Namespace) -> SweepConfig:
    """The sweep's `SweepConfig` from the options (0 for the gain, tolerance or frames: the scene's)."""
    rates = args.rates or (FAST_RATES if args.fast else DEFAULT_RATES)
    return SweepConfig(
        duration_s=args.duration, gain=args.gain or None, tolerance=args.tolerance or None,
        convergence_frames=args.convergence_frames or None, rates=rates,
        max_position_m=args.max_position_mm * 1e-3, max_angle_rad=math.radians(args.max_angle_deg),
        axes_error=args.axes_error, orientation_error_rad=math.radians(args.orientation_error_deg),
        position_error_m=args.position_error_mm * 1e-3, seed=args.seed,
    )


def print_summary(agg: dict, timing: dict, info: dict, duration: float) -> None:
    """The totals line and the throughput line under the table."""
    a = agg["all"]
    print(f"\nall: {a['trials']} runs, {a['invalid']} invalid, {a['exceptions']} exceptions, success "
          f"{_fmt(a['success_rate'], '.1%')} of valid; median convergence "
          f"{_fmt(a['convergence_time_median_s'], '.2f')} s")
    overhead = info.get("backend_overhead_per_trial_s")
    print(f"wall {timing['wall_total_s']:.1f} s ({info['backend']}, {info['workers']} workers, start-up "
          f"{info['startup_s']:.1f} s, trials {info['run_s']:.1f} s = {timing['runs_per_s']:.2f} runs/s, backend "
          f"overhead {_fmt(None if overhead is None else overhead * 1e3, '.1f')} ms per trial); per run "
          f"median {_fmt(timing['trial_wall_median_s'], '.3f')} s (build {_fmt(timing['trial_build_median_s'], '.3f')}"
          f" s), full {duration:g} s loop {_fmt(timing['full_duration_loop_median_s'], '.3f')} s; "
          f"{_fmt(timing['real_time_factor_per_worker'], '.1f')}× real time per worker "
          f"({_fmt(timing['real_time_factor_per_cpu_s'], '.1f')}× per CPU second: "
          f"{timing['cpu_bound_wall_estimate_s']:.1f} s of trials on {info['workers']} uncontended workers)")
    acc = info.get("cpu_accounting")
    if acc:
        client = acc["client_cpu_s"]
        print(f"trial phase: workers busy {acc['busy_fraction']:.0%} of their wall clock (trials' CPU "
              f"{acc['cpu_fraction_of_wall']:.0%}); CPU s: trials {acc['trials_cpu_s']:.1f}, workers between trials "
              f"{acc['workers_outside_trials_cpu_s']:.1f}, scheduler + nannies + client "
              f"{_fmt(client, '.1f')}; start-up: cluster {info['cluster_start_s']:.1f} s, warm-up "
              f"{info['warm_up_s']:.1f} s")


def write_outputs(args: argparse.Namespace, config: SweepConfig, trials: int, organs: list[str], models: list[str],
                  edges: tuple[np.ndarray, np.ndarray], agg: dict, timing: dict, info: dict,
                  records: list[dict]) -> tuple[Path, Path]:
    """sweep.json (configuration, timings, aggregates, every trial) and sweep.png; returns their paths."""
    out = results_dir(args.results)
    json_path, png_path = out / f"{args.out}.json", out / f"{args.out}.png"
    rates = config.rates
    payload = {
        "benchmark": "sweep", "date": datetime.now().isoformat(timespec="seconds"), "machine": platform.machine(),
        "python": platform.python_version(), "cores": cores(), "command": " ".join(sys.argv),
        "config": {**asdict(config), "trials_per_cell": trials, "organs": organs, "models": models,
                   "features": list(args.features),
                   "scenes": {o: ORGANS[o] for o in organs}, "field_of_view_m": FIELD_OF_VIEW_M,
                   "position_edges_mm": edges[0].tolist(), "angle_edges_deg": edges[1].tolist()},
        "timing": timing, "workers_env": info.get("workers_env"), "aggregates": agg, "trials": records,
    }
    json_path.write_text(json.dumps(payload, indent=1, default=float))
    title = (f"{len(records)} runs, {args.duration:g} s, rates {rates[0]:g}/{rates[1]:g} Hz/{rates[2] * 1e3:g} ms, "
             f"λ = {config.gain or 'scene'}, tol {config.tolerance or 'scene'}, offsets ≤ {args.max_position_mm:g} mm,"
             f" ≤ {args.max_angle_deg:g}°, seed {args.seed}")
    plot(agg, organs, png_path, title)
    return json_path, png_path


def _announcement(config: SweepConfig, duration: float, cells: tuple[list, list, list], trials: int,
                  runs: int) -> str:
    """The sweep's first line: its cells (organs, models, feature sets), trials, runs, rates, gain, tolerance."""
    organs, models, feature_sets = cells
    sets = f" × {len(feature_sets)} feature sets" if len(feature_sets) > 1 else ""
    rates = config.rates
    return (f"sweep: {len(organs)} organs × {len(models)} models{sets} × {trials} trials = {runs} runs of "
            f"{duration:g} s, rates {rates[0]:g} Hz / {rates[1]:g} Hz / {rates[2] * 1e3:g} ms, "
            f"gain {config.gain or 'scene'}, tolerance {config.tolerance or 'scene'}")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    organs, models = list(dict.fromkeys(args.organs)), list(dict.fromkeys(args.models))
    feature_sets = list(dict.fromkeys(args.features))
    cells = len(organs) * len(models) * len(feature_sets)
    trials = args.trials if args.trials is not None else (math.ceil(args.total / cells) if args.total else 10)
    config = config_from_args(args)
    try:  # fail fast (exit 2, one line) on a bad rate combination or scene before starting any worker
        check_scenes(config, organs, models, feature_sets)
    except SceneError as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2

    specs = make_specs(config, organs, models, trials, feature_sets)
    print(_announcement(config, args.duration, (organs, models, feature_sets), trials, len(specs)))
    load_before = os.getloadavg()
    stream_path = args.stream or results_dir(args.results) / f"{args.out}.jsonl"
    try:
        stream = ResultStream(stream_path, config, resume=args.resume)
    except StreamMismatch as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2
    wanted = {trial_key(s) for s in specs}
    kept = [r for r in stream.done if trial_key(r) in wanted]
    todo = [s for s in specs if trial_key(s) not in {trial_key(r) for r in kept}]
    if args.resume:
        print(f"sweep: {len(kept)} trials already in {stream_path}, {len(todo)} to run")
    t0 = time.perf_counter()
    try:
        with stream:
            new, info = run_all(todo, config, args.workers, args.batch, args.scheduler, stream, args.dashboard)
    except KeyboardInterrupt:
        print(f"\nsweep interrupted: the finished trials are in {stream_path}; --resume runs the rest",
              file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    if info.get("dashboard"):
        print(f"dashboard was at {info['dashboard']}")
    records = kept + new
    order = {trial_key(s): k for k, s in enumerate(specs)}
    records.sort(key=lambda r: order[trial_key(r)])

    edges = (np.linspace(0.0, args.max_position_mm, args.bins + 1), np.linspace(0.0, args.max_angle_deg, args.bins + 1))
    agg = aggregate(records, organs, models, *edges)
    timing = {**(timing_summary(new, info, wall) if new else {"wall_total_s": wall, "runs": 0}),
              "resumed_runs": len(kept), "stream": str(stream_path), "load_average_before": list(load_before),
              "load_average_after": list(os.getloadavg())}
    json_path, png_path = write_outputs(args, config, trials, organs, models, edges, agg, timing, info, records)

    print()
    print_table(agg)
    if new:
        print_summary(agg, timing, info, args.duration)
    print(f"wrote {json_path} and {png_path}")
    errors = [r for r in records if r["status"] == "exception"]
    if errors:
        print(f"{len(errors)} runs raised in the harness; first:\n{errors[0]['traceback']}", file=sys.stderr)
    return 0


