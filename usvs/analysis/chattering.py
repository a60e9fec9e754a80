"""Chattering of the commanded twist: how much its direction turns from one image to the next while saturated.

A law that saturates by scaling a twist whose direction the feature error no longer fixes (far from the
goal, where L̂⁺·e swings as the section changes) bangs from one limit to another: the twist keeps its norm at
the limit and its direction flips. The measure is the angle between consecutive commanded twists (`FrameRecord.twist`,
{s}), each made dimensionless by the law's limits, (v / v_max, ω / ω_max), so that a linear and an angular
change weigh alike at saturation. A frame is *saturated* when either part of its twist is within
`SATURATED_FRACTION` of its limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: A twist part at this fraction of its limit or above counts as saturated (the law scales to exactly 1.0).
SATURATED_FRACTION = 0.98
#: A turn of the twist direction larger than this between two images counts as a flip (degrees).
FLIP_DEG = 90.0


def normalised_twists(twists: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    """(n, 6) twists (m/s, rad/s) → (n, 6) (v / max_linear, ω / max_angular), dimensionless."""
    return np.asarray(twists, float) / np.array([max_linear] * 3 + [max_angular] * 3)


def saturated(scaled: np.ndarray) -> np.ndarray:
    """(n,) bool: frames whose scaled linear or angular norm is at least `SATURATED_FRACTION`."""
    parts = np.maximum(np.linalg.norm(scaled[:, :3], axis=1), np.linalg.norm(scaled[:, 3:], axis=1))
    return parts >= SATURATED_FRACTION


def turn_angles_deg(scaled: np.ndarray) -> np.ndarray:
    """(n − 1,) angle in degrees between consecutive rows of (n, 6) twists (NaN where either is zero)."""
    a, b = scaled[:-1], scaled[1:]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", a, b) / (na * nb)
    cos = np.where((na > 0) & (nb > 0), np.clip(cos, -1.0, 1.0), np.nan)
    return np.degrees(np.arccos(cos))


def chattering(twists: Sequence[np.ndarray] | np.ndarray, max_linear: float, max_angular: float) -> dict:
    """The chattering figures of a run's commanded twists (n, 6), m/s and rad/s, at the image rate.

    Returns:
        saturated_frames: frames at the limit; saturated_fraction of all frames;
        chattering_deg: mean turn (degrees) between consecutive twists over the pairs where both are saturated
            (0 when no pair is): the chattering metric; turn_max_deg: the largest such turn;
        flips: saturated pairs turning by more than `FLIP_DEG`; turn_mean_deg: the mean turn over all pairs.
    """
    scaled = normalised_twists(np.reshape(np.asarray(twists, float), (-1, 6)), max_linear, max_angular)
    sat = saturated(scaled)
    turns = turn_angles_deg(scaled) if len(scaled) > 1 else np.zeros(0)
    both = sat[:-1] & sat[1:] & np.isfinite(turns) if len(scaled) > 1 else np.zeros(0, bool)
    sat_turns = turns[both]
    finite = turns[np.isfinite(turns)]
    return {
        "saturated_frames": int(sat.sum()),
        "saturated_fraction": float(sat.mean()) if len(sat) else 0.0,
        "chattering_deg": float(sat_turns.mean()) if len(sat_turns) else 0.0,
        "turn_max_deg": float(sat_turns.max()) if len(sat_turns) else 0.0,
        "flips": int((sat_turns > FLIP_DEG).sum()),
        "turn_mean_deg": float(finite.mean()) if len(finite) else 0.0,
    }


def run_chattering(frames: Sequence, max_linear: float, max_angular: float) -> dict:
    """`chattering` of a run's `FrameRecord`s (their commanded ``twist``), with the law's limits (m/s, rad/s);
    frames with a non-finite twist are left out."""
    twists = [f.twist for f in frames if f.twist is not None and np.all(np.isfinite(f.twist))]
    return chattering(np.array(twists).reshape(-1, 6), max_linear, max_angular)


def describe(figures: dict) -> str:
    """One line: saturated fraction, chattering metric, flips."""
    return (f"saturated {figures['saturated_fraction'] * 100:.0f} % of frames, chattering "
            f"{figures['chattering_deg']:.1f}° (max {figures['turn_max_deg']:.0f}°), flips {figures['flips']}"
            if math.isfinite(figures["chattering_deg"]) else "no twists")
