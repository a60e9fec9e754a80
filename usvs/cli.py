"""The ``usvs`` console script: one entry point for the command lines of the package.

    usvs run [SCENE] [--out DIR] [--set FIELD=VALUE ...] ...   # = python -m usvs.run
    usvs check SCENE [SCENE ...]                               # = python -m usvs.scene (validate scene files)
    usvs sweep [--trials N] ...                                # the Monte-Carlo sweep of benchmarks/sweep.py
    usvs runs [ROOT] | usvs runs diff A B                      # = python -m usvs.runs

Each subcommand takes the options of the command it stands for (``usvs run --help``) and returns its exit code.
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Callable
from pathlib import Path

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


def sweep_script() -> Path | None:
    """benchmarks/sweep.py of the checkout usvs runs from, or None (an installed package has no benchmarks)."""
    import usvs

    script = Path(usvs.__file__).resolve().parent.parent / "benchmarks" / "sweep.py"
    return script if script.is_file() else None


def _sweep(argv: list[str]) -> int:
    try:  # the sweep's command line, once it lives in the package
        from usvs.analysis.sweep_cli import main  # type: ignore[import-not-found]
    except ImportError:
        script = sweep_script()
        if script is None:
            print("usvs sweep: the sweep's command line (benchmarks/sweep.py) is only in a source checkout",
                  file=sys.stderr)
            return 2
        main = runpy.run_path(str(script))["main"]
    program, sys.argv[0] = sys.argv[0], "usvs sweep"  # the script's argparse names itself after argv[0]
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
