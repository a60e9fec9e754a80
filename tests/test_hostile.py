"""Hostile input: every bad or extreme scene is refused with one line naming the file and the field.

Each case writes a scene (or points at a hostile file) and checks that it is refused the way the README
promises: a `SceneError` whose text is exactly one line, starting with the scene file and naming the
field (in process: `load_scene`, then `build_experiment` where the fault only shows once built), or, for
the command-line cases, exit status 2, one stderr line naming the file and the field, no traceback and
no summary written. Every case is bounded in time (an alarm in process, a timeout for a subprocess)
and in memory (an address-space limit), so a regression fails instead of hanging or swapping.

Classes (the prefix of each case id): file (what the scene path is), yaml (structure), strict (YAML 1.1
coercions), range (physically meaningless sizes and poses), budget (sizes that drive memory or time),
version (scene format), build (faults only found while building: arm model, mesh file), cli.
"""

from __future__ import annotations

import contextlib
import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
import yaml

from usvs.resources import DEFAULT_ARM_PATH, shipped_scene
from usvs.scene import SceneError, load_scene

BASE = shipped_scene("tiny/ellipsoid_short")
BMODE_BASE = shipped_scene("tiny/bmode_short")
IN_PROCESS_SECONDS = 15
IN_PROCESS_EXTRA_BYTES = 2 << 30
CLI_SECONDS = 60
CLI_ADDRESS_SPACE = 6 << 30


# ---------------------------------------------------------------------------------------------
# Bounds on every case.


def _address_space() -> int:
    """Current virtual memory size of this process in bytes (VmSize)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


class CaseTimeout(BaseException):
    """Raised by the alarm of `bounded`: a BaseException, so that no `except Exception` (or OSError) in the
    code under test swallows it."""


@contextlib.contextmanager
def bounded(seconds: int = IN_PROCESS_SECONDS, extra_bytes: int = IN_PROCESS_EXTRA_BYTES) -> Iterator[None]:
    """Run the block with an alarm after `seconds` and at most `extra_bytes` more address space."""

    def timeout(signum: int, frame: Any) -> None:
        raise CaseTimeout(f"case took more than {seconds} s")

    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    previous = signal.signal(signal.SIGALRM, timeout)
    limit = _address_space() + extra_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        signal.signal(signal.SIGALRM, previous)


def _limit_child() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CLI_ADDRESS_SPACE, CLI_ADDRESS_SPACE))


# ---------------------------------------------------------------------------------------------
# Writing hostile scenes.


def _base_data(base: Path) -> dict:
    return yaml.safe_load(base.read_text())


def _set(data: dict, dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def scene_text(patch: dict[str, Any] | None = None, raw: str = "", base: Path = BASE) -> str:
    """The base scene with `patch` (dotted key → value) applied, and `raw` YAML text replacing the whole
    top-level section it starts with (for values that must be written verbatim, such as ``gain: 1:30``)."""
    data = _base_data(base)
    for dotted, value in (patch or {}).items():
        _set(data, dotted, value)
    if raw:
        data.pop(raw.split(":", 1)[0].strip(), None)
    return yaml.safe_dump(data, sort_keys=False) + raw


@dataclass(frozen=True)
class Case:
    """One hostile input: how to make the scene file (in `tmp_path`), the field the refusal must name, and
    whether the experiment must be built to see the fault."""

    id: str
    make: Callable[[Path], Path]
    field: str
    build: bool = False
    cli_args: tuple[str, ...] = ()


def text_case(id: str, field: str, patch: dict | None = None, raw: str = "", *, base: Path = BASE,
              build: bool = False) -> Case:
    def make(tmp: Path) -> Path:
        path = tmp / "scene.yaml"
        path.write_text(scene_text(patch, raw, base))
        return path

    return Case(id, make, field, build)


def file_case(id: str, field: str, make: Callable[[Path], Path], *, build: bool = False) -> Case:
    return Case(id, make, field, build)


def _fifo(tmp: Path) -> Path:
    path = tmp / "scene.yaml"
    os.mkfifo(path)
    return path


def _bytes(name: str, content: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.write_bytes(content)
        return path

    return make


def _deep_flow(tmp: Path) -> Path:
    path = tmp / "scene.yaml"
    path.write_text(scene_text() + "description: " + "[" * 3000 + "]" * 3000 + "\n")
    return path


def _deep_block(tmp: Path) -> Path:
    path = tmp / "scene.yaml"
    body = "".join(" " * i + f"k{i}:\n" for i in range(600)) + " " * 600 + "end: 1\n"
    path.write_text(scene_text() + "extra:\n" + "".join(" " + line + "\n" for line in body.splitlines()))
    return path


def _big_file(tmp: Path) -> Path:
    path = tmp / "scene.yaml"
    path.write_text(scene_text() + "# " + "x" * (3 << 20) + "\n")
    return path


def _alias_bomb(tmp: Path) -> Path:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    path = tmp / "scene.yaml"
    path.write_text(scene_text() + "bomb:\n" + "".join(f"  {line}\n" for line in lines))
    return path


def _symlink_to(target: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / "scene.yaml"
        path.symlink_to(target)
        return path

    return make


def _with_arm(content: str | bytes | None, *, fifo: bool = False) -> Callable[[Path], Path]:
    """A scene whose robot.model is a file with this content (a FIFO when asked)."""

    def make(tmp: Path) -> Path:
        arm = tmp / "arm.xml"
        if fifo:
            os.mkfifo(arm)
        elif isinstance(content, bytes):
            arm.write_bytes(content)
        else:
            arm.write_text(content)
        path = tmp / "scene.yaml"
        path.write_text(scene_text({"robot.model": "arm.xml"}))
        return path

    return make


def _with_mesh(mesh_file: str, patch: dict | None = None, *, base: Path = BASE,
               writer: Callable[[Path], None] | None = None) -> Callable[[Path], Path]:
    """A scene of type mesh whose file is written by `writer` (default: a closed 2 cm icosphere, 1280 faces)."""

    def make(tmp: Path) -> Path:
        target = tmp / mesh_file
        if writer is None:
            trimesh.creation.icosphere(subdivisions=3, radius=0.02).export(target)
        else:
            writer(target)
        organ = {"type": "mesh", "file": mesh_file, "pose": _base_data(base)["organ"]["pose"]}
        data = {"organ": organ, "servo.model.semi_axes_m": [0.02, 0.02, 0.02], **(patch or {})}
        path = tmp / "scene.yaml"
        path.write_text(scene_text(data, base=base))
        return path

    return make


def _write_text(content: str) -> Callable[[Path], None]:
    return lambda path: path.write_text(content)


_TRUNCATED_ARM = DEFAULT_ARM_PATH.read_text()[: len(DEFAULT_ARM_PATH.read_text()) // 2]
_BIG = 1e308
_TINY = 5e-324

CASES = [
    # --- file: what the scene path is
    file_case("file-empty", "empty", _bytes("scene.yaml", b"")),
    file_case("file-fifo", "not a regular file", _fifo),
    file_case("file-dev-zero", "not a regular file", lambda tmp: Path("/dev/zero")),
    file_case("file-symlink-dev-zero", "not a regular file", _symlink_to("/dev/zero")),
    file_case("file-directory", "directory", lambda tmp: tmp),
    file_case("file-too-big", "limits.scene_file_bytes", _big_file),
    file_case("file-binary", "UTF-8", _bytes("scene.yaml", bytes(range(256)) * 8)),
    file_case("file-missing", "not found", lambda tmp: tmp / "nothing.yaml"),
    # --- yaml: structure
    file_case("yaml-deep-flow", "nesting", _deep_flow),
    file_case("yaml-deep-block", "nesting", _deep_block),
    file_case("yaml-alias-bomb", "bomb", _alias_bomb),
    file_case("yaml-top-list", "mapping", _bytes("scene.yaml", b"- a\n- b\n")),
    file_case("yaml-python-tag", "YAML", _bytes("scene.yaml", b"name: !!python/object/apply:os.system [echo]\n")),
    file_case("yaml-syntax", "YAML", _bytes("scene.yaml", b"organ: {type: [\n")),
    text_case("yaml-duplicate-key", "duplicate", raw="servo:\n  gain: 1.0\n  gain: 2.0\n"),
    text_case("yaml-unknown-key", "servo.gian", raw="servo:\n  gian: 1.0\n"),
    # --- strict: YAML 1.1 coercions
    text_case("strict-sexagesimal-int", "servo.gain", raw="servo:\n  gain: 1:30\n"),
    text_case("strict-sexagesimal-float", "servo.gain", raw="servo:\n  gain: 1:30.5\n"),
    text_case("strict-sexagesimal-seed", "seed", raw="seed: 190:20:30\n"),
    *[text_case(f"strict-bool-{word}", "record.enabled", raw=f"record:\n  enabled: {word}\n")
      for word in ("yes", "no", "on", "off", "y", "n", "Yes", "OFF")],
    text_case("strict-octal", "seed", raw="seed: 017\n"),
    text_case("strict-hex", "seed", raw="seed: 0x1f\n"),
    text_case("strict-binary", "seed", raw="seed: 0b11\n"),
    text_case("strict-underscore-int", "seed", raw="seed: 1_000\n"),
    text_case("strict-underscore-float", "servo.gain", raw="servo:\n  gain: 1_0.5\n"),
    text_case("strict-date", "description", raw="description: 2001-01-01\n"),
    text_case("strict-inf", "servo.gain", raw="servo:\n  gain: .inf\n"),
    text_case("strict-nan", "servo.gain", raw="servo:\n  gain: .nan\n"),
    text_case("strict-string-number", "servo.gain", {"servo.gain": "1.5"}),
    text_case("strict-bool-number", "servo.gain", {"servo.gain": True}),
    text_case("strict-float-seed", "seed", {"seed": 1.5}),
    # --- range: physically meaningless sizes and poses
    text_case("range-organ-position-1e308", "organ.pose.position_m[0]", {"organ.pose.position_m": [_BIG, 0.0, 0.2]}),
    text_case("range-organ-position-far", "organ.pose.position_m[2]", {"organ.pose.position_m": [0.45, 0.0, 50.0]}),
    text_case("range-initial-position-1e308", "initial.pose.position_m[1]",
              {"initial.pose.position_m": [0.0, -_BIG, 0.04]}),
    text_case("range-desired-rotation-1e308", "desired.pose.rotation_deg[0]",
              {"desired.pose.rotation_deg": [_BIG, 0.0, 0.0]}),
    text_case("range-semi-axes-1e-300", "organ.semi_axes_m[0]", {"organ.semi_axes_m": [1e-300, 0.025, 0.04]}),
    text_case("range-semi-axes-5e-324", "organ.semi_axes_m[1]", {"organ.semi_axes_m": [0.01, _TINY, 0.04]}),
    text_case("range-semi-axes-1e308", "organ.semi_axes_m[2]", {"organ.semi_axes_m": [0.01, 0.025, _BIG]}),
    text_case("range-model-semi-axes-1e-300", "servo.model.semi_axes_m[0]",
              {"servo.model.semi_axes_m": [1e-300, 0.025, 0.04]}),
    text_case("range-resolution-5e-324", "organ.resolution_m", {"organ.resolution_m": _TINY}),
    text_case("range-image-width-1e308", "probe.image_width_m", {"probe.image_width_m": _BIG}),
    text_case("range-calibration-1e308", "probe.calibration_error.position_m[0]",
              {"probe.calibration_error": {"position_m": [_BIG, 0.0, 0.0]}}),
    text_case("range-motion-amplitude-1e308", "organ.motion.amplitude_m[0]",
              {"organ.motion": {"amplitude_m": [_BIG, 0.0, 0.0]}}),
    text_case("range-motion-frequency-1e308", "organ.motion.frequency_hz",
              {"organ.motion": {"amplitude_m": [0.001, 0.0, 0.0], "frequency_hz": _BIG}}),
    text_case("range-contour-noise-1e308", "imaging.contour_noise_m", {"imaging.contour_noise_m": _BIG}),
    text_case("range-pose-noise-1e308", "servo.model.pose_noise.position_m",
              {"servo.model.pose_noise": {"position_m": _BIG}}),
    text_case("range-pixel-size-1e-300", "imaging.bmode.pixel_size_m", {"imaging.bmode.pixel_size_m": 1e-300},
              base=BMODE_BASE),
    text_case("range-aperture-1e3", "imaging.bmode.aperture_m", {"imaging.bmode.aperture_m": 1e3},
              base=BMODE_BASE),
    text_case("range-elevation-aperture-5e-324", "imaging.bmode.elevation_aperture_m",
              {"imaging.bmode.elevation_aperture_m": _TINY}, base=BMODE_BASE),
    # --- budget: sizes that drive memory or time, checked before anything is allocated
    text_case("budget-resolution-1e-5", "organ.resolution_m", {"organ.resolution_m": 1e-5}),
    text_case("budget-semi-axes-10m", "limits.mesh_faces",
              {"organ.semi_axes_m": [10.0, 10.0, 10.0], "organ.resolution_m": 0.004}),
    text_case("budget-physics-dt-1e-300", "rates.physics_dt_s", {"rates.physics_dt_s": 1e-300}),
    text_case("budget-physics-dt-5e-324", "rates.physics_dt_s", {"rates.physics_dt_s": _TINY}),
    text_case("budget-duration-1e9", "duration_s", {"duration_s": 1e9}),
    text_case("budget-duration-1e308", "duration_s", {"duration_s": _BIG}),
    text_case("budget-image-hz-1e308", "rates", {"rates.image_hz": _BIG, "rates.control_hz": _BIG}),
    text_case("budget-image-pixels", "limits.image_pixels",
              {"imaging.bmode.width_px": 100000, "imaging.bmode.depth_px": 100000}, base=BMODE_BASE),
    text_case("budget-speckle-frequency", "limits.speckle_elements",
              {"imaging.bmode.frequency_mhz": 50.0, "imaging.bmode.scatterers_per_cell": 100.0,
               "imaging.bmode.bandwidth": 2.0, "imaging.bmode.receive_f_number": 0.5,
               "imaging.bmode.transmit_f_number": 0.5, "imaging.bmode.pixel_size_m": 2e-5,
               "imaging.bmode.medium_speckle": True}, base=BMODE_BASE),
    text_case("budget-memory", "limits.memory_bytes",
              {"duration_s": 3000.0, "imaging.bmode.width_px": 1500, "imaging.bmode.depth_px": 1500},
              base=BMODE_BASE),
    text_case("budget-recording", "limits.recording_bytes",
              {"duration_s": 3000.0, "imaging.bmode.width_px": 1500, "imaging.bmode.depth_px": 1500,
               "limits.memory_bytes": 10**12}, base=BMODE_BASE),
    text_case("budget-limit-not-integer", "limits.mesh_faces", {"limits.mesh_faces": "many"}),
    text_case("budget-limit-zero", "limits.frames", {"limits.frames": 0}),
    # --- version: the scene format
    text_case("version-newer", "version", {"version": 99}),
    text_case("version-older", "version", {"version": 0}),
    text_case("version-string", "version", {"version": "1"}),
    # --- build: faults found while building the experiment
    file_case("build-arm-not-mjcf", "robot.model", _with_arm("hello, not an MJCF\n"), build=True),
    file_case("build-arm-truncated", "robot.model", _with_arm(_TRUNCATED_ARM), build=True),
    file_case("build-arm-binary", "robot.model", _with_arm(bytes(range(256))), build=True),
    file_case("build-arm-empty", "robot.model", _with_arm(""), build=True),
    file_case("build-arm-fifo", "robot.model", _with_arm(None, fifo=True), build=True),
    file_case("build-mesh-scale-1e300", "organ.scale", _with_mesh("organ.stl", {"organ.scale": 1e300}), build=True),
    file_case("build-mesh-scale-1e-300", "organ.scale", _with_mesh("organ.stl", {"organ.scale": 1e-300}),
              build=True),
    file_case("build-mesh-scale-too-big", "organ.scale", _with_mesh("organ.stl", {"organ.scale": 1e3}),
              build=True),
    file_case("build-mesh-stl-faces", "limits.mesh_faces", _with_mesh("organ.stl", {"limits.mesh_faces": 100}),
              build=True),
    file_case("build-mesh-obj-faces", "limits.mesh_faces", _with_mesh("organ.obj", {"limits.mesh_faces": 100}),
              build=True),
    file_case("build-mesh-not-a-mesh", "organ.file", _with_mesh("organ.stl", writer=_write_text("solid x\n")),
              build=True),
    file_case("build-mesh-speckle", "limits.speckle_elements",
              _with_mesh("organ.stl", {"imaging.bmode.frequency_mhz": 50.0, "imaging.bmode.scatterers_per_cell": 100.0,
                                       "imaging.bmode.bandwidth": 2.0, "imaging.bmode.receive_f_number": 0.5,
                                       "imaging.bmode.transmit_f_number": 0.5, "imaging.bmode.pixel_size_m": 2e-5},
                         base=BMODE_BASE), build=True),
]


def _check_refusal(message: str, path: Path, want: str) -> None:
    assert "\n" not in message.strip(), f"not one line: {message!r}"
    assert "Traceback" not in message
    assert message.startswith(str(path)), f"does not start with the file: {message!r}"
    assert want.lower() in message.lower(), f"does not name {want!r}: {message!r}"


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_refused_in_process(case: Case, tmp_path: Path) -> None:
    """load_scene (and build_experiment for build cases) raises one SceneError line naming file and field."""
    path = case.make(tmp_path)
    with bounded():
        try:
            scene = load_scene(path)
            if case.build:
                from usvs.sim.experiment import build_experiment

                build_experiment(scene, path)
        except SceneError as err:
            message = str(err)
        else:
            pytest.fail(f"accepted: {path}")
    _check_refusal(message, path, case.field)


def test_case_count() -> None:
    """The issue asks for at least 60 hostile cases."""
    assert len(CASES) + len(CLI_CASES) >= 60


# ---------------------------------------------------------------------------------------------
# Command-line cases: exit 2, one stderr line, no traceback, no summary.


CLI_CASES = [
    file_case("cli-fifo", "not a regular file", _fifo),
    file_case("cli-dev-zero", "not a regular file", lambda tmp: Path("/dev/zero")),
    file_case("cli-deep-nesting", "nesting", _deep_flow),
    text_case("cli-sexagesimal", "servo.gain", raw="servo:\n  gain: 1:30\n"),
    Case("cli-physics-dt-1e-300", lambda tmp: BASE, "rates.physics_dt_s",
         cli_args=("--set", "rates.physics_dt_s=1e-300")),
    *[Case(f"cli-duration-{text}", lambda tmp: BASE, "duration_s", cli_args=("--duration", text))
      for text in ("1e9", "1e308")],
    file_case("cli-arm-truncated", "robot.model", _with_arm(_TRUNCATED_ARM)),
]


@pytest.mark.parametrize("case", CLI_CASES, ids=[case.id for case in CLI_CASES])
def test_refused_by_cli(case: Case, tmp_path: Path) -> None:
    """python -m usvs.run: exit 2, one stderr line naming the file and the field, no traceback, no summary."""
    path = case.make(tmp_path)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "usvs.run", str(path), "--out", str(out), "--no-record", "--quiet",
               *case.cli_args]
    done = subprocess.run(command, capture_output=True, text=True, timeout=CLI_SECONDS, preexec_fn=_limit_child,
                          stdin=subprocess.DEVNULL, cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr[-2000:]
    assert len(lines) == 1, done.stderr[-2000:]
    _check_refusal(lines[0], path, case.field)
    assert not (out / "summary.json").exists()


def test_bounded_catches_a_runaway_allocation() -> None:
    """The in-process bound turns an allocation beyond it into MemoryError (so a regression cannot swap)."""
    with pytest.raises(MemoryError), bounded(extra_bytes=256 << 20):
        np.ones(1 << 30, dtype=np.uint8)


# ---------------------------------------------------------------------------------------------
# An unexpected exception inside the loop: status error naming the frame, the arm held, the exception kept.


def test_exception_in_the_loop_stops_with_error_naming_the_frame() -> None:
    """A bug raised at frame 2 (here a control law that divides by zero) ends the run with status error, the
    message naming the frame, time and exception, the exception on the result, and the arm held still."""
    from usvs.sim.experiment import build_experiment
    from usvs.sim.loop import run_loop
    from usvs.sim.world import joint_positions
    from usvs.vision.servo import CONTROL_LAWS, PseudoInverseLaw

    class FaultyLaw(PseudoInverseLaw):
        calls = 0

        def twist(self, *args: Any, **kwargs: Any) -> Any:
            FaultyLaw.calls += 1
            if FaultyLaw.calls == 3:
                return 1.0 / 0.0
            return super().twist(*args, **kwargs)

    with CONTROL_LAWS.scoped():
        CONTROL_LAWS.register("faulty", FaultyLaw)
        scene = load_scene(BASE, {"servo.law": "faulty", "convergence.tolerance": 1e-6})
        exp = build_experiment(scene, BASE)
        with bounded():
            result = run_loop(exp)
    assert result.status == "error"
    assert result.message.startswith("internal error at frame 2 (t = 0.080 s): ZeroDivisionError")
    assert isinstance(result.exception, ZeroDivisionError)
    assert result.status_frame == 2 and len(result.frames) == 2
    world = exp.world
    np.testing.assert_array_equal(world.data.ctrl[world.actuator_ids], joint_positions(world))
