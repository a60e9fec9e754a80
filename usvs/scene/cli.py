"""``python -m usvs.scene [--schema | --write-docs] [--suggest MESH_OR_SCENE] [SCENE ...]``: check scene files,
export the schema, suggest probe poses.

A SCENE is a file or a shipped scene's name (``egg_bmode``). Exit status 0 when every scene is valid,
2 on the first bad one (its one-line `SceneError` on stderr) or without anything to do. ``--suggest`` prints a
desired and a reachable initial probe pose as YAML to paste into a scene (`usvs.scene.suggest`); a bad mesh or
scene exits 2 with one line.
"""

from __future__ import annotations

import argparse
import sys

from usvs.scene.docs import DOCS_PATH, SCHEMA_PATH, schema_text, write_docs
from usvs.scene.errors import SceneError
from usvs.scene.loader import load_scene


def main(argv: list[str] | None = None) -> int:
    """Run the command line with `argv` (default: sys.argv[1:]); returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m usvs.scene", description="Check scene files; export the schema.")
    parser.add_argument("scenes", nargs="*", help="scene files (or shipped scene names) to validate")
    parser.add_argument("--schema", action="store_true", help="print the JSON schema of scene files")
    parser.add_argument("--write-docs", action="store_true", help="rewrite docs/scene.schema.json and the table")
    parser.add_argument("--suggest", metavar="MESH_OR_SCENE",
                        help="print a desired and a reachable initial probe pose (scene YAML) for a mesh or a scene")
    parser.add_argument("--units", choices=("m", "cm", "mm"), default="m", help="--suggest MESH: the mesh's units")
    parser.add_argument("--repair", choices=("none", "fill", "voxel"), default="none",
                        help="--suggest MESH: organ.repair for an open mesh")
    parser.add_argument("--repair-pitch-m", type=float, default=None, help="--suggest MESH: organ.repair_pitch_m")
    parser.add_argument("--offset-mm", type=float, default=10.0, help="--suggest: initial pose distance (mm)")
    parser.add_argument("--offset-deg", type=float, default=10.0, help="--suggest: initial pose angle (degrees)")
    args = parser.parse_args(argv)
    if args.suggest is not None:
        return _suggest(args)
    if args.schema:
        sys.stdout.write(schema_text())
    if args.write_docs:
        write_docs()
        print(f"wrote {SCHEMA_PATH} and the field table of {DOCS_PATH}")
    status = 0
    for path in args.scenes:
        try:
            scene = load_scene(path)
        except SceneError as exc:
            print(exc, file=sys.stderr)
            status = 2
        else:
            print(f"{path}: ok ({scene.name}, {scene.organ.type}, {scene.imaging.mode}, {scene.servo.interaction})")
    if not (args.schema or args.write_docs or args.scenes):
        parser.print_usage(sys.stderr)
        return 2
    return status


def _suggest(args: argparse.Namespace) -> int:
    """``--suggest``: the YAML on stdout (status 0), or the one-line error on stderr (status 2)."""
    from usvs.scene.suggest import suggest, suggestion_yaml

    try:
        found = suggest(args.suggest, units=args.units, repair=args.repair, repair_pitch_m=args.repair_pitch_m,
                        offset_m=args.offset_mm * 1e-3, offset_deg=args.offset_deg)
    except SceneError as exc:
        print(exc, file=sys.stderr)
        return 2
    sys.stdout.write(suggestion_yaml(found, args.suggest))
    return 0
