"""The training loop: sample windows, one AdamW step, EMA, logs, checkpoints, hooks.

:class:`Trainer` reads top to bottom in :meth:`Trainer.train`: ``_next_batch`` (sampling,
transforms, transfer; timed as data work), ``_optimise`` (forward, finite check, backward, clip,
step), ``_after_step`` (EMA, logs, checkpoint, hooks). Hooks receive the trainer and are how
periodic evaluation and the loss plot plug in without growing the loop.

SIGTERM and SIGINT (Ctrl-C) during :meth:`Trainer.train` do not kill the process mid-step: the
current step finishes, rank 0 writes its checkpoint and flushes the logs, and
:class:`~mmil.errors.TrainingInterrupted` is raised; ``--resume`` continues from exactly that
step. Every DDP rank stops at the same step. A second signal acts at once, as usual.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torchrl.data import ReplayBuffer
from tqdm.auto import tqdm

from mmil.config import layout
from mmil.config.migrate import flat_layout
from mmil.config.resolved import RunConfig
from mmil.core.precision import autocast, resolve_precision
from mmil.core.threads import AdaptiveThreads
from mmil.errors import CheckpointConfigError, TrainingError, TrainingInterrupted
from mmil.policies import DiffusionLoss
from mmil.trainers import training_state as ckpt
from mmil.trainers.distributed import DistInfo, all_finite, any_rank, mean_over_ranks
from mmil.trainers.logs import flush_logger, make_logger
from mmil.trainers.optim import kl_weight, make_ema, make_optimizer, make_scheduler

_log = logging.getLogger(__name__)


class TrainerHook(Protocol):
    """Something called by the trainer on rank 0 (all methods optional to implement)."""

    def on_step(self, trainer: Trainer, metrics: dict[str, float]) -> None: ...

    def on_checkpoint(self, trainer: Trainer, path: Path) -> None: ...

    def on_end(self, trainer: Trainer) -> None: ...


class Trainer:
    """Trains a diffusion policy on windows from a replay buffer.

    Args:
        run: the resolved configuration (saved in checkpoints and compared on resume).
        policy: the policy, already on ``device``.
        buffer: a replay buffer whose ``sample()`` returns a training batch (batch contract of
            docs/ARCHITECTURE.md), its sampler holding a ``generator``.
        run_dir: where checkpoints and logs go.
        device: the training device.
        dist_info: this process's rank (rank 0 logs and checkpoints).
        hooks: called on rank 0 after steps, checkpoints and at the end.

    Examples:
        >>> trainer = Trainer(run, policy, buffer, Path("runs/x"), torch.device("cpu"))  # doctest: +SKIP
        >>> trainer.train()  # doctest: +SKIP
    """

    def __init__(
        self,
        run: RunConfig,
        policy: nn.Module,
        buffer: ReplayBuffer,
        run_dir: Path,
        device: torch.device,
        dist_info: DistInfo | None = None,
        hooks: Sequence[TrainerHook] = (),
    ) -> None:
        self.run, self.cfg = run, run.train
        self.policy, self.buffer = policy, buffer
        self.run_dir, self.device = Path(run_dir), device
        self.dist = dist_info or DistInfo()
        self.hooks = list(hooks)
        self.step = 0
        self.last_checkpoint: Path | None = None
        self.history: list[dict[str, float]] = []
        self.optimizer = make_optimizer(policy, self.cfg)
        self.scheduler = make_scheduler(self.optimizer, self.cfg)
        self.ema = make_ema(policy, self.cfg.optim.ema_power, self.cfg.optim.ema_max_decay)
        self.precision = resolve_precision(self.cfg.optim.precision, device)
        _log.info("training precision: %s (asked: %s)", self.precision, self.cfg.optim.precision)
        self.loss = DiffusionLoss(policy)
        self.model: nn.Module = self.loss
        if self.dist.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.model = DistributedDataParallel(self.model, device_ids=ids)
        self.logger = (
            make_logger(
                self.cfg.runtime.logger,
                self.run_dir,
                self.cfg.runtime.log_group,
                # By the short names, as runs logged them before the sections: a tracker's
                # dashboards compare old and new runs field by field.
                _flat(flat_layout(self.cfg.to_dict())),
            )
            if self.dist.is_main
            else None
        )
        # Under DDP each rank owns its share of the cores; adapting there would fight the split.
        adaptive = (
            device.type == "cpu" and self.cfg.runtime.num_threads == 0 and not self.dist.enabled
        )
        self.threads = AdaptiveThreads() if adaptive else None
        self._timing = {"data": 0.0, "total": 0.0, "steps": 0.0}

    # -- the loop -------------------------------------------------------------------------
    def train(self) -> list[dict[str, float]]:
        """Run until ``cfg.optim.steps`` gradient steps are done; returns the logged metrics.

        Raises:
            TrainingInterrupted: SIGTERM or SIGINT arrived; the checkpoint of the step reached
                is written first.
        """
        self.policy.train()
        bar = tqdm(
            total=self.cfg.optim.steps,
            initial=self.step,
            desc="train",
            disable=not (self.cfg.runtime.progress and self.dist.is_main),
            dynamic_ncols=True,
        )
        with bar, StopSignals() as stop:
            while self.step < self.cfg.optim.steps:
                if any_rank(stop.received is not None, self.dist):
                    self._interrupt(stop.received or signal.SIGTERM)
                if self.threads is not None:
                    self.threads.update()
                start = time.perf_counter()
                batch = self._next_batch()
                data_done = time.perf_counter()
                losses = self._optimise(batch)
                self.step += 1
                self._timing["data"] += data_done - start
                self._timing["total"] += time.perf_counter() - start
                self._timing["steps"] += 1
                self._after_step(losses, bar)
        if self.dist.is_main and (self.last_checkpoint is None or self._last_saved != self.step):
            self.save()
        if self.dist.is_main:
            for hook in self.hooks:
                _call(hook, "on_end", self)
        return self.history

    def _next_batch(self) -> TensorDictBase:
        batch = self.buffer.sample()
        return batch.to(self.device, non_blocking=True)

    def _optimise(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        self.loss.kl_weight = kl_weight(self.step, self.cfg.optim.vib_warmup)
        # Autocast covers forward and loss only: backward follows the forward's dtypes, and the
        # optimiser and EMA then work on the float32 master weights.
        with autocast(self.device, self.precision):
            out = self.model(batch)
        loss = out["loss"]
        if not all_finite(loss, self.dist):
            self._fail(f"the loss became {loss.item()} at step {self.step + 1}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(
            self.policy.parameters(),
            self.cfg.optim.grad_clip if self.cfg.optim.grad_clip > 0 else float("inf"),
        )
        if not all_finite(grad_norm, self.dist):
            self._fail(f"the gradient norm became {grad_norm.item()} at step {self.step + 1}")
        self.optimizer.step()
        self.scheduler.step()
        self.ema.update_parameters(self.policy)
        return {
            "loss": loss.detach(),
            "loss_diffusion": out["loss_diffusion"].detach(),
            "loss_kl": out["loss_kl"].detach(),
            "grad_norm": grad_norm.detach(),
            **(
                {"kl_weight": torch.tensor(self.loss.kl_weight)}
                if self.cfg.optim.vib_warmup
                else {}
            ),
        }

    def _after_step(self, losses: dict[str, torch.Tensor], bar: tqdm) -> None:
        cfg = self.cfg
        log_now = self.step % cfg.runtime.log_every == 0 or self.step == cfg.optim.steps
        if log_now:
            metrics = {k: mean_over_ranks(v, self.dist) for k, v in losses.items()}
            metrics["lr"] = self.optimizer.param_groups[0]["lr"]
            metrics["data_share"] = self._timing["data"] / max(self._timing["total"], 1e-9)
            metrics["steps_per_s"] = self._timing["steps"] / max(self._timing["total"], 1e-9)
            metrics["threads"] = float(torch.get_num_threads())
            self._timing = {"data": 0.0, "total": 0.0, "steps": 0.0}
            if self.dist.is_main:
                self._log_metrics(metrics)
                bar.set_postfix(loss=f"{metrics['loss']:.4f}", lr=f"{metrics['lr']:.2e}")
        bar.update(1)
        if self.dist.is_main and self.step % cfg.runtime.checkpoint_every == 0:
            self.save()
        if self.dist.is_main:
            latest = self.history[-1] if self.history else {}
            for hook in self.hooks:
                _call(hook, "on_step", self, latest)

    def _log_metrics(self, metrics: dict[str, float]) -> None:
        self.history.append({"step": float(self.step), **metrics})
        for name, value in metrics.items():
            self.logger.log_scalar(name, value, step=self.step)

    def _interrupt(self, signum: int) -> None:
        if self.dist.is_main and self._last_saved != self.step:
            self.save()
        name = signal.Signals(signum).name
        raise TrainingInterrupted(
            f"training stopped by {name} at step {self.step} of {self.cfg.optim.steps}; its checkpoint "
            f"is in {self.run_dir / layout.CHECKPOINT_DIR}. Continue with: python -m mmil.train "
            f"--resume {self.run_dir}",
            signum,
        )

    def _fail(self, what: str) -> None:
        where = (
            f"the last good checkpoint is {self.last_checkpoint}"
            if self.last_checkpoint
            else "no checkpoint was written yet"
        )
        raise TrainingError(
            f"{what}; training stopped and {where}. Try a lower --lr, a smaller --grad-clip or "
            f"check the demonstrations for NaN/inf values"
        )

    # -- checkpoints ----------------------------------------------------------------------
    _last_saved = -1

    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue exactly (plain tensors/dicts)."""
        sampler = self.buffer.sampler
        return {
            "config": self.run.to_dict(),
            "policy": self.policy.state_dict(),
            "ema": self.ema.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "normalizer": self.policy.normalizer.state_dict(),
            "sampler": sampler.state_dict(),
            "transform_generators": [g.get_state() for g in self._transform_generators()],
            "rng": ckpt.rng_state(),
        }

    def _transform_generators(self) -> list[torch.Generator]:
        """Generators of the sample-time transforms (crop offsets, PixMix plans), in order."""
        transforms = getattr(self.buffer.transform, "transforms", [])
        found = [getattr(t, "generator", None) for t in transforms]
        return [g for g in found if isinstance(g, torch.Generator)]

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore a checkpoint written by :meth:`save` (step, weights, optimiser, RNG)."""
        self.policy.load_state_dict(data["policy"])
        self.ema.load_state_dict(data["ema"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.scheduler.load_state_dict(data["scheduler"])
        self.buffer.sampler.load_state_dict(data["sampler"])
        generators = self._transform_generators()
        saved = data.get("transform_generators", [])
        if len(saved) != len(generators):
            raise CheckpointConfigError(
                f"the checkpoint holds {len(saved)} transform generators but this run's "
                f"transforms have {len(generators)}: it was written with other augmentations"
            )
        for generator, state in zip(generators, saved):
            generator.set_state(state)
        ckpt.set_rng_state(data["rng"])
        if self.dist.enabled and not self.dist.is_main:
            # The checkpoint holds rank 0's streams; the others continue fresh streams of their own.
            seed = self.cfg.seed + 1000 * self.dist.rank + int(data["step"])
            for i, generator in enumerate([self.buffer.sampler.generator, *generators]):
                generator.manual_seed(seed + i)
            torch.manual_seed(seed)
        self.step = self._last_saved = int(data["step"])

    def save(self) -> Path:
        """Write a checkpoint of the current step (rank 0) and notify hooks.

        The logs are flushed to disk first, so a checkpoint never claims steps whose rows a
        crash could still lose.
        """
        flush_logger(self.logger)
        path = ckpt.save_checkpoint(
            self.run_dir, self.step, self.state_dict(), keep=self.cfg.runtime.keep_checkpoints
        )
        self.last_checkpoint, self._last_saved = path, self.step
        for hook in self.hooks:
            _call(hook, "on_checkpoint", self, path)
        return path


class StopSignals:
    """Within its ``with`` block, SIGTERM and SIGINT only set :attr:`received` (the training
    loop stops at the next step); a second signal restores the previous handlers and is
    delivered to them. Outside the main thread (where Python cannot install handlers) it does
    nothing.

    Examples:
        >>> with StopSignals() as stop:
        ...     signal.raise_signal(signal.SIGTERM)
        >>> stop.received == signal.SIGTERM
        True
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:
            self._restore()
            signal.raise_signal(signum)
            return
        self.received = signum
        _log.warning("%s received: stopping after this step", signal.Signals(signum).name)

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def __exit__(self, *exc: object) -> None:
        self._restore()


def _call(hook: object, name: str, *args: Any) -> None:
    method: Callable[..., None] | None = getattr(hook, name, None)
    if method is not None:
        method(*args)


def _flat(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"policy.method": ...}``, scalars and strings only (what trackers show)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{name}."))
        else:
            out[name] = value if isinstance(value, (int, float, str, bool)) else str(value)
    return out
