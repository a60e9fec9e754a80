"""The measurement helpers behind the benchmarks (`usvs.analysis`): statistics against known values,
accuracy metrics against exact models, the sweep's draws and aggregates, the timing and results files."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from usvs.analysis.accuracy import angles_deg, column_errors, stability
from usvs.analysis.basin import outcome, random_offset, shipped_model
from usvs.analysis.cuts import cut_pose, exact_L, make_cut, random_cut, support_distance
from usvs.analysis.kinematic import kinematic_servo, servo_error
from usvs.analysis.sweep import MODELS, SweepConfig, draw_trial, make_specs
from usvs.analysis.sweep_stats import aggregate, binned_stats, cell_stats, wilson_interval
from usvs.analysis.timing import median_time, results_dir, write_results
from usvs.geometry import inverse, pose_error
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.imaging.organs import egg_mesh
from usvs.imaging.section import section
from usvs.vision.features6 import SCALE6
from usvs.vision.interaction import boundary_interaction, paper_interaction
from usvs.vision.moments import polygon_moments

AXES = np.array([0.01, 0.025, 0.04])


# ---------------------------------------------------------------------------------------------------------
# Statistics


def test_wilson_interval_known_values():
    """5/10 → [0.2366, 0.7634] and 10/10 → [n/(n + z²), 1] = [0.7225, 1] (the textbook 95 % Wilson intervals)."""
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.23659, abs=1e-5) and hi == pytest.approx(0.76341, abs=1e-5)
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(10 / (10 + 1.96**2), abs=1e-12) and hi == 1.0
    assert wilson_interval(0, 0) == (None, None)


def _record(organ: str, model: str, status: str, *, offset_mm: float, t_conv: float | None = None,
            e_final: float = 0.05) -> dict:
    valid = status != "invalid"
    return {"organ": organ, "model": model, "status": status, "valid": valid, "converged": status == "converged",
            "convergence_time_s": t_conv, "error_norm_final": e_final if valid else None,
            "error_ratio": 0.01 if valid else None, "final_position_error_mm": 0.5, "final_angle_error_deg": 0.2,
            "wall_s": 1.0, "offset_position_mm": offset_mm, "offset_angle_deg": 5.0}


def test_aggregate_on_hand_made_trials():
    """Two converged, one timeout (final norm above 1), one invalid: success 2/3 of valid, the invalid one
    counted apart; per-bin stats split by the initial offset, the last bin closed."""
    records = [
        _record("egg", "boundary", "converged", offset_mm=1.0, t_conv=2.0),
        _record("egg", "boundary", "converged", offset_mm=9.0, t_conv=4.0),
        _record("egg", "boundary", "timeout", offset_mm=10.0, e_final=3.0),
        _record("egg", "boundary", "invalid", offset_mm=2.0),
    ]
    agg = aggregate(records, ["egg"], ["boundary"], np.array([0.0, 5.0, 10.0]), np.array([0.0, 10.0]))
    cell = agg["cells"]["egg/boundary"]
    assert (cell["trials"], cell["valid"], cell["invalid"], cell["converged"]) == (4, 3, 1, 2)
    assert cell["success_rate"] == pytest.approx(2 / 3)
    assert cell["success_ci95"] == list(wilson_interval(2, 3))
    assert cell["final_below_1"] == 2 and cell["statuses"]["timeout"] == 1
    assert cell["convergence_time_median_s"] == pytest.approx(3.0)
    low, high = cell["by_position_offset_mm"]
    assert (low["trials"], low["converged"]) == (2, 1)
    assert (high["trials"], high["converged"]) == (2, 1)  # 10 mm falls in the closed last bin
    assert agg["all"]["trials"] == 4 and agg["per_model"]["boundary"]["converged"] == 2


def test_aggregate_splits_cells_by_feature_set_when_the_records_hold_several():
    five = _record("kidney", "estimated", "converged", offset_mm=5.0, t_conv=2.0)
    six = {**_record("kidney", "estimated", "timeout", offset_mm=5.0), "features": "paper_chi"}
    edges = np.array([0.0, 10.0])
    assert set(aggregate([five], ["kidney"], ["estimated"], edges, edges)["cells"]) == {"kidney/estimated"}
    cells = aggregate([five, six], ["kidney"], ["estimated"], edges, edges)["cells"]
    assert set(cells) == {"kidney/estimated/paper", "kidney/estimated/paper_chi"}
    assert cells["kidney/estimated/paper"]["converged"] == 1 and cells["kidney/estimated/paper_chi"]["trials"] == 1
    assert cells["kidney/estimated/paper_chi"]["converged"] == 0


def test_binned_stats_of_nothing():
    out = binned_stats([], "offset_angle_deg", np.array([0.0, 1.0]))
    assert out[0]["trials"] == 0 and out[0]["success_rate"] is None
    assert cell_stats([])["success_ci95"] == [None, None]


# ---------------------------------------------------------------------------------------------------------
# Accuracy metrics


def test_column_errors_by_hand():
    L = np.arange(1.0, 31.0).reshape(5, 6)
    assert np.allclose(column_errors(2.0 * L, L), 1.0)
    assert np.all(column_errors(L, L) == 0.0)
    off = L.copy()
    off[:, 4] *= 1.1
    assert np.allclose(column_errors(off, L), [0, 0, 0, 0, 0.1, 0])


def test_column_errors_of_the_exact_model_are_small_on_an_ellipsoid(rng):
    """The boundary form with the analytic normals on a fine exact polygon is the exact L (< 0.5 % per
    column); the paper's L̂ with the exact model is exact in plane (vx, vy, ωz) only."""
    for _ in range(5):
        sMo = random_cut(rng, AXES, depth=0.5)
        P = ellipse_polygon(exact_section(AXES, sMo), 2000)
        L_ref = exact_L(AXES, sMo)
        assert np.all(column_errors(boundary_interaction(P, section_normals(AXES, sMo, P)), L_ref) < 5e-3)
        paper = column_errors(paper_interaction(polygon_moments(P), sMo, AXES), L_ref)
        assert np.all(paper[[0, 1, 5]] < 1e-4)


def test_stability_of_the_exact_matrix_and_of_a_flipped_one(rng):
    """L·L⁺ = I for a full-row-rank L: both margins 1; flipping the sign of L̂ makes it unstable."""
    L = exact_L(AXES, cut_pose(AXES, (1.0, 1.0, 1.0), 0.3, 0.2))
    assert stability(L, L) == pytest.approx((1.0, 1.0), abs=1e-9)
    assert stability(L, -L)[0] == pytest.approx(-1.0, abs=1e-9)


def test_angles_deg():
    n = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    m = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert np.allclose(angles_deg(n, m), [0.0, 90.0])


def test_cut_pose_offset_and_normal_are_recovered():
    normal = np.array([1.0, 2.0, 2.0]) / 3.0
    cut = make_cut(AXES, cut_pose(AXES, normal, 0.5, 0.4))
    assert cut.offset == pytest.approx(0.5, abs=1e-12)
    assert np.allclose(cut.normal_o, normal)
    assert support_distance(AXES, np.array([0.0, 0.0, 1.0])) == pytest.approx(0.04)
    assert make_cut(AXES, cut_pose(AXES, normal, 1.2, 0.0)) is None  # the plane misses the ellipsoid


# ---------------------------------------------------------------------------------------------------------
# Kinematic servo


def test_kinematic_servo_with_six_features_reaches_the_pose():
    """From a small offset (5 mm, 10°) around a central cut of the egg, the 6-feature servo reaches the
    desired probe pose (1 mm, 1°) — the reason for the sixth feature."""
    mesh = egg_mesh()
    sMo_star = cut_pose(np.array([0.0056, 0.008, 0.0165]), (1.0, 0.2, 0.1), 0.1, 0.3)
    sec = section(mesh, sMo_star)
    s_star, L_star = shipped_model(sec.contour, sec.normals)
    sMo0 = inverse(inverse(sMo_star) @ random_offset(np.random.default_rng(3)))
    sMo, norm = kinematic_servo(mesh, sMo0, s_star, L_star, shipped_model, SCALE6)
    dist, angle = pose_error(inverse(sMo), inverse(sMo_star))
    assert outcome(norm, dist, angle) == "pose"


def test_servo_error_wraps_angles():
    s, s_star = np.array([0, 0, 1.5, 0, 0, 1.5]), np.array([0, 0, -1.5, 0, 0, -1.5])
    e = servo_error(s, s_star, angle_sixth=True)
    assert e[2] == pytest.approx(3.0 - math.pi) and e[5] == pytest.approx(3.0 - math.pi)
    assert servo_error(s, s_star)[5] == pytest.approx(3.0)
    assert outcome(math.inf, 0.0, 0.0) == "lost" and outcome(1e-4, 0.01, 0.0) == "image only"


# ---------------------------------------------------------------------------------------------------------
# The sweep's draws


def _config(**kw: object) -> SweepConfig:
    base = {"duration_s": 1.0, "gain": None, "tolerance": None, "convergence_frames": None,
            "rates": (25.0, 250.0, 0.002), "max_position_m": 0.015, "max_angle_rad": math.radians(20.0),
            "axes_error": 0.5, "orientation_error_rad": math.radians(30.0), "position_error_m": 0.01, "seed": 0}
    return SweepConfig(**{**base, **kw})


def test_draws_depend_on_seed_organ_and_index_only():
    config = _config()
    a = draw_trial(config, "egg", 3)
    assert a == draw_trial(config, "egg", 3) and a != draw_trial(config, "egg", 4)
    assert a != draw_trial(config, "heart", 3) and a != draw_trial(_config(seed=1), "egg", 3)
    assert np.linalg.norm(a.offset_position_m) <= 0.015
    assert np.linalg.norm(a.offset_rotvec_rad) <= math.radians(20.0)
    assert np.all(np.abs(np.array(a.axes_factor) - 1.0) <= 0.5)
    specs = make_specs(config, ["egg", "ellipsoid"], list(MODELS), 2)
    assert len(specs) == 2 * 2 * len(MODELS) and specs[0].organ == "egg" and specs[-1].organ == "ellipsoid"
    assert len({s.draw for s in specs if s.organ == "egg" and s.index == 1}) == 1  # paired across models


# ---------------------------------------------------------------------------------------------------------
# Timing and results


def test_median_time_calls_and_keys():
    calls = []
    out = median_time(lambda: calls.append(1), repeats=3, number=4, clock=time.perf_counter)
    assert len(calls) == 1 + 3 * 4  # one warm-up call
    assert set(out) == {"median_us", "min_us", "max_us", "repeats", "number"}
    assert out["min_us"] <= out["median_us"] <= out["max_us"]


def test_results_go_under_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = write_results("unit", {"x": 1})
    assert path == tmp_path / "benchmarks" / "results" / "unit.json"
    payload = json.loads(path.read_text())
    assert payload["benchmark"] == "unit" and payload["results"] == {"x": 1}
    assert write_results("unit", {}, tmp_path / "elsewhere").parent == tmp_path / "elsewhere"
    assert results_dir("rel") == tmp_path / "rel"


def _without_timings(record: dict) -> dict:
    return {k: v for k, v in record.items() if not k.startswith(("wall_", "cpu_")) and k != "pid"}


def test_same_seed_same_records_whatever_the_number_of_workers():
    """The sweep's records (every figure but the timings) do not depend on how many worker processes run the
    trials nor in which order: one process in order, and two processes with the batches reversed."""
    from concurrent.futures import ProcessPoolExecutor

    from usvs.analysis.sweep import run_batch

    config = _config(duration_s=0.4, rates=(25.0, 100.0, 0.005))
    specs = make_specs(config, ["ellipsoid"], ["boundary", "paper_errors"], 2)
    serial = [_without_timings(r) for r in run_batch(specs, config)]
    batches = [[s] for s in reversed(specs)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        parallel = [r for batch in pool.map(run_batch, batches, [config] * len(batches)) for r in batch]
    parallel = [_without_timings(r) for r in reversed(parallel)]
    assert len(serial) == 4 and all(r["status"] not in ("exception", "invalid") for r in serial), serial
    assert serial == parallel


# ---------------------------------------------------------------------------------------------------------
# The sweep's CT-like organs and feature-set dimension (usvs.analysis.sweep, usvs.analysis.domain)


def test_offset_ranges_with_a_minimum_and_the_old_draws_unchanged():
    """min = max gives offsets of exactly that size in random directions; min = 0 the draws of before (the same
    generator calls: uniform(0, max) is what the draw made before the minimum existed)."""
    fixed = _config(min_position_m=0.005, max_position_m=0.005, min_angle_rad=math.radians(10.0),
                    max_angle_rad=math.radians(10.0))
    draws = [draw_trial(fixed, "kidney", j) for j in range(5)]
    assert all(np.linalg.norm(d.offset_position_m) == pytest.approx(0.005) for d in draws)
    assert all(np.linalg.norm(d.offset_rotvec_rad) == pytest.approx(math.radians(10.0)) for d in draws)
    assert len({d.offset_position_m for d in draws}) == 5
    rng = np.random.default_rng(np.random.SeedSequence([0, 1, 3]))  # seed 0, organ "egg" (key 1), trial 3
    v = rng.normal(size=3)
    while np.linalg.norm(v) <= 1e-12:
        v = rng.normal(size=3)
    expected = v / np.linalg.norm(v) * rng.uniform(0.0, 0.015)
    assert np.allclose(draw_trial(_config(), "egg", 3).offset_position_m, expected)



def test_config_overrides_reach_every_trial_scene_last():
    from usvs.analysis.sweep import scene_overrides

    config = _config(gain=2.0, overrides=(("servo.law", "smooth_saturation"), ("servo.gain", 3.0)))
    spec = make_specs(config, ["kidney"], ["estimated"], 1, ("paper", "paper_chi"))[1]
    overrides = scene_overrides(spec, config, np.eye(4), np.ones(3))
    assert overrides["servo.law"] == "smooth_saturation" and overrides["servo.gain"] == 3.0
    assert overrides["servo.features"] == "paper_chi" and overrides["servo.interaction"] == "estimated"


def _tiny_ct_scenes(tmp_path: Path) -> Path:
    """A scenes folder holding kidney.yaml and liver.yaml on the tiny CT-like organs (the sweep reads it)."""
    from usvs.resources import SCENES_DIR

    for organ in ("kidney", "liver"):
        text = (SCENES_DIR / f"{organ}.yaml").read_text()
        assert f"  type: {organ}\n" in text
        (tmp_path / f"{organ}.yaml").write_text(text.replace(f"  type: {organ}\n", f"  type: {organ}_tiny\n"))
    return tmp_path


def test_sweep_feature_sets_and_models_give_paired_records_on_the_tiny_ct_organs(tmp_path):
    from usvs.analysis.domain import CELLS, Level, cell_rate, domain_table, level_config
    from usvs.analysis.sweep import FEATURE_SETS, run_batch

    config = replace(level_config(Level(3.0, 4.0), duration_s=0.3), rates=(25.0, 100.0, 0.005),
                     scenes_dir=str(_tiny_ct_scenes(tmp_path)))
    specs = make_specs(config, ["kidney", "liver"], ["boundary", "estimated"], 1, FEATURE_SETS)
    assert len(specs) == 2 * 2 * 2 and {(s.features, s.model) for s in specs} == set(CELLS)
    records = run_batch(specs, config)
    for r in records:
        r.update(level_position_mm=3.0, level_angle_deg=4.0)
    assert all(r["status"] not in ("exception", "invalid") for r in records), records
    for organ in ("kidney", "liver"):
        mine = [r for r in records if r["organ"] == organ]
        assert {(r["features"], r["model"]) for r in mine} == set(CELLS)
        assert len({tuple(r["offset_position_m"]) for r in mine}) == 1  # one start for every cell: paired
        assert all(r["offset_position_mm"] == pytest.approx(3.0) for r in mine)
        assert all({"chattering_deg", "flips", "saturated_fraction"} <= set(r) for r in mine)
    six = [r for r in records if r["features"] == "paper_chi"]
    assert all(r["frames"] > 0 for r in six)
    row = cell_rate(records, "kidney", ("paper", "boundary"), Level(3.0, 4.0))
    assert row["trials"] == 1 and row["valid"] == 1
    assert len(domain_table(records, levels=[Level(3.0, 4.0)])) == 2 * len(CELLS)


def test_segmentation_study_splits_the_error_by_its_source():
    """The segmentation study's row reports the desired contour's own error against the true section at the
    desired pose, and the diagnostic start from each cut's true loop: on the egg in water the edge model holds
    that loop within a pixel and a few per cent, and a loop it was not started from scores as far off as it is."""
    from usvs.analysis.gallery import entries
    from usvs.analysis.segmentation_accuracy import from_true_contour, organ_accuracy
    from usvs.imaging.bmode import render_bmode, tissue_speckle
    from usvs.imaging.organs import build_organ_mesh
    from usvs.imaging.section import section_loops

    entry = next(e for e in entries() if e.name == "egg")
    params = entry.bmode.resolved(entry.width_m, entry.depth_m)
    mesh = build_organ_mesh(entry.organ)
    loops = section_loops(mesh, entry.sMo)
    image = render_bmode(loops, entry.sMo, params, tissue_speckle(params, 0), np.random.default_rng(0))
    cut = from_true_contour(image, loops[0], params)
    assert not cut.lost and cut.centroid_px < 1.0 and abs(cut.area_error) < 0.05
    shifted = replace(loops[0], contour=loops[0].contour + [8 * params.pixel_size_m, 0.0])
    assert from_true_contour(image, shifted, params).centroid_px > 3.0  # scored against the loop it is given
    row = organ_accuracy(entry, 2, 0)
    assert row["desired_centroid_px"] < 1.0 and abs(row["desired_area_pct"]) < 5.0
    assert row["from_truth"]["lost"] == 0 and row["from_truth"]["centroid_rms_px"] < 1.5


def test_an_organ_whose_desired_image_is_refused_has_every_cut_lost_and_says_why():
    """The study goes on past an organ whose desired image the segmentation refuses (a run's teaching step would
    fail there): its row counts every cut lost, gives no errors and names the reason."""
    from usvs.analysis.gallery import entries
    from usvs.analysis.segmentation_accuracy import organ_accuracy
    from usvs.imaging.segment import SegmentParams

    entry = next(e for e in entries() if e.name == "egg")
    row = organ_accuracy(entry, 3, 0, segmentation=replace(SegmentParams(), min_contrast_db=1000.0))
    assert row["cuts"] == row["lost"] == 3 and "not visible" in row["desired_lost"]
    assert np.isnan(row["centroid_rms_px"]) and np.isnan(row["desired_centroid_px"])


def test_every_default_sweep_cell_loads_its_scene_the_paper_model_on_the_ct_organs_included():
    """`benchmarks/sweep.py` with its defaults (every organ × model) passes the up-front check: the paper's exact
    model on the CT-like kidney and liver, whose scenes give no ellipsoid approximation, uses the base estimate
    (the mesh's bounding-box half-sizes), as paper_errors varies it."""
    from usvs.analysis.sweep import MODELS, ORGANS, _base, check_scenes, scene_overrides

    config = _config()
    check_scenes(config, list(ORGANS), list(MODELS))
    spec = make_specs(config, ["kidney"], ["paper_exact"], 1)[0]
    path, oMs_star, base_axes = _base("kidney", config.scenes_dir)
    assert scene_overrides(spec, config, oMs_star, base_axes)["servo.model.semi_axes_m"] == list(base_axes)
