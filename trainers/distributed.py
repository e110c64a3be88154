"""DistributedDataParallel set-up for ``torchrun --nproc-per-node N -m mmil.train ...``.

torchrun exports ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``; without them training runs in one
process and nothing here touches ``torch.distributed``. The backend is gloo on CPU and nccl on
CUDA. Rank 0 alone logs, checkpoints and evaluates; every rank samples its own batches from a
generator seeded with ``seed + rank``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the job.

    Examples:
        >>> DistInfo().is_main, DistInfo(rank=1, world_size=2).is_main
        (True, False)
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, checkpoints and evaluates."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """More than one process."""
        return self.world_size > 1


def init_distributed(device: torch.device | None = None) -> DistInfo:
    """Join the process group torchrun describes (no-op for a single process)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistInfo()
    info = DistInfo(
        rank=int(os.environ["RANK"]),
        world_size=world_size,
        local_rank=int(os.environ.get("LOCAL_RANK", "0")),
    )
    if not dist.is_initialized():
        use_cuda = device is not None and device.type == "cuda"
        if use_cuda:
            torch.cuda.set_device(device)
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return info


def all_finite(value: torch.Tensor, info: DistInfo) -> bool:
    """Whether ``value`` is finite on every rank (all ranks agree, so none hangs)."""
    flag = torch.isfinite(value.detach()).all().to(torch.float32).reshape(1)
    if info.enabled:
        flag = flag.to(value.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
    return bool(flag.item() > 0)


def any_rank(flag: bool, info: DistInfo) -> bool:
    """Whether ``flag`` is set on any rank (all ranks agree, so they stop at the same step)."""
    if not info.enabled:
        return flag
    value = torch.tensor([float(flag)], device=_collective_device(info))
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0)


def _collective_device(info: DistInfo) -> torch.device:
    # nccl reduces only CUDA tensors, gloo only CPU ones.
    if dist.get_backend() == "nccl":
        return torch.device("cuda", info.local_rank)
    return torch.device("cpu")


def mean_over_ranks(value: torch.Tensor, info: DistInfo) -> float:
    """The mean of a scalar over all ranks (for logging)."""
    value = value.detach().float().reshape(1).clone()
    if info.enabled:
        dist.all_reduce(value)
        value /= info.world_size
    return float(value.item())


def barrier(info: DistInfo) -> None:
    """Wait for every rank (no-op for a single process)."""
    if info.enabled:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    """Leave the process group."""
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()
