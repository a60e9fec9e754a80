"""Timing of repeated calls, and the JSON files the benchmarks write.

Results go to ``benchmarks/results/`` *relative to the current working directory* (or the folder a script's
``--results`` option names), never next to the package: `usvs` may be installed non-editable.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path

import numpy as np

#: The default results folder, relative to the current working directory.
DEFAULT_RESULTS = Path("benchmarks") / "results"


def median_time(fn: Callable[[], object], *, repeats: int = 7, number: int = 200,
                clock: Callable[[], float] = time.perf_counter) -> dict:
    """Median, min and max over `repeats` runs of the mean time of `number` calls, in microseconds.

    Returns {"median_us", "min_us", "max_us", "repeats", "number"}. `fn` is called once first (warm-up:
    caches, lazy imports). `clock` is wall time by default; `time.process_time` gives CPU time, which does
    not count the time the process waits for a core on a shared machine."""
    fn()
    runs = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(number):
            fn()
        runs.append((clock() - t0) / number * 1e6)
    return timing_stats(runs, repeats, number)


def timing_stats(runs_us: list[float], repeats: int, number: int) -> dict:
    """{"median_us", "min_us", "max_us", "repeats", "number"} of per-call times `runs_us` (µs)."""
    return {"median_us": float(np.median(runs_us)), "min_us": float(min(runs_us)), "max_us": float(max(runs_us)),
            "repeats": repeats, "number": number}


def add_results_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--results DIR`` (default ``benchmarks/results`` under the current working directory)."""
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                        help="folder of the JSON (and PNG) outputs (default: benchmarks/results here)")


def results_dir(directory: str | Path | None = None) -> Path:
    """The results folder, absolute and created: `directory`, or `DEFAULT_RESULTS` under the current
    working directory."""
    path = (Path(directory) if directory is not None else DEFAULT_RESULTS).resolve()
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_results(name: str, results: dict, directory: str | Path | None = None) -> Path:
    """Write `results` with the date and machine to <results folder>/<name>.json; returns the path."""
    path = results_dir(directory) / f"{name}.json"
    payload = {"benchmark": name, "date": date.today().isoformat(), "machine": platform.machine(),
               "python": platform.python_version(), "results": results}
    path.write_text(json.dumps(payload, indent=2))
    return path


def print_table(rows: dict[str, dict], title: str) -> None:
    """Print `name  median  min  max` in microseconds (rows as `median_time` returns them)."""
    print(title)
    print(f"  {'stage':<34}{'median µs':>12}{'min µs':>10}{'max µs':>10}")
    for name, r in rows.items():
        print(f"  {name:<34}{r['median_us']:>12.1f}{r['min_us']:>10.1f}{r['max_us']:>10.1f}")
