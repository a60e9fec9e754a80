"""The scene loader's parsed-document cache (`usvs.scene.loader._PARSED`): what a sweep's trials get is what
parsing each time gives, and a changed file is read again."""

from __future__ import annotations

import pytest

from usvs.analysis.sweep import SweepConfig, make_specs, run_trial
from usvs.resources import shipped_scene
from usvs.scene import SceneError, load_scene, loader

#: Record fields that are timings or the process: every other field must be equal.
TIMING_FIELDS = {"wall_build_s", "wall_run_s", "wall_s", "cpu_s", "pid"}


def _tiny_config() -> SweepConfig:
    return SweepConfig(duration_s=0.4, gain=1.5, tolerance=0.1, convergence_frames=5, rates=(25.0, 100.0, 0.005),
                       max_position_m=0.015, max_angle_rad=0.35, axes_error=0.5, orientation_error_rad=0.5,
                       position_error_m=0.01, seed=3)


def _without_timings(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def test_a_sweeps_records_are_those_of_parsing_each_trials_scene_afresh():
    config = _tiny_config()
    specs = make_specs(config, ["ellipsoid", "egg"], ["boundary", "paper_errors"], 1)
    cold = []
    for spec in specs:
        loader._PARSED.clear()  # every trial parses its file, as before the cache
        cold.append(_without_timings(run_trial(spec, config)))
    warm = [_without_timings(run_trial(spec, config)) for spec in specs]
    assert all(r["valid"] and r["frames"] > 1 for r in cold)  # real runs, not refusals
    assert warm == cold


def test_the_cache_hands_out_copies_and_reads_an_edited_file_again(tmp_path):
    original = shipped_scene("tiny/ellipsoid_short").read_text()
    assert "duration_s: 2.0\n" in original
    scene = tmp_path / "s.yaml"
    scene.write_text(original)
    assert load_scene(scene).duration_s == 2.0
    assert load_scene(scene, {"duration_s": 0.3}).duration_s == 0.3
    assert load_scene(scene).duration_s == 2.0  # the override did not change the cached document
    scene.write_text(original.replace("duration_s: 2.0\n", "duration_s: 1.5\n"))
    assert load_scene(scene).duration_s == 1.5
    scene.write_text(original + "\nservo: [\n")
    for _ in range(2):  # a bad file is refused each time (errors are not cached)
        with pytest.raises(SceneError, match="not valid YAML"):
            load_scene(scene)
