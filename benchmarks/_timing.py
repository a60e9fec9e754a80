"""Shared timing helpers for the benchmark scripts: medians of repeated runs, JSON output."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def median_time(fn: Callable[[], object], *, repeats: int = 7, number: int = 200,
                clock: Callable[[], float] = time.perf_counter) -> dict:
    """Median, min and max over `repeats` runs of the mean time of `number` calls, in microseconds.

    `clock` is wall time by default; `time.process_time` gives CPU time, which does not count the time
    the process waits for a core on a shared machine."""
    fn()  # warm up caches and lazy imports
    runs = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(number):
            fn()
        runs.append((clock() - t0) / number * 1e6)
    return {"median_us": float(np.median(runs)), "min_us": float(min(runs)), "max_us": float(max(runs)),
            "repeats": repeats, "number": number}


def write_results(name: str, results: dict) -> Path:
    """Write results with the date and machine to benchmarks/results/<name>.json; returns the path."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {"benchmark": name, "date": date.today().isoformat(), "machine": platform.machine(),
               "python": platform.python_version(), "results": results}
    path.write_text(json.dumps(payload, indent=2))
    return path


def print_table(rows: dict[str, dict], title: str) -> None:
    """Print `name  median  min  max` in microseconds."""
    print(title)
    print(f"  {'stage':<34}{'median µs':>12}{'min µs':>10}{'max µs':>10}")
    for name, r in rows.items():
        print(f"  {name:<34}{r['median_us']:>12.1f}{r['min_us']:>10.1f}{r['max_us']:>10.1f}")
