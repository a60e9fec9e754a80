"""The sweep on its own Dask cluster (`usvs.analysis.sweep_dask.run_all`): the same records as in this process (every
field but the timings), workers that run without Dask's statistical profiler, and a CPU account of the trial phase
that adds up. Skipped without the `[sweep]` extra (Dask), as the other Dask tests are."""

from __future__ import annotations

import pytest

from usvs.analysis import sweep_dask
from usvs.analysis.sweep import SweepConfig, make_specs

dask = pytest.importorskip("dask")
pytest.importorskip("distributed")

#: Record fields that are timings or the process: every other field must be equal.
TIMING_FIELDS = {"wall_build_s", "wall_run_s", "wall_s", "cpu_s", "pid"}


def _tiny_config() -> SweepConfig:
    return SweepConfig(duration_s=0.4, gain=1.5, tolerance=0.1, convergence_frames=5, rates=(25.0, 100.0, 0.005),
                       max_position_m=0.015, max_angle_rad=0.35, axes_error=0.5, orientation_error_rad=0.5,
                       position_error_m=0.01, seed=5)


def _without_timings(records: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in records),
                  key=sweep_dask.trial_key)


def _worker_settings() -> dict:
    """The Dask settings a worker runs with (sent to the workers by reference)."""
    return {key: dask.config.get(key) for key in sweep_dask.QUIET_WORKERS}


def test_dask_records_equal_in_process_ones_and_the_cpu_account_adds_up(monkeypatch):
    config = _tiny_config()
    specs = make_specs(config, ["ellipsoid"], ["boundary", "paper_errors"], 3)
    serial, _ = sweep_dask.run_all(specs, config, workers=0, batch=2)

    settings: list[dict] = []
    start = sweep_dask.start_client

    def start_and_read_settings(*args, **kwargs):
        client, cluster = start(*args, **kwargs)
        settings.extend(client.run(_worker_settings).values())
        client.restart()  # workers spawned again by their nannies keep the settings
        settings.extend(client.run(_worker_settings).values())
        return client, cluster

    caller_settings = _worker_settings()

    monkeypatch.setattr(sweep_dask, "start_client", start_and_read_settings)
    on_dask, info = sweep_dask.run_all(specs, config, workers=2, batch=2)

    assert any(r["valid"] and r["frames"] > 1 for r in serial)  # real runs, not refusals
    assert _without_timings(on_dask) == _without_timings(serial)
    assert len(settings) == 4 and all(s == sweep_dask.QUIET_WORKERS for s in settings)
    assert _worker_settings() == caller_settings != sweep_dask.QUIET_WORKERS  # the caller's configuration as it was
    acc = info["cpu_accounting"]
    assert acc["trials_cpu_s"] > 0
    # the workers' processes spent at least their trials' CPU over the phase (each trial's cpu_s is a part of it)
    assert acc["workers_cpu_s"] >= acc["trials_cpu_s"] - 1e-6
    assert acc["client_cpu_s"] is not None and acc["client_cpu_s"] >= 0
    assert 0 < acc["busy_fraction"] <= 1
    assert {"cluster_start_s", "warm_up_s"} <= info.keys()
