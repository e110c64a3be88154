"""Evaluate a checkpoint's EMA policy over its task's variants: success rates with intervals.

Usage::

    python -m mmil.eval --checkpoint RUN_DIR [--step N] [--variants id,ood_distractor]
        [--episodes 15] [--num-envs K] [--backend auto|serial|parallel] [--videos N] [--seed S]
        [--out DIR]

It scores exactly the weights it names: a run's exported ``policy.pt`` (or ``--step N``'s
checkpoint, or the newest checkpoint of a run still training), and ``results.json`` records the
file and its step. ``--out`` and ``--device`` are checked before the first rollout.

Writes ``results.json`` (one record per variant, with per-episode records), ``results.md``
(the paper's table layout, stratified by initial distance for place_banana_on_plate),
``results.png`` (bars with Wilson 95 % intervals) and ``videos/*.mp4`` into ``RUN_DIR/eval/``
(or ``--out``). Trial i of a variant starts from the same state for every checkpoint under the
same ``--seed``, so two checkpoints' results are paired.

The trainer calls :func:`evaluate` at the end of a run.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase
from tqdm import tqdm

from mmil.atomic import ensure_writable_dir
from mmil.errors import (
    ConfigError,
    UnknownTaskError,
    UnknownVariantError,
    check_choice,
    run_cli,
)
from mmil.evaluation.checkpoint import LoadedCheckpoint, load_checkpoint
from mmil.evaluation.episodes import EpisodeTrace
from mmil.evaluation.report import write_report
from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
from mmil.evaluation.rollout import BACKENDS, RolloutConfig, run_variant
from mmil.evaluation.video import write_episode_video
from mmil.keys import CAMERAS
from mmil.policies.config import ROLLOUT_SAMPLERS
from mmil.precision import PRECISIONS

log = logging.getLogger(__name__)

EVAL_DIR = "eval"


def resolve_variants(task: str, variants: Sequence[str] | None) -> list[str]:
    """The requested variants of ``task`` (all of them when ``None`` or empty), validated.

    Raises:
        UnknownTaskError: ``task`` is not in ``mmil.envs.TASKS``.
        UnknownVariantError: a variant is not one of the task's (the message lists them).
    """
    from mmil.envs import TASKS

    check_choice("task", task, TASKS, UnknownTaskError)
    if not variants:
        return list(TASKS[task])
    for v in variants:
        check_choice(f"variant of {task}", v, TASKS[task], UnknownVariantError)
    return list(dict.fromkeys(variants))


def _default_env_fn() -> Callable[..., EnvBase]:
    from mmil.envs import make_env

    return make_env


def evaluate(
    checkpoint: str | Path | LoadedCheckpoint,
    variants: Sequence[str] | None = None,
    episodes: int = 15,
    num_envs: int = 1,
    videos: int = 0,
    seed: int = 0,
    out: str | Path | None = None,
    device: str = "cpu",
    *,
    backend: str = "auto",
    progress: bool = True,
    env_fn: Callable[..., EnvBase] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    worker_timeout_s: float = 300.0,
    n_action_steps: int | None = None,
    num_inference_steps: int | None = None,
    precision: str = "auto",
    sampler: str | None = None,
    step: int | None = None,
) -> EvalResult:
    """Roll a checkpoint's policy out over variants and write the report.

    Args:
        checkpoint: a run directory, a checkpoint/policy file, or an already loaded checkpoint.
        variants: variant names of the checkpoint's task; ``None``: all of them.
        episodes: trials per variant.
        num_envs: envs stepped together.
        videos: mp4s of the first ``videos`` trials per variant.
        seed: base seed of the trials' initial states and of the policy's sampling noise.
        out: output folder (default ``<run dir>/eval``).
        device: device of the policy.
        backend: ``auto``, ``serial`` or ``parallel`` (see :class:`RolloutConfig`).
        progress: show a tqdm bar over episodes.
        env_fn: factory of the batch-less env, called as ``env_fn(task=, variant=, image_size=,
            seed=, **env_kwargs)`` (default ``mmil.envs.make_env``); must be picklable for the
            parallel backend.
        env_kwargs: extra keyword arguments of ``env_fn``.
        worker_timeout_s: a parallel worker silent for longer counts as dead.
        n_action_steps: actions executed per predicted chunk (default: the policy's Ta).
        num_inference_steps: denoising steps per chunk (default: the policy's).
        precision: arithmetic of the rollouts' policy, ``auto`` (bf16 on CUDA, fp32 on CPU),
            ``fp32`` or ``bf16`` (see :class:`~mmil.policies.ChunkedActor`).
        sampler: ``ddim`` or ``dpm`` (default: the policy's).
        step: of a run directory, the checkpoint step to score (default: its ``policy.pt``).

    Returns:
        The :class:`EvalResult` (also written to ``out/results.json``).

    Raises:
        CheckpointError: the checkpoint cannot be loaded.
        UnknownVariantError: a variant is not one of the task's.
        ConfigError: an unavailable device or a ``max_steps`` below 1.
        OutputPathError: ``out`` cannot be written (checked before any rollout).
    """
    from mmil.policies import ChunkedActor
    from mmil.trainers.distributed import DistInfo, resolve_device

    device = str(resolve_device(device, DistInfo()))
    max_steps = (env_kwargs or {}).get("max_steps")
    if max_steps is not None and (type(max_steps) is not int or max_steps < 1):
        raise ConfigError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    cfg = RolloutConfig(
        episodes=episodes,
        num_envs=num_envs,
        backend=backend,
        seed=seed,
        videos=videos,
        worker_timeout_s=worker_timeout_s,
        device=device,
    )
    loaded = (
        checkpoint
        if isinstance(checkpoint, LoadedCheckpoint)
        else load_checkpoint(checkpoint, device, step=step)
    )
    names = resolve_variants(loaded.task, variants)
    out_dir = ensure_writable_dir(
        Path(out) if out is not None else loaded.run_dir / EVAL_DIR, "evaluation output --out"
    )
    if env_fn is None:
        env_fn = _default_env_fn()
        # Rollouts never read the masks: rendering only RGB halves the render time per step.
        env_kwargs = {"masks": False, **(env_kwargs or {})}
    attention = videos > 0 and bool(loaded.policy.config.attention_views)
    actor = ChunkedActor(
        loaded.policy,
        seed=seed,
        n_action_steps=n_action_steps,
        write_attention=attention,
        num_inference_steps=num_inference_steps,
        precision=precision,
        sampler=sampler,
    )
    result = EvalResult(
        loaded.task,
        loaded.method,
        checkpoint=str(getattr(checkpoint, "run_dir", checkpoint)),
        seed=seed,
        weights=str(loaded.weights.resolve()) if loaded.weights is not None else "",
        step=loaded.step if loaded.step >= 0 else None,
    )
    bar = tqdm(total=episodes * len(names), desc="eval", unit="ep", disable=not progress)
    try:
        for name in names:
            actor.reset()
            wins = [0, 0]

            def on_record(
                record: EpisodeRecord, _trace: EpisodeTrace | None, name=name, wins=wins
            ) -> None:
                wins[0] += record.success
                wins[1] += 1
                bar.set_postfix_str(f"{name} {wins[0]}/{wins[1]}")
                bar.update()

            kwargs = {
                "task": loaded.task,
                "variant": name,
                "image_size": loaded.image_size,
                "seed": seed,
                **(env_kwargs or {}),
            }
            records, traces = run_variant(
                name,
                env_fn,
                kwargs,
                actor,
                cfg,
                crop=loaded.crop,
                cameras=CAMERAS,
                on_record=on_record,
            )
            result.variants.append(VariantResult(name, records))
            for trial, trace in sorted(traces.items()):
                tag = "success" if trace.record.success else "failure"
                write_episode_video(
                    trace,
                    out_dir / "videos" / f"{name}_trial{trial:02d}_{tag}.mp4",
                    loaded.views,
                    title=name,
                )
    finally:
        bar.close()
    write_report(result, out_dir)
    return result


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.eval",
        description="Evaluate a checkpoint's EMA policy over its task's ID/OOD variants.",
    )
    parser.add_argument(
        "--checkpoint",
        required=True,
        help="training run directory (or a checkpoint/policy .pt file)",
    )
    parser.add_argument(
        "--step",
        type=int,
        default=None,
        help="of a run directory, the checkpoint step to evaluate (default: its policy.pt, "
        "else its newest checkpoint)",
    )
    parser.add_argument(
        "--variants", default="", help="comma-separated variants (default: all of the task's)"
    )
    parser.add_argument(
        "--episodes", type=int, default=15, help="trials per variant (default 15, as the paper)"
    )
    parser.add_argument("--num-envs", type=int, default=1, help="envs stepped together (default 1)")
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="serial, parallel (one process per env) or auto",
    )
    parser.add_argument(
        "--videos", type=int, default=0, help="mp4s of the first N trials per variant"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="base seed of the trials' initial states"
    )
    parser.add_argument("--out", default=None, help="output folder (default RUN_DIR/eval)")
    parser.add_argument("--device", default="cpu", help="policy device (default cpu)")
    parser.add_argument(
        "--worker-timeout",
        type=float,
        default=300.0,
        help="seconds before a silent worker counts as dead",
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="episode step limit (default: the task's)"
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument(
        "--action-steps",
        type=int,
        default=None,
        help="actions executed per predicted chunk (default: the policy's Ta)",
    )
    parser.add_argument(
        "--inference-steps",
        type=int,
        default=None,
        help="denoising steps per chunk (default: the policy's)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="policy arithmetic: auto (bf16 on CUDA, fp32 on CPU, where bf16 measured slower "
        "for a batch-1 chunk), fp32 or bf16 (weights cast once)",
    )
    parser.add_argument(
        "--sampler",
        choices=ROLLOUT_SAMPLERS,
        default=None,
        help="denoising sampler: ddim or dpm (DPM-Solver++(2M)); default: the policy's",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for a user error, printed on stderr)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]

    def body() -> int:
        if args.threads < 0:
            raise ConfigError(f"--threads must be >= 0 (0: torch's default), got {args.threads}")
        if args.threads > 0:
            torch.set_num_threads(args.threads)
        result = evaluate(
            args.checkpoint,
            variants or None,
            episodes=args.episodes,
            num_envs=args.num_envs,
            videos=args.videos,
            seed=args.seed,
            out=args.out,
            device=args.device,
            backend=args.backend,
            worker_timeout_s=args.worker_timeout,
            env_kwargs=None if args.max_steps is None else {"max_steps": args.max_steps},
            n_action_steps=args.action_steps,
            num_inference_steps=args.inference_steps,
            precision=args.precision,
            sampler=args.sampler,
            step=args.step,
        )
        from mmil.evaluation.report import markdown_report

        print(markdown_report([result]))
        return 0

    return run_cli(body, "no results were written")


if __name__ == "__main__":
    raise SystemExit(main())
