"""Feature sets: which visual features the servo regulates, computed from the section's moments.

A `FeatureSet` is one object that knows, for its features s (k,): their names, SI units and display
units, the error scales for norms and tolerances, how to compute s from the moments M, the error s − s*
(angles wrapped), and its interaction rows L_s (k, 6): always from the exact boundary form (true or
estimated normals), and from the paper's ellipsoid model where that is defined (docs/design.md).

Built in (`FEATURE_SETS`):

- ``paper``: the paper's five features s = (xg, yg, α, l1, a) (eqs 1, 8, 24, 25; `usvs.vision.features`);
- ``paper_chi``: the five and the principal-axes skew χ (`usvs.vision.features6`), which makes the probe
  pose locally unique on a non-symmetric organ; no paper model.

A new set is a subclass registered by name, usable from a scene file as ``servo.features: NAME``:

.. code-block:: python

    @FEATURE_SETS.register("centroid_area")
    class CentroidArea(FeatureSet):
        names = ("xg", "yg", "a")
        ...
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from usvs.errors import UsvsError
from usvs.registry import Registry
from usvs.vision import features as five
from usvs.vision import features6 as six
from usvs.vision.interaction import boundary_interaction, paper_interaction

#: SI unit → (factor, display unit) for tables, plots and recordings.
DISPLAY_UNITS = {"m": (1e3, "mm"), "rad": (180.0 / math.pi, "deg"), "m^2": (1e6, "mm^2"), "1": (1.0, "")}


class FeatureSet(ABC):
    """The features s (k,) the servo regulates, and everything the loop needs to know about them.

    Class attributes (set by each implementation):
        names: (k,) feature names, in the order of s (the summary's ``feature_names``).
        units: (k,) SI units of s ("m", "rad", "m^2", "1").
        scale: (k,) error scales: ``error_norm(e) = ‖e / scale‖`` (docs/design.md).
        angles: indices of the entries defined modulo π (wrapped in errors and differences).
        moment_order: the highest moment order `features` reads (polygon_moments(contour, order)).
        has_paper_model: whether `paper_interaction` is defined (the paper's ellipsoid model, eqs 10–23).
    """

    names: ClassVar[tuple[str, ...]]
    units: ClassVar[tuple[str, ...]]
    scale: ClassVar[np.ndarray]
    angles: ClassVar[tuple[int, ...]] = ()
    moment_order: ClassVar[int] = 4
    has_paper_model: ClassVar[bool] = False

    def __len__(self) -> int:
        return len(self.names)

    @abstractmethod
    def features(self, M: np.ndarray) -> np.ndarray:
        """s (k,) from the moments M ((order + 1, order + 1), `usvs.vision.moments.polygon_moments`)."""

    @abstractmethod
    def boundary_interaction(self, contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """L_s (k, 6) by the exact boundary form: contour (N, 2) m in {s}, normals (N, 3) unit in {s}
        on each segment contour[i] → contour[i + 1]."""

    def paper_interaction(self, M: np.ndarray, sMo: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """L̂ (k, 6) of the paper's model (eqs 7, 20–23) at the estimated pose sMo (4, 4) and semi-axes (3,) m."""
        raise UsvsError(f"feature set {type(self).__name__} has no paper interaction model")

    def error(self, s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
        """s − s* (k,) with the angle entries wrapped into (−π/2, π/2]."""
        e = np.asarray(s, float) - np.asarray(s_star, float)
        for i in self.angles:
            e[i] = five.wrap_half_pi(float(e[i]))
        return e

    def error_norm(self, error: np.ndarray) -> float:
        """‖error / scale‖, dimensionless (the convergence test and the adaptive gain use it)."""
        scaled = np.asarray(error, float) / self.scale
        return float(math.sqrt(scaled @ scaled))

    def display(self) -> list[tuple[str, float, str]]:
        """(name, factor, unit) per feature: SI value × factor is shown in unit (mm, deg, mm², …)."""
        return [(name, *DISPLAY_UNITS.get(unit, (1.0, unit))) for name, unit in zip(self.names, self.units,
                                                                                   strict=True)]


FEATURE_SETS: Registry[type[FeatureSet]] = Registry("feature set")


@FEATURE_SETS.register("paper")
class PaperFeatures(FeatureSet):
    """s = (xg, yg, α, l1, a): the paper's five features (`usvs.vision.features`), with the paper's model."""

    names, units, scale, angles = five.FEATURE_NAMES, five.FEATURE_UNITS, five.SCALE, (2,)
    has_paper_model = True
    features = staticmethod(five.features)
    boundary_interaction = staticmethod(boundary_interaction)
    paper_interaction = staticmethod(paper_interaction)


@FEATURE_SETS.register("paper_chi")
class PaperChiFeatures(FeatureSet):
    """s = (xg, yg, α, l1, a, χ): the paper's five and the principal-axes skew χ (`usvs.vision.features6`)."""

    names, units, scale, angles = six.FEATURE6_NAMES, six.FEATURE6_UNITS, six.SCALE6, (2,)
    features = staticmethod(six.features6)
    boundary_interaction = staticmethod(six.boundary_interaction6)


FEATURE_SETS.seal_builtins()


def make_feature_set(name: str) -> FeatureSet:
    """The registered feature set `name`, instantiated; raises `usvs.errors.RegistryError` if unknown."""
    return FEATURE_SETS.get(name)()
