"""Import structure: reading a scene does not import what only the docs, the command line or a fallback need.

Checked in a fresh interpreter (sys.modules of the test process already holds everything)."""

from __future__ import annotations

import json
import subprocess
import sys

import usvs.scene

LAZY_PROBE = """
import json, sys
import usvs.scene
before = sorted(m for m in ("scipy.spatial", "usvs.scene.docs", "usvs.scene.cli") if m in sys.modules)
usvs.scene.load_scene("tiny/ellipsoid_short")
print(json.dumps(before))
"""


def test_import_usvs_scene_skips_scipy_spatial_docs_and_cli():
    out = subprocess.run([sys.executable, "-c", LAZY_PROBE], check=True, capture_output=True, text=True)
    assert json.loads(out.stdout.splitlines()[-1]) == []


def test_lazy_scene_names_resolve_to_their_modules():
    from usvs.scene import cli, docs

    assert usvs.scene.main is cli.main
    assert usvs.scene.schema_text is docs.schema_text
    assert usvs.scene.DOCS_PATH == docs.DOCS_PATH
    assert set(usvs.scene.__all__) <= set(dir(usvs.scene))
    for name in usvs.scene.__all__:
        getattr(usvs.scene, name)


FIRST_FRAME_PROBE = """
import json, sys
from usvs.run import run  # first, as `python -m usvs.run` (it sets MUJOCO_GL before MuJoCo is imported)
import usvs.sim.loop
class FirstFrame(BaseException):  # not an Exception: the command line lets it through
    pass
def first_frame(exp, **kwargs):  # the command line's loop, stopped before its first frame
    raise FirstFrame(sorted(sys.modules))
usvs.sim.loop.run_loop = first_frame
try:
    run(["--no-record", "--quiet", "--duration", "0.04", "--out", sys.argv[1]])
except FirstFrame as stop:
    print(json.dumps(stop.args[0]))
"""

NOT_BEFORE_THE_FIRST_FRAME = (
    "numba", "llvmlite",  # the compiled tick: imported by the loop (usvs.sim.compiled)
    "matplotlib", "rerun",  # figure.png and recording.rrd: not written with --no-record
    "dask", "distributed",  # sweeps
    "scipy.integrate",  # the egg's volume only
    "usvs.imaging.bmode", "usvs.imaging.segment", "usvs.imaging.speckle",  # B-mode imaging only
    "usvs.output.record", "usvs.output.report",
    "skimage", "pymust", "fast_simplification",
    # trimesh and what it imports: the default organ is generated (usvs.imaging.organ_mesh.OrganMesh), trimesh is
    # for mesh files; scipy.spatial's k-d tree for B-mode contours only (scipy.sparse comes with mink's qpsolvers)
    "trimesh", "networkx", "shapely", "rtree", "scipy.spatial", "scipy.optimize",
    "glfw",  # MuJoCo's OpenGL windows: the command line sets MUJOCO_GL=disable (Rerun draws the recording)
)
"""Modules the default scene's first frame must not wait for (a top-level import of one of them is a regression
of the time to the first frame, benchmarks/speed.py)."""


def test_the_default_runs_first_frame_waits_for_no_heavy_module_it_does_not_use(tmp_path):
    """``python -m usvs.run --no-record`` on the default (geometric) scene, stopped where its loop would take the
    first frame (fresh interpreter): none of `NOT_BEFORE_THE_FIRST_FRAME` is imported yet."""
    out = subprocess.run([sys.executable, "-c", FIRST_FRAME_PROBE, str(tmp_path / "run")], check=True,
                         capture_output=True, text=True)
    loaded = set(json.loads(out.stdout.splitlines()[-1]))
    assert {"mink", "usvs.sim.experiment", "usvs.imaging.section"} <= loaded  # the probe stopped after the build
    assert sorted(m for m in NOT_BEFORE_THE_FIRST_FRAME if m in loaded) == []
