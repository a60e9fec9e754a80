"""Running the sweep's trials: in this process, or on Dask (the optional ``dask``/``distributed`` extra,
imported only here and only when a sweep runs on it).

Dask: a `distributed.LocalCluster` of `workers` processes (default: the usable cores), one thread each,
BLAS/OpenMP limited to one thread before the workers import numpy (the nanny's
``distributed.nanny.pre-spawn-environ``), scheduler and workers on 127.0.0.1 and no dashboard; or an
existing scheduler (its workers need ``usvs`` installed). Trials are submitted in batches of one organ;
each worker process keeps the organ meshes it has built (and so their section precomputation) for later
tasks. The tasks are `usvs.analysis.sweep.run_batch` and friends, sent by reference.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import TYPE_CHECKING

from usvs.analysis import sweep
from usvs.analysis.sweep import THREAD_VARIABLES, SweepConfig, TrialSpec

if TYPE_CHECKING:  # distributed is an optional extra: imported only when a sweep runs on it
    from distributed import Client, LocalCluster


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def batches(specs: list[TrialSpec], size: int) -> list[list[TrialSpec]]:
    """Consecutive runs of one organ, at most `size` per batch."""
    out: list[list[TrialSpec]] = []
    for spec in specs:
        if out and len(out[-1]) < size and out[-1][0].organ == spec.organ:
            out[-1].append(spec)
        else:
            out.append([spec])
    return out


def _organs(specs: list[TrialSpec]) -> list[str]:
    return list(dict.fromkeys(s.organ for s in specs))


def run_serial(specs: list[TrialSpec], config: SweepConfig, batch: int | None) -> tuple[list[dict], dict]:
    """Every trial in this process, `batch` (default 8) per mesh-cache batch; (records, timing info)."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    records: list[dict] = []
    sweep.warm_up(_organs(specs), config.scenes_dir)
    info: dict = {"startup_s": time.perf_counter() - t0}
    with tqdm(total=len(specs), unit="run", desc="sweep") as bar:
        for b in batches(specs, batch or 8):
            records.extend(sweep.run_batch(b, config))
            bar.update(len(b))
    info["run_s"] = time.perf_counter() - t0 - info["startup_s"]
    info.update(backend="serial (this process)", workers=1, workers_env=[sweep.worker_environment()])
    return records, info


def start_client(scheduler: str | None, workers: int) -> tuple[Client, LocalCluster | None]:
    """(a Dask client, its LocalCluster or None): a new cluster (localhost only, no dashboard) or `scheduler`.

    Raises:
        SystemExit(2): Dask is not installed (the `[sweep]` extra), with one line saying how to get it.
    """
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        print("usvs sweep: the Dask sweep needs `pip install 'usvs[sweep]'` (or run in-process with --workers 0)",
              file=sys.stderr)
        raise SystemExit(2) from None

    if scheduler:
        return Client(scheduler), None
    # The nanny puts these in the environment before it spawns a worker, so they are set when the worker
    # imports numpy; variables already in this process's environment take precedence, hence the override.
    env = {k: "1" for k in THREAD_VARIABLES}
    os.environ.update(env)
    dask.config.set({"distributed.nanny.pre-spawn-environ": {**dask.config.get("distributed.nanny.pre-spawn-environ"),
                                                             **env}})
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, worker_dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


def _collect(futures: list, total: int) -> list[dict]:
    """The records of the finished tasks as they complete, with a progress bar (success rate so far)."""
    from distributed import as_completed
    from tqdm import tqdm

    records: list[dict] = []
    with tqdm(total=total, unit="run", desc="sweep") as bar:
        for future in as_completed(futures):
            out = future.result()
            records.extend(out)
            bar.update(len(out))
            done = [r for r in records if r["valid"]]
            if done:
                bar.set_postfix(success=f"{sum(r['converged'] for r in done) / len(done):.0%}")
    return records


def run_dask(specs: list[TrialSpec], config: SweepConfig, workers: int | None, batch: int | None,
             scheduler: str | None) -> tuple[list[dict], dict]:
    """Every trial on Dask, `batch` trials per task (default: about 4 tasks per worker, at most 8)."""
    t0 = time.perf_counter()
    workers = workers or cores()
    client, cluster = start_client(scheduler, workers)
    try:
        n_workers = len(client.scheduler_info(n_workers=-1)["workers"]) if scheduler else workers
        size = batch or max(1, min(8, math.ceil(len(specs) / (4 * max(1, n_workers)))))
        tasks = batches(specs, size)
        client.run(sweep.warm_up, _organs(specs), config.scenes_dir)  # imports, meshes
        info: dict = {"backend": f"dask {scheduler or 'LocalCluster'}", "workers": n_workers, "batch": size,
                      "tasks": len(tasks), "startup_s": time.perf_counter() - t0}
        t1 = time.perf_counter()
        config_future = client.scatter(config, broadcast=True)
        futures = [client.submit(sweep.run_batch, b, config_future, pure=False) for b in tasks]
        records = _collect(futures, len(specs))
        info["run_s"] = time.perf_counter() - t1
        info["workers_env"] = list(client.run(sweep.worker_environment).values())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return records, info


def run_all(specs: list[TrialSpec], config: SweepConfig, workers: int | None = None, batch: int | None = None,
            scheduler: str | None = None) -> tuple[list[dict], dict]:
    """Run every trial: in this process when `workers` is 0, else on Dask; returns (records, timing and
    set-up information: backend, workers, startup_s, run_s, workers_env, …)."""
    if workers == 0:
        return run_serial(specs, config, batch)
    return run_dask(specs, config, workers, batch, scheduler)
