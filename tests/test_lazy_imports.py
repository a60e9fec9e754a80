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
