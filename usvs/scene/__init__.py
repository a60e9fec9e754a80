"""Scene files: one YAML file describes one whole experiment, validated into a frozen `Scene`.

``load_scene(path)`` reads a file (or a shipped scene by name, ``load_scene("egg_bmode")``) and returns
the frozen `Scene`, or raises `SceneError`, one line naming the file and the dotted field:
``scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)``. `docs/scenes.md` is the reference.

The package, one concept a module:

- `usvs.scene.schema`: the models, one per section (`Scene`, `Organ`, `Servo`, …);
- `usvs.scene.values`: value types (strict numbers, registry names, sections made from a dataclass);
- `usvs.scene.loader`: reading files (strict YAML, overrides, shipped scenes by name);
- `usvs.scene.errors`: `SceneError` and the one-line translation of pydantic's errors;
- `usvs.scene.probe_poses`: the probe poses' three forms (θu, look_at, principal);
- `usvs.scene.docs`: the JSON schema and the field table of docs/scenes.md;
- `usvs.scene.suggest`: suggested desired and initial probe poses for a mesh or a scene;
- `usvs.scene.cli`: ``python -m usvs.scene [--schema | --write-docs] [--suggest MESH_OR_SCENE] [SCENE ...]``.

Regenerate the JSON schema and the field table of docs/scenes.md with
``python -m usvs.scene --write-docs`` (or print the schema: ``python -m usvs.scene --schema``).
"""

from __future__ import annotations

from usvs.lazy import lazy_attributes
from usvs.scene.errors import SceneError
from usvs.scene.loader import default_scene_path, load_scene, parse_yaml_value
from usvs.scene.schema import (
    AdaptiveGain,
    BMode,
    Convergence,
    Desired,
    EstimateModel,
    Imaging,
    Initial,
    Motion,
    Organ,
    Pose,
    PoseNoise,
    Probe,
    Rates,
    Record,
    Robot,
    Scene,
    Servo,
)

__all__ = [
    "DOCS_PATH",
    "REPO_ROOT",
    "SCHEMA_PATH",
    "AdaptiveGain",
    "BMode",
    "Convergence",
    "Desired",
    "EstimateModel",
    "Imaging",
    "Initial",
    "Motion",
    "Organ",
    "Pose",
    "PoseNoise",
    "Probe",
    "Rates",
    "Record",
    "Robot",
    "Scene",
    "SceneError",
    "Servo",
    "default_scene_path",
    "docs_with_table",
    "load_scene",
    "main",
    "parse_yaml_value",
    "scene_json_schema",
    "scene_reference_table",
    "schema_text",
]

#: Names imported on first use: the JSON schema, the docs table and the command line (pydantic's schema
#: generation and argparse) are not needed to load and run a scene.
_LAZY = {
    "main": "usvs.scene.cli",
    **{name: "usvs.scene.docs" for name in ("DOCS_PATH", "REPO_ROOT", "SCHEMA_PATH", "docs_with_table",
                                           "scene_json_schema", "scene_reference_table", "schema_text")},
}


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, __all__)
