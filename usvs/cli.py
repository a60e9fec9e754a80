"""The ``usvs`` console script: one entry point for the command lines of the package.

    usvs run [SCENE] [--out DIR] [--set FIELD=VALUE ...] ...   # = python -m usvs.run
    usvs check SCENE [SCENE ...]                               # = python -m usvs.scene (validate scene files)
    usvs sweep [--trials N] ...                                # the Monte-Carlo sweep (usvs.analysis.sweep_cli)
    usvs runs [ROOT] | usvs runs diff A B                      # = python -m usvs.runs

Each subcommand takes the options of the command it stands for (``usvs run --help``) and returns its exit code.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

USAGE = __doc__.split("\n\n")[1].rstrip()


def _run(argv: list[str]) -> int:
    from usvs.output.provenance import Timings
    from usvs.run import run

    return run(argv, prog="usvs run", timings=Timings.since_process_start())


def _check(argv: list[str]) -> int:
    from usvs.scene.cli import main

    return main(argv)


def _runs(argv: list[str]) -> int:
    from usvs.runs import main

    return main(argv, prog="usvs runs")


def _sweep(argv: list[str]) -> int:
    """The Monte-Carlo sweep (`usvs.analysis.sweep_cli`; Dask with the `[sweep]` extra, or --workers 0)."""
    from usvs.analysis.sweep_cli import main

    program, sys.argv[0] = sys.argv[0], "usvs sweep"  # the sweep's argparse names itself after argv[0]
    try:
        return int(main(argv) or 0)
    finally:
        sys.argv[0] = program


COMMANDS: dict[str, Callable[[list[str]], int]] = {"run": _run, "check": _check, "sweep": _sweep, "runs": _runs}


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``usvs COMMAND ARGS...``; returns the exit code (2 for an unknown command)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage:\n{USAGE}", file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    command = COMMANDS.get(argv[0])
    if command is None:
        print(f"usvs: unknown command {argv[0]!r} (choose from {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    try:
        return command(argv[1:])
    except SystemExit as stop:  # argparse inside a subcommand
        return stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 2)


def console() -> None:
    """Entry point of the ``usvs`` script."""
    raise SystemExit(main())


if __name__ == "__main__":
    console()
