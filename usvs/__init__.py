"""usvs: image-moments-based ultrasound visual servoing, simulated end to end.

Data flow (docs/design.md): scene → section (or B-mode image → segment) → moments → features →
interaction → servo → robot (mink IK) → MuJoCo → record / report. A script needs only these names:

.. code-block:: python

    import usvs

    scene = usvs.load_scene("egg_bmode")              # a file, or a shipped scene's name
    exp = usvs.build_experiment(scene, scene.name)
    result = usvs.run_loop(exp)
    print(usvs.summary(exp, result)["status"])

Extension points (registered by name, usable from scene files): `FEATURE_SETS`, `INTERACTION_MODELS`,
`CONTROL_LAWS`, `IMAGING_MODES`, `ORGAN_KINDS`. The names are imported on first use, so ``import usvs``
stays fast.
"""

from __future__ import annotations

from usvs.lazy import lazy_attributes

__version__ = "0.1.0"

_EXPORTS = {
    "UsvsError": "usvs.errors",
    "RegistryError": "usvs.errors",
    "Registry": "usvs.registry",
    "Scene": "usvs.scene",
    "SceneError": "usvs.scene",
    "load_scene": "usvs.scene",
    "Experiment": "usvs.sim.experiment",
    "build_experiment": "usvs.sim.experiment",
    "RunResult": "usvs.sim.loop",
    "run_loop": "usvs.sim.loop",
    "summary": "usvs.output.summary",
    "FrameRecord": "usvs.sim.trace",
    "polygon_moments": "usvs.vision.moments",
    "FeatureSet": "usvs.vision.feature_set",
    "FEATURE_SETS": "usvs.vision.feature_set",
    "InteractionModel": "usvs.vision.interaction_model",
    "INTERACTION_MODELS": "usvs.vision.interaction_model",
    "ControlLaw": "usvs.vision.servo",
    "CONTROL_LAWS": "usvs.vision.servo",
    "Imaging": "usvs.imaging.sensors",
    "IMAGING_MODES": "usvs.imaging.sensors",
    "ORGAN_KINDS": "usvs.imaging.organs",
}

__all__ = ["__version__", *_EXPORTS]


__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, __all__)
