"""Resource budgets of a scene, checked when it is validated, before anything is built.

`check_budgets` estimates, from the scene's values alone, every size that drives a run's memory or time
(`usvs.limits`): physics steps per image and per run, image frames, organ mesh faces (`OrganKind.faces`:
the geodesic frequency of a generated organ, the header of a mesh file), B-mode image pixels, speckle
scatterers (a generated organ's bounds and the elevation PSF), the memory of those arrays and the
recording's size. Each is compared with the scene's ``limits:`` section; the first one over its budget
raises `FieldIssue` naming the scene field that drives it, in words that say what would be needed.
Sizes that are only known once built (a mesh file's faces when its format has no header, the speckle
field of a mesh organ) are checked again where they are built, before allocating.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from usvs import limits
from usvs.imaging.organs import ORGAN_KINDS, OrganError, check_faces, faces_driver
from usvs.limits import BudgetError
from usvs.scene.errors import FieldIssue

if TYPE_CHECKING:
    from usvs.scene.schema import Scene


def _time_budgets(scene: Scene) -> float:
    """Check physics steps per image, frames and physics steps per run; returns the number of frames."""
    rates, budget = scene.rates, scene.limits
    limits.check(1.0 / (rates.image_hz * rates.physics_dt_s), "physics_steps_per_image",
                 budget.physics_steps_per_image, what="physics steps per image",
                 hint="use a larger rates.physics_dt_s or a higher rates.image_hz", field="rates.physics_dt_s")
    frames = scene.duration_s * rates.image_hz + 1.0
    limits.check(frames, "frames", budget.frames, what="image frames",
                 hint="shorten duration_s or lower rates.image_hz", field="duration_s")
    limits.check(scene.duration_s / rates.physics_dt_s, "physics_steps", budget.physics_steps,
                 what="physics steps", hint="shorten duration_s or use a larger rates.physics_dt_s",
                 field="duration_s")
    return frames


def _speckle(scene: Scene) -> float:
    """Scatterers one B-mode image of the scene takes (`usvs.imaging.bmode.frame_scatterers`), checked."""
    from usvs.imaging.bmode import frame_scatterers  # here: a geometric scene never loads the B-mode modules

    elements = frame_scatterers(scene.bmode_params())
    limits.check(elements, "speckle_elements", scene.limits.speckle_elements, what="speckle scatterers per image",
                 hint="use a smaller field of view, a lower imaging.bmode.frequency_mhz or fewer scatterers_per_cell",
                 field="imaging.bmode.frequency_mhz")
    return elements


def _faces(scene: Scene) -> float:
    """Faces of the organ mesh, checked when its kind can tell them before building (else 0)."""
    check_faces(scene.organ, scene.limits.mesh_faces)
    kind = ORGAN_KINDS.get(scene.organ.type)
    return float(kind.faces(scene.organ)) if kind.faces is not None else 0.0


def _check(scene: Scene) -> None:
    frames = _time_budgets(scene)
    faces = _faces(scene)
    pixels, speckle = 0.0, 0.0
    if scene.imaging.mode == "bmode":
        bmode = scene.bmode_params()
        pixels = float(bmode.width_px) * float(bmode.depth_px)
        limits.check(pixels, "image_pixels", scene.limits.image_pixels, what="pixels per image",
                     hint="use a smaller probe field of view or imaging.bmode.width_px × depth_px",
                     field="imaging.bmode.width_px")
        speckle = _speckle(scene)
    parts = {
        "organ mesh": (faces * limits.BYTES_PER_FACE, faces_driver(scene.organ)),
        "speckle field": (speckle * limits.BYTES_PER_SCATTERER, "imaging.bmode.frequency_mhz"),
        "frames": (frames * (limits.BYTES_PER_FRAME + pixels), "duration_s"),
    }
    what, (_, field) = max(parts.items(), key=lambda item: item[1][0])
    limits.check(sum(size for size, _ in parts.values()), "memory_bytes", scene.limits.memory_bytes,
                 what=f"bytes of memory (mostly the {what})", hint=f"reduce {field}", field=field)
    if scene.record.enabled:
        limits.check(frames * (limits.RECORDED_BYTES_PER_FRAME + pixels), "recording_bytes",
                     scene.limits.recording_bytes, what="bytes of recording",
                     hint="shorten duration_s, use smaller images or set record.enabled: false", field="duration_s")


def check_budgets(scene: Scene) -> None:
    """Raise `FieldIssue` (field from the top of the scene) when a size the scene drives exceeds its budget."""
    try:
        _check(scene)
    except BudgetError as err:
        raise FieldIssue(err.field or f"limits.{err.budget}", str(err)) from None
    except OrganError as err:  # a mesh file whose header cannot be read
        raise FieldIssue(f"organ.{err.field or 'file'}", str(err)) from None
