"""The visual factors of the Meta-World envs (:mod:`mmil.envs.metaworld`), as MjSpec edits.

After Factor World (Xie et al., CoRL 2023), one visual factor at strength 1 (near Meta-World's
look) or 2 (far) per variant: ``floor_texture_N``, ``table_texture_N``, ``light_N`` (intensity
and colour), ``camera_pose_N`` (the ``scene`` camera moved), ``distractors_N`` (static shapes on
the table that nothing collides with) and ``object_texture_N`` (the task objects' surface). Each
is an edit of the task's ``mujoco.MjSpec`` before it compiles (procedural textures,
:mod:`mmil.envs.textures`; nothing taken from Factor World's code), and none changes the physics.
The ``scene`` camera is added here too, so that ``camera_pose`` moves the camera it placed.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mmil.errors import UnknownVariantError, check_choice

from ..textures import Texture, add_material

#: The model name of mmil's fixed ``scene`` camera.
SCENE_CAMERA = "mmil_scene"
#: Where the ``scene`` camera sits and what it looks at (world frame, m; the table top is z = 0).
SCENE_CAMERA_POS = np.array([0.7, 0.35, 0.45])
SCENE_CAMERA_TARGET = np.array([0.0, 0.7, 0.05])
SCENE_CAMERA_FOVY = 45.0

FACTORS: tuple[str, ...] = (
    "floor_texture",
    "table_texture",
    "light",
    "camera_pose",
    "distractors",
    "object_texture",
)
STRENGTHS: tuple[int, ...] = (1, 2)
ID_VARIANT = "id"
#: Every variant name: ``id`` and ``<factor>_<strength>``.
VARIANTS: tuple[str, ...] = (ID_VARIANT,) + tuple(f"{f}_{s}" for f in FACTORS for s in STRENGTHS)
#: What an outside caller without a variant (``mmil.eval --env`` without ``--variants``) gets.
_ALIASES = {"default": ID_VARIANT}

# The factors' settings per strength. Strength 1 stays near Meta-World's look, strength 2 is far.
_FLOOR = {
    1: Texture(kind="checker", rgb1=(0.55, 0.55, 0.58), rgb2=(0.40, 0.40, 0.44)),
    2: Texture(kind="tiles", rgb1=(0.75, 0.25, 0.15), rgb2=(0.15, 0.15, 0.35), seed=3),
}
_TABLE = {
    1: Texture(kind="wood", rgb1=(0.72, 0.62, 0.48), rgb2=(0.60, 0.50, 0.38), seed=5),
    2: Texture(kind="noise", rgb1=(0.20, 0.55, 0.30), rgb2=(0.85, 0.85, 0.80), seed=7),
}
_OBJECT = {
    1: Texture(kind="flat", rgb1=(0.85, 0.75, 0.20)),
    2: Texture(kind="checker", rgb1=(0.10, 0.10, 0.10), rgb2=(0.20, 0.80, 0.90)),
}
#: (intensity scale of every light and the headlight, colour of the lights).
_LIGHT = {1: (0.6, (1.0, 0.85, 0.65)), 2: (1.8, (0.65, 0.75, 1.0))}
#: Scene camera offset (m, world frame); it keeps looking at the same point.
_CAMERA_SHIFT = {1: np.array([0.12, -0.10, 0.06]), 2: np.array([0.30, -0.25, 0.18])}
#: Distractors per strength; placed at fixed spots beside the workspace.
_DISTRACTOR_COUNT = {1: 2, 2: 5}
_DISTRACTOR_SPOTS = np.array(
    [[0.38, 0.80], [-0.40, 0.78], [0.45, 0.50], [-0.45, 0.48], [0.30, 0.35]], dtype=float
)
_DISTRACTOR_LOOKS = (
    ("box", (0.035, 0.035, 0.035), (0.9, 0.5, 0.1, 1.0)),
    ("cylinder", (0.03, 0.05, 0.0), (0.2, 0.4, 0.9, 1.0)),
    ("sphere", (0.04, 0.0, 0.0), (0.9, 0.2, 0.6, 1.0)),
    ("capsule", (0.025, 0.04, 0.0), (0.3, 0.8, 0.3, 1.0)),
    ("box", (0.05, 0.02, 0.03), (0.95, 0.9, 0.2, 1.0)),
)
_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}
#: Geom groups MuJoCo draws by default: Meta-World's visual geoms are in group 1, its collision
#: geoms in groups 3 and 4 (hidden), whose look the factors leave alone.
_VISIBLE_GROUPS = (0, 1, 2)


@dataclass(frozen=True)
class FactorVariant:
    """One variant: a visual factor at a strength, or none (``id``).

    Attributes:
        name: the variant's name (one of :data:`VARIANTS`).
        factor: one of :data:`FACTORS`, or None for ``id``.
        strength: 1 or 2 (0 for ``id``).

    Examples:
        >>> FactorVariant.parse("light_2")
        FactorVariant(name='light_2', factor='light', strength=2)
    """

    name: str
    factor: str | None = None
    strength: int = 0

    @classmethod
    def parse(cls, name: str) -> FactorVariant:
        """The variant of ``name``.

        Raises:
            UnknownVariantError: ``name`` is not one of :data:`VARIANTS` (listed).
        """
        name = _ALIASES.get(name, name)
        check_choice("Meta-World variant", name, VARIANTS, UnknownVariantError)
        if name == ID_VARIANT:
            return cls(name)
        factor, _, strength = name.rpartition("_")
        return cls(name, factor, int(strength))

    def edit(self, spec: mujoco.MjSpec, objects: tuple[str, ...]) -> None:
        """Apply the factor to a task's ``spec`` whose task objects are the subtrees of the
        bodies ``objects`` (the ``scene`` camera is always added)."""
        shift = _CAMERA_SHIFT[self.strength] if self.factor == "camera_pose" else np.zeros(3)
        _add_scene_camera(spec, SCENE_CAMERA_POS + shift)
        if self.factor is None or self.factor == "camera_pose":
            return
        if self.factor == "floor_texture":
            _retexture(
                spec, "mmil_floor", _FLOOR[self.strength], (12.0, 12.0), [spec.geom("floor")]
            )
        elif self.factor == "table_texture":
            table = [g for g in spec.body("tablelink").geoms if g.group in _VISIBLE_GROUPS]
            _retexture(spec, "mmil_table", _TABLE[self.strength], (2.0, 2.0), table)
        elif self.factor == "object_texture":
            geoms = [
                g
                for root in objects
                for body in _subtree(spec.body(root))
                for g in body.geoms
                if g.group in _VISIBLE_GROUPS
            ]
            _retexture(spec, "mmil_object", _OBJECT[self.strength], (1.0, 1.0), geoms)
        elif self.factor == "light":
            scale, rgb = _LIGHT[self.strength]
            for light in spec.lights:
                light.diffuse = [scale * d * c for d, c in zip(light.diffuse, rgb)]
                light.specular = [scale * s for s in light.specular]
            head = spec.visual.headlight
            head.ambient = [scale * a * c for a, c in zip(head.ambient, rgb)]
            head.diffuse = [scale * d * c for d, c in zip(head.diffuse, rgb)]
        elif self.factor == "distractors":
            _add_distractors(spec, _DISTRACTOR_COUNT[self.strength])


def _subtree(body: mujoco.MjsBody) -> list[mujoco.MjsBody]:
    out = [body]
    for child in body.bodies:
        out += _subtree(child)
    return out


def _look_at(pos: np.ndarray, target: np.ndarray) -> list[float]:
    """A camera's ``xyaxes`` at ``pos`` looking at ``target``, its image upright (world z up)."""
    back = (pos - target) / np.linalg.norm(pos - target)  # MuJoCo cameras look along -z
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    return [*right, *np.cross(back, right)]


def _add_scene_camera(spec: mujoco.MjSpec, pos: np.ndarray) -> None:
    spec.worldbody.add_camera(
        name=SCENE_CAMERA,
        pos=list(pos),
        xyaxes=_look_at(pos, SCENE_CAMERA_TARGET),
        fovy=SCENE_CAMERA_FOVY,
    )


def _retexture(
    spec: mujoco.MjSpec,
    name: str,
    texture: Texture,
    repeat: tuple[float, float],
    geoms: list[mujoco.MjsGeom],
) -> None:
    add_material(spec, name, texture, repeat)
    for geom in geoms:
        geom.material = name
        # White: the texture's colours as they are (a geom colour would tint them).
        geom.rgba = [1.0, 1.0, 1.0, 1.0]


def _add_distractors(spec: mujoco.MjSpec, count: int) -> None:
    for i in range(count):
        shape, size, rgba = _DISTRACTOR_LOOKS[i]
        x, y = _DISTRACTOR_SPOTS[i]
        height = size[2] if shape == "box" else size[0] if shape == "sphere" else size[1]
        if shape == "capsule":
            height += size[0]
        spec.worldbody.add_geom(
            name=f"mmil_distractor{i}",
            type=_SHAPES[shape],
            size=list(size),
            pos=[x, y, height],
            rgba=list(rgba),
            # Seen, never touched: no contact, so the physics is the id variant's.
            contype=0,
            conaffinity=0,
            group=2,
        )
