"""Resource budgets: every size that drives memory or time has a named ceiling, checked before allocating.

A run's memory and time grow with a few sizes a scene file sets, often indirectly: the organ mesh's
faces (from ``organ.semi_axes_m`` / ``organ.resolution_m`` through the geodesic frequency, or the mesh
file), the B-mode image's pixels, the speckle field's scatterers (organ bounds and elevation PSF), the
image frames (duration × image rate), the physics steps (duration / physics step, and per image), and
the recording. Each is compared with its budget here before anything is built; a scene's ``limits:``
section may raise a budget explicitly (`usvs.scene.schema.Limits`). The scene file's own size cap
(`SCENE_FILE_BYTES`) and nesting depth (`SCENE_NESTING`) are checked before the file is parsed, so the
file itself cannot raise them.

A size over its budget raises `BudgetError`, whose text says what would be needed:
``3.2e+07 mesh faces exceed the budget of 2e+06 (limits.mesh_faces); raise it or use a coarser
organ.resolution_m``.
"""

from __future__ import annotations

import math

from usvs.errors import UsvsError

SCENE_FILE_BYTES = 1 << 20
"""Largest scene file read (1 MiB; the shipped scenes are about 2 kB)."""
SCENE_NESTING = 32
"""Deepest nesting of mappings and lists in a scene file (the schema needs 4)."""
MJCF_FILE_BYTES = 16 << 20
"""Largest arm model (MJCF) file read (16 MiB)."""

MESH_FACES = 2_000_000
"""Faces of the organ mesh, generated or loaded (the shipped organs have 2 000 to 20 000)."""
MESH_FILE_BYTES_PER_FACE = 300
"""A mesh file larger than mesh_faces × this is refused before it is parsed (an ASCII STL takes about 250
bytes a face, a binary STL 50, an OBJ or PLY less)."""
VOXELS = 64_000_000
"""Cells of the voxel grid of a mesh repair (``organ.repair: voxel``; 400³, about 0.5 GB while it is built)."""
IMAGE_PIXELS = 4_000_000
"""Pixels of one B-mode image (the shipped images have 9 000 to 40 000)."""
SPECKLE_ELEMENTS = 100_000_000
"""Scatterers of the speckle field (about 20 bytes each: 2 GB; the shipped B-mode scenes need about 2e6)."""
FRAMES = 100_000
"""Image frames of a run, duration × image rate (an hour at 25 Hz is 90 000)."""
PHYSICS_STEPS = 5_000_000
"""MuJoCo steps of a run, duration / physics step (the shipped scenes take 15 000)."""
PHYSICS_STEPS_PER_IMAGE = 10_000
"""MuJoCo steps between two images (the shipped scenes take 8 to 20)."""
RECORDING_BYTES = 4 << 30
"""Estimated size of the Rerun recording (4 GiB)."""
MEMORY_BYTES = 4 << 30
"""Estimated memory of a run's large arrays: mesh, speckle field and the frames kept for the summary (4 GiB)."""

#: Estimates used by the budgets (bytes).
BYTES_PER_FACE = 200
"""Memory per organ mesh face: trimesh arrays and caches, the MuJoCo copy, the section's BVH."""
BYTES_PER_SCATTERER = 20
"""Memory per speckle scatterer: three float32 coordinates and a complex64 amplitude."""
BYTES_PER_FRAME = 16_000
"""Memory per image frame kept by the loop besides its image: poses, features, contour, twists."""
RECORDED_BYTES_PER_FRAME = 8_000
"""Recording per image frame besides its image: poses of every body, contours, time series."""

#: The budgets a scene's ``limits:`` section may set, by field name.
DEFAULTS: dict[str, int] = {
    "mesh_faces": MESH_FACES,
    "voxels": VOXELS,
    "image_pixels": IMAGE_PIXELS,
    "speckle_elements": SPECKLE_ELEMENTS,
    "frames": FRAMES,
    "physics_steps": PHYSICS_STEPS,
    "physics_steps_per_image": PHYSICS_STEPS_PER_IMAGE,
    "recording_bytes": RECORDING_BYTES,
    "memory_bytes": MEMORY_BYTES,
}


class BudgetError(UsvsError, ValueError):
    """A size over its budget. ``str(error)`` is one line saying what would be needed.

    Attributes:
        budget: the budget's name in the scene's ``limits:`` section (``mesh_faces``).
        needed: the size the input asks for; allowed: the budget.
        field: the scene field that drives the size (``organ.resolution_m``), when the check knows it.
    """

    def __init__(self, what: str, needed: float, budget: str, allowed: float, hint: str = "",
                 field: str | None = None) -> None:
        self.budget, self.needed, self.allowed, self.field = budget, needed, allowed, field
        self._args = (what, needed, budget, allowed, hint, field)
        count = f"{needed:.3g}" if math.isfinite(needed) else "more than 1e308"
        message = f"{count} {what} exceed the budget of {allowed:.3g} (limits.{budget})"
        super().__init__(message + (f"; raise it or {hint}" if hint else "; raise it"))

    def __reduce__(self) -> tuple:
        return (type(self), self._args)  # picklable (dask) despite the custom signature


def check(needed: float, budget: str, allowed: float | None = None, *, what: str, hint: str = "",
          field: str | None = None) -> None:
    """Raise `BudgetError` when `needed` exceeds `allowed` (default: the budget's default, `DEFAULTS`).

    `needed` may be inf (an overflowing estimate is over every budget) but not NaN.
    """
    allowed = DEFAULTS[budget] if allowed is None else allowed
    if not needed <= allowed:
        raise BudgetError(what, needed, budget, allowed, hint, field)

#: Physically meaningful ranges of scene values (checked by the scene's value types, `usvs.scene.values`).
MIN_SIZE_M = 1e-5
"""Smallest length: a size (semi-axis, resolution, field of view) below 10 µm is a typo or an overflow."""
MAX_SIZE_M = 10.0
"""Largest length of a size."""
MAX_POSITION_M = 5.0
"""Largest coordinate of a position: the arm reaches about a metre."""
MAX_ANGLE_DEG = 360.0
"""Largest component of a θu rotation vector, in degrees."""
