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

import torch
from mmil.trainers.augmentation import Augmentation, prepare_augmentation
from mmil.trainers.sampler import EpisodeWindowSampler, WindowStorage
from tensordict import NestedKey, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import Compose, Transform

from mmil import keys
from mmil.data import META_FILE, DemoDataset, load_demos, read_meta
from mmil.errors import DatasetError
from mmil.policies import Normalizer
from mmil.run_config import RunConfig, TrainConfig

_log = logging.getLogger(__name__)


def prepare_demos(cfg: TrainConfig, *, collect: bool = True) -> Path:
    """The dataset directory, collected first when it is the (missing) default one.

    Args:
        cfg: the training config.
        collect: collect the default dataset if it has fewer than ``n_demos`` episodes (off
            on resume).

    Raises:
        DatasetError: the dataset is missing or holds no episode (and is not to be collected).
    """
    directory = cfg.resolved_dataset_dir()
    have = read_meta(directory).num_episodes if (directory / META_FILE).is_file() else 0
    if collect and not cfg.dataset_dir and have < cfg.n_demos:
        from mmil.data.collection import collect as collect_demos

        _log.info("collecting %d demonstrations into %s", cfg.n_demos - have, directory)
        collect_demos(
            cfg.task,
            "id",
            episodes=cfg.n_demos,
            seed=cfg.seed,
            out=directory,
            image_size=cfg.image_size,
            progress=cfg.progress,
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
        raise DatasetError(
            f"dataset directory {where!r} is missing or holds no demonstrations{hint}; "
            f"collect some with: python -m mmil.collect --task {cfg.task} --out {directory}"
        )
    return directory


def open_demos(directory: Path, cfg: TrainConfig) -> tuple[DemoDataset, int]:
    """Load the demos and check them against the config; returns (dataset, steps used)."""
    dataset = load_demos(directory)
    meta = dataset.meta
    if meta.task != cfg.task:
        raise DatasetError(
            f"dataset {str(directory)!r} holds task {meta.task!r} but --task is {cfg.task!r}"
        )
    if tuple(meta.image_size) != tuple(cfg.image_size):
        raise DatasetError(
            f"dataset {str(directory)!r} has image size {tuple(meta.image_size)} but "
            f"--image-size is {tuple(cfg.image_size)}; valid: {tuple(meta.image_size)}"
        )
    used = min(cfg.n_demos, meta.num_episodes)
    if used < cfg.n_demos:
        _log.warning("dataset has %d episodes, fewer than --n-demos %d", used, cfg.n_demos)
    steps = sum(r.length for r in meta.episodes[:used])
    if cfg.batch_size > steps:
        _log.warning(
            "--batch-size %d exceeds the %d steps of the %d training episodes: every batch "
            "repeats the same windows many times over",
            cfg.batch_size, steps, used,
        )  # fmt: skip
    return dataset, steps


@dataclass
class TrainingData:
    """The data of a run, opened once per process: the demos, how many of their leading steps
    train, and the sample-time augmentation (masks or copies cached beside the demos, transforms).
    """

    demos: DemoDataset
    num_steps: int
    augmentation: Augmentation


def open_training_data(
    directory: Path, cfg: TrainConfig, *, build: bool, seed: int
) -> TrainingData:
    """Load the demos once, check them against ``cfg``, and build (``build``, rank 0) or open
    the augmentation caches beside them; ``seed`` seeds the sample-time transforms."""
    demos, num_steps = open_demos(directory, cfg)
    return TrainingData(demos, num_steps, prepare_augmentation(demos, cfg, build=build, seed=seed))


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
        batch_size=run.train.batch_size,
        transform=Compose(*(transforms or [])),
        collate_fn=_as_is,
        prefetch=run.train.num_workers or None,
    )


def _as_is(batch: torch.Tensor) -> torch.Tensor:
    # WindowStorage already returns a collated batch.
    return batch
