"""`python -m usvs.runs` (list, diff) on real runs, and the `usvs` console script's subcommands."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from usvs.resources import SCENES_DIR
from usvs.runs import diff, error_ratio, flatten, list_runs, load_summary

ROOT = Path(__file__).resolve().parent.parent
TINY = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"


def python_m(module: str, *args, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Two default-folder runs of the tiny scene under <tmp>/runs: as shipped, and with a gain and seed changed."""
    cwd = tmp_path_factory.mktemp("work")
    for extra in ((), ("--set", "servo.gain=2", "--seed", "4")):
        proc = python_m("usvs.run", TINY, "--no-record", "--duration", "0.4", "--quiet", *extra, cwd=cwd)
        assert proc.returncode == 0, proc.stderr
    a, b = sorted(p for p in (cwd / "runs" / "ellipsoid_short").iterdir() if p.is_dir())
    if "servo.gain" in load_summary(a)["overrides"]:  # same second: order the folders by what they ran
        a, b = b, a
    return cwd, a, b


def test_list_shows_each_run_with_status_ratio_and_date(two_runs):
    cwd, a, b = two_runs
    proc = python_m("usvs.runs", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    header, *rows = proc.stdout.strip().splitlines()
    assert header.split() == ["scene", "folder", "status", "ratio", "converged_s", "date"]
    assert len(rows) == 2
    for run in (a, b):
        s = load_summary(run)
        row = next(r for r in rows if f"ellipsoid_short/{run.name}" in r)
        assert row.split()[:4] == ["ellipsoid_short", f"ellipsoid_short/{run.name}", s["status"],
                                   f"{error_ratio(s):.4g}"]
        assert s["provenance"]["started_at"][:10] in row
    assert python_m("usvs.cli", "runs", "runs", cwd=cwd).stdout == proc.stdout  # the console script's path


def test_diff_names_the_changed_fields_and_the_key_figures(two_runs):
    cwd, a, b = two_runs
    proc = python_m("usvs.runs", "diff", a, b, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()[2:] if line.strip()}
    assert rows["scene.servo.gain"] == ["3", "2"]
    assert rows["scene.seed"] == ["0", "4"] and rows["seed"] == ["0", "4"]
    assert rows["overrides.servo.gain"] == ["—", "2"]
    assert "scene.organ.semi_axes_m" not in rows  # the same in both
    sa, sb = load_summary(a), load_summary(b)
    assert rows["status"] == [sa["status"], sb["status"]]
    assert rows["error_norm_final"] == [f"{sa['error_norm_final']:.4g}", f"{sb['error_norm_final']:.4g}"]
    assert "frames" in rows and "max_probe_speed_m_s" in rows


def test_diff_of_a_run_with_itself_shows_the_same_scene():
    payload = {"scene": "x", "status": "converged", "scene_resolved": {"servo": {"gain": 1.0}}, "overrides": {}}
    text = diff(payload, payload)
    assert "(same scene)" in text and "scene.servo.gain" not in text


def test_unreadable_or_missing_summaries(tmp_path):
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "summary.json").write_text("{not json")
    assert "unreadable" in list_runs(tmp_path)
    assert list_runs(tmp_path / "broken" / "nothing-here") .startswith("no runs")
    proc = python_m("usvs.runs", "diff", tmp_path / "broken", tmp_path / "missing")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "broken" in proc.stderr
    proc = python_m("usvs.runs", tmp_path / "missing")
    assert proc.returncode == 2 and "no such folder" in proc.stderr


def test_flatten_and_ratio():
    assert flatten({"a": {"b": 1, "c": {"d": [1, 2]}}, "e": {}}) == {"a.b": 1, "a.c.d": [1, 2], "e": {}}
    assert error_ratio({"error_norm_initial": 4.0, "error_norm_final": 1.0}) == 0.25
    assert error_ratio({"error_norm_initial": 0.0, "error_norm_final": 1.0}) is None
    assert error_ratio({"error_norm_initial": None, "error_norm_final": 1.0}) is None


def test_console_script_declared_and_its_subcommands_dispatch(tmp_path):
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["usvs"] == "usvs.cli:console"
    check = python_m("usvs.cli", "check", "tiny/ellipsoid_short")
    assert check.returncode == 0 and "ok" in check.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [")
    check = python_m("usvs.cli", "check", bad)
    assert check.returncode == 2 and str(bad) in check.stderr
    proc = python_m("usvs.cli", "bogus")
    assert proc.returncode == 2 and "unknown command 'bogus'" in proc.stderr
    help_ = python_m("usvs.cli", "run", "--help")
    assert help_.returncode == 0 and help_.stdout.startswith("usage: usvs run")
    sweep = python_m("usvs.cli", "sweep", "--help")
    if sweep.returncode == 0:
        assert "usage: usvs sweep" in sweep.stdout and "--trials" in sweep.stdout
    else:  # an installed package without the benchmarks
        assert "source checkout" in sweep.stderr


def test_run_folder_summary_is_what_the_listing_reads(two_runs):
    _, a, _ = two_runs
    assert load_summary(a) == json.loads((a / "summary.json").read_text())
