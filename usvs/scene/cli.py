"""``python -m usvs.scene [--schema | --write-docs] [SCENE ...]``: check scene files, export the schema.

A SCENE is a file or a shipped scene's name (``egg_bmode``). Exit status 0 when every scene is valid,
2 on the first bad one (its one-line `SceneError` on stderr) or without anything to do.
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
    args = parser.parse_args(argv)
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
