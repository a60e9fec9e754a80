"""Command line: run one scene and write its outputs.

    python -m usvs.run [SCENE.yaml] [--out DIR] [--duration S] [--no-record] [--seed N] [--spawn]
                       [--set FIELD=VALUE ...]

Without a scene it runs the default scene (the shipped `ellipsoid_exact`, the paper's simulation A
with the exact model); SCENE is a YAML file or the name of a shipped scene (`egg_bmode`,
`tiny/bmode_short`). Outputs in DIR (default `runs/<scene name>/`): `summary.json` (always, the run
contract of docs/design.md), `recording.rrd` (Rerun) and `figure.png` (the paper's four panels) unless
--no-record. Exit codes: 0 the run ran (its status is in the summary), 2 bad scene file or arguments
(one line on stderr naming the file and the field), 1 internal failure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import yaml

from usvs.scene import SceneError, default_scene_path, load_scene, parse_yaml_value

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE = 0, 1, 2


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


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = _ArgumentParser(prog="python -m usvs.run", description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", nargs="?", type=Path, default=None,
                        help="scene YAML file, or a shipped scene's name such as egg_bmode (default: ellipsoid_exact)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<scene name>/)")
    parser.add_argument("--duration", type=_positive_float, default=None,
                        help="simulated seconds (overrides the scene)")
    parser.add_argument("--no-record", action="store_true", help="write neither recording.rrd nor figure.png")
    parser.add_argument("--seed", type=_seed, default=None, help="random seed (overrides the scene)")
    parser.add_argument("--spawn", action="store_true", help="also stream to a Rerun viewer, where one can start")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                        type=_override, help="override a scene field, e.g. --set servo.interaction=boundary "
                        "(VALUE is read as YAML; repeatable)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    return parser.parse_args(argv)


def _write_json_atomic(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=False))
    os.replace(tmp, path)


def run(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    args = parse_args(argv)
    scene_path = args.scene if args.scene is not None else default_scene_path()
    overrides = dict(args.overrides)
    if args.seed is not None:
        overrides["seed"] = args.seed
    try:
        scene = load_scene(scene_path, overrides)
    except SceneError as err:
        print(err, file=sys.stderr)
        return EXIT_USAGE

    out_dir = args.out if args.out is not None else Path("runs") / scene.name
    record = scene.record.enabled and not args.no_record
    wall_start = time.perf_counter()
    try:
        # Imported here so that `--help` and bad scene files answer fast.
        from usvs.output.summary import summary
        from usvs.sim.experiment import build_experiment
        from usvs.sim.loop import run_loop

        try:
            exp = build_experiment(scene, scene_path)
        except SceneError as err:
            print(err, file=sys.stderr)
            return EXIT_USAGE
        out_dir.mkdir(parents=True, exist_ok=True)
        summary_path = out_dir / "summary.json"
        summary_path.unlink(missing_ok=True)  # never leave an older run's summary claiming success
        recorder = _make_recorder(exp, out_dir, spawn=args.spawn) if record else None
        try:
            result = run_loop(exp, duration_s=args.duration, recorder=recorder, progress=not args.quiet)
        finally:
            if recorder is not None:
                recorder.close()
        payload = summary(exp, result, wall_time_s=time.perf_counter() - wall_start)
        if record and scene.record.figure:
            _write_figure(exp, result, out_dir / "figure.png")
        _write_json_atomic(summary_path, payload)
    except Exception:  # an internal failure: say so, exit 1, claim nothing
        traceback.print_exc()
        print(f"usvs.run: internal failure while running {scene_path}", file=sys.stderr)
        return EXIT_INTERNAL

    if not args.quiet:
        from usvs.output.report import print_table

        def features_of(key: str) -> np.ndarray:  # the summary's lists, None → NaN
            values = payload[key]
            return np.full(len(exp.s_star), np.nan) if values is None else np.array(
                [np.nan if v is None else v for v in values])

        print(print_table(features_of("s_initial"), features_of("s_final"), exp.s_star, result.status,
                          exp.feature_set))
        print(f"{result.message}. Outputs in {out_dir}/")
    return EXIT_OK


def _make_recorder(exp, out_dir: Path, *, spawn: bool):
    from usvs.output.record import Recorder

    scene = exp.scene
    bmode = scene.imaging.bmode if scene.imaging.mode == "bmode" else None
    width, depth = scene.field_of_view_m
    return Recorder(
        out_dir / "recording.rrd", model=exp.world.model, organ_mesh=exp.mesh,
        image_width_m=width, image_depth_m=depth,
        contour_star=exp.desired.contour, s_star=exp.s_star, feature_set=exp.feature_set, scene_name=scene.name,
        bmode_image_size=(bmode.depth_px, bmode.width_px, bmode.pixel_size_m) if bmode else None,
        wMs_star=exp.wMs_star, spawn=spawn,
    )


def _write_figure(exp, result, path: Path) -> None:
    from usvs.output.report import reached_contour, write_figure

    first = next((f.contour for f in result.frames if f.contour is not None), None)
    if first is None:
        first = reached_contour(result.frames)
    write_figure(result.frames, path, contour_initial=first, contour_star=exp.desired.contour,
                 title=f"{exp.scene.name}: {result.status}", probe_star=exp.wMs_star[:3, 3],
                 feature_set=exp.feature_set)


def main() -> None:
    raise SystemExit(run())


if __name__ == "__main__":
    main()
