"""The scene's operator outline (``imaging.outline_m``): where the B-mode sensor's first frame starts the snake,
validated like every scene field (one line naming the file and the field)."""

from __future__ import annotations

import numpy as np
import pytest

from usvs.geometry import inverse
from usvs.imaging.organs import build_organ_mesh
from usvs.imaging.section import section_loops
from usvs.imaging.sensors import BmodeImaging
from usvs.resources import SCENES_DIR
from usvs.scene import SceneError, load_scene
from usvs.vision.moments import centroid, signed_area

SCENE = SCENES_DIR / "tiny" / "bmode_short.yaml"


def _rough_outline(truth: np.ndarray) -> list[list[float]]:
    """An operator's clicks on the desired image: 10 points of the true loop, 15 % smaller, 1 mm off."""
    pick = truth[np.linspace(0, len(truth), 10, endpoint=False).astype(int)]
    c = centroid(truth)
    return (c + 0.85 * (pick - c) + [0.001, -0.001]).tolist()


def test_the_first_frame_starts_from_the_operators_outline():
    plain = load_scene(SCENE)
    sMo = inverse(plain.desired.pose.matrix())
    mesh = build_organ_mesh(plain.organ)
    truth = section_loops(mesh, sMo)[0].contour
    scene = load_scene(SCENE, {"imaging.outline_m": _rough_outline(truth)})
    sensor = BmodeImaging.from_scene(scene, mesh, np.random.default_rng(0), False)
    np.testing.assert_allclose(sensor.tracker.reference, scene.imaging.outline_m)
    assert sensor.tracker.reference_is_outline  # the scene says the reference is an operator's outline
    contour = sensor.observe(sMo).contour
    assert abs(signed_area(contour) / signed_area(truth) - 1.0) < 0.05
    assert np.hypot(*(centroid(contour) - centroid(truth))) < scene.bmode_params().pixel_size_m  # 1 px
    sensor.reset()  # a reset alone changes no reference
    np.testing.assert_allclose(sensor.tracker.reference, scene.imaging.outline_m)
    desired = sensor.observe(sMo)
    sensor.teach(desired)  # the teaching step: the desired contour, segmented from the outline, is the reference
    sensor.reset()
    np.testing.assert_allclose(sensor.tracker.reference, desired.contour)
    assert not sensor.tracker.reference_is_outline  # an extracted contour: the firm shape prior
    sensor.observe(sMo)
    sensor.reset()  # kept for the next first frame
    np.testing.assert_allclose(sensor.tracker.reference, desired.contour)


@pytest.mark.parametrize("outline, words", [
    ([[0.0, 0.01], [0.002, 0.012]], "at least 3 points"),
    ([[0.0, 0.01], [0.002, 0.012], [0.5, 0.01]], "outside the image"),
    ([[0.0, 0.01], [0.001, 0.011], [0.002, 0.012]], "encloses no area"),
])
def test_a_bad_outline_is_one_line_naming_the_field(outline, words):
    with pytest.raises(SceneError) as info:
        load_scene(SCENE, {"imaging.outline_m": outline})
    assert info.value.field == "imaging.outline_m" and words in str(info.value) and "\n" not in str(info.value)


def test_an_outline_needs_bmode():
    with pytest.raises(SceneError) as info:
        load_scene(SCENES_DIR / "tiny" / "ellipsoid_short.yaml", {"imaging.outline_m": [[0, 0.01], [0.001, 0.01],
                                                                                        [0, 0.011]]})
    assert info.value.field == "imaging.outline_m" and "bmode" in str(info.value)
