"""``python -m usvs.scene --suggest MESH_OR_SCENE``: a desired and a reachable initial probe pose, as scene YAML.

The argument is a mesh file (STL/OBJ/PLY: the organ is then a ``type: mesh`` with ``origin: centroid`` at the
shipped scenes' place in front of the default arm, its units given by ``--units``) or a scene (its organ, organ
pose, probe, imaging and arm). `usvs.imaging.poses.suggest_poses` proposes the desired pose (a single-loop
section inside the image, the best-conditioned six-feature L, the probe above the organ: its view within 50° of
the world's −z) and an initial pose `offset_m` / `offset_deg` away
whose section fits too; both are written in the look-at form (0.1 mm, 1e-4), and the scene with them is built as
a run builds it (`usvs.sim.experiment.build_experiment`: the arm's IK reaches the initial pose, the desired image
is usable), then the arm's IK reaches the desired pose as well. A draw the arm cannot reach is redrawn (another
seed), up to `tries` times. Every failure is a `SceneError`, one line naming the argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from usvs.geometry import pose_error
from usvs.scene.errors import SceneError, scene_error
from usvs.scene.loader import load_scene
from usvs.scene.schema import MESH_SUFFIXES, Scene

#: Where a bare mesh is placed in the world: in front of the default arm, like the shipped scenes (m).
MESH_ORGAN_POSITION_M = (0.45, 0.0, 0.2)
_PLACEHOLDER_POSE = {"position_m": [0.0, 0.0, 0.0]}


@dataclass(frozen=True)
class Suggestion:
    """The suggested scene parts: the organ section (a mesh argument only, else None), the desired and initial
    poses in look-at form (scene mappings), their oMs (4, 4), the six-feature condition number at the desired pose,
    the offset between them (m, degrees) and the seed of the draw kept."""

    organ: dict | None
    desired: dict
    initial: dict
    oMs_desired: np.ndarray
    oMs_initial: np.ndarray
    condition: float
    offset_m: float
    offset_deg: float
    seed: int


def look_at_mapping(oMs: np.ndarray) -> dict:
    """A probe pose oMs (4, 4) as the scene's look-at form, rounded to 0.1 mm and 1e-4."""
    def rounded(v: np.ndarray) -> list[float]:
        return (np.round(v, 4) + 0.0).tolist()  # + 0.0: no "-0.0"

    return {"look_at": {"face_position_m": rounded(oMs[:3, 3]), "view_direction": rounded(oMs[:3, 1]),
                        "image_x_direction": rounded(oMs[:3, 0])}}


def _validated(data: dict, shown: str, base_dir: Path) -> Scene:
    try:
        return Scene.model_validate(data, context={"base_dir": base_dir, "stem": Path(shown).stem})
    except ValidationError as exc:
        raise scene_error(shown, Scene, exc) from None


def _mesh_organ(path: Path, units: str, repair: str, repair_pitch_m: float | None) -> dict:
    organ = {"type": "mesh", "file": str(path.resolve()), "units": units, "origin": "centroid",
             "pose": {"position_m": list(MESH_ORGAN_POSITION_M), "rotation_deg": [0.0, 0.0, 0.0]}}
    if repair != "none":
        organ["repair"] = repair
    if repair_pitch_m is not None:
        organ["repair_pitch_m"] = repair_pitch_m
    return organ


def base_scene(argument: str, units: str = "m", repair: str = "none",
               repair_pitch_m: float | None = None) -> tuple[dict, Path, dict | None]:
    """(scene mapping, folder its relative paths are read from, organ section of a mesh argument or None)."""
    path = Path(argument)
    if path.suffix.lower() in MESH_SUFFIXES:
        organ = _mesh_organ(path, units, repair, repair_pitch_m)
        data = {"name": path.stem, "organ": organ, "desired": {"pose": _PLACEHOLDER_POSE},
                "initial": {"pose": _PLACEHOLDER_POSE}, "servo": {"interaction": "boundary"},
                "record": {"enabled": False, "figure": False}}
        return data, Path.cwd(), organ
    scene = load_scene(argument)
    return scene.model_dump(mode="json"), Path.cwd(), None


def _organ_mesh(scene: Scene, shown: str):
    from usvs.imaging.organs import OrganError, build_organ_mesh
    from usvs.limits import BudgetError

    try:
        return build_organ_mesh(scene.organ, scene.limits.mesh_faces, scene.limits.voxels)
    except BudgetError as err:
        raise SceneError(shown, str(err), err.field or "organ") from None
    except OrganError as err:
        units_or_repair = scene.organ.type == "mesh" and ("organ.units" in str(err) or "organ.repair" in str(err))
        hint = " (--units, --repair)" if units_or_repair else ""
        raise SceneError(shown, str(err) + hint, f"organ.{err.field or 'file'}") from None


def _reached(scene: Scene, shown: str, mesh, seed_shown: int):
    """Build the scene as a run does and check the arm reaches the desired pose too; returns the experiment."""
    from usvs.sim.experiment import build_experiment, probe_pose_joints
    from usvs.sim.robot import IKError

    exp = build_experiment(scene, shown, mesh=mesh)
    try:
        probe_pose_joints(scene, exp.ik, scene.organ.pose_at(0.0) @ scene.desired.pose.matrix())
    except IKError as err:
        raise SceneError(shown, f"the arm cannot reach the suggested desired pose (draw {seed_shown}): {err}; move "
                         "organ.pose", "desired.pose") from None
    return exp


def suggest(argument: str, *, units: str = "m", repair: str = "none", repair_pitch_m: float | None = None,
            offset_m: float = 0.01, offset_deg: float = 10.0, tries: int = 5) -> Suggestion:
    """Suggested desired and initial poses for a mesh or a scene (module docstring).

    Raises:
        SceneError: a bad argument (its one line), no section that fits the image, or no reachable draw.
    """
    from usvs.imaging.poses import PoseError, suggest_poses

    data, base_dir, organ = base_scene(argument, units, repair, repair_pitch_m)
    scene = _validated(data, argument, base_dir)
    mesh = _organ_mesh(scene, argument)
    width_m, depth_m = scene.field_of_view_m
    down_o = scene.organ.pose_at(0.0)[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # the world's −z (MuJoCo: z up) in {o}
    last: SceneError | None = None
    for seed in range(tries):
        try:
            poses = suggest_poses(mesh, width_m, depth_m, offset_m=offset_m, offset_deg=offset_deg, seed=seed,
                                  down=down_o)
        except PoseError as err:
            raise SceneError(argument, str(err), "desired.pose") from None
        desired, initial = look_at_mapping(poses.desired), look_at_mapping(poses.initial)
        data = {**data, "desired": {"pose": desired}, "initial": {"pose": initial}}
        candidate = _validated(data, argument, base_dir)
        try:
            _reached(candidate, argument, mesh, seed)
        except SceneError as err:
            last = err
            continue
        oMs_d, oMs_i = candidate.desired.pose.matrix(), candidate.initial.pose.matrix()
        distance, angle = pose_error(oMs_i, oMs_d)
        return Suggestion(organ, desired, initial, oMs_d, oMs_i, poses.condition, distance, float(np.degrees(angle)),
                          seed)
    raise SceneError(argument, f"no suggested pose pair is usable in {tries} draws; the last: {last.reason}",
                     last.field)


def _flow(mapping: dict) -> str:
    """A mapping of scalars and lists as one YAML flow mapping."""
    return "{" + ", ".join(f"{key}: {_flow(value) if isinstance(value, dict) else value}"
                           for key, value in mapping.items()) + "}"


def suggestion_yaml(s: Suggestion, argument: str) -> str:
    """The YAML a user pastes into a scene: a comment saying what was checked, the organ section (a mesh argument),
    the desired and the initial pose."""
    lines = [f"# python -m usvs.scene --suggest {argument}: desired section one loop inside the image, six-feature "
             f"condition {s.condition:.3g} (1 mm, 1°);",
             f"# initial pose {s.offset_m * 1e3:.1f} mm / {s.offset_deg:.1f}° from it, reached by the arm's IK "
             f"(as the desired one), its section inside the image too."]
    if s.organ is not None:
        lines.append("organ:")
        lines += [f"  {key}: {_flow(value) if isinstance(value, dict) else value}" for key, value in s.organ.items()]
    for name, pose in (("desired", s.desired), ("initial", s.initial)):
        lines += [f"{name}:", "  pose:", f"    look_at: {_flow(pose['look_at'])}"]
    return "\n".join(lines) + "\n"
