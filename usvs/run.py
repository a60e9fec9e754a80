"""Command line: run one scene and write its outputs.

    python -m usvs.run [SCENE.yaml] [--out DIR] [--duration S] [--no-record] [--seed N] [--spawn]
                       [--set FIELD=VALUE ...] [--quiet]

Without a scene it runs the default scene (the shipped `ellipsoid_exact`, the paper's simulation A with the
exact model); SCENE is a YAML file or the name of a shipped scene (`egg_bmode`, `tiny/bmode_short`). Each run
gets a new folder `runs/<scene name>/<YYYYmmdd-HHMMSS>-<n>/` (`runs/<scene name>/latest` names the newest), or
writes into `--out DIR`, whose previous outputs are removed first; a run locks its folder (a second run into
it is refused). Outputs: `summary.json` (always, the run contract of docs/design.md, with the run's
provenance), `recording.rrd` (Rerun) and `figure.png` (the paper's four panels) unless --no-record; each is
written to a temp file and renamed, so an artefact is whole or absent. The last line printed gives the status,
the error-norm ratio, the first warning and the folder (`--quiet` prints only that line). Exit codes: 0 the run
ran (its status is in the summary, whatever it is), 2 bad scene file, arguments or output folder (one line on
stderr), 1 an internal failure (traceback; the summary says `error`) or outputs that cannot be written (a full
disk); 128 + N after signal N (SIGINT, SIGTERM, SIGHUP: the recording is closed, the summary says
`interrupted`).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
import traceback
from contextlib import contextmanager
from pathlib import Path

# The command line never renders with MuJoCo (Rerun draws the recording): unless the user chose an OpenGL
# backend, MuJoCo skips loading one (GLFW) at import, a tenth of a second or more before the first frame.
os.environ.setdefault("MUJOCO_GL", "disable")

import yaml  # noqa: E402  (after the environment MuJoCo reads at import)

from usvs.output.files import OutputError, RunFolder, new_run_folder, write_latest  # noqa: E402
from usvs.output.interrupts import interrupt, uninterrupted  # noqa: E402
from usvs.output.provenance import Timings, provenance  # noqa: E402
from usvs.scene import Scene, SceneError, default_scene_path, load_scene, parse_yaml_value  # noqa: E402

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE = 0, 1, 2
RUNS_ROOT = Path("runs")
"""Where the default run folders go (relative to the working directory)."""
HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
SYNC_INTERVAL_S = 2.0
"""Wall seconds between checks that the recording reaches the disk (a full disk stops the run this soon)."""
RECORDING, FIGURE, SUMMARY = "recording.rrd", "figure.png", "summary.json"
STAGES = ("startup_s", "scene_s", "imports_s", "build_s", "recording_s", "loop_s", "figure_s")
"""The timed stages of a run (summary.json ``timings``, wall seconds, with ``total_s``): startup_s the interpreter and
the imports before `run` (from the process start, where the system tells it), scene_s reading the scene, imports_s
the simulation's imports, build_s the experiment, recording_s the recorder's set-up and close (its logging is part of
loop_s), loop_s the loop, figure_s the figure. Beside them first_frame_s is a moment, not a stage: the seconds from
that start until frame 0's servo step was done (`usvs.sim.loop.RunResult.first_frame_at`): the time to the first
frame, the loop's own set-up (its compiled kernels loaded) included."""


class Interrupted(KeyboardInterrupt):
    """A handled signal arrived (SIGINT, SIGTERM or SIGHUP); `signum` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum


def _interrupt(signum: int, _frame) -> None:
    for sig in HANDLED_SIGNALS:  # a second signal ends the process at once
        signal.signal(sig, signal.SIG_DFL)
    interrupt(Interrupted(signum))  # at once, or after the recorder's send in progress (usvs.output.interrupts)


@contextmanager
def _signals_handled():
    """SIGINT, SIGTERM and SIGHUP raise `Interrupted` inside the block (main thread only)."""
    try:
        previous = {sig: signal.signal(sig, _interrupt) for sig in HANDLED_SIGNALS}
    except ValueError:  # not the main thread: leave the signals alone
        previous = {}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for bad scene files
        print(f"usvs.run: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {value}")
    return value


def _override(text: str) -> tuple[str, object]:
    field, sep, value = text.partition("=")
    if not sep or not field:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        return field.strip(), parse_yaml_value(value)
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f"value of {field!r} is not valid YAML: {value!r}") from None


def parse_args(argv: list[str] | None, prog: str = "python -m usvs.run") -> argparse.Namespace:
    parser = _ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", nargs="?", type=Path, default=None,
                        help="scene YAML file, or a shipped scene's name such as egg_bmode (default: ellipsoid_exact)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder, cleaned of an earlier run's outputs (default: a new folder "
                        "runs/<scene name>/<stamp>-<n>/)")
    parser.add_argument("--duration", type=_positive_float, default=None,
                        help="simulated seconds (overrides the scene)")
    parser.add_argument("--no-record", action="store_true", help="write neither recording.rrd nor figure.png")
    parser.add_argument("--seed", type=_seed, default=None, help="random seed (overrides the scene)")
    parser.add_argument("--spawn", action="store_true", help="also stream to a Rerun viewer, where one can start")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                        type=_override, help="override a scene field, e.g. --set servo.interaction=boundary "
                        "(VALUE is read as YAML; repeatable)")
    parser.add_argument("--quiet", action="store_true", help="print only the final line (no progress bar, no table)")
    return parser.parse_args(argv)


class _SyncedRecorder:
    """The recorder as the loop sees it (``log_frame``); every `SYNC_INTERVAL_S` of wall time it waits until the
    recording is on disk (`usvs.output.record.Recorder.sync`), so a full disk stops the run within seconds."""

    def __init__(self, recorder) -> None:
        self.recorder = recorder
        self._next_sync = time.perf_counter() + SYNC_INTERVAL_S
        self.frames, self.sim_time_s = 0, None  # how far the run got (for a run interrupted in the loop)

    def log_frame(self, rec, data) -> None:
        self.recorder.log_frame(rec, data)
        self.frames, self.sim_time_s = self.frames + 1, float(rec.t)
        if time.perf_counter() >= self._next_sync:
            self.recorder.sync()
            self._next_sync = time.perf_counter() + SYNC_INTERVAL_S


def _is_output_failure(exc: BaseException) -> bool:
    """An output that cannot be written (a full disk, a file size limit), as opposed to a bug."""
    if isinstance(exc, OutputError | OSError):
        return True
    record = sys.modules.get("usvs.output.record")
    return record is not None and isinstance(exc, record.RecordError)


class Session:
    """One run of the command line in its (claimed) folder: build, loop, recording, figure, summary. Every way out
    maps to an exit code and, once the scene is built, a summary that says what happened (module docstring)."""

    def __init__(self, args: argparse.Namespace, scene: Scene, scene_path: Path, overrides: dict,
                 folder: RunFolder, timings: Timings, started: float) -> None:
        self.args, self.scene, self.scene_path, self.overrides = args, scene, scene_path, overrides
        self.folder, self.timings, self.started = folder, timings, started
        self.duration_s = scene.duration_s
        self.record = scene.record.enabled and not args.no_record
        self.exp = self.result = self.recorder = self.guard = None
        self.outputs: list[str] = []

    def execute(self) -> int:
        """Run; returns the exit code."""
        failure = None
        try:
            if not self._build():
                return EXIT_USAGE
            if self.args.out is None:
                write_latest(self.folder)
            self._loop()
            failure = getattr(self.result, "exception", None)  # a bug the loop stopped on, the arm held
            if failure is None:
                self._figure()
                payload = self._payload()
                self._write_summary(payload)
        except Interrupted as stop:
            return self._interrupted(stop)
        except Exception as exc:
            failure = exc
        if failure is not None:
            return self._failed(failure)
        self._print(payload, table=not self.args.quiet)
        return EXIT_OK

    def _build(self) -> bool:
        from usvs.sim.experiment import build_experiment  # here, so that --help and bad scenes answer fast
        from usvs.sim.loop import run_loop  # noqa: F401  (its import time belongs to "imports")

        self.timings.lap("imports")
        try:
            self.exp = build_experiment(self.scene, self.scene_path)
        except SceneError as err:
            print(err, file=sys.stderr)
            return False
        self.timings.lap("build")
        return True

    def _loop(self) -> None:
        from usvs.sim.loop import run_loop

        guard = None
        if self.record:
            self.recorder = _make_recorder(self.exp, self.folder.temp_path(RECORDING), self.overrides,
                                           spawn=self.args.spawn)
            guard = self.guard = _SyncedRecorder(self.recorder)
            self.timings.lap("recording")
        progress = not self.args.quiet and sys.stderr.isatty()
        self.result = run_loop(self.exp, recorder=guard, progress=progress)
        self.timings.lap("loop")
        if self.result.first_frame_at is not None:
            self.timings.mark("first_frame", self.result.first_frame_at)
        if self.recorder is not None:
            self._close_recording()
            self.timings.lap("recording")

    def _close_recording(self) -> None:
        """Close the recording (footer written) and rename it into place; discard it if it cannot be closed. A
        signal arriving meanwhile is raised once the recording is in place (`uninterrupted`): raised from the
        close's last send, it used to skip the flush and have the whole recording discarded."""
        recorder, self.recorder = self.recorder, None
        if recorder is None:
            return
        with uninterrupted():
            try:
                recorder.close()
            except BaseException:
                self.folder.discard(RECORDING)
                raise
            self.folder.commit(RECORDING)
            self.outputs.append(RECORDING)

    def _figure(self) -> None:
        if not (self.record and self.scene.record.figure and self.result.frames):
            return
        path = self.folder.temp_path(FIGURE)
        try:
            _write_figure(self.exp, self.result, path, self.overrides)
        except OSError as err:
            raise OutputError(f"{self.folder.path / FIGURE}: cannot write: {err.strerror or err}") from None
        self.folder.commit(FIGURE)
        self.outputs.append(FIGURE)
        self.timings.lap("figure")

    def _payload(self, status: str | None = None, message: str | None = None, **extra) -> dict:
        """summary.json: the run's summary (or a stub before there is a result) with `status`/`message` replacing
        the loop's when given (kept as loop_status/loop_message), the scene record and the provenance."""
        from usvs.output.summary import scene_record, stub_summary, summary

        if self.result is not None:
            out = summary(self.exp, self.result)
            if status is not None:
                out.update(loop_status=out["status"], loop_message=out["message"], status=status, message=message)
        else:  # how far the loop got, when the recorder saw it
            seen = {} if self.guard is None else {"frames": self.guard.frames, "sim_time_s": self.guard.sim_time_s}
            out = stub_summary(self.scene.name, status, message, **seen)
        out.update(extra)
        out.update(scene_record(self.scene, self.scene_path, self.overrides, self.duration_s))
        out["provenance"] = provenance(self.started)
        return out

    def _write_summary(self, payload: dict) -> None:
        """Timings, outputs and the whole run's wall time into `payload`, then summary.json, written last."""
        payload["outputs"] = [*self.outputs, SUMMARY]
        payload["timings"] = {**dict.fromkeys(STAGES), **self.timings.as_dict()}  # None: a stage not run
        payload["wall_time_s"] = payload["timings"]["total_s"]
        self.folder.write_json(SUMMARY, _json_safe(payload))

    def _print(self, payload: dict, *, table: bool) -> None:
        if table and self.result is not None:
            from usvs.output.report import print_table

            print(print_table(_features(payload, "s_initial"), _features(payload, "s_final"), self.exp.s_star,
                              payload["status"], self.exp.feature_set))
            print(f"{payload['message']}.")
        print(final_line(payload, self.folder.path), flush=True)

    def _salvage_recording(self) -> None:
        """After a stop: keep the recording if it closes whole, else drop its temp file."""
        try:
            self._close_recording()
        except Exception:
            pass

    def _interrupted(self, stop: Interrupted) -> int:
        """A signal: the recording closed and kept, the summary says `interrupted`; exit 128 + signal number."""
        self._salvage_recording()
        where = "during the loop" if self.result is None else "after the loop"
        payload = self._payload("interrupted", f"{stop} {where}" if self.exp is not None else f"{stop} before the run")
        self._write_summary(payload)
        self._print(payload, table=False)
        print(f"usvs.run: {stop}", file=sys.stderr)
        return 128 + stop.signum

    def _failed(self, exc: BaseException) -> int:
        """An output that cannot be written (one line) or a bug (traceback); the summary says `error`; exit 1."""
        self._salvage_recording()
        output = _is_output_failure(exc)
        if output:
            line = f"usvs.run: cannot write the outputs: {exc}"
        else:
            traceback.print_exception(exc)
            line = f"usvs.run: internal failure while running {self.scene_path}: {type(exc).__name__}: {exc}"
        payload = self._payload("error", line.removeprefix("usvs.run: "),
                                exception={"type": type(exc).__name__, "message": str(exc)})
        try:
            self._write_summary(payload)
        except OutputError as err:  # a full disk may refuse the summary too
            line += f" (and {err})"
        else:
            self._print(payload, table=False)
        print(line, file=sys.stderr)
        return EXIT_INTERNAL


def _json_safe(value):
    """`value` with every non-finite float as None (JSON has no NaN), numpy values as Python ones."""
    import numpy as np

    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _features(payload: dict, key: str):
    """A feature vector of the summary as an array, None → NaN."""
    import numpy as np

    values = payload[key]
    n = len(payload["feature_names"])
    return np.full(n, np.nan) if values is None else np.array([np.nan if v is None else v for v in values])


def _other_errors(payload: dict) -> str:
    """", last image X, true sections' Y" when the error the run stopped on is not the last image's own (a feature
    filter) or not the true sections' (an extracted contour); "" when all three agree (geometric imaging)."""
    e1 = payload.get("error_norm_final")
    parts = [(label, payload.get(key)) for label, key in (("last image", "error_norm_final_measured"),
                                                          ("true sections'", "error_norm_final_true"))]
    if e1 is None or all(value is None or abs(value - e1) <= 1e-9 * max(1.0, e1) for _, value in parts):
        return ""
    return "".join(f", {label} {value:.3g}" for label, value in parts if value is not None)


def final_line(payload: dict, folder: Path) -> str:
    """The last line a run prints: status, error norms and their ratio, the first warning, the output folder."""
    from usvs.output.summary import warnings

    e0, e1 = payload.get("error_norm_initial"), payload.get("error_norm_final")
    norms = f"error norm {e0:.3g} → {e1:.3g} (ratio {e1 / e0:.2g})" if e0 and e1 is not None else "error norm —"
    norms += _other_errors(payload)
    found = warnings(payload)
    more = f" (+{len(found) - 1} more)" if len(found) > 1 else ""
    warning = f"warning: {found[0]}{more}" if found else "no warnings"
    return f"{payload['status']}: {norms}; {warning}; outputs in {folder}/"


def run(argv: list[str] | None = None, prog: str = "python -m usvs.run", timings: Timings | None = None) -> int:
    """Run the command line; returns the exit code. `timings` (default: from now) times the run; the entry points
    pass `Timings.since_process_start` so that the whole run counts."""
    timings = Timings() if timings is None else timings
    started = time.time() - timings.total()
    args = parse_args(argv, prog)
    scene_path = args.scene if args.scene is not None else default_scene_path()
    overrides = dict(args.overrides)
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.duration is not None:  # validated with the scene (its budgets), like any other field
        overrides["duration_s"] = args.duration
    try:
        scene = load_scene(scene_path, overrides)
    except SceneError as err:
        print(err, file=sys.stderr)
        return EXIT_USAGE
    timings.lap("scene")
    try:
        folder = RunFolder.claim(args.out) if args.out is not None else new_run_folder(RUNS_ROOT, scene.name)
    except OutputError as err:
        print(f"usvs.run: {err}", file=sys.stderr)
        return EXIT_USAGE
    with _signals_handled():
        session = Session(args, scene, scene_path, overrides, folder, timings, started)
        try:
            code = session.execute()
        finally:
            folder.release()
        if code == EXIT_USAGE and args.out is None:
            _remove_empty(folder.path)
    return code


def _make_recorder(exp, path: Path, overrides: dict, *, spawn: bool):
    from usvs.output.record import Recorder
    from usvs.output.report import RunLabel

    scene = exp.scene
    bmode = scene.bmode_params() if scene.imaging.mode == "bmode" else None
    width, depth = scene.field_of_view_m
    return Recorder(
        path, model=exp.world.model, organ_mesh=exp.mesh, image_width_m=width, image_depth_m=depth,
        contour_star=exp.desired.contour, s_star=exp.s_star, feature_set=exp.feature_set, scene_name=scene.name,
        bmode_image_size=(bmode.depth_px, bmode.width_px, bmode.pixel_size_m) if bmode else None,
        wMs_star=exp.wMs_star, wMo=scene.organ.pose_at(0.0), label=RunLabel.of(scene, overrides),
        interaction_error=exp.scores_interaction, spawn=spawn,
    )


def _write_figure(exp, result, path: Path, overrides: dict) -> None:
    from usvs.output.report import RunLabel, reached_contour, write_figure

    first = next((f.contour for f in result.frames if f.contour is not None), None)
    if first is None:
        first = reached_contour(result.frames)
    write_figure(result.frames, path, contour_initial=first, contour_star=exp.desired.contour,
                 title=f"{exp.scene.name}: {result.status}", probe_star=exp.wMs_star[:3, 3],
                 feature_set=exp.feature_set, label=RunLabel.of(exp.scene, overrides))


def _remove_empty(path: Path) -> None:
    """Remove a new run folder that stayed empty (the run never started), and its scene folder if now empty."""
    for folder in (path, path.parent):
        try:
            folder.rmdir()
        except OSError:
            return


def main() -> None:
    raise SystemExit(run(timings=Timings.since_process_start()))


if __name__ == "__main__":
    main()
