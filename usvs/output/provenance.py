"""Provenance of a run: what produced a run folder, for summary.json (docs/design.md, run contract).

`provenance` gathers the command line, the working directory, the start time, the usvs version and
the versions of the key dependencies (`DEPENDENCIES`, from the installed distributions), the Python
version and platform, and the git commit of the checkout usvs runs from (with whether tracked files
differ from it), or None when usvs is installed outside a git checkout. `Timings` measures the stages
of a run in wall-clock seconds.
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
import time
from datetime import datetime
from importlib import metadata
from pathlib import Path

DEPENDENCIES = ("mujoco", "mink", "daqp", "numpy", "scipy", "trimesh", "rerun-sdk", "opencv-python-headless",
                "pydantic", "pyyaml", "matplotlib")
"""Distributions whose versions are recorded (those that shape a run's numbers or its files)."""
GIT_TIMEOUT_S = 5.0


def distribution_version(name: str) -> str | None:
    """Installed version of distribution `name`, or None if it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, str | None]:
    """``{"usvs": ..., "python": ..., <each of DEPENDENCIES>: ...}`` (None: not installed)."""
    import usvs

    out = {"usvs": distribution_version("usvs") or usvs.__version__, "python": platform.python_version()}
    out.update({name: distribution_version(name) for name in DEPENDENCIES})
    return out


def _git(checkout: Path, *args: str) -> str | None:
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}  # read only: never take the index lock of a shared tree
    try:
        proc = subprocess.run(["git", "-C", str(checkout), *args], capture_output=True, text=True,
                              timeout=GIT_TIMEOUT_S, env=env, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def git_state(package_dir: Path | None = None) -> dict | None:
    """``{"commit": sha, "dirty": bool}`` of the git checkout holding the usvs package, or None when the package
    is not inside one (an installed wheel) or git is missing. ``dirty``: tracked files differ from the commit."""
    if package_dir is None:
        import usvs

        package_dir = Path(usvs.__file__).resolve().parent
    checkout = package_dir.parent
    top = _git(checkout, "rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != checkout:
        return None
    commit = _git(checkout, "rev-parse", "HEAD")
    status = _git(checkout, "status", "--porcelain", "--untracked-files=no")
    if commit is None:
        return None
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def provenance(started_at: float) -> dict:
    """The provenance mapping of summary.json (module docstring); `started_at` is a ``time.time()`` stamp."""
    argv = list(getattr(sys, "orig_argv", sys.argv))
    return {
        "command": shlex.join(argv),
        "cwd": os.getcwd(),
        "started_at": datetime.fromtimestamp(started_at).astimezone().isoformat(timespec="seconds"),
        "versions": versions(),
        "platform": platform.platform(),
        "git": git_state(),
    }


def process_age_s() -> float | None:
    """Seconds since this process started (Linux: ``/proc/self/stat`` start time against CLOCK_BOOTTIME, to the
    clock tick), or None where that cannot be read."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start_s = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22, starttime, counted after the name
        return max(0.0, time.clock_gettime(time.CLOCK_BOOTTIME) - start_s)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


class Timings:
    """Wall-clock seconds of the stages of a run: ``lap(name)`` closes the stage begun at the previous lap
    (or at construction); `as_dict` adds ``total_s``, the time since construction. `since_process_start`
    begins with a ``startup_s`` stage: the interpreter's start and the imports before the run (when known)."""

    def __init__(self, start: float | None = None) -> None:
        self._start = time.perf_counter() if start is None else start
        self._last = self._start
        self.stages: dict[str, float] = {}

    @classmethod
    def since_process_start(cls) -> Timings:
        age = process_age_s()
        timings = cls(None if age is None else time.perf_counter() - age)
        if age is not None:
            timings.lap("startup")
        return timings

    def lap(self, name: str) -> float:
        """Record stage `name` (summed if recorded twice) as ``<name>_s``; returns its seconds."""
        now = time.perf_counter()
        seconds, self._last = now - self._last, now
        self.stages[f"{name}_s"] = self.stages.get(f"{name}_s", 0.0) + seconds
        return seconds

    def mark(self, name: str, at: float) -> None:
        """Record ``<name>_s``: the seconds from the start to `at`, a `time.perf_counter` reading (a moment of a
        stage, not a stage: `total` does not count it twice)."""
        self.stages[f"{name}_s"] = at - self._start

    def skip(self) -> None:
        """Start the next stage now, without recording the time since the last lap."""
        self._last = time.perf_counter()

    def total(self) -> float:
        return time.perf_counter() - self._start

    def as_dict(self) -> dict[str, float]:
        return {**self.stages, "total_s": self.total()}
