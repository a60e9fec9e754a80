"""Running the sweep's trials: in this process, or on Dask (the optional ``dask``/``distributed`` extra,
imported only here and only when a sweep runs on it).

Dask: a `distributed.LocalCluster` of `workers` processes (default: the usable cores), one thread each,
BLAS/OpenMP limited to one thread before the workers import numpy (the nanny's
``distributed.nanny.pre-spawn-environ``), scheduler, workers and (when asked for) the dashboard on
127.0.0.1 only (`LOOPBACK`); or an existing scheduler (its workers need ``usvs`` installed). Trials are
submitted in batches of one organ; each worker process imports the loop and builds the organ meshes once
(`usvs.analysis.sweep.warm_up`, before the clock) and keeps them for later tasks. The tasks are
`usvs.analysis.sweep.run_batch` and friends, sent by reference. A worker that dies is restarted by its
nanny and its task re-run elsewhere (Dask's own retry); the records of finished tasks are already on disk.

Streaming (`ResultStream`): every finished batch's records are appended to a JSON-lines file at once (one
record per line, flushed and fsynced), after a first line with the sweep's configuration, so a crash, a
killed worker or an interrupted run loses none of the trials done; `read_stream` reads it back (a last line
cut by a crash is dropped) and a resumed sweep (``--resume``) runs only the trials not in it.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from usvs.analysis import sweep
from usvs.analysis.sweep import FIVE_FEATURES, THREAD_VARIABLES, SweepConfig, TrialSpec

#: The only interface the sweep's own cluster binds to: scheduler, workers, nannies and the dashboard.
LOOPBACK = "127.0.0.1"

#: Dask settings of the sweep's own cluster that take CPU from the trials and give the sweep nothing: the workers'
#: statistical profiler (a stack sample of the trial's thread every 10 ms, in the worker's event loop: measured
#: about 60 % of that loop's CPU and ~9 % of a worker's during trials), the event loop's blocked-loop check
#: every 20 ms (a warning only) and the system monitor (the dashboard's CPU/memory plots) every 500 ms.
QUIET_WORKERS: dict[str, object] = {"distributed.worker.profile.enabled": False,
                                    "distributed.admin.tick.interval": "500ms",
                                    "distributed.admin.system-monitor.interval": "2s"}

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


def dask_tasks(specs: list[TrialSpec], size: int, workers: int) -> list[list[TrialSpec]]:
    """The tasks of a Dask sweep in submission order: `batches` of one organ, the organs taken in turn (batch j
    of every organ before batch j + 1 of any), then the trials of the last 2 × workers tasks one per task, so
    the workers run out of work within about one trial of each other (a batch of the slowest organ last would
    leave the other workers idle for its whole length). Every spec once; the records are the same in any order."""
    by_organ: dict[str, list[list[TrialSpec]]] = {}
    for b in batches(specs, size):
        by_organ.setdefault(b[0].organ, []).append(b)
    turns = max((len(v) for v in by_organ.values()), default=0)
    ordered = [v[j] for j in range(turns) for v in by_organ.values() if j < len(v)]
    last = max(len(ordered) - 2 * workers, 0)
    return ordered[:last] + [[spec] for b in ordered[last:] for spec in b]


def _organs(specs: list[TrialSpec]) -> list[str]:
    return list(dict.fromkeys(s.organ for s in specs))


def trial_key(item: TrialSpec | dict) -> tuple[str, str, str, int]:
    """(organ, model, feature set, trial index) of a spec or of its record: what identifies a trial in a sweep
    (a record without a feature set is a five-feature one)."""
    if isinstance(item, dict):
        return item["organ"], item["model"], item.get("features", FIVE_FEATURES), int(item["trial"])
    return item.organ, item.model, item.features, item.index


class StreamMismatch(ValueError):
    """A results stream written by a sweep of another configuration (not resumable into this one)."""


def read_stream(path: Path) -> tuple[dict | None, list[dict]]:
    """(header, records) of a results stream: the configuration line and every whole record line after it.
    A last line that does not parse (cut by a crash in the middle of a write) is dropped; so is a second
    record of the same trial (a task re-run after its worker died)."""
    header, records, seen = None, [], set()
    for number, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines()):
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if number == 0 and "sweep_config" in item:
            header = item
        elif isinstance(item, dict) and "organ" in item and trial_key(item) not in seen:
            seen.add(trial_key(item))
            records.append(item)
    return header, records


class ResultStream:
    """The trial records of a sweep, appended to a JSON-lines file as they finish.

    Args:
        path: the file; created (with its folder) and started with a header line ``{"sweep_config": …}``,
            unless `resume` and it exists.
        config: the sweep's configuration (the header; a resumed stream must have the same one).
        resume: keep the records already in the file (`done`) and append after them.

    Raises:
        StreamMismatch: resuming a file whose header is another configuration's (or has none).
    """

    def __init__(self, path: Path, config: SweepConfig, *, resume: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = {"sweep_config": json.loads(json.dumps(asdict(config), default=float))}
        self.done: list[dict] = []
        if resume and self.path.exists() and self.path.stat().st_size:
            found, self.done = read_stream(self.path)
            if found != header:
                raise StreamMismatch(f"{self.path}: written by a sweep of another configuration "
                                     f"({'no header' if found is None else found['sweep_config']}); cannot resume")
            _cut_partial_line(self.path)
            self._file = self.path.open("a", encoding="utf-8")
        else:
            self._file = self.path.open("w", encoding="utf-8")
            self._write_lines([header])

    def write(self, records: Iterable[dict]) -> None:
        """Append the records (one JSON line each) and push them to the disk."""
        self._write_lines(records)

    def _write_lines(self, items: Iterable[dict]) -> None:
        self._file.write("".join(json.dumps(item, default=float) + "\n" for item in items))
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> ResultStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _cut_partial_line(path: Path) -> None:
    """Truncate the file after its last newline (a line cut by a crash is dropped before appending)."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with path.open("r+b") as f:
            f.truncate(end)


def _sink(stream: ResultStream | None) -> Callable[[list[dict]], None]:
    return (lambda records: None) if stream is None else stream.write


def backend_overhead_per_trial_s(records: list[dict], run_s: float, workers: int) -> float | None:
    """Seconds per trial the backend adds (scheduling, transfer, idle workers at the end): the workers' wall
    time (run_s × workers) less the trials' own (each record's ``wall_s``: build and loop), per trial."""
    if not records:
        return None
    return (run_s * workers - sum(r["wall_s"] for r in records)) / len(records)


def cpu_accounting(records: list[dict], run_s: float, workers: int, client_cpu_s: float | None,
                   workers_cpu_s: float) -> dict:
    """Where the trial phase's time went (seconds over the whole phase, all workers):

    - ``trials_cpu_s``: the trials' own CPU (each record's ``cpu_s``: build and loop, the worker's threads
      included); ``workers_cpu_s``: the worker processes' CPU over the phase, so ``workers_outside_trials_cpu_s``
      is what they spent between trials (receiving tasks, sending records, heartbeats);
    - ``client_cpu_s``: this process's CPU over the phase (the scheduler, the nannies and the client all run
      here for a LocalCluster; None on an external scheduler), taken from the same cores;
    - ``busy_fraction``: the trials' wall clock over the workers' (run_s × workers); ``cpu_fraction_of_wall``:
      the trials' CPU over the workers' wall clock (below busy_fraction when other processes share the cores).
    """
    trials_cpu = sum(r["cpu_s"] for r in records)
    capacity = run_s * workers
    return {"trials_cpu_s": trials_cpu, "workers_cpu_s": workers_cpu_s,
            "workers_outside_trials_cpu_s": workers_cpu_s - trials_cpu, "client_cpu_s": client_cpu_s,
            "busy_fraction": sum(r["wall_s"] for r in records) / capacity if capacity else None,
            "cpu_fraction_of_wall": trials_cpu / capacity if capacity else None}


def run_serial(specs: list[TrialSpec], config: SweepConfig, batch: int | None,
               stream: ResultStream | None = None) -> tuple[list[dict], dict]:
    """Every trial in this process, `batch` (default 8) per mesh-cache batch, each batch's records streamed
    as it finishes; (records, timing info)."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    records: list[dict] = []
    sink = _sink(stream)
    sweep.warm_up(_organs(specs), config.scenes_dir)
    info: dict = {"startup_s": time.perf_counter() - t0}
    with tqdm(total=len(specs), unit="run", desc="sweep") as bar:
        for b in batches(specs, batch or 8):
            out = sweep.run_batch(b, config)
            sink(out)
            records.extend(out)
            bar.update(len(b))
    info["run_s"] = time.perf_counter() - t0 - info["startup_s"]
    info.update(backend="serial (this process)", workers=1, workers_env=[sweep.worker_environment()],
                backend_overhead_per_trial_s=backend_overhead_per_trial_s(records, info["run_s"], 1))
    return records, info


def start_client(scheduler: str | None, workers: int,
                 dashboard_port: int | None = None) -> tuple[Client, LocalCluster | None]:
    """(a Dask client, its LocalCluster or None): a new cluster bound to `LOOPBACK` only (scheduler, workers,
    nannies; the dashboard at LOOPBACK:dashboard_port when a port is given, 0 for any free one, else none),
    or `scheduler`. The sweep's Dask settings (`QUIET_WORKERS`) hold for the new cluster only; the thread variables
    (`THREAD_VARIABLES` = 1) are set in this process's environment too, which the workers' processes inherit.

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
    dashboard = None if dashboard_port is None else f"{LOOPBACK}:{dashboard_port}"
    # The settings hold for this cluster only, and the caller's own Dask configuration is left as it was: the
    # scheduler and the nannies read theirs as they start (inside the block), and the workers get theirs from their
    # nanny (config=), which spawns a restarted worker with them too (the block's settings alone would not reach it).
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {
            **dask.config.get("distributed.nanny.pre-spawn-environ"), **env}, **QUIET_WORKERS}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK,
                               dashboard_address=dashboard, worker_dashboard_address=None, silence_logs=40,
                               config=QUIET_WORKERS)
    return Client(cluster), cluster


def _collect(futures: list, total: int, sink: Callable[[list[dict]], None]) -> list[dict]:
    """The records of the finished tasks as they complete (each task's handed to `sink` at once), with a
    progress bar (success rate so far)."""
    from distributed import as_completed
    from tqdm import tqdm

    records: list[dict] = []
    valid = converged = 0
    with tqdm(total=total, unit="run", desc="sweep") as bar:
        for future in as_completed(futures):
            out = future.result()
            future.release()  # the records are here now: the worker may drop its copy
            sink(out)
            records.extend(out)
            bar.update(len(out))
            valid += sum(r["valid"] for r in out)  # running counts: no pass over every record per task
            converged += sum(r["converged"] for r in out if r["valid"])
            if valid:
                bar.set_postfix(success=f"{converged / valid:.0%}")
    return records


def run_dask(specs: list[TrialSpec], config: SweepConfig, workers: int | None, batch: int | None,
             scheduler: str | None, stream: ResultStream | None = None,
             dashboard_port: int | None = None) -> tuple[list[dict], dict]:
    """Every trial on Dask, `batch` trials per task (default: about 4 tasks per worker, at most 8; the last
    ones a trial each, `dask_tasks`), each task's records streamed as it finishes."""
    t0 = time.perf_counter()
    workers = workers or cores()
    client, cluster = start_client(scheduler, workers, dashboard_port)
    try:
        n_workers = len(client.scheduler_info(n_workers=-1)["workers"]) if scheduler else workers
        size = batch or max(1, min(8, math.ceil(len(specs) / (4 * max(1, n_workers)))))
        tasks = dask_tasks(specs, size, n_workers)
        t_cluster = time.perf_counter()
        client.run(sweep.warm_up, _organs(specs), config.scenes_dir)  # imports, meshes
        info: dict = {"backend": f"dask {scheduler or 'LocalCluster'}", "workers": n_workers, "batch": size,
                      "tasks": len(tasks), "startup_s": time.perf_counter() - t0, "cluster_start_s": t_cluster - t0,
                      "warm_up_s": time.perf_counter() - t_cluster,
                      "dashboard": client.dashboard_link if dashboard_port is not None else None}
        t1, cpu_here0 = time.perf_counter(), time.process_time()
        cpu_workers0 = client.run(sweep.process_cpu_s)
        config_future = client.scatter(config, broadcast=True)
        futures = [client.submit(sweep.run_batch, b, config_future, pure=False) for b in tasks]
        records = _collect(futures, len(specs), _sink(stream))
        info["run_s"] = time.perf_counter() - t1
        cpu_workers1 = client.run(sweep.process_cpu_s)
        info["backend_overhead_per_trial_s"] = backend_overhead_per_trial_s(records, info["run_s"], n_workers)
        info["cpu_accounting"] = cpu_accounting(
            records, info["run_s"], n_workers, time.process_time() - cpu_here0 if cluster is not None else None,
            sum(cpu_workers1[w] - cpu_workers0[w] for w in cpu_workers1 if w in cpu_workers0))
        info["workers_env"] = list(client.run(sweep.worker_environment).values())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return records, info


def run_all(specs: list[TrialSpec], config: SweepConfig, workers: int | None = None, batch: int | None = None,
            scheduler: str | None = None, stream: ResultStream | None = None,
            dashboard_port: int | None = None) -> tuple[list[dict], dict]:
    """Run every trial: in this process when `workers` is 0, else on Dask, streaming the records to `stream`
    as they finish; returns (records, timing and set-up information: backend, workers, startup_s, run_s,
    backend_overhead_per_trial_s, workers_env, …)."""
    if not specs:
        return [], {"backend": "none (every trial done already)", "workers": 0, "startup_s": 0.0, "run_s": 0.0,
                    "backend_overhead_per_trial_s": None, "workers_env": []}
    if workers == 0:
        return run_serial(specs, config, batch, stream)
    return run_dask(specs, config, workers, batch, scheduler, stream, dashboard_port)
