"""The runs on disk: ``python -m usvs.runs [ROOT]`` lists them, ``python -m usvs.runs diff A B`` compares two.

A run is a folder holding a ``summary.json`` (`usvs.run`'s run contract, docs/design.md). The listing finds
every one under ROOT (default ``runs``), oldest first, one line each: scene, folder (relative to ROOT), status,
error-norm ratio (final / initial), convergence time and start date. ``diff`` takes two run folders (or their
summary files) and prints what differs: the scene (file, resolved fields, overrides, seed, duration), the
outcome (status, message) and the key figures side by side, then the versions and commits. Exit codes: 0,
2 for a bad argument or a summary that cannot be read (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator, Mapping
from datetime import datetime
from pathlib import Path

from usvs.errors import UsvsError

SUMMARY = "summary.json"
DEFAULT_ROOT = Path("runs")
KEY_FIGURES = (
    "status", "frames", "sim_time_s", "convergence_time_s", "error_norm_initial", "error_norm_final",
    "error_norm_ratio", "probe_pose_error_final.position_m", "probe_pose_error_final.angle_rad",
    "max_probe_speed_m_s", "max_probe_angular_speed_rad_s", "max_joint_speed_rad_s", "speed_limit_violations",
    "joint_limit_violations", "joint_speed_limit_violations", "twist_tracking_error.linear.median",
    "twist_tracking_error.angular.median", "loop_wall_time_s", "wall_time_s",
)
"""Dotted keys of the summary compared by `diff` (a missing key shows as —)."""


class RunsError(UsvsError):
    """A run folder or summary that cannot be read; one line naming the path."""


def summary_path(path: str | Path) -> Path:
    """The summary file of a run folder (or the file itself)."""
    path = Path(path)
    return path / SUMMARY if path.is_dir() else path


def load_summary(path: str | Path) -> dict:
    """The summary of run folder (or summary file) `path`; raises `RunsError`."""
    file = summary_path(path)
    try:
        payload = json.loads(file.read_text())
    except FileNotFoundError:
        raise RunsError(f"{file}: no such run summary") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunsError(f"{file}: cannot read the run summary: {err}") from None
    if not isinstance(payload, dict):
        raise RunsError(f"{file}: not a run summary (not a JSON object)")
    return payload


def find_runs(root: str | Path) -> list[Path]:
    """Folders under `root` (itself included) that hold a summary, sorted by path."""
    return sorted(file.parent for file in Path(root).rglob(SUMMARY) if file.is_file())


def flatten(mapping: Mapping, prefix: str = "") -> dict:
    """Nested mappings as one level of dotted keys: ``{"a": {"b": 1}}`` → ``{"a.b": 1}`` (lists stay values)."""
    out = {}
    for key, value in mapping.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def error_ratio(payload: Mapping) -> float | None:
    """Final over initial error norm, or None when either is missing or the initial is zero."""
    e0, e1 = payload.get("error_norm_initial"), payload.get("error_norm_final")
    if not isinstance(e0, int | float) or not isinstance(e1, int | float) or e0 == 0:
        return None
    return e1 / e0


def _started(payload: Mapping, folder: Path) -> str:
    """When the run started (its provenance), else the summary file's time, as ``YYYY-mm-dd HH:MM:SS``."""
    stamp = (payload.get("provenance") or {}).get("started_at")
    try:
        when = datetime.fromisoformat(stamp) if stamp else datetime.fromtimestamp(summary_path(folder).stat().st_mtime)
    except (TypeError, ValueError, OSError):
        return "—"
    return when.strftime("%Y-%m-%d %H:%M:%S")


def show(value) -> str:
    """A summary value for a table cell: floats to 4 significant digits, None as —."""
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, list | dict):
        return json.dumps(value)
    return str(value)


def run_rows(root: str | Path) -> Iterator[dict]:
    """One row per run under `root`: scene, folder, status, ratio, convergence time, date (unreadable summaries
    give a row with status ``unreadable``)."""
    root = Path(root)
    for folder in find_runs(root):
        try:
            payload = load_summary(folder)
        except RunsError:
            payload = {"status": "unreadable"}
        yield {"scene": show(payload.get("scene")), "folder": str(folder.relative_to(root)) or ".",
               "status": show(payload.get("status")), "ratio": show(error_ratio(payload)),
               "converged_s": show(payload.get("convergence_time_s")), "date": _started(payload, folder)}


def table(rows: list[dict], columns: tuple[str, ...]) -> str:
    """Rows (dicts of text) as a left-aligned text table with a header."""
    widths = [max([len(c), *(len(r[c]) for r in rows)]) for c in columns]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(r[c].ljust(w) for c, w in zip(columns, widths, strict=True)) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def list_runs(root: str | Path) -> str:
    """The listing of the runs under `root`, oldest first (module docstring)."""
    rows = sorted(run_rows(root), key=lambda r: (r["date"], r["folder"]))
    if not rows:
        return f"no runs under {root}"
    return table(rows, ("scene", "folder", "status", "ratio", "converged_s", "date"))


def _differences(a: Mapping, b: Mapping, keys=None) -> list[tuple[str, str, str]]:
    """(key, a, b) of the dotted keys whose values differ (all keys of both, or `keys`)."""
    keys = keys if keys is not None else sorted(set(a) | set(b))
    return [(k, show(a.get(k)), show(b.get(k))) for k in keys if a.get(k) != b.get(k)]


def _scene_part(payload: Mapping) -> dict:
    """The scene of a run as dotted keys: name, file, seed, duration, resolved fields, overrides."""
    part = {key: payload.get(key) for key in ("scene", "scene_file", "scene_sha256", "seed", "duration_s")}
    part.update(flatten(payload.get("scene_resolved") or {}, "scene."))
    part.update(flatten(payload.get("overrides") or {}, "overrides."))
    return part


def diff(a: Mapping, b: Mapping, names: tuple[str, str] = ("A", "B")) -> str:
    """What differs between two summaries: scene and overrides, outcome and key figures, versions and commits."""
    rows = [{"field": "", "A": names[0], "B": names[1]}]
    scene = _differences(_scene_part(a), _scene_part(b))
    if not (a.get("scene_resolved") and b.get("scene_resolved")):  # an older summary: no resolved scene to compare
        scene = [row for row in scene if not row[0].startswith("scene.")]
        rows += [{"field": "(scene not recorded)", "A": show(bool(a.get("scene_resolved"))),
                  "B": show(bool(b.get("scene_resolved")))}]
    rows += [{"field": k, "A": x, "B": y} for k, x, y in scene] or [{"field": "(same scene)", "A": "", "B": ""}]
    figures = {**a, "error_norm_ratio": error_ratio(a)}, {**b, "error_norm_ratio": error_ratio(b)}
    flat_a, flat_b = flatten(figures[0]), flatten(figures[1])
    rows += [{"field": k, "A": show(flat_a.get(k)), "B": show(flat_b.get(k))} for k in KEY_FIGURES]
    if a.get("message") != b.get("message"):
        rows += [{"field": "message", "A": show(a.get("message")), "B": show(b.get("message"))}]
    prov_a, prov_b = flatten(a.get("provenance") or {}), flatten(b.get("provenance") or {})
    keys = sorted(k for k in set(prov_a) | set(prov_b) if k.startswith(("versions.", "git.")))
    rows += [{"field": k, "A": x, "B": y} for k, x, y in _differences(prov_a, prov_b, keys)]
    return table(rows, ("field", "A", "B"))


def main(argv: list[str] | None = None, prog: str = "python -m usvs.runs") -> int:
    """``[ROOT]`` lists the runs; ``diff A B`` compares two; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv[:1] == ["diff"]:
            parser = argparse.ArgumentParser(prog=f"{prog} diff", description="Compare two runs.")
            parser.add_argument("a", type=Path, help="run folder or summary.json")
            parser.add_argument("b", type=Path, help="run folder or summary.json")
            args = parser.parse_args(argv[1:])
            print(diff(load_summary(args.a), load_summary(args.b), (str(args.a), str(args.b))))
            return 0
        parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
        parser.add_argument("root", nargs="?", type=Path, default=DEFAULT_ROOT, help="folder to search (default: runs)")
        args = parser.parse_args(argv)
        if not args.root.is_dir():
            raise RunsError(f"{args.root}: no such folder")
        print(list_runs(args.root))
        return 0
    except RunsError as err:
        print(err, file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
