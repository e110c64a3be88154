"""Scene construction with :class:`mujoco.MjSpec`: the robot plus one task's world, from a
:class:`~mmil.envs.variants.Variant`.

Two models are built from the same variant: the physics model (with the free task objects and
distractors) and the IK model (``with_objects=False``: robot and static world only, so that no
object DoF enters the IK's QP and the IK's collision limit sees the shelf and the floor).

Free objects are created at a parking spot far from the robot; each reset places the ones an
episode uses (see ``mmil.envs.tasks``). Simulation settings are the ones the sketch validated:
2 ms steps, ``implicitfast``, an elliptic friction cone with ``impratio`` 10 (a 0.4 kg bottle held
with < 1 mm slip), and rendering without shadows or multisampling (~1 ms per small frame on
llvmpipe instead of ~45 ms).

Examples:
    >>> from mmil.envs.variants import get_variant
    >>> model = build_scene(get_variant("pick_bottle_from_shelf", "id")).compile()
    >>> model.body("bottle").id > 0
    True
"""

from __future__ import annotations

import mujoco
import numpy as np

from .robot import add_robot
from .textures import Texture, add_material
from .variants import PICK, Distractor, Room, ShelfStructure, Variant

TIMESTEP = 0.002
#: Free objects not in use wait here, outside every camera's view.
PARKING_XY = (-30.0, 0.0)
BOTTLE_RADIUS, BOTTLE_HALF_HEIGHT = 0.033, 0.1
PLATE_RADIUS, PLATE_HALF_HEIGHT = 0.11, 0.008
BANANA_RADIUS, BANANA_HALF_LENGTH = 0.018, 0.07
#: Geom name prefixes of the task objects (their pixels form the ground-truth mask).
TASK_OBJECTS: dict[str, tuple[str, ...]] = {
    "pick_bottle_from_shelf": ("bottle",),
    "place_banana_on_plate": ("banana", "plate"),
}

_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}


def _set_world_contact(geom: mujoco.MjsGeom) -> None:
    geom.contype, geom.conaffinity = 1, 7
    geom.solref = [0.01, 1.0]
    geom.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]


# A directional light: ``type`` since mujoco 3.3.1, the ``directional`` flag before (mujoco 3.3.0
# is what the metaworld extra installs).
_DIRECTIONAL: dict[str, object] = (
    {"type": mujoco.mjtLightType.mjLIGHT_DIRECTIONAL}
    if hasattr(mujoco, "mjtLightType")
    else {"directional": True}
)


def _add_settings(spec: mujoco.MjSpec, light: float, light_rgb=(1.0, 1.0, 1.0)) -> None:
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 640, 480
    # Clip planes scale with the model extent, which the parked objects would inflate to ~30 m
    # (and push the near plane past the in-hand camera's fingers): fix both.
    spec.stat.extent = 4.0
    spec.visual.map.znear, spec.visual.map.zfar = 0.003, 12.0
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    world = spec.worldbody
    world.add_light(
        name="sun", pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[light * c for c in light_rgb],
        castshadow=False, **_DIRECTIONAL,
    )  # fmt: skip
    world.add_light(
        name="fill", pos=[1, 1, 2.5], dir=[-0.3, -0.3, -1], diffuse=[0.3] * 3, castshadow=False
    )


def _add_floor(spec: mujoco.MjSpec, variant: Variant) -> None:
    look = variant.appearance
    add_material(spec, "floor", look.floor, (look.floor_repeat, look.floor_repeat))
    floor = spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.05], material="floor"
    )
    _set_world_contact(floor)


def _add_shelf(spec: mujoco.MjSpec, shelf: ShelfStructure, texture: Texture) -> None:
    add_material(spec, "shelf", texture, (2.0, 2.0))
    box = mujoco.mjtGeom.mjGEOM_BOX
    hx, hy, t = shelf.depth / 2, shelf.width / 2, shelf.board_thickness
    top = max(shelf.board_heights) + t
    body = spec.worldbody.add_body(name="shelf", pos=[shelf.front_x + hx, 0, 0])

    def part(name: str, size: list[float], pos: list[float]) -> None:
        _set_world_contact(body.add_geom(name=name, type=box, size=size, pos=pos, material="shelf"))

    for i, height in enumerate(shelf.board_heights):
        part(f"shelf_board{i}", [hx, hy, t / 2], [0, 0, height - t / 2])
    if shelf.back_wall:
        part("shelf_back", [0.01, hy, top / 2], [hx + 0.01, 0, top / 2])
    if shelf.side_walls:
        for side, sign in (("left", 1), ("right", -1)):
            part(f"shelf_{side}", [hx, 0.01, top / 2], [0, sign * (hy + 0.01), top / 2])
    else:
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            part(
                f"shelf_post{i}",
                [0.015, 0.015, top / 2],
                [sx * (hx - 0.015), sy * (hy - 0.015), top / 2],
            )


def _add_room(spec: mujoco.MjSpec, room: Room, wall: Texture) -> None:
    """Four walls, a ceiling and the room's furniture (static geoms of the world body)."""
    add_material(spec, "wall", wall, (1.0, 1.0))
    box = mujoco.mjtGeom.mjGEOM_BOX
    (x0, x1), (y0, y1), h, t = room.x_range, room.y_range, room.height, 0.05
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2 + t, (y1 - y0) / 2 + t
    walls = {
        "wall_back": ([t, hy, h / 2], [x1 + t, cy, h / 2]),
        "wall_front": ([t, hy, h / 2], [x0 - t, cy, h / 2]),
        "wall_left": ([hx, t, h / 2], [cx, y1 + t, h / 2]),
        "wall_right": ([hx, t, h / 2], [cx, y0 - t, h / 2]),
        "ceiling": ([hx, hy, t], [cx, cy, h + t]),
    }
    for name, (size, pos) in walls.items():
        geom = spec.worldbody.add_geom(name=name, type=box, size=size, pos=pos, material="wall")
        _set_world_contact(geom)
    for item in room.furniture:
        material = f"furniture_{item.name}"
        add_material(spec, material, item.texture, (2.0, 2.0))
        geom = spec.worldbody.add_geom(
            name=material, type=box, size=list(item.size), material=material,
            pos=[*item.xy, item.size[2]], quat=[np.cos(item.yaw / 2), 0, 0, np.sin(item.yaw / 2)],
        )  # fmt: skip
        _set_world_contact(geom)


def _free_body(spec: mujoco.MjSpec, name: str, index: int) -> mujoco.MjsBody:
    x, y = PARKING_XY
    body = spec.worldbody.add_body(name=name, pos=[x - 0.5 * index, y, 0.2])
    body.add_freejoint(name=f"{name}_free")
    return body


def _object_geom(body: mujoco.MjsBody, name: str, shape: str, size, rgba, mass: float, **kw):
    geom = body.add_geom(
        name=name, type=_SHAPES[shape], size=[*size, *[0.0] * (3 - len(size))], rgba=list(rgba),
        mass=mass, condim=4,
        friction=[1.0, 0.01, 0.001], **kw,
    )  # fmt: skip
    _set_world_contact(geom)
    return geom


def _add_pick_objects(spec: mujoco.MjSpec, distractors: tuple[Distractor, ...]) -> None:
    bottle = _free_body(spec, "bottle", 0)
    _object_geom(
        bottle, "bottle", "cylinder", (BOTTLE_RADIUS, BOTTLE_HALF_HEIGHT), (0.1, 0.45, 0.9, 1), 0.4
    )
    _object_geom(
        bottle, "bottle_cap", "cylinder", (0.014, 0.03), (0.95, 0.95, 0.95, 1), 0.02,
        pos=[0, 0, BOTTLE_HALF_HEIGHT + 0.03],
    )  # fmt: skip
    for i, d in enumerate(distractors):
        body = _free_body(spec, f"distractor{i}", i + 1)
        _object_geom(body, f"distractor{i}", d.shape, d.size, d.rgba, d.mass)


def _add_place_objects(spec: mujoco.MjSpec) -> None:
    plate = _free_body(spec, "plate", 0)
    _object_geom(
        plate, "plate", "cylinder", (PLATE_RADIUS, PLATE_HALF_HEIGHT), (0.96, 0.96, 0.94, 1), 0.3
    )
    _object_geom(
        plate, "plate_rim", "cylinder", (PLATE_RADIUS * 0.72, 0.001), (0.8, 0.85, 0.9, 1), 0.001,
        pos=[0, 0, PLATE_HALF_HEIGHT + 0.0005], contype=0, conaffinity=0,
    )  # fmt: skip
    banana = _free_body(spec, "banana", 1)
    # The capsule's axis is the body's z axis; the tips are darker, as on a ripe banana.
    _object_geom(
        banana,
        "banana",
        "capsule",
        (BANANA_RADIUS, BANANA_HALF_LENGTH),
        (0.96, 0.82, 0.12, 1),
        0.12,
    )
    for sign in (1, -1):
        tip = _object_geom(
            banana, f"banana_tip{'ab'[sign > 0]}", "sphere", (BANANA_RADIUS * 0.7,),
            (0.35, 0.25, 0.08, 1), 0.001, pos=[0, 0, sign * (BANANA_HALF_LENGTH + 0.008)],
        )  # fmt: skip
        tip.contype = tip.conaffinity = 0


def build_scene(variant: Variant, *, with_objects: bool = True) -> mujoco.MjSpec:
    """The robot plus the world of ``variant.task``.

    Args:
        variant: the environment to build (appearance, shelf, distractor pool).
        with_objects: add the free task objects and distractors (False for the IK model).

    Returns:
        An uncompiled spec; call ``.compile()`` for the model.
    """
    spec = mujoco.MjSpec()
    spec.modelname = f"mmil_{variant.task}_{variant.name}"
    _add_settings(spec, variant.appearance.light, variant.appearance.light_rgb)
    _add_floor(spec, variant)
    if variant.room is not None:
        _add_room(spec, variant.room, variant.appearance.wall)
    add_robot(spec)
    if variant.task == PICK:
        _add_shelf(spec, variant.shelf, variant.appearance.shelf)
        if with_objects:
            _add_pick_objects(spec, variant.distractors)
    elif with_objects:
        _add_place_objects(spec)
    return spec


def geom_ids_with_prefix(model: mujoco.MjModel, prefixes: tuple[str, ...]) -> np.ndarray:
    """Ids of the geoms whose names start with one of ``prefixes``."""
    names = [model.geom(i).name for i in range(model.ngeom)]
    return np.array([i for i, n in enumerate(names) if n.startswith(prefixes)], dtype=np.int64)
