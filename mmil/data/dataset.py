"""Opening a demonstration dataset for training: :func:`load_demos` -> :class:`DemoDataset`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, TensorStorage

from mmil import keys
from mmil.data.meta import DemoMeta
from mmil.data.storage import open_steps
from mmil.errors import DatasetError


class DemoDataset:
    """A loaded demonstration directory: a replay buffer over its steps plus its metadata.

    Attributes:
        meta: the parsed ``meta.json``.
        buffer: a ``TensorDictReplayBuffer`` over the valid steps (memory-mapped, or in RAM with
            ``in_memory=True``). It is meant for sampling: extending it would overwrite demos.
        directory: the folder it was loaded from (where the caches beside the demos go), or None.

    Examples:
        >>> demos = load_demos("data/pick_bottle_from_shelf-id-96x128")  # doctest: +SKIP
        >>> demos.episode(0)["action"].shape  # doctest: +SKIP
        torch.Size([61, 7])
    """

    def __init__(
        self, meta: DemoMeta, buffer: TensorDictReplayBuffer, directory: Path | None = None
    ) -> None:
        self.meta = meta
        self.buffer = buffer
        self.directory = directory

    def __len__(self) -> int:
        return self.meta.num_steps

    @property
    def num_episodes(self) -> int:
        """Number of stored episodes."""
        return self.meta.num_episodes

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras whose ``("observation", cam, "rgb")`` images are stored, sorted by name
        (``("head", "in_hand")`` for the built-in robot)."""
        return keys.stored_cameras(self._first_step().keys(include_nested=True))

    @property
    def action_dim(self) -> int:
        """Size A of the stored ``"action"`` entries."""
        return int(self._first_step().get(keys.ACTION).shape[-1])

    @property
    def proprio_dim(self) -> int:
        """Size P of the stored ``("observation", "proprio")`` entries.

        Raises:
            DatasetError: the steps hold no proprio entry.
        """
        first = self._first_step()
        if keys.PROPRIO not in first.keys(include_nested=True):
            raise DatasetError(
                f"the dataset in '{self.directory}' stores no {keys.PROPRIO} entry; the policy "
                "conditions on it (a float32 [P] vector per step)"
            )
        return int(first.get(keys.PROPRIO).shape[-1])

    def _first_step(self) -> TensorDictBase:
        return self.buffer.storage.get(slice(0, 1))

    def episode_slices(self) -> list[slice]:
        """Step range of each episode in the storage, in episode order."""
        out, start = [], 0
        for record in self.meta.episodes:
            out.append(slice(start, start + record.length))
            start += record.length
        return out

    def episode(self, index: int) -> TensorDictBase:
        """All steps of episode ``index`` (batch ``[T]``)."""
        if not 0 <= index < self.num_episodes:
            raise DatasetError(f"episode {index} out of range: the dataset has {self.num_episodes}")
        return self.buffer.storage.get(self.episode_slices()[index])

    def __repr__(self) -> str:
        m = self.meta
        return (
            f"DemoDataset(task={m.task!r}, variant={m.variant!r}, image_size={m.image_size}, "
            f"episodes={m.num_episodes}, steps={m.num_steps})"
        )


def load_demos(
    directory: str | Path,
    *,
    in_memory: bool = False,
    batch_size: int | None = None,
    **buffer_kwargs: Any,
) -> DemoDataset:
    """Open a demonstration directory written by :class:`~mmil.data.writer.DemoWriter` (``python -m mmil.collect``).

    Args:
        directory: the dataset folder.
        in_memory: copy the steps into RAM (faster random access, costs the dataset's size).
        batch_size: default batch size of ``buffer.sample()``.
        **buffer_kwargs: forwarded to ``TensorDictReplayBuffer`` (e.g. ``sampler``).

    Raises:
        DatasetError: the folder, ``meta.json`` or the storage is missing, empty or damaged
            (the message names the damaged files and the episodes affected).
    """
    directory = Path(directory)
    meta, steps = open_steps(directory)
    if keys.EPISODE not in steps or keys.ACTION not in steps:
        raise DatasetError(f"storage in '{directory}' lacks the 'episode' or 'action' entries")
    if in_memory:
        storage = LazyTensorStorage(meta.num_steps)
        storage.set(range(meta.num_steps), steps)
    else:
        # A TensorStorage over the sliced memmap view: zero-copy, and its length is exactly the
        # steps meta.json vouches for (a crashed episode's trailing steps stay invisible).
        storage = TensorStorage(steps)
    buffer = TensorDictReplayBuffer(storage=storage, batch_size=batch_size, **buffer_kwargs)
    return DemoDataset(meta, buffer, directory)
