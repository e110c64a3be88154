"""The data path of training: demos -> masks -> (augmented copies) -> windows -> transforms.

:func:`prepare_demos` collects the default dataset when it is missing
(:func:`mmil.data.collection.collect`), :func:`mmil.trainers.augmentation.prepare_augmentation`
caches task-region masks beside the demos (:func:`mmil.transforms.compute_masks`), and
:func:`make_train_buffer` composes the replay buffer the trainer samples from: a
:class:`~mmil.trainers.sampler.WindowStorage` over the first ``n_demos`` episodes, an
:class:`~mmil.trainers.sampler.EpisodeWindowSampler` seeded per rank, and the training transforms
(random crop with one offset per window, fractal PixMix of non-task regions online or a pick among
the offline augmented copies).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import Compose, Transform

from mmil import keys
from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.data import META_FILE, DemoDataset, load_demos, read_meta
from mmil.errors import ConfigError, DatasetError
from mmil.policies import METHODS, Normalizer
from mmil.policies.config import vib_cameras
from mmil.trainers.augmentation import Augmentation, prepare_augmentation
from mmil.trainers.sampler import EpisodeWindowSampler, WindowStorage

_log = logging.getLogger(__name__)


def prepare_demos(cfg: TrainConfig, *, collect: bool = True) -> Path:
    """The dataset directory, collected first when it is the (missing) default one: in the
    built-in simulator, or by the scripted expert of ``cfg.data.env`` when set.

    Args:
        cfg: the training config.
        collect: collect the default dataset if it has fewer than ``n_demos`` episodes (off
            on resume).

    Raises:
        DatasetError: the dataset is missing or holds no episode (and is not to be collected).
    """
    directory = cfg.resolved_dataset_dir()
    have = read_meta(directory).num_episodes if (directory / META_FILE).is_file() else 0
    if collect and not cfg.data.dataset_dir and have < cfg.data.n_demos:
        from mmil.data.collection import collect as collect_demos

        _log.info("collecting %d demonstrations into %s", cfg.data.n_demos - have, directory)
        collect_demos(
            cfg.task,
            "id",
            episodes=cfg.data.n_demos,
            seed=cfg.seed,
            out=directory,
            image_size=cfg.data.image_size,
            progress=cfg.runtime.progress,
            env=cfg.data.env or None,
        )
        return directory
    if have == 0:
        where = str(directory.resolve())
        hint = (
            "; the run's config.json names it relative to the folder training started in "
            "(runs written before mmil stored absolute paths): resume from that folder"
            if not collect and not directory.is_absolute()
            else ""
        )
        env = f" --env {cfg.data.env}" if cfg.data.env else ""
        raise DatasetError(
            f"dataset directory {where!r} is missing or holds no demonstrations{hint}; "
            f"collect some with: python -m mmil.collect{env} --task {cfg.task} --out {directory}"
        )
    return directory


def dataset_fields(directory: str | Path) -> dict[str, Any]:
    """The training fields that ``python -m mmil.train --data DIR`` takes from a dataset: its
    (absolute) folder, task and image size; the cameras, proprio and action sizes follow when
    it opens (:func:`open_training_data`, :func:`make_run_config`).

    Raises:
        DatasetError: ``directory`` does not exist, or is no mmil dataset (no readable
            ``meta.json``).

    Examples:
        >>> dataset_fields("data/my_robot")  # doctest: +SKIP
        {'dataset_dir': '/home/me/data/my_robot', 'task': 'stack_cups', 'image_size': (96, 128)}
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"--data {str(directory)!r} is not a directory")
    meta = read_meta(directory)
    return {
        "dataset_dir": str(directory.resolve()),
        "task": meta.task,
        "image_size": tuple(meta.image_size),
    }


def dataset_views(cfg: TrainConfig, demos: DemoDataset) -> tuple[str, ...]:
    """The cameras the policy sees: ``cfg.views`` checked against the dataset's cameras, or every
    one of them when ``cfg.views`` is empty.

    Raises:
        ConfigError: a view is not a camera of the dataset, or ``cfg.method`` puts a VIB on a
            camera the dataset lacks (each message lists what the dataset allows).
    """
    cameras = demos.cameras
    where = f"dataset {str(demos.directory)!r}"
    if not cameras:
        raise DatasetError(f"{where} stores no camera images (('observation', cam, 'rgb') entries)")
    lacking = [cam for cam in vib_cameras(cfg.method) if cam not in cameras]
    if lacking:
        fitting = [m for m in METHODS if all(c in cameras for c in vib_cameras(m))]
        raise ConfigError(
            f"method {cfg.method!r} puts a VIB on camera {', '.join(map(repr, lacking))}, which "
            f"{where} lacks (its cameras: {', '.join(cameras)}). Valid methods for it: "
            f"{', '.join(fitting)}"
        )
    for cam in cfg.views:
        if cam not in cameras:
            raise ConfigError(
                f"view {cam!r} is not a camera of {where}. Valid choices: {', '.join(cameras)}"
            )
    return cfg.views or cameras


def open_demos(directory: Path, cfg: TrainConfig) -> tuple[DemoDataset, int]:
    """Load the demos and check them against the config; returns (dataset, steps used)."""
    dataset = load_demos(directory)
    meta = dataset.meta
    if meta.task != cfg.task:
        raise DatasetError(
            f"dataset {str(directory)!r} holds task {meta.task!r} but --task is {cfg.task!r} "
            f"(--data {str(directory)!r} takes the task from the dataset)"
        )
    if tuple(meta.image_size) != tuple(cfg.data.image_size):
        raise DatasetError(
            f"dataset {str(directory)!r} has image size {tuple(meta.image_size)} but "
            f"--image-size is {tuple(cfg.data.image_size)}; valid: {tuple(meta.image_size)}"
        )
    used = min(cfg.data.n_demos, meta.num_episodes)
    if used < cfg.data.n_demos:
        _log.warning("dataset has %d episodes, fewer than --n-demos %d", used, cfg.data.n_demos)
    steps = sum(r.length for r in meta.episodes[:used])
    if cfg.optim.batch_size > steps:
        _log.warning(
            "--batch-size %d exceeds the %d steps of the %d training episodes: every batch "
            "repeats the same windows many times over",
            cfg.optim.batch_size, steps, used,
        )  # fmt: skip
    return dataset, steps


@dataclass
class TrainingData:
    """The data of a run, opened once per process: the demos, how many of their leading steps
    train, the sample-time augmentation (masks or copies cached beside the demos, transforms),
    and the training config with its views set from the dataset (:func:`dataset_views`).
    """

    demos: DemoDataset
    num_steps: int
    augmentation: Augmentation
    train: TrainConfig


def open_training_data(
    directory: Path, cfg: TrainConfig, *, build: bool, seed: int
) -> TrainingData:
    """Load the demos once, check them against ``cfg`` (views included), and build (``build``,
    rank 0) or open the augmentation caches beside them; ``seed`` seeds the sample-time
    transforms."""
    demos, num_steps = open_demos(directory, cfg)
    cfg = cfg.replace(views=dataset_views(cfg, demos))
    augmentation = prepare_augmentation(demos, cfg, build=build, seed=seed)
    return TrainingData(demos, num_steps, augmentation, cfg)


def make_run_config(
    cfg: TrainConfig, demos: DemoDataset, policy_overrides: dict[str, Any] | None = None
) -> RunConfig:
    """The resolved run config of a new run: ``cfg`` (views set) and a policy config whose
    proprio and action sizes are the dataset's."""
    return RunConfig.resolve(cfg, demos.proprio_dim, policy_overrides, action_dim=demos.action_dim)


def fit_normalizer(dataset: DemoDataset, num_steps: int) -> Normalizer:
    """Min-max statistics of actions and proprio over the steps used for training."""
    steps = dataset.buffer.storage.get(slice(0, num_steps))
    return Normalizer.fit(steps.get(keys.ACTION), steps.get(keys.PROPRIO))


def make_train_buffer(
    dataset: DemoDataset,
    num_steps: int,
    run: RunConfig,
    *,
    seed: int,
    transforms: list[Transform] | None = None,
    extra_obs_keys: list[NestedKey] | tuple = (),
    sources: list[TensorDictBase] | tuple = (),
) -> TensorDictReplayBuffer:
    """The replay buffer the trainer samples windows from.

    Args:
        dataset: the loaded demos.
        num_steps: how many leading steps of the storage to train on (the first n episodes).
        run: resolved config (horizons, views, batch size).
        seed: the sampler's seed (``cfg.seed + rank``).
        transforms: applied to each sampled batch, in order.
        extra_obs_keys: more keys to gather at the observation steps (masks, augmented copies).
        sources: step tables aligned with the demos that hold ``extra_obs_keys``.
    """
    policy = run.policy
    base = dataset.buffer.storage
    storage = WindowStorage(
        base,
        [*keys.observation_keys(run.train.views), *extra_obs_keys],
        [keys.ACTION],
        policy.n_obs_steps,
        length=num_steps,
        sources=sources,
    )
    sampler = EpisodeWindowSampler(
        policy.n_obs_steps, policy.n_action_steps, policy.horizon, seed=seed
    )
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=sampler,
        batch_size=run.train.optim.batch_size,
        transform=Compose(*(transforms or [])),
        collate_fn=_as_is,
        prefetch=run.train.runtime.num_workers or None,
    )


def _as_is(batch: torch.Tensor) -> torch.Tensor:
    # WindowStorage already returns a collated batch.
    return batch
