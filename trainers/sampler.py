"""Diffusion-Policy windows from a flat demo storage: an edge-padding sampler and a window storage.

A window of an episode of length L starts at ``s`` in ``[-(To-1), L - Tp + Ta - 1]`` and covers
the steps ``s .. s+Tp-1`` clamped into ``[0, L-1]``: the first frame is repeated To-1 times
before the episode and the last one Ta-1 times after it, as the DP reference pads. Every window
of every episode is equally likely. TorchRL's ``SliceSampler`` (0.14.1) cannot do this (it pads
only when an episode is shorter than the slice, never samples past an episode end with
``strict_length=True``, and can return all-padding windows with ``span=True``), hence
:class:`EpisodeWindowSampler`.

The sampler returns storage indices of shape ``[B, Tp]``. :class:`WindowStorage` turns them into a
TensorDict of batch ``[B]`` whose observation keys hold only the To observation steps and whose
action keys hold all Tp steps: gathering images for 16 steps instead of 2 was 17 vs 314
batches/s in docs/CALIBRATION.md's measurement. It wraps the demo storage (no copy) and is read-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import Storage
from torchrl.data.replay_buffers.samplers import Sampler

from mmil import keys
from mmil.errors import ConfigError, DatasetError


def episode_table(episode: torch.Tensor, step: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-episode (first storage position in sorted order, length) and the sort order.

    Returns:
        ``(order, bounds)``: ``order[k]`` is the storage index of the k-th step sorted by
        (episode, step); ``bounds`` is ``[E, 2]`` int64 of (start position in ``order``, length).

    Raises:
        DatasetError: an episode's steps are not exactly ``0 .. L-1``.
    """
    episode = episode.reshape(-1).long()
    step = step.reshape(-1).long()
    if episode.numel() == 0:
        raise DatasetError("the demonstration storage is empty: no steps to sample windows from")
    # Sort by (episode, step); steps are < 2**31 in any real dataset.
    order = torch.argsort(episode * (1 << 31) + step, stable=True)
    ep_sorted, step_sorted = episode[order], step[order]
    _, lengths = torch.unique_consecutive(ep_sorted, return_counts=True)
    starts = torch.cumsum(lengths, 0) - lengths
    expected = torch.arange(ep_sorted.numel()) - torch.repeat_interleave(starts, lengths)
    if not torch.equal(step_sorted, expected):
        bad = int(ep_sorted[(step_sorted != expected).nonzero()[0, 0]])
        raise DatasetError(
            f"episode {bad} does not hold consecutive steps 0..L-1; the demo buffer is corrupt"
        )
    return order, torch.stack([starts, lengths], dim=1)


class EpisodeWindowSampler(Sampler):
    """Samples DP windows with edge padding, uniformly over all windows of all episodes.

    Args:
        obs_horizon: To, observation steps (frames repeated before the episode: To-1).
        action_horizon: Ta, executed actions (frames repeated after the episode: Ta-1).
        horizon: Tp, predicted actions per window (the window length).
        seed: seed of the sampler's own generator; each DDP rank passes ``seed + rank``.
        episode_key / step_key: storage keys holding the trajectory id and the step index.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> steps = TensorDict({"episode": torch.tensor([0, 0, 0, 1, 1]),
        ...                     "step": torch.tensor([0, 1, 2, 0, 1])}, [5])
        >>> storage = LazyTensorStorage(5); storage.set(torch.arange(5), steps)
        >>> index, _ = EpisodeWindowSampler(2, 2, 4, seed=0).sample(storage, 3)
        >>> index.shape
        torch.Size([3, 4])
    """

    def __init__(
        self,
        obs_horizon: int,
        action_horizon: int,
        horizon: int,
        *,
        seed: int = 0,
        episode_key: NestedKey = keys.EPISODE,
        step_key: NestedKey = keys.STEP,
    ) -> None:
        if not 1 <= obs_horizon <= horizon or not 1 <= action_horizon <= horizon:
            raise ConfigError(
                f"window needs 1 <= To, Ta <= Tp, got To={obs_horizon}, Ta={action_horizon}, "
                f"Tp={horizon}"
            )
        self.obs_horizon, self.action_horizon, self.horizon = obs_horizon, action_horizon, horizon
        self.episode_key, self.step_key = episode_key, step_key
        self.generator = torch.Generator().manual_seed(seed)
        self._order: torch.Tensor | None = None
        self._window_start: torch.Tensor | None = None  # per window: first (unclamped) offset
        self._window_episode: torch.Tensor | None = None  # per window: episode row in bounds
        self._bounds: torch.Tensor | None = None
        self._indexed_len = -1

    @property
    def num_windows(self) -> int:
        """Number of distinct windows (after the first :meth:`sample` or :meth:`index_storage`)."""
        return 0 if self._window_start is None else int(self._window_start.numel())

    def index_storage(self, storage: Storage) -> None:
        """Read the episode/step columns (not the images) and enumerate every window."""
        n = len(storage)
        columns = storage.get(slice(0, n)) if n else None
        if columns is None:
            raise DatasetError(
                "the demonstration storage is empty: no steps to sample windows from"
            )
        order, bounds = episode_table(columns.get(self.episode_key), columns.get(self.step_key))
        pad_before, pad_after = self.obs_horizon - 1, self.action_horizon - 1
        lengths = bounds[:, 1]
        # Offsets s in [-pad_before, L - Tp + pad_after]; at least one window per episode.
        counts = (lengths - self.horizon + pad_before + pad_after + 1).clamp_min(1)
        self._window_episode = torch.repeat_interleave(torch.arange(len(bounds)), counts)
        first = torch.cumsum(counts, 0) - counts
        within = torch.arange(int(counts.sum())) - torch.repeat_interleave(first, counts)
        self._window_start = within - pad_before
        self._order, self._bounds, self._indexed_len = order, bounds, n

    def window_index(self, windows: torch.Tensor) -> torch.Tensor:
        """Storage indices ``[len(windows), Tp]`` of the given window ids (edge-clamped)."""
        episode = self._window_episode[windows]
        start, length = self._bounds[episode, 0], self._bounds[episode, 1]
        offsets = self._window_start[windows, None] + torch.arange(self.horizon)
        offsets = torch.minimum(offsets.clamp_min(0), (length - 1)[:, None])
        return self._order[start[:, None] + offsets]

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict[str, Any]]:
        """``batch_size`` windows drawn with replacement: storage indices ``[B, Tp]``."""
        if self._indexed_len != len(storage):
            self.index_storage(storage)
        windows = torch.randint(self.num_windows, (batch_size,), generator=self.generator)
        return self.window_index(windows), {}

    def state_dict(self) -> dict[str, Any]:
        """The generator state (the window table is rebuilt from the storage)."""
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the generator state saved by :meth:`state_dict`."""
        self.generator.set_state(state_dict["generator"])

    def _empty(self) -> None:
        self._indexed_len = -1

    def dumps(self, path: Any) -> None:
        """Nothing to dump: the sampler state lives in training checkpoints."""

    def loads(self, path: Any) -> None:
        """Nothing to load (see :meth:`dumps`)."""

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(To={self.obs_horizon}, Ta={self.action_horizon}, "
            f"Tp={self.horizon}, windows={self.num_windows})"
        )


_ALIGN_KEYS = (keys.EPISODE, keys.STEP)


class WindowStorage(Storage):
    """Read-only view of a flat step storage that gathers ``[B, Tp]`` window indices.

    Observation keys are read for the first ``obs_horizon`` columns of the index only, action keys
    for all of them; other keys are not read at all.

    Args:
        base: the demo storage (e.g. the ``LazyMemmapStorage`` of :func:`mmil.data.load_demos`).
        obs_keys: keys gathered at the To observation steps -> ``[B, To, ...]``.
        action_keys: keys gathered over the whole window -> ``[B, Tp, ...]``.
        obs_horizon: To.
        length: use only the first ``length`` steps (default: all); e.g. the first n episodes.
        sources: more step tables aligned with ``base`` (same step order), e.g. cached masks or
            augmented copies; their keys can be gathered like the demo's own.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> steps = TensorDict({"x": torch.arange(6.0), "action": torch.zeros(6, 7)}, [6])
        >>> base = LazyTensorStorage(6); base.set(torch.arange(6), steps)
        >>> out = WindowStorage(base, ["x"], ["action"], 2).get(torch.tensor([[0, 1, 2, 3]]))
        >>> out["x"].shape, out["action"].shape
        (torch.Size([1, 2]), torch.Size([1, 4, 7]))
    """

    def __init__(
        self,
        base: Storage,
        obs_keys: Sequence[NestedKey],
        action_keys: Sequence[NestedKey],
        obs_horizon: int,
        length: int | None = None,
        sources: Sequence[TensorDictBase] = (),
    ) -> None:
        length = len(base) if length is None else int(length)
        if not 0 < length <= len(base):
            raise DatasetError(
                f"window storage length {length} must lie in 1..{len(base)} (the stored steps)"
            )
        super().__init__(max_size=length)
        self.base, self._length = base, length
        self.obs_keys, self.action_keys = list(obs_keys), list(action_keys)
        self.obs_horizon = obs_horizon
        self._steps = base.get(slice(0, length))  # a view: memmap leaves stay on disk
        for source in sources:
            if source.batch_size[0] < length:
                raise DatasetError(
                    f"a step table aligned with the demos has {source.batch_size[0]} steps, "
                    f"fewer than the {length} used; recompute it (e.g. delete the mask cache)"
                )
            # Only references are added: memmap leaves of the extra tables stay on disk too.
            self._steps = self._steps.clone(False).update(source[:length].exclude(*_ALIGN_KEYS))
        missing = [k for k in self.obs_keys + self.action_keys if k not in self._steps.keys(True)]
        if missing:
            raise DatasetError(
                f"the demo storage has no keys {missing}. Keys present: "
                f"{sorted(map(str, self._steps.keys(True, True)))}"
            )
        self._obs = self._steps.select(*self.obs_keys)
        self._act = self._steps.select(*self.action_keys)

    def get(self, index: Any) -> TensorDictBase:
        """Gather a window batch; a slice or 1-D index returns flat steps of the base storage."""
        if not isinstance(index, torch.Tensor) or index.ndim != 2:
            return self._steps[index]
        obs = self._obs[index[:, : self.obs_horizon]]
        act = self._act[index]
        # Drop the time dim from the batch size so [B, To] and [B, Tp] entries can live together.
        obs.batch_size = act.batch_size = index.shape[:1]
        return obs.update(act)

    def set(self, cursor: Any, data: Any, *, set_cursor: bool = True) -> None:
        """Refuse writes: demonstrations are written by :mod:`mmil.collect` only."""
        raise DatasetError("WindowStorage is read-only; write demonstrations with mmil.collect")

    def __len__(self) -> int:
        return self._length

    def state_dict(self) -> dict[str, Any]:
        """Empty: the data lives in the wrapped storage on disk."""
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Nothing to restore (see :meth:`state_dict`)."""

    def _empty(self) -> None:
        raise DatasetError("WindowStorage is read-only and cannot be emptied")
