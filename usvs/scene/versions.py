"""Scene format versions: the ``version:`` key of a scene file, and the migration of older files.

A file without ``version`` is version 1 (the format before the key existed). A file of the current
version (`SCENE_VERSION`) is read as it is; an older one is migrated step by step by `MIGRATIONS` (each
takes the raw mapping of version n to version n + 1); a newer one, or an older one without a migration,
is refused with a line saying how to update it.
"""

from __future__ import annotations

from collections.abc import Callable

from usvs.scene.errors import SceneError, describe_value
from usvs.scene.schema import SCENE_VERSION

#: version n → the function turning a raw mapping of version n into one of version n + 1.
MIGRATIONS: dict[int, Callable[[dict], dict]] = {}


def migrate(data: dict, shown: str) -> dict:
    """The raw scene mapping `data` brought to `SCENE_VERSION` (a copy when migrated).

    Raises:
        SceneError: ``version`` is not an integer, is newer than `SCENE_VERSION`, or is older without a
            migration; the line says what to do.
    """
    version = data.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int):
        raise SceneError(shown, f"must be an integer, the scene format version (got {describe_value(version)})",
                         "version")
    if version > SCENE_VERSION:
        raise SceneError(shown, f"scene format version {version} is newer than this usvs reads ({SCENE_VERSION}): "
                         "update usvs, or rewrite the file for version "
                         f"{SCENE_VERSION} (docs/scenes.md)", "version")
    while version < SCENE_VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise SceneError(shown, f"scene format version {version} is not supported and cannot be migrated: "
                             f"rewrite the file for version {SCENE_VERSION} (docs/scenes.md lists the fields)",
                             "version")
        data = {**step(dict(data)), "version": version + 1}
        version += 1
    return data
