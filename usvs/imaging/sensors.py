"""The probe as a sensor: from the true organ pose in the probe frame to the contour the servo sees.

Two modes (scene `imaging.mode`):

- geometric: the mesh section (`usvs.imaging.section`), optionally with Gaussian noise on the contour points;
  the field of view is the scene's image width × depth.
- bmode: a simulated B-mode image of the section (`usvs.imaging.bmode`) and the contour extracted from it
  (`usvs.imaging.segment`), the paper's realistic-image case; the field of view is the image itself, and
  whether the target is in view is decided from the image alone (the segmentation and its confidence), never
  from the true section, which only simulates the image.

Both return an `Observation` or raise `TargetLost`. The surface normals attached to the contour
are the true ones of the mesh faces the plane cuts ("oracle" normals): with them the boundary form
of the interaction matrix is exact. For an extracted B-mode contour each segment takes the normal
of the nearest true section segment.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from usvs.deferred import Deferred, DeferredField
from usvs.geometry import inverse
from usvs.imaging.section import Section, leaves_field_of_view, section, section_loops
from usvs.imaging.tracking import LoopTracker, TrackEvent
from usvs.registry import Registry

if TYPE_CHECKING:  # the B-mode modules are imported by `BmodeImaging` (a geometric run never loads them)
    import trimesh  # (half a second at import) only for mesh files; a generated organ is an OrganMesh

    from usvs.imaging.bmode import BmodeParams, SpeckleField
    from usvs.imaging.speckle import TissueSpeckle
    from usvs.scene import Scene


class TargetLost(RuntimeError):
    """The organ section is not (fully) visible: the plane misses it, it leaves the field of view,
    or the contour cannot be extracted from the image."""


@dataclass(frozen=True)
class Observation:
    """What one image frame gives the servo.

    contour: (N, 2) contour in {s}, metres, counter-clockwise.
    normals: (N, 3) unit outward surface normals in {s}, one per segment contour[k] → contour[k+1]
        (None for a B-mode contour when the interaction model does not need them; the geometric sensor gives its
        section's, read from it when first read: `usvs.deferred`).
    image: (H, W) uint8 B-mode image, or None in geometric mode.
    true_section: the exact mesh section (ground truth), for the record (None when a B-mode image shows a
        contour where the plane misses the organ).
    loop_event: how the followed loop of a multi-loop section changed since the last image
        (`usvs.imaging.tracking.TrackEvent`; NONE without loop tracking).
    confidence: the segmentation's own confidence in the contour, in [0, 1], read from the image
        (`usvs.imaging.contour_quality`); 1 for the geometric sensor.
    """

    contour: np.ndarray
    normals: np.ndarray | None = DeferredField()
    image: np.ndarray | None
    true_section: Section | None
    loop_event: TrackEvent = TrackEvent.NONE
    confidence: float = 1.0


def _true_section(mesh: trimesh.Trimesh, sMo: np.ndarray, width_m: float, depth_m: float) -> Section:
    cut = section(mesh, sMo)
    if cut is None:
        raise TargetLost("the image plane misses the organ")
    _check_field_of_view(cut, width_m, depth_m)
    return cut


def _check_field_of_view(cut: Section, width_m: float, depth_m: float) -> None:
    if leaves_field_of_view(cut, width_m, depth_m):
        raise TargetLost(f"the section leaves the field of view ({width_m * 100:.1f} × {depth_m * 100:.1f} cm)")


def _normals_of(cut: Section) -> np.ndarray:
    """The true surface normals (N, 3) of a section (read when an observation's are first read)."""
    return cut.normals


def nearest_segment_normals(contour: np.ndarray, reference: Section) -> np.ndarray:
    """(N, 3) normals for the segments of `contour`: the normal of the nearest segment midpoint of
    `reference` (the true section), found with a k-d tree."""
    mid = 0.5 * (contour + np.roll(contour, -1, axis=0))
    ref_mid = 0.5 * (reference.contour + np.roll(reference.contour, -1, axis=0))
    from scipy.spatial import cKDTree  # here: scipy.spatial's import is a tenth of a second, B-mode contours only

    _, nearest = cKDTree(ref_mid).query(mid)
    return reference.normals[nearest]


class Imaging(ABC):
    """The probe as a sensor (scene ``imaging.mode``): `observe` gives the contour at the true organ pose.

    Class attributes:
        noisy_contours: the contours carry measurement noise (models that learn from them smooth more).
    """

    noisy_contours: ClassVar[bool] = False

    @classmethod
    @abstractmethod
    def from_scene(cls, scene: Scene, mesh: trimesh.Trimesh, rng: np.random.Generator,
                   with_normals: bool) -> Imaging:
        """The sensor of the scene for the organ mesh in {o}; with_normals: attach the true surface normals
        to each observation (for an oracle interaction model or for reporting the L̂ error)."""

    @abstractmethod
    def observe(self, sMo: np.ndarray) -> Observation:
        """The contour seen at the true organ pose sMo (4, 4); raises `TargetLost`."""

    def reset(self) -> None:  # noqa: B027 (an optional hook: a stateless sensor has nothing to forget)
        """Forget what the previous images taught (the next image is a first frame)."""

    def teach(self, desired: Observation) -> None:  # noqa: B027 (an optional hook)
        """The teaching step: `desired` is the observation at the desired pose (the paper's learnt image); a sensor
        may keep what it needs of it for the run, then is `reset`."""


IMAGING_MODES: Registry[type[Imaging]] = Registry("imaging mode")


@IMAGING_MODES.register("geometric")
class GeometricImaging(Imaging):
    """Contours straight from the mesh section.

    Args:
        mesh: organ mesh in {o}.
        width_m, depth_m: field of view, x ∈ [−w/2, w/2], y ∈ [0, depth] in {s}.
        contour_noise_m: std of Gaussian noise added to each contour coordinate, metres.
        rng: generator for the noise.
        target: with loop tracking, the loop to follow (the section's loop at the desired pose): each image
            then shows the loop of greatest overlap with the last one (`usvs.imaging.tracking.LoopTracker`),
            not the largest; None: the largest loop.
    """

    def __init__(self, mesh: trimesh.Trimesh, width_m: float, depth_m: float, contour_noise_m: float = 0.0,
                 rng: np.random.Generator | None = None, target: Section | None = None) -> None:
        self.mesh = mesh
        self.width_m = width_m
        self.depth_m = depth_m
        self.contour_noise_m = contour_noise_m
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.target = target
        self.reset()

    @classmethod
    def from_scene(cls, scene: Scene, mesh: trimesh.Trimesh, rng: np.random.Generator,
                   with_normals: bool) -> GeometricImaging:
        """The scene's field of view and contour noise (the mesh section always has its normals); loop tracking
        as `imaging.loops` says (auto: for the organ kinds whose sections have several loops)."""
        target = None
        if tracks_loops(scene):
            try:
                target = LoopTracker.at_pose(mesh, inverse(scene.desired.pose.matrix())).tracked
            except ValueError:  # no loop at the desired pose: the desired image says so (`TargetLost`)
                target = None
        return cls(mesh, scene.probe.image_width_m, scene.probe.image_depth_m, scene.imaging.contour_noise_m, rng,
                   target)

    def reset(self) -> None:
        """Start following the target loop afresh (the next image may be far from it)."""
        self.tracker = None if self.target is None else LoopTracker(self.target)
        self._first = True

    def observe(self, sMo: np.ndarray) -> Observation:
        """The contour seen at the true organ pose sMo (4, 4); raises `TargetLost`."""
        cut, event = self._section(sMo)
        contour = cut.contour
        if self.contour_noise_m > 0.0:
            contour = contour + self.rng.normal(0.0, self.contour_noise_m, contour.shape)
        return Observation(contour, Deferred(_normals_of, cut), None, cut, event)

    def _section(self, sMo: np.ndarray) -> tuple[Section, TrackEvent]:
        """The largest loop, or the followed one and how it changed (the first image may jump to it)."""
        if self.tracker is None:
            return _true_section(self.mesh, sMo, self.width_m, self.depth_m), TrackEvent.NONE
        result = self.tracker.track(self.mesh, sMo, allow_jump=self._first)
        if result.section is None:
            raise TargetLost("the followed loop disappeared" if result.n_loops else "the image plane misses the organ")
        event = TrackEvent.NONE if self._first else result.event
        self._first = False
        _check_field_of_view(result.section, self.width_m, self.depth_m)
        return result.section, event


def tracks_loops(scene: Scene) -> bool:
    """Whether the scene's sensor follows one loop (``imaging.loops``: tracked; auto: for organ kinds whose
    sections have several loops, `usvs.imaging.organs.OrganKind.multi_loop`)."""
    from usvs.imaging.organs import ORGAN_KINDS

    loops = scene.imaging.loops
    return loops == "tracked" or (loops == "auto" and scene.imaging.mode == "geometric"
                                  and ORGAN_KINDS.get(scene.organ.type).multi_loop)


@IMAGING_MODES.register("bmode")
class BmodeImaging(Imaging):
    """Contours extracted from simulated B-mode images (the paper's sections IV-B and IV-C).

    Args:
        mesh: organ mesh in {o}.
        params: image parameters; the image spans width_px·pixel × depth_px·pixel.
        field: the tissue's scatterers, fixed in {o} (`usvs.imaging.speckle.TissueSpeckle`, or an organ-only
            `usvs.imaging.bmode.SpeckleField`).
        contour_noise_m: extra Gaussian noise on the extracted contour points (a shaky snake), metres.
        rng: generator for the electronic noise of the image and the contour noise.
        with_normals: attach surface normals to the extracted contour (only the boundary L̂ needs them);
            without, `Observation.normals` is None.
        inclusions: other structures, (mesh in {o}, `usvs.imaging.medium.Inclusion`) pairs (scene
            ``imaging.structures``): imaged, never segmented.
    """

    def __init__(self, mesh: trimesh.Trimesh, params: BmodeParams, field: SpeckleField | TissueSpeckle,
                 contour_noise_m: float = 0.0, rng: np.random.Generator | None = None,
                 with_normals: bool = True, inclusions: tuple = ()) -> None:
        self.mesh = mesh
        self.params = params
        self.field = field
        self.contour_noise_m = contour_noise_m
        self.rng = rng if rng is not None else np.random.default_rng(0)
        from usvs.imaging.segment import ContourTracker

        self.tracker = ContourTracker(params)
        self.with_normals = with_normals
        self.inclusions = tuple(inclusions)

    noisy_contours = True

    @classmethod
    def from_scene(cls, scene: Scene, mesh: trimesh.Trimesh, rng: np.random.Generator,
                   with_normals: bool) -> BmodeImaging:
        """The scene's B-mode parameters (`usvs.scene.Scene.bmode_params`); the tissue's scatterers fixed in {o},
        generated on demand (`usvs.imaging.bmode.tissue_speckle`), seeded by the scene's seed, within the
        speckle budget; ``imaging.outline_m`` as the tracker's reference (`ContourTracker`)."""
        from usvs.imaging.bmode import tissue_speckle
        from usvs.imaging.medium import MATERIALS, structure_mesh

        params = scene.bmode_params()
        field = tissue_speckle(params, scene.seed, max_elements=scene.limits.speckle_elements)
        inclusions = tuple((structure_mesh(s.shape, s.radius_m, s.length_m, s.pose.matrix()), MATERIALS[s.material])
                           for s in scene.imaging.structures)
        imaging = cls(mesh, params, field, scene.imaging.contour_noise_m, rng, with_normals=with_normals,
                      inclusions=inclusions)
        if scene.imaging.outline_m:  # the operator's outline: where a first frame's snake starts
            imaging.tracker.reference = np.asarray(scene.imaging.outline_m, float)
            imaging.tracker.reference_is_outline = True
        return imaging

    def teach(self, desired: Observation) -> None:
        """Called right after `desired` was observed. With an operator's outline as the tracker's reference, the
        contour the segmentation extracted from the desired image (its own, before the scene's contour noise),
        segmented from that outline, becomes the reference in its place: the organ's shape from the image, not the
        operator's rough clicks. Without an outline the tracker has no reference and gets none."""
        if self.tracker.reference is not None and self.tracker.previous is not None:
            self.tracker.reference = self.tracker.previous
            self.tracker.reference_is_outline = False  # a contour extracted from the image, not clicks

    def reset(self) -> None:
        """Forget the previous contour (the next image is a first frame)."""
        self.tracker.reset()

    def observe(self, sMo: np.ndarray) -> Observation:
        """Render the image at the true pose sMo (`render`), extract the contour from it (`measure`); raises
        `TargetLost`. The true section only simulates the image and, with_normals, lends its normals."""
        image, cut = self.render(sMo)
        contour = self.measure(image)
        normals = nearest_segment_normals(contour, cut) if self.with_normals and cut is not None else None
        return Observation(contour, normals, image, cut, confidence=self.tracker.quality.confidence)

    def render(self, sMo: np.ndarray) -> tuple[np.ndarray, Section | None]:
        """The B-mode image (H, W) uint8 at the true organ pose sMo (4, 4), and the true section it shows (None
        when the plane misses the organ: the image then shows no organ). Ground truth, for the image only."""
        from usvs.imaging.bmode import render_bmode

        loops = section_loops(self.mesh, sMo)  # every loop is imaged (holes included); largest first
        cuts = [(section_loops(m, sMo), inclusion) for m, inclusion in self.inclusions]
        image = render_bmode(loops, sMo, self.params, self.field, self.rng, inclusions=cuts)
        return image, (loops[0] if loops and loops[0].area > 0 else None)

    def measure(self, image: np.ndarray) -> np.ndarray:
        """The contour (N, 2) m in {s} from the image alone; raises `TargetLost` when the segmentation says
        so: no organ region, a region on the image border (the section leaves the field of view), a contour it
        does not trust (`usvs.imaging.contour_quality`) or one that jumped since the last image."""
        from usvs.imaging.segment import SegmentationLost

        try:
            contour = self.tracker.extract(image)
        except SegmentationLost as err:
            raise TargetLost(f"contour extraction failed: {err}") from err
        if self.contour_noise_m > 0.0:
            contour = contour + self.rng.normal(0.0, self.contour_noise_m, contour.shape)
        return contour


IMAGING_MODES.seal_builtins()
