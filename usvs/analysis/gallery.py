"""The B-mode gallery: for each shipped organ, its geometric section, its B-mode image in its preset and the
contour the segmentation extracts from that image (`first_contour`: from the image alone, or for the organs in
tissue that have one from an operator's rough outline, like the paper's hand-initialised snake).

Each entry is a probe pose sMo (4, 4) (the organ in the probe frame {s}), a probe field of view and an
``imaging.bmode`` section (`usvs.scene.schema.BMode`: the preset and the fields a scene would set); the image
parameters are resolved like a scene's (`BMode.resolved`), the tissue is `usvs.imaging.bmode.tissue_speckle`.
Panels (uint8 BGR, the image's pixel grid): the true section (every loop) filled white on black (other
structures gray), the B-mode
image, the B-mode image with the true loops (red) and the extracted contour (green, or the reason it was lost).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose
from usvs.imaging.bmode import BmodeParams, inside_mask, pixel_to_probe, probe_to_pixel, render_bmode, tissue_speckle
from usvs.imaging.medium import CALCIFICATION, VESSEL
from usvs.imaging.organs import build_organ_mesh
from usvs.imaging.section import section_loops
from usvs.imaging.segment import SegmentationLost, SegmentParams, check_quality, segment
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.scene.schema import BMode, Organ, Pose


@dataclass(frozen=True)
class Entry:
    """One organ of the gallery: what it shows and how it is imaged."""

    name: str
    caption: str
    organ: Organ
    sMo: np.ndarray  # (4, 4) the organ in {s}
    width_m: float  # probe field of view
    depth_m: float
    bmode: BMode
    inclusions: tuple = ()  # (mesh in {o}, usvs.imaging.medium.Inclusion) pairs
    outline_px: tuple = ()  # an operator's rough outline ((u, v) pixels) of the organ in the image at sMo


#: Rough outlines of the organ drawn by hand on the B-mode image at the entry's pose (tissue seed 0), as an
#: operator initialises the paper's snake on the first image: a dozen points clicked on the visible capsule
#: and the brighter parenchyma, a few pixels off (pixels (u, v) of the entry's image). The kidney's: points
#: read every 25–50 px off the capsule's echo line (top, left, bottom) and the edge of the brighter
#: parenchyma (right) in the image alone, at 2× with ticks every 50 px (an earlier outline that cut under
#: the faint upper wall's echo, 11 % small, left a desired contour 5 % small, 7 px off).
HEART_TISSUE_OUTLINE = ((125, 40), (100, 58), (80, 95), (68, 140), (75, 180), (100, 205), (140, 212), (175, 195),
                        (186, 160), (183, 120), (170, 80), (150, 50))
KIDNEY_OUTLINE = ((325, 88), (300, 84), (275, 86), (250, 92), (225, 98), (200, 105), (150, 145), (100, 162),
                  (65, 175), (40, 190), (25, 210), (20, 225), (25, 255), (35, 270), (65, 290), (115, 308), (165, 312),
                  (215, 312), (260, 300), (300, 280), (330, 250), (345, 215), (355, 175), (352, 135), (340, 105))


def _scene_entry(name: str, caption: str, scene_file: str) -> Entry:
    """The desired pose, organ, probe and imaging section of a shipped scene."""
    scene = load_scene(SCENES_DIR / scene_file)
    bmode = scene.imaging.bmode if scene.imaging.mode == "bmode" else BMode()
    return Entry(name, caption, scene.organ, inverse(scene.desired.pose.matrix()), scene.probe.image_width_m,
                 scene.probe.image_depth_m, bmode)


def _with_preset(entry: Entry, preset: str) -> Entry:
    """The entry imaged with another preset (the scene's other set fields kept)."""
    given = {name: getattr(entry.bmode, name) for name in entry.bmode.model_fields_set if name != "preset"}
    return dataclasses.replace(entry, bmode=BMode(preset=preset, **given))


def _with_structures(entry: Entry) -> Entry:
    """The entry with a vessel (radius 4 mm) crossing the image plane at (−2.5, 3) cm in {s} and a calcification
    (radius 3 mm) in the plane at (1.5, 6.5) cm, both fixed in {o}."""
    oMs = inverse(entry.sMo)
    vessel = trimesh.creation.cylinder(radius=0.004, height=0.1, sections=48)
    vessel.apply_transform(oMs @ make_pose(Rotation.from_euler("x", 20.0, degrees=True).as_matrix(), (-0.025, 0.03, 0)))
    stone = trimesh.creation.icosphere(subdivisions=3, radius=0.003)
    stone.apply_transform(oMs @ make_pose(None, (0.015, 0.065, 0.0)))
    return dataclasses.replace(entry, inclusions=((vessel, VESSEL), (stone, CALCIFICATION)))


def _looking_down(rotation_deg, depth_m: float) -> np.ndarray:
    """sMo with the organ centre `depth_m` below the probe on its axis, organ turned by xyz Euler angles."""
    return make_pose(Rotation.from_euler("xyz", rotation_deg, degrees=True).as_matrix(), (0.0, depth_m, 0.0))


def entries() -> list[Entry]:
    """The shipped organs: the paper's scenes at their desired poses, kidney and liver with default settings."""
    origin = Pose(position_m=(0.45, 0.0, 0.2))
    return [
        _scene_entry("ellipsoid", "Ellipsoid (ellipsoid_exact.yaml's desired cut) in soft tissue, the default "
                     "12 × 12 cm probe and preset.", "ellipsoid_exact.yaml"),
        _scene_entry("egg", "Egg-shaped phantom in water (egg_bmode.yaml, preset water_phantom, 7.5 MHz), the "
                     "paper's section IV-B image.", "egg_bmode.yaml"),
        _scene_entry("heart", "Heart in water like the paper's rabbit heart (heart_bmode.yaml, preset "
                     "water_phantom).", "heart_bmode.yaml"),
        dataclasses.replace(_with_preset(_scene_entry(
            "heart_tissue", "The same heart and cut in soft tissue (heart_bmode.yaml with imaging.bmode.preset: "
            "soft_tissue).", "heart_bmode.yaml"), "soft_tissue"), outline_px=HEART_TISSUE_OUTLINE),
        Entry("kidney", "Kidney (11 cm, shipped kind) in soft tissue, oblique long-axis cut, default probe "
              "(12 × 12 cm) and preset.", Organ(type="kidney", pose=origin),
              _looking_down((90.0, 0.0, 70.0), 0.065), 0.12, 0.12, BMode(), outline_px=KIDNEY_OUTLINE),
        _with_structures(Entry(
            "kidney_structures", "The same kidney with other structures (`render_bmode`'s inclusions): a vessel "
            "crossing the plane above it (anechoic, enhancement below) and a calcification inside it (bright wall, "
            "acoustic shadow).", Organ(type="kidney", pose=origin), _looking_down((90.0, 0.0, 70.0), 0.065),
            0.12, 0.12, BMode())),
        Entry("liver", "Liver (10 cm, shipped kind) in soft tissue, transverse cut, default probe and preset.",
              Organ(type="liver", pose=origin), _looking_down((10.0, 0.0, 0.0), 0.06), 0.12, 0.12, BMode()),
    ]


def first_contour(entry: Entry, image: np.ndarray, params: BmodeParams,
                  segmentation: SegmentParams | None = None) -> np.ndarray:
    """The contour (N, 2) m in {s} of the organ in the entry's first image (at sMo), as a run's teaching step
    extracts it: from the operator's outline (`Entry.outline_px`) when the entry has one (moved onto the organ,
    then refined: `segment` with ``align``), else from the image alone; `SegmentationLost` when the
    segmentation does not trust it (`check_quality`). segmentation: the extraction parameters (None: defaults)."""
    segmentation = SegmentParams() if segmentation is None else segmentation
    if entry.outline_px:
        outline = pixel_to_probe(np.asarray(entry.outline_px, float), params)
        result = segment(image, params, segmentation, initial_xy=outline, align=True, prior_is_outline=True)
    else:
        result = segment(image, params, segmentation)
    check_quality(result.quality, segmentation)
    return result.contour


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)


def _polyline(canvas: np.ndarray, contour_m: np.ndarray, params: BmodeParams, colour) -> None:
    uv = probe_to_pixel(contour_m, params)
    cv2.polylines(canvas, [np.round(uv * 4).astype(np.int32)], True, colour, 1, cv2.LINE_AA, shift=2)


def panels(entry: Entry, seed: int = 0) -> tuple[list[np.ndarray], str, BmodeParams]:
    """(section, B-mode, contours) panels (H, W, 3) uint8, the segmentation's outcome, the image parameters."""
    params = entry.bmode.resolved(entry.width_m, entry.depth_m)
    mesh = build_organ_mesh(entry.organ)
    loops = section_loops(mesh, entry.sMo)
    cuts = [(section_loops(m, entry.sMo), inclusion) for m, inclusion in entry.inclusions]
    image = render_bmode(loops, entry.sMo, params, tissue_speckle(params, seed), inclusions=cuts)
    geometric = np.zeros(params.shape, np.uint8)
    for shade, parts in ((255, loops), *((128, cut) for cut, _ in cuts)):
        inside = np.zeros(params.shape, bool)
        for loop in parts:  # even–odd: holes are loops too
            inside ^= inside_mask(loop.contour, params)
        geometric[inside] = shade
    geometric = _gray(geometric)
    overlay = _gray(image)
    for loop in loops:
        _polyline(overlay, loop.contour, params, (0, 0, 255))
    try:
        contour = first_contour(entry, image, params)
        _polyline(overlay, contour, params, (0, 255, 0))
        start = "from the operator's outline" if entry.outline_px else "from the image alone"
        outcome = f"extracted {start} ({len(contour)} points)"
    except SegmentationLost as err:
        outcome = f"lost: {err}"
    return [geometric, _gray(image), overlay], outcome, params


def sheet(images: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """The panels side by side with a gray gap."""
    h = max(i.shape[0] for i in images)
    padded = [np.pad(i, ((0, h - i.shape[0]), (0, gap), (0, 0)), constant_values=96) for i in images]
    return np.hstack(padded)[:, :-gap]
