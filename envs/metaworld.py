"""Meta-World v3 tasks as mmil environments, under visual factors (``pip install 'mmil[metaworld]'``).

:class:`MetaWorldEnv` is a native TorchRL ``EnvBase`` around one Meta-World v3 task (the Sawyer
arm, its 4-D action and Meta-World's own scripted expert in ``metaworld.policies``), with mmil's
keys (``docs/METAWORLD.md``)::

    ("observation", "scene" | "gripper", "rgb")         uint8 [3, H, W]
    ("observation", "scene" | "gripper", "gt_mask")     bool [1, H, W]  (masks=True) task objects
    ("observation", "scene" | "gripper", "robot_mask")  bool [1, H, W]  (masks=True) the arm
    ("observation", "proprio")    float32 [4]   end-effector x, y, z and the gripper opening
    "action"                      float32 [4]   Meta-World's: dx, dy, dz, gripper effort in [-1, 1]
    ("info", "seed")              int64 []      the episode seed
    ("info", "initial_distance")  float32 []    hand to the task object at reset (m)
    ("next", "success")           bool [1]      Meta-World's ``info["success"]``; it ends the episode

``scene`` is a fixed camera added to the model (front right of the table, looking at the
workspace), ``gripper`` is Meta-World's ``gripperPOV`` camera on the hand.

Episodes: the episode seed seeds Meta-World's own sampler of the task's object and goal positions
(its ``_random_reset_space``, from which ``metaworld.MT1`` draws its 50 tasks), so an episode of
seed ``s`` is the same every time, under every variant, and any number of distinct episodes
exist (``MT1``'s fixed list of 50 would make the training demos and the test trials overlap).

Variants (:data:`VARIANTS`, the ``variant=`` of :func:`make_env`): ``id`` (Meta-World's scene
plus the ``scene`` camera) and, after Factor World (Xie et al., CoRL 2023), one visual factor at
strength 1 or 2 each: ``floor_texture_N``, ``table_texture_N``, ``light_N`` (intensity and colour),
``camera_pose_N`` (the scene camera moved), ``distractors_N`` (static shapes on the table that
nothing collides with) and ``object_texture_N`` (the task objects' surface). Each is an edit of the
task's ``mujoco.MjSpec`` before it compiles (procedural textures, :mod:`mmil.envs.textures`), and
none changes the physics: the same seed gives the same object poses and the same expert actions.

``metaworld`` is imported inside the functions that need it, so ``import mmil.envs.metaworld``
works without the extra.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from mmil import keys
from mmil.errors import (
    ActionError,
    ConfigError,
    MissingDependencyError,
    UnknownTaskError,
    UnknownVariantError,
    check_choice,
)

from .render import CameraRig
from .textures import Texture, add_material

#: The supported tasks -> (bodies whose subtrees are the task objects, task sites, expert class).
TASK_OBJECTS: dict[str, tuple[tuple[str, ...], tuple[str, ...], str]] = {
    "pick-place-v3": (("obj",), ("goal",), "SawyerPickPlaceV3Policy"),
    "drawer-open-v3": (("drawer",), ("goal",), "SawyerDrawerOpenV3Policy"),
    "button-press-v3": (("box",), (), "SawyerButtonPressV3Policy"),
}
TASKS: tuple[str, ...] = tuple(TASK_OBJECTS)
#: The root of the robot's bodies (pedestal, arm and gripper).
ROBOT_BODY = "base"
#: mmil camera name -> the model's camera.
CAMERAS: dict[str, str] = {"scene": "mmil_scene", "gripper": "gripperPOV"}
#: Where the ``scene`` camera sits and what it looks at (world frame, m; the table top is z = 0).
SCENE_CAMERA_POS = np.array([0.7, 0.35, 0.45])
SCENE_CAMERA_TARGET = np.array([0.0, 0.7, 0.05])
SCENE_CAMERA_FOVY = 45.0
#: Shadow map size (pixels): Meta-World's 4096 is made for 480x480 frames; at 96x128 the cameras
#: rendered in 147 ms with it and in 91 ms with 1024 on the 2-core CPU (llvmpipe), shadows kept.
SHADOW_SIZE = 1024
#: Steps before truncation: the expert needs at most about 100 (docs/METAWORLD.md).
DEFAULT_MAX_STEPS = 150
PROPRIO_NAMES: tuple[str, ...] = ("hand_x", "hand_y", "hand_z", "gripper_opening")
ACTION_DIM = 4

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


def _metaworld() -> Any:
    try:
        import metaworld
    except ImportError as err:
        raise MissingDependencyError(
            f"the Meta-World envs need the Python package 'metaworld' ({err}); install it with: "
            "pip install 'mmil[metaworld]' (docs/METAWORLD.md)"
        ) from err
    return metaworld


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

    def edit(self, spec: mujoco.MjSpec, task: str) -> None:
        """Apply the factor to the task's ``spec`` (the ``scene`` camera is always added)."""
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
                for root in TASK_OBJECTS[task][0]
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
        name=CAMERAS["scene"],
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


def _subtree_geoms(model: mujoco.MjModel, roots: tuple[str, ...]) -> np.ndarray:
    root_ids = {model.body(name).id for name in roots}
    out = []
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        while body != 0 and body not in root_ids:
            body = int(model.body_parentid[body])
        if body in root_ids:
            out.append(geom)
    return np.asarray(out, dtype=int)


def _make_task_env(task: str, variant: FactorVariant, image_size: tuple[int, int]) -> Any:
    """Meta-World's env of ``task`` built from the variant's spec, its positions seeded."""
    metaworld = _metaworld()
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    cls = ALL_V3_ENVIRONMENTS[task]
    height, width = image_size

    def initialize_simulation(self: Any) -> tuple[mujoco.MjModel, mujoco.MjData]:
        # gymnasium's MujocoEnv loads the XML here; the variant edits its spec before compiling.
        spec = mujoco.MjSpec.from_file(self.fullpath)
        variant.edit(spec, task)
        model = spec.compile()
        model.vis.quality.shadowsize = min(model.vis.quality.shadowsize, SHADOW_SIZE)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    edited = type(cls.__name__, (cls,), {"_initialize_simulation": initialize_simulation})
    env = edited(width=width, height=height)
    # A task as metaworld.MT1 makes one (goal observable: the expert reads the goal), ...
    data = {"env_cls": cls, "rand_vec": np.zeros(0), "partially_observable": False}
    env.set_task(metaworld.Task(env_name=task, data=pickle.dumps(data)))
    # ... but with its positions drawn from the env's seeded generator at every reset rather than
    # frozen to the task's vector: env.seed(s) then reset() is the episode of seed s. MT1 itself
    # draws its tasks by unfreezing the same flag.
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    return env


class MetaWorldEnv(EnvBase):
    """One Meta-World v3 task under one variant, with mmil's keys.

    Args:
        task: one of :data:`TASKS`.
        variant: one of :data:`VARIANTS` (``default`` is ``id``).
        image_size: (height, width) of both cameras.
        seed: seed of the episode-seed generator (None: OS entropy); a reset tensordict carrying
            ``("info", "seed")`` starts the episode of that seed instead.
        device: device of the output tensors.
        max_steps: steps before truncation (default :data:`DEFAULT_MAX_STEPS`).
        masks: render ``gt_mask`` and ``robot_mask`` (False: RGB only, faster).

    Raises:
        UnknownTaskError, UnknownVariantError: listing the valid names.
        ConfigError: an image size or ``max_steps`` out of range.
        MissingDependencyError: metaworld is not installed.

    Examples:
        >>> env = MetaWorldEnv("drawer-open-v3", "light_2", seed=0)  # doctest: +SKIP
        >>> env.reset()["observation", "scene", "rgb"].shape  # doctest: +SKIP
        torch.Size([3, 96, 128])
    """

    batch_locked = True

    def __init__(
        self,
        task: str = "pick-place-v3",
        variant: str = ID_VARIANT,
        *,
        image_size: tuple[int, int] = (96, 128),
        seed: int | None = None,
        device: str | torch.device = "cpu",
        max_steps: int | None = None,
        masks: bool = True,
    ) -> None:
        check_choice("Meta-World task", task, TASKS, UnknownTaskError)
        self.variant = FactorVariant.parse(variant)
        height, width = int(image_size[0]), int(image_size[1])
        if height < 8 or width < 8 or height > 480 or width > 640:
            raise ConfigError(f"image_size={image_size}: height 8-480 and width 8-640 pixels")
        self.max_steps = DEFAULT_MAX_STEPS if max_steps is None else int(max_steps)
        if self.max_steps < 1:
            raise ConfigError(f"max_steps={max_steps} must be >= 1")
        super().__init__(device=device, batch_size=torch.Size([]))
        self.task = task
        self.image_size = (height, width)
        self.masks = masks
        self.mw = _make_task_env(task, self.variant, self.image_size)
        # Meta-World refuses to step past its own limit; ours truncates first.
        self.mw.max_path_length = max(self.mw.max_path_length, self.max_steps + 1)
        self.control_hz = 1.0 / self.mw.dt
        model = self.mw.model
        roots, sites, _ = TASK_OBJECTS[task]
        self.task_geoms = _subtree_geoms(model, roots)
        self.robot_geoms = _subtree_geoms(model, (ROBOT_BODY,))
        self.task_sites = np.asarray([model.site(name).id for name in sites], dtype=int)
        self.cameras = CameraRig(
            model,
            tuple(CAMERAS.values()),
            height,
            width,
            self.task_geoms,
            self.robot_geoms,
            masks=masks,
            task_sites=self.task_sites,
        )
        self.raw_observation: np.ndarray | None = None
        self.episode_seed = 0
        self.step_count = 0
        self._initial_distance = float("nan")
        self._rng = np.random.default_rng(seed)
        self._make_specs()

    @property
    def model(self) -> mujoco.MjModel:
        return self.mw.model

    @property
    def data(self) -> mujoco.MjData:
        return self.mw.data

    def object_poses(self) -> dict[str, np.ndarray]:
        """World position and quaternion (7 values) of each task-object root body."""
        return {
            name: np.r_[self.data.body(name).xpos, self.data.body(name).xquat]
            for name in TASK_OBJECTS[self.task][0]
        }

    def scripted_expert(self) -> MetaWorldExpert:
        """Meta-World's scripted policy of this task (what :mod:`mmil.data.collection` runs)."""
        return MetaWorldExpert(self.task)

    def _make_specs(self) -> None:
        h, w = self.image_size
        dev = self.device
        views = {"rgb": Bounded(0, 255, (3, h, w), dtype=torch.uint8, device=dev)}
        if self.masks:
            mask = Bounded(0, 1, (1, h, w), dtype=torch.bool, device=dev)
            views.update(gt_mask=mask, robot_mask=mask.clone())
        cams = {
            cam: Composite({k: v.clone() for k, v in views.items()}, device=dev) for cam in CAMERAS
        }
        proprio = Unbounded((len(PROPRIO_NAMES),), dtype=torch.float32, device=dev)
        seed = Unbounded((), dtype=torch.int64, device=dev)
        self.observation_spec = Composite(
            {
                keys.OBSERVATION: Composite(**cams, proprio=proprio, device=dev),
                keys.INFO: Composite(
                    {
                        keys.INITIAL_DISTANCE[1]: Unbounded((), dtype=torch.float32, device=dev),
                        keys.EPISODE_SEED[1]: seed.clone(),
                    },
                    device=dev,
                ),
                keys.SUCCESS: Bounded(0, 1, (1,), dtype=torch.bool, device=dev),
            },
            device=dev,
        )
        self.action_spec = Bounded(-1.0, 1.0, (ACTION_DIM,), dtype=torch.float32, device=dev)
        # Declared as state so that reset() lets a requested episode seed through to _reset.
        self.state_spec = Composite(
            {keys.INFO: Composite({keys.EPISODE_SEED[1]: seed.clone()}, device=dev)}, device=dev
        )
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=dev)
        flag = Bounded(0, 1, (1,), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), device=dev
        )

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        seed = None if tensordict is None else tensordict.get(keys.EPISODE_SEED, None)
        if seed is None:
            seed = int(self._rng.integers(2**31 - 1))
        self.episode_seed = int(seed)
        self.mw.seed(self.episode_seed)
        self.raw_observation, _ = self.mw.reset()
        # Meta-World moves some bodies through the model after its last forward pass (the drawer
        # by its model pose): bring the rendered poses up to date. Physics is not advanced.
        mujoco.mj_forward(self.mw.model, self.mw.data)
        self.step_count = 0
        obs = self.raw_observation
        self._initial_distance = float(np.linalg.norm(obs[4:7] - obs[:3]))
        return self._observe(success=False, done=None, reward=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        if action.dtype != torch.float32:
            raise ActionError(
                f"action of dtype {action.dtype}: the action spec is float32 [{ACTION_DIM}]. "
                "Valid choices: torch.float32 (convert with action.float())"
            )
        a = action.detach().cpu().numpy().astype(np.float64)
        if a.shape != (ACTION_DIM,) or not np.isfinite(a).all():
            raise ActionError(
                f"action of shape {a.shape} with values {a}: need {ACTION_DIM} finite values "
                "(dx, dy, dz, gripper effort)"
            )
        obs, reward, _, _, info = self.mw.step(np.clip(a, -1.0, 1.0).astype(np.float32))
        self.raw_observation = obs
        self.step_count += 1
        success = bool(info["success"])
        truncated = self.step_count >= self.max_steps and not success
        return self._observe(success=success, done=(success, truncated), reward=float(reward))

    def _observe(
        self, success: bool, done: tuple[bool, bool] | None, reward: float | None
    ) -> TensorDict:
        frames = self.cameras.render(self.mw.data)
        obs: dict[str, Any] = {}
        for cam, model_cam in CAMERAS.items():
            rgb, gt, robot = frames[model_cam]
            obs[cam] = {"rgb": torch.from_numpy(rgb)}
            if gt is not None:
                obs[cam].update(gt_mask=torch.from_numpy(gt), robot_mask=torch.from_numpy(robot))
        obs["proprio"] = torch.from_numpy(self.raw_observation[:4].astype(np.float32))
        terminated, truncated = (False, False) if done is None else done
        out = {
            keys.OBSERVATION: obs,
            keys.INFO: {
                keys.INITIAL_DISTANCE[1]: torch.tensor(self._initial_distance, dtype=torch.float32),
                keys.EPISODE_SEED[1]: torch.tensor(self.episode_seed, dtype=torch.int64),
            },
            keys.SUCCESS: torch.tensor([success]),
            "done": torch.tensor([terminated or truncated]),
            "terminated": torch.tensor([terminated]),
            "truncated": torch.tensor([truncated]),
        }
        if reward is not None:
            out["reward"] = torch.tensor([reward], dtype=torch.float32)
        return TensorDict(out, batch_size=[], device=self.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.cameras.close()
        self.mw.close()
        super().close(raise_if_closed=raise_if_closed)


class MetaWorldExpert:
    """Meta-World's scripted policy of a task, as an mmil expert (``reset(env)``, ``act(env)``).

    It reads the env's full Meta-World observation (object and goal positions: privileged, as
    the built-in experts' physics state) and returns the 4-D action.

    Examples:
        >>> expert = MetaWorldExpert("button-press-v3")  # doctest: +SKIP
        >>> expert.reset(env); expert.act(env).shape  # doctest: +SKIP
        torch.Size([4])
    """

    def __init__(self, task: str) -> None:
        check_choice("Meta-World task", task, TASKS, UnknownTaskError)
        _metaworld()
        from metaworld import policies

        self.task = task
        self.policy = getattr(policies, TASK_OBJECTS[task][2])()

    def reset(self, env: Any) -> None:
        """Nothing to plan: Meta-World's policies are stateless."""

    def act(self, env: Any, td: TensorDictBase | None = None) -> torch.Tensor:
        """The next action (float32 [4]) for the env's current state; ``td`` is unused."""
        base = env
        while hasattr(base, "base_env"):
            base = base.base_env
        action = self.policy.get_action(base.raw_observation)
        return torch.as_tensor(np.clip(action, -1.0, 1.0), dtype=torch.float32)


def make_env(
    task: str = "pick-place-v3",
    variant: str = ID_VARIANT,
    *,
    image_size: tuple[int, int] = (96, 128),
    seed: int | None = None,
    max_steps: int | None = None,
    masks: bool = True,
) -> MetaWorldEnv:
    """The factory of ``python -m mmil.collect --env mmil.envs.metaworld:make_env --task TASK``.

    See :class:`MetaWorldEnv` for the arguments. For ``mmil.eval --env``, which does not pass a
    task, use the task's own factory (:func:`pick_place`, :func:`drawer_open`,
    :func:`button_press`).

    Examples:
        >>> env = make_env("button-press-v3", "distractors_2", seed=0)  # doctest: +SKIP
    """
    return MetaWorldEnv(
        task, variant, image_size=image_size, seed=seed, max_steps=max_steps, masks=masks
    )


def _task_factory(task: str) -> Callable[..., MetaWorldEnv]:
    def factory(variant: str = ID_VARIANT, **kwargs: Any) -> MetaWorldEnv:
        # ExternalEnv hands a **kwargs factory every keyword it has (variant, seed, image_size).
        return make_env(task, variant, **kwargs)

    factory.__name__ = factory.__qualname__ = task.removesuffix("-v3").replace("-", "_")
    factory.__doc__ = (
        f"``{task}`` under ``variant`` (``python -m mmil.eval --env "
        f"mmil.envs.metaworld:{factory.__name__}``); see :class:`MetaWorldEnv`."
    )
    return factory


pick_place = _task_factory("pick-place-v3")
drawer_open = _task_factory("drawer-open-v3")
button_press = _task_factory("button-press-v3")
#: Task name -> its factory (``mmil.envs.metaworld:NAME`` for ``mmil.eval --env``).
TASK_FACTORIES: dict[str, Callable[..., MetaWorldEnv]] = {
    "pick-place-v3": pick_place,
    "drawer-open-v3": drawer_open,
    "button-press-v3": button_press,
}
