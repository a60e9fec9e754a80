"""Interaction models: how the servo gets its L̂ (k, 6) at each image (scene ``servo.interaction``).

Built in (`INTERACTION_MODELS`), for any `usvs.vision.feature_set.FeatureSet`:

- ``paper``: the paper's ellipsoid model (eqs 7, 20–23) at the pose estimated by the robot (eq 27) with
  estimated semi-axes: the paper's method and baseline;
- ``boundary``: the exact boundary form with the true surface normals of the section (an oracle: the exact L);
- ``estimated``: the boundary form with normals learnt online from the contours and the probe's measured
  motion (`usvs.vision.normal_estimation`): no shape model, no organ pose. While the normals are not learnt
  it asks for an out-of-plane excitation (`InteractionModel.excitation`), without which nothing is; the
  excitation stops once they are (`EstimatedModel.dithering`), so it leaves no residual feature error.

A new model subclasses `InteractionModel` and registers itself by name; `from_scene` builds it from the
scene (the default calls the constructor with the feature set alone).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from usvs.registry import Registry
from usvs.vision.feature_set import FeatureSet
from usvs.vision.normal_estimation import NormalEstimator, probing_twist

if TYPE_CHECKING:
    import trimesh

    from usvs.imaging.sensors import Observation
    from usvs.scene import Scene

#: Out-of-plane dither of the estimated model while its normals are not learnt, scaled by 1 − confidence.
DITHER_AMPLITUDE = 2e-3  # m/s
DITHER_FREQUENCY = 1.0  # Hz
#: The dither stops when the confidence of every segment of the section reaches LEARNT_CONFIDENCE and starts
#: again only if it falls below RELEARN_CONFIDENCE (a part of the organ not seen yet). Confidence 0.9 is a
#: posterior variance of k a tenth of the prior's: the data of every segment weigh at least nine times the prior
#: (`usvs.vision.normal_estimation.NormalEstimator`, prior_weight); the servo's own motion goes on refining it.
LEARNT_CONFIDENCE = 0.9
RELEARN_CONFIDENCE = 0.5
#: `NormalEstimator` options for noisy contours: 7-vertex moving averages, the noise-aware prior (σ_k = 1: the
#: confidence counts information above the measured contour noise) and key contours ≥ 0.1 mm apart out of plane.
#: heart_bmode at λ = 0.07: median |k̂ − k| 1.6 → 0.28, L̂ 63 % → 22 % from the exact L over 5–40 s
#: (`usvs.analysis.noisy_normals.bmode_run`; benchmarks/normal_estimation.py --bmode).
NOISY_CONTOUR_OPTIONS = {"smoothing": 3, "prior_sd": 1.0, "min_motion": 1e-4}


class InteractionModel(ABC):
    """L̂ (k, 6) of a feature set at one observation.

    Class attributes:
        uses_true_normals: the observations must carry the true surface normals of the section (an oracle
            sensor); a model that uses them only to report its own error says so with `reports_error`.
        uses_probe_twist: `interaction` reads its ``probe_twist`` (the probe's measured motion between images);
            False: the loop may pass None and spare its computation.
    """

    uses_true_normals: ClassVar[bool] = False
    uses_probe_twist: ClassVar[bool] = True

    def __init__(self, feature_set: FeatureSet) -> None:
        self.feature_set = feature_set

    @classmethod
    def from_scene(cls, feature_set: FeatureSet, scene: Scene, mesh: trimesh.Trimesh) -> InteractionModel:
        """The model the scene asks for (mesh: the organ in {o}, for models that need a shape prior)."""
        return cls(feature_set)

    @abstractmethod
    def interaction(self, obs: Observation, M: np.ndarray, sMo_estimate: np.ndarray,
                    probe_twist: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        """L̂ (k, 6) at an observation.

        Args:
            obs: the contour (N, 2) m in {s} and, for oracle models, its true normals (N, 3).
            M: the contour's moments (`usvs.vision.moments.polygon_moments`).
            sMo_estimate: (4, 4) the robot's estimate of the organ pose in {s} (eq 27).
            probe_twist: (6,) the probe's measured twist over the last image interval (None on the first frame).
            dt: that interval, s.
        """

    def excitation(self, t: float) -> np.ndarray | None:
        """A twist (6,) to add to the servo's at time t (s) so that the model can learn, or None."""
        return None

    @property
    def reports_error(self) -> bool:
        """Whether the recording compares this L̂ with the exact L (every model but the exact one)."""
        return True


INTERACTION_MODELS: Registry[type[InteractionModel]] = Registry("interaction model")


@INTERACTION_MODELS.register("paper")
class PaperModel(InteractionModel):
    """The paper's model (eqs 7, 20–23) with the estimated pose and semi-axes (3,) m of the ellipsoid."""

    uses_probe_twist = False

    def __init__(self, feature_set: FeatureSet, axes: np.ndarray) -> None:
        super().__init__(feature_set)
        self.axes = np.asarray(axes, float)

    @classmethod
    def from_scene(cls, feature_set: FeatureSet, scene: Scene, mesh: trimesh.Trimesh) -> PaperModel:
        """Semi-axes from the scene's estimate, else the half extents of the mesh's bounding box."""
        axes = scene.estimated_semi_axes_m
        return cls(feature_set, 0.5 * (mesh.bounds[1] - mesh.bounds[0]) if axes is None else axes)

    def interaction(self, obs: Observation, M: np.ndarray, sMo_estimate: np.ndarray,
                    probe_twist: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        return self.feature_set.paper_interaction(M, sMo_estimate, self.axes)


@INTERACTION_MODELS.register("boundary")
class ExactModel(InteractionModel):
    """The exact L: the boundary form with the observation's true surface normals."""

    uses_true_normals = True
    uses_probe_twist = False

    def interaction(self, obs: Observation, M: np.ndarray, sMo_estimate: np.ndarray,
                    probe_twist: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        return self.feature_set.boundary_interaction(obs.contour, obs.normals)

    @property
    def reports_error(self) -> bool:
        return False


@INTERACTION_MODELS.register("estimated")
class EstimatedModel(InteractionModel):
    """The boundary form with normals learnt online (model-free); `confidence` ∈ [0, 1] says how well.

    `dithering` says whether it asks for the out-of-plane dither: from the start until the confidence (the
    least over the section's segments) reaches `LEARNT_CONFIDENCE`, and again if it drops below
    `RELEARN_CONFIDENCE` (hysteresis). A dither that never stops (1 − confidence never reaches 0 exactly)
    keeps the out-of-plane features oscillating around s* with an amplitude the convergence test sees.
    The true normals reach it only for the recorded comparison with the exact L, never its estimate.
    """

    uses_true_normals = True  # for the recorded L̂ error only

    def __init__(self, feature_set: FeatureSet, estimator: NormalEstimator,
                 confidence_weighting: bool = False) -> None:
        """confidence_weighting: weigh each update by the segmentation's confidence in the contour
        (`Observation.confidence` ∈ [0, 1], read from the image): a contour the segmentation doubts teaches less."""
        super().__init__(feature_set)
        self.estimator = estimator
        self.confidence_weighting = bool(confidence_weighting)
        self.confidence = 0.0
        self.dithering = True

    @classmethod
    def from_scene(cls, feature_set: FeatureSet, scene: Scene, mesh: trimesh.Trimesh) -> EstimatedModel:
        """Normals parametrised by direction on a convex organ, by arc length otherwise; with
        `NOISY_CONTOUR_OPTIONS` when the contours are noisy (B-mode, contour noise), the plain estimator otherwise."""
        from usvs.imaging.organs import ORGAN_KINDS
        from usvs.imaging.sensors import IMAGING_MODES

        convex = ORGAN_KINDS.get(scene.organ.type).convex
        noisy = IMAGING_MODES.get(scene.imaging.mode).noisy_contours or scene.imaging.contour_noise_m > 0.0
        robust = NOISY_CONTOUR_OPTIONS if noisy else {}
        estimator = NormalEstimator(parametrisation="normal" if convex else "arclength", **robust)
        return cls(feature_set, estimator)

    def interaction(self, obs: Observation, M: np.ndarray, sMo_estimate: np.ndarray,
                    probe_twist: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        weight = min(max(float(obs.confidence), 0.0), 1.0) if self.confidence_weighting else 1.0
        estimate = self.estimator.observe(obs.contour, probe_twist, dt, weight)
        self.confidence = float(estimate.confidence.min())
        if self.dithering and self.confidence >= LEARNT_CONFIDENCE:
            self.dithering = False
        elif not self.dithering and self.confidence < RELEARN_CONFIDENCE:
            self.dithering = True
        return self.feature_set.boundary_interaction(obs.contour, estimate.normals)

    def excitation(self, t: float) -> np.ndarray | None:
        """Out-of-plane dither scaled by 1 − confidence while `dithering` (without excitation the normals are
        not learnt), None once they are."""
        if not self.dithering:
            return None
        return (1.0 - self.confidence) * probing_twist(t, DITHER_AMPLITUDE, DITHER_FREQUENCY)


INTERACTION_MODELS.seal_builtins()
