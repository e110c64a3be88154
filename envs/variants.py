"""Task variants as data: what the world looks like and how the shelf is built.

A :class:`Variant` is plain data, so a user defines a new out-of-distribution environment by
constructing one, without editing the package::

    from mmil.envs import make_env
    from mmil.envs.textures import Texture
    from mmil.envs.variants import Appearance, Variant

    carpet = Variant(
        name="ood_carpet",
        task="place_banana_on_plate",
        appearance=Appearance(floor=Texture(kind="image", image="carpet.png", repeat=(6, 6))),
    )
    env = make_env("place_banana_on_plate", variant=carpet)

The built-in variants are listed in :data:`VARIANTS` (and their names in ``mmil.envs.TASKS``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mmil.errors import ConfigError, UnknownTaskError, UnknownVariantError, check_choice

from .textures import Texture

PICK = "pick_bottle_from_shelf"
PLACE = "place_banana_on_plate"
DISTRACTOR_SHAPES = ("box", "sphere", "cylinder", "capsule")


@dataclass(frozen=True)
class Appearance:
    """Colours and textures of the static world.

    Attributes:
        floor: texture of the floor plane.
        floor_repeat: how many times the floor texture tiles across 10 m.
        shelf: texture of the shelf boards and walls.
        light: diffuse intensity of the main (overhead) light.
    """

    floor: Texture = field(
        default_factory=lambda: Texture(
            kind="checker", rgb1=(0.36, 0.36, 0.39), rgb2=(0.46, 0.46, 0.49)
        )
    )
    floor_repeat: float = 20.0
    shelf: Texture = field(
        default_factory=lambda: Texture(
            kind="wood", rgb1=(0.55, 0.40, 0.25), rgb2=(0.45, 0.31, 0.18)
        )
    )
    light: float = 0.7


@dataclass(frozen=True)
class ShelfStructure:
    """Geometry of the shelf the bottle stands on (world frame; the robot starts near the origin
    facing +x).

    Attributes:
        front_x: x of the shelf's front edge (m).
        width: outer width along y (m).
        depth: board depth along x (m).
        board_heights: top surface height of each board (m), bottom to top.
        bottle_board: index into ``board_heights`` of the board carrying the bottle.
        board_thickness: thickness of each board (m).
        side_walls: closed side walls (else four thin corner posts).
        back_wall: a closed back wall.
    """

    front_x: float = 0.82
    width: float = 0.9
    depth: float = 0.36
    board_heights: tuple[float, ...] = (0.31, 0.70, 1.11)
    bottle_board: int = 1
    board_thickness: float = 0.02
    side_walls: bool = True
    back_wall: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.bottle_board < len(self.board_heights):
            raise ConfigError(
                f"bottle_board={self.bottle_board} but the shelf has {len(self.board_heights)} boards"
            )
        height = self.board_heights[self.bottle_board]
        if not 0.45 <= height <= 1.0:
            raise ConfigError(f"bottle board height {height} m is out of reach: use 0.45-1.0 m")


@dataclass(frozen=True)
class Distractor:
    """One distractor object that may be placed near the bottle.

    Attributes:
        shape: one of ``box``, ``sphere``, ``cylinder``, ``capsule``.
        size: MuJoCo geom size (half extents / radius, half length).
        rgba: colour.
        mass: mass in kg.
    """

    shape: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass: float = 0.2

    def __post_init__(self) -> None:
        check_choice("distractor shape", self.shape, DISTRACTOR_SHAPES)


#: Objects of other shapes and colours than the (blue, cylindrical) bottle.
DEFAULT_DISTRACTORS: tuple[Distractor, ...] = (
    Distractor("box", (0.03, 0.03, 0.06), (0.85, 0.2, 0.15, 1.0)),
    Distractor("sphere", (0.035,), (0.2, 0.75, 0.25, 1.0)),
    Distractor("cylinder", (0.045, 0.035), (0.95, 0.75, 0.1, 1.0)),
    Distractor("capsule", (0.02, 0.04), (0.7, 0.3, 0.8, 1.0)),
    Distractor("box", (0.05, 0.025, 0.04), (0.95, 0.55, 0.1, 1.0)),
    Distractor("cylinder", (0.025, 0.07), (0.9, 0.9, 0.9, 1.0)),
)


@dataclass(frozen=True)
class Variant:
    """One environment of a task: its appearance, shelf and distractors.

    Attributes:
        name: the variant's name (shown in logs and metadata).
        task: the task it belongs to (``pick_bottle_from_shelf`` or ``place_banana_on_plate``).
        appearance: colours and textures.
        shelf: shelf structure (pick task only).
        distractor_count: inclusive range of how many distractors each episode draws.
        distractors: the pool they are drawn from (without repetition).

    Examples:
        >>> from dataclasses import replace
        >>> v = replace(get_variant(PICK, "id"), name="more_clutter", distractor_count=(5, 6))
        >>> v.distractor_count
        (5, 6)
    """

    name: str
    task: str
    appearance: Appearance = field(default_factory=Appearance)
    shelf: ShelfStructure = field(default_factory=ShelfStructure)
    distractor_count: tuple[int, int] = (0, 0)
    distractors: tuple[Distractor, ...] = DEFAULT_DISTRACTORS

    def __post_init__(self) -> None:
        check_choice("task", self.task, (PICK, PLACE), UnknownTaskError)
        lo, hi = self.distractor_count
        if not 0 <= lo <= hi <= len(self.distractors):
            raise ConfigError(
                f"distractor_count={self.distractor_count} must satisfy "
                f"0 <= min <= max <= {len(self.distractors)} (the pool size)"
            )


_OOD_SHELF = ShelfStructure(
    front_x=0.80,
    width=0.7,
    depth=0.42,
    board_heights=(0.22, 0.62, 1.02, 1.35),
    bottle_board=1,
    board_thickness=0.03,
    side_walls=False,
    back_wall=False,
)
_OOD_SHELF_LOOK = Appearance(
    shelf=Texture(kind="noise", rgb1=(0.82, 0.84, 0.86), rgb2=(0.55, 0.6, 0.66), seed=3)
)
_OOD_FLOOR_LOOK = Appearance(
    floor=Texture(kind="tiles", rgb1=(0.62, 0.48, 0.36), rgb2=(0.2, 0.18, 0.16), seed=7),
    floor_repeat=12.0,
)

#: Built-in variants per task, in the order of ``mmil.envs.TASKS``.
VARIANTS: dict[str, dict[str, Variant]] = {
    PICK: {
        "id": Variant("id", PICK),
        "ood_distractor": Variant("ood_distractor", PICK, distractor_count=(2, 5)),
        "ood_shelf": Variant("ood_shelf", PICK, appearance=_OOD_SHELF_LOOK, shelf=_OOD_SHELF),
    },
    PLACE: {
        "id": Variant("id", PLACE),
        "ood_floor": Variant("ood_floor", PLACE, appearance=_OOD_FLOOR_LOOK),
    },
}


def get_variant(task: str, variant: str | Variant) -> Variant:
    """The :class:`Variant` of ``task`` named ``variant`` (a ``Variant`` passes through).

    Raises:
        UnknownTaskError: ``task`` is not a known task.
        UnknownVariantError: ``variant`` is not a built-in variant of ``task``, or a ``Variant``
            object made for another task.
    """
    check_choice("task", task, VARIANTS, UnknownTaskError)
    if isinstance(variant, Variant):
        if variant.task != task:
            raise UnknownVariantError(
                f"variant {variant.name!r} was defined for task {variant.task!r}, not {task!r}"
            )
        return variant
    check_choice(f"variant of {task}", variant, VARIANTS[task], UnknownVariantError)
    return VARIANTS[task][variant]
