"""The two tasks: how an episode is drawn from a seed, how it starts, and when it succeeds.

``pick_bottle_from_shelf``
    The robot stands 0.6 m in front of a shelf, facing it, the hand low and forward; a bottle
    stands on a board. Each episode draws the base pose (+-5 cm, +-0.1 rad), the bottle's place
    on the board (+-3 cm deep, +-20 cm sideways) and, in ``ood_distractor``, 2-5 distractors
    beside and behind the bottle (never in the approach corridor). Success: the bottle is lifted
    2 cm off its board and carried out of the shelf (its centre in front of the shelf's front
    edge). It fails early if the bottle drops below the board.

``place_banana_on_plate``
    The robot holds a banana top-down, the head (panned 0.5 rad right) looking at a plate on the
    floor 0.4-1.1 m away (base centre to plate centre, 0.2-0.8 rad right of the base's heading,
    so the arm is out of the head's view at first). Each episode draws the
    base pose, the plate's distance and bearing. Success: the banana rests on the plate, touches
    neither the floor nor the fingers, and has (almost) stopped. It fails early if the banana
    touches the floor.

Both tasks draw everything from one ``numpy.random.Generator`` seeded with the episode seed, so a
seed always gives the same episode.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from .ik import yaw_rotation
from .robot import GRIPPER_OPEN, PAD_GEOMS, ROBOT_GEOM_GROUP
from .scene import (
    BANANA_RADIUS,
    BOTTLE_HALF_HEIGHT,
    BOTTLE_RADIUS,
    PLATE_HALF_HEIGHT,
    TASK_OBJECTS,
    geom_ids_with_prefix,
)
from .sim import HsrSim
from .variants import PICK, PLACE, Distractor, Variant


@dataclass
class Episode:
    """Everything a reset draws: the start of one episode.

    Attributes:
        seed: the seed it was drawn from.
        robot_qpos: start positions of the IK joints (base x, y, yaw, arm).
        head: head pan and tilt (rad), held for the whole episode.
        gripper: start finger travel (m).
        objects: body name -> (world position [3], yaw) of each placed free object.
        initial_distance: horizontal robot-to-target distance (m).
    """

    seed: int
    robot_qpos: np.ndarray
    head: tuple[float, float]
    gripper: float
    objects: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)
    initial_distance: float = 0.0


def _height(d: Distractor) -> float:
    """Half height of a distractor standing upright."""
    if d.shape == "box":
        return d.size[2]
    if d.shape == "sphere":
        return d.size[0]
    if d.shape == "cylinder":
        return d.size[1]
    return d.size[1] + d.size[0]


class Task(ABC):
    """Base of a task: episode sampling, start, success and failure, on one :class:`HsrSim`.

    Args:
        sim: the physics of the task's variant.
    """

    name: str = ""
    #: Steps before truncation (about twice a scripted expert's episode).
    max_steps: int = 0
    #: Arm posture at the start (arm_lift, arm_flex, arm_roll, wrist_flex, wrist_roll).
    arm_posture: tuple[float, ...] = ()
    head: tuple[float, float] = (0.0, 0.0)
    #: Free bodies placed relative to the robot at the start (not in ``Episode.objects``).
    attached_bodies: tuple[str, ...] = ()

    def __init__(self, sim: HsrSim) -> None:
        self.sim = sim
        self.variant: Variant = sim.variant
        self.task_geoms = geom_ids_with_prefix(sim.model, TASK_OBJECTS[self.name])
        self.robot_geoms = np.flatnonzero(sim.model.geom_group == ROBOT_GEOM_GROUP)
        self.pad_geoms = np.array([sim.model.geom(g).id for g in PAD_GEOMS])
        self.floor_geoms = np.array([sim.model.geom("floor").id])

    @abstractmethod
    def sample(self, seed: int) -> Episode:
        """Draw the episode of ``seed``."""

    def start(self, episode: Episode) -> None:
        """Reset the physics to the episode's first state."""
        self.sim.reset(episode.robot_qpos, episode.head, episode.gripper)
        for body, (pos, yaw) in episode.objects.items():
            self.sim.set_body_pose(body, pos, yaw_rotation(yaw))

    @abstractmethod
    def success(self) -> bool:
        """Whether the task is done now."""

    @abstractmethod
    def failed(self) -> bool:
        """Whether the episode can no longer succeed (ends it early)."""


class PickBottleFromShelf(Task):
    """Pick the bottle from the shelf and carry it out (see the module docstring)."""

    name = PICK
    max_steps = 120
    arm_posture = (0.0, -0.3, 0.0, -1.27, 0.0)
    head = (0.0, -0.15)

    def __init__(self, sim: HsrSim) -> None:
        super().__init__(sim)
        shelf = self.variant.shelf
        self.board_top = shelf.board_heights[shelf.bottle_board]
        self.front_x = shelf.front_x

    def sample(self, seed: int) -> Episode:
        rng = np.random.default_rng(seed)
        shelf = self.variant.shelf
        base = np.array(
            [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1)]
        )
        half_span = shelf.width / 2 - 0.12
        bottle = np.array(
            [
                shelf.front_x + 0.07 + rng.uniform(-0.03, 0.03),
                rng.uniform(-min(0.2, half_span), min(0.2, half_span)),
                self.board_top + BOTTLE_HALF_HEIGHT + 1e-3,
            ]
        )
        objects = {"bottle": (bottle, 0.0)}
        lo, hi = self.variant.distractor_count
        count = int(rng.integers(lo, hi + 1))
        chosen = rng.choice(len(self.variant.distractors), size=count, replace=False)
        placed = [bottle[:2]]
        for index in chosen:
            d = self.variant.distractors[index]
            for _ in range(100):
                xy = np.array(
                    [
                        rng.uniform(shelf.front_x + 0.05, shelf.front_x + shelf.depth - 0.06),
                        rng.uniform(-shelf.width / 2 + 0.07, shelf.width / 2 - 0.07),
                    ]
                )
                # Keep the approach corridor in front of and beside the bottle free.
                in_corridor = abs(xy[1] - bottle[1]) < 0.12 and xy[0] < bottle[0] + 0.09
                if not in_corridor and all(np.linalg.norm(xy - p) > 0.1 for p in placed):
                    placed.append(xy)
                    pos = np.array([*xy, self.board_top + _height(d) + 1e-3])
                    objects[f"distractor{index}"] = (pos, float(rng.uniform(-np.pi, np.pi)))
                    break
        distance = float(np.linalg.norm(bottle[:2] - base[:2]))
        qpos = np.concatenate([base, self.arm_posture])
        return Episode(seed, qpos, self.head, GRIPPER_OPEN, objects, distance)

    def success(self) -> bool:
        pos, _ = self.sim.body_pose("bottle")
        lifted = pos[2] > self.board_top + BOTTLE_HALF_HEIGHT + 0.02
        out = pos[0] < self.front_x - BOTTLE_RADIUS
        return bool(lifted and out)

    def failed(self) -> bool:
        pos, _ = self.sim.body_pose("bottle")
        return bool(pos[2] < self.board_top - 0.05)


class PlaceBananaOnPlate(Task):
    """Place the held banana on the plate on the floor (see the module docstring)."""

    name = PLACE
    max_steps = 100
    # Hand pointing straight down (arm_flex + wrist_flex = -pi), 0.34 m in front of the base
    # and 0.3 m above the floor.
    arm_posture = (0.455, -2.57, 0.0, -np.pi + 2.57, 0.0)
    # The head looks 0.5 rad to the right and down at the plate, which lies in that direction:
    # the arm (forward, on the left) stays out of view until the banana is carried over.
    head = (-0.5, -1.0)
    plate_bearing = (-0.8, -0.2)
    attached_bodies = ("banana",)

    def __init__(self, sim: HsrSim) -> None:
        super().__init__(sim)
        self.banana_geoms = geom_ids_with_prefix(sim.model, ("banana",))
        self.plate_geoms = geom_ids_with_prefix(sim.model, ("plate",))

    def sample(self, seed: int) -> Episode:
        rng = np.random.default_rng(seed)
        base = np.array(
            [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-np.pi, np.pi)]
        )
        distance = float(rng.uniform(0.4, 1.1))
        bearing = base[2] + rng.uniform(*self.plate_bearing)
        plate = np.array(
            [
                base[0] + distance * np.cos(bearing),
                base[1] + distance * np.sin(bearing),
                PLATE_HALF_HEIGHT + 1e-3,
            ]
        )
        qpos = np.concatenate([base, self.arm_posture])
        objects = {"plate": (plate, float(rng.uniform(-np.pi, np.pi)))}
        return Episode(seed, qpos, self.head, BANANA_RADIUS, objects, distance)

    def start(self, episode: Episode) -> None:
        super().start(episode)
        # The banana's axis (body z) lies along the hand's x axis, between the pads.
        hand_pos, hand_rot = self.sim.hand_pose()
        rotation = np.stack([hand_rot[:, 1], hand_rot[:, 2], hand_rot[:, 0]], axis=1)
        self.sim.set_body_pose("banana", hand_pos, rotation)
        # Close the fingers on it and let the grasp settle before the first observation.
        self.sim.step(episode.robot_qpos, gripper=0.0, n_substeps=100)

    def success(self) -> bool:
        sim = self.sim
        on_plate = sim.in_contact(self.banana_geoms, self.plate_geoms)
        free = not sim.in_contact(self.banana_geoms, self.robot_geoms)
        on_floor = sim.in_contact(self.banana_geoms, self.floor_geoms)
        joint = sim.model.body("banana").jntadr[0]
        vadr = sim.model.jnt_dofadr[joint]
        still = float(np.linalg.norm(sim.data.qvel[vadr : vadr + 3])) < 0.05
        return bool(on_plate and free and not on_floor and still)

    def failed(self) -> bool:
        return self.sim.in_contact(self.banana_geoms, self.floor_geoms)


TASK_CLASSES: dict[str, type[Task]] = {PICK: PickBottleFromShelf, PLACE: PlaceBananaOnPlate}
