"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.vision.features`."""

from usvs.vision.features import (  # noqa: F401
    FEATURE_NAMES,
    FEATURE_UNITS,
    SCALE,
    error_norm,
    feature_error,
    feature_jacobian,
    features,
)

__all__ = ["FEATURE_NAMES", "FEATURE_UNITS", "SCALE", "error_norm", "feature_error", "feature_jacobian", "features"]
