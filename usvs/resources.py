"""Files shipped inside the package: the arm model, the heart mesh and the shipped scenes.

Found with `importlib.resources`, so a regular (non-editable) `pip install .` runs the shipped scenes
from any folder. `models/` holds the MJCF and meshes (with the script that generates each generated
mesh), `scenes/` the YAML scenes (`scenes/tiny/` the short ones the tests run), found by file or by name
(`shipped_scene("egg_bmode")`).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

PACKAGE_ROOT = Path(str(files("usvs")))
MODELS_DIR = PACKAGE_ROOT / "models"
SCENES_DIR = PACKAGE_ROOT / "scenes"

DEFAULT_ARM_PATH = MODELS_DIR / "arm.xml"
"""The UR5e-like arm with its probe (`models/arm.xml`)."""
HEART_PATH = MODELS_DIR / "heart.ply"
"""The heart-like organ mesh (`models/heart.ply`, made by `models/make_heart.py`)."""
CT_LIKE_MESHES = {name: MODELS_DIR / f"{name}.ply" for name in ("kidney", "kidney_tiny", "liver", "liver_tiny")}
"""CT-like organs (label volume → marching cubes, `models/make_kidney.py`, `models/make_liver.py`): a bean-shaped
kidney with a hilum (~11 × 6 × 6 cm) and a lobed liver-like organ (~10 × 7 × 6 cm), full and tiny (for tests)."""
DEFAULT_SCENE_PATH = SCENES_DIR / "ellipsoid_exact.yaml"
"""The scene `python -m usvs.run` runs without argument (the paper's simulation A)."""


def shipped_scenes() -> list[Path]:
    """Every shipped scene file (`scenes/*.yaml`, then `scenes/tiny/*.yaml`), sorted."""
    return sorted(SCENES_DIR.glob("*.yaml")) + sorted((SCENES_DIR / "tiny").glob("*.yaml"))


def shipped_scene(name: str) -> Path | None:
    """The shipped scene called `name` (``egg_bmode``, ``tiny/bmode_short``, with or without ``.yaml``), or None."""
    if not name or Path(name).is_absolute() or ".." in Path(name).parts:
        return None
    file = SCENES_DIR / (name if name.endswith(".yaml") else f"{name}.yaml")
    return file if file.is_file() else None
