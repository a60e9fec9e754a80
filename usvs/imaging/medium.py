"""The acoustic world around the organ: presets of the B-mode scene like a scanner's, and the echo of a wall.

Two presets (scene ``imaging.bmode.preset``):

- ``soft_tissue``: the organ inside a speckled medium (fat and muscle like: 5 dB darker than the organ's
  parenchyma, 0.6 dB/cm/MHz, impedance 1.45 MRayl against the organ's 1.65: a capsule echo of
  R ≈ 0.065), a tissue-fixed echogenicity texture of 3 dB rms (1 dB in the organ), electronic noise 60 dB
  below the tissue at the skin, 60 dB displayed.
- ``water_phantom``: the paper's set-ups (an egg-shaped phantom, a rabbit heart, in water): an anechoic
  lossless medium of 1.48 MRayl around an organ of 1.62 MRayl (R ≈ 0.045), noise 60 dB down, 50 dB displayed.

Both follow the probe's depth D like a scanner's exam preset: centre frequency
f = 7.5 MHz·(D / 5 cm)^−0.69 (3.5 MHz at 15 cm, 7.5 MHz at 5 cm) rounded to 0.5 MHz within 2–12 MHz,
transmit focus at D/2, an active aperture of D/3 (19.2–40 mm), an elevation lens focused at 0.4·D
(1.5–8 cm) of height focus/4 (4–14 mm), pixels of D/400 rounded to 0.05 mm (0.1–0.4 mm), the image width
the probe's. Any field the scene sets wins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # trimesh (with scipy.spatial) is imported where a structure is meshed, not with the scene
    import trimesh

PRESETS: dict[str, dict[str, float | bool]] = {
    "soft_tissue": {"medium_speckle": True, "medium_echo_db": -5.0, "medium_attenuation_db_cm_mhz": 0.6,
                    "medium_impedance_mrayl": 1.45, "organ_echo_db": 0.0, "attenuation_db_cm_mhz": 0.5,
                    "organ_impedance_mrayl": 1.65, "noise_std": 0.001, "dynamic_range_db": 60.0,
                    "medium_texture_db": 3.0, "organ_texture_db": 1.0},
    "water_phantom": {"medium_speckle": False, "medium_echo_db": 0.0, "medium_attenuation_db_cm_mhz": 0.0,
                      "medium_impedance_mrayl": 1.48, "organ_echo_db": 0.0, "attenuation_db_cm_mhz": 0.5,
                      "organ_impedance_mrayl": 1.62, "noise_std": 0.001, "dynamic_range_db": 50.0,
                      "medium_texture_db": 0.0, "organ_texture_db": 0.0},
}
"""Values of `usvs.imaging.bmode.BmodeParams` fields per preset (the depth-dependent ones: `scanner_defaults`)."""


def preset_frequency_mhz(depth_m: float) -> float:
    """The exam preset's centre frequency for an imaging depth: 7.5·(D / 5 cm)^−0.69 MHz, 0.5 MHz steps,
    2–12 MHz (3.5 MHz at 15 cm, 4 MHz at 12 cm, 7.5 MHz at 5 cm)."""
    f = 7.5 * (depth_m / 0.05) ** (-np.log(7.5 / 3.5) / np.log(3.0))
    return float(np.clip(np.round(2.0 * f) / 2.0, 2.0, 12.0))


def preset_pixel_m(depth_m: float) -> float:
    """Default pixel side: D / 400 rounded to 0.05 mm, within 0.1–0.4 mm."""
    return round(float(np.clip(np.round(depth_m / 400.0 / 5e-5) * 5e-5, 1e-4, 4e-4)), 7)


def scanner_defaults(preset: str, width_m: float, depth_m: float) -> dict[str, float | int | bool]:
    """`BmodeParams` field values of the preset for a field of view width_m × depth_m (metres).

    Raises:
        KeyError: an unknown preset.
    """
    pixel = preset_pixel_m(depth_m)
    focus_e = float(np.clip(0.4 * depth_m, 0.015, 0.08))
    return {**PRESETS[preset], "frequency_mhz": preset_frequency_mhz(depth_m), "pixel_size_m": pixel,
            "width_px": max(8, int(round(width_m / pixel))), "depth_px": max(8, int(round(depth_m / pixel))),
            "focus_m": 0.5 * depth_m, "aperture_m": float(np.clip(depth_m / 3.0, 0.0192, 0.04)),
            "elevation_focus_m": focus_e,
            "elevation_aperture_m": float(np.clip(focus_e / 4.0, 0.004, 0.014))}


def reflection_coefficient(z1_mrayl: float, z2_mrayl: float) -> float:
    """Pressure reflection coefficient R = (Z2 − Z1) / (Z2 + Z1) of a wall between impedances Z1 and Z2."""
    return (z2_mrayl - z1_mrayl) / (z2_mrayl + z1_mrayl)


@dataclass(frozen=True)
class Inclusion:
    """A structure other than the organ that the image plane may cut (`usvs.imaging.bmode.render_bmode`'s
    ``inclusions``): its backscatter (None: anechoic, no scatterers), attenuation and impedance. Its wall echoes
    and shadows like the organ's, against the organ when it starts inside it, else against the medium."""

    echo_db: float | None
    attenuation_db_cm_mhz: float
    impedance_mrayl: float


VESSEL = Inclusion(echo_db=None, attenuation_db_cm_mhz=0.15, impedance_mrayl=1.61)
"""Blood in a vessel (or a cyst): anechoic and little attenuating (enhancement behind it)."""
CALCIFICATION = Inclusion(echo_db=10.0, attenuation_db_cm_mhz=5.0, impedance_mrayl=6.0)
"""A calcified nodule (or a stone): bright, a strong wall echo (R ≈ 0.57) and an acoustic shadow."""

MATERIALS: dict[str, Inclusion] = {"vessel": VESSEL, "calcification": CALCIFICATION}
"""The scene's ``imaging.structures[].material`` names."""


def structure_mesh(shape: str, radius_m: float, length_m: float, pose: np.ndarray) -> trimesh.Trimesh:
    """A closed mesh in {o}: a sphere, or a tube (cylinder along its z axis, ends closed), moved by pose (4, 4).

    Raises:
        ValueError: an unknown shape.
    """
    import trimesh.creation

    if shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius_m)
    elif shape == "tube":
        mesh = trimesh.creation.cylinder(radius=radius_m, height=length_m, sections=48)
    else:
        raise ValueError(f"unknown structure shape {shape!r}")
    mesh.apply_transform(np.asarray(pose, float))
    return mesh
