"""Evaluate a checkpoint's EMA policy over its task's variants: success rates with intervals.

Usage::

    python -m mmil.eval --checkpoint RUN_DIR [--step N] [--variants id,ood_distractor]
        [--episodes 15] [--num-envs K] [--backend auto|serial|parallel] [--videos N] [--seed S]
        [--out DIR]
    python -m mmil.eval --checkpoint RUN_DIR --variants-from my_pkg.variants:VARIANTS
    python -m mmil.eval --checkpoint RUN_DIR --env my_pkg.envs:make_env \
        [--key-map pixels=observation.head.rgb agent_pos=observation.proprio] [--variants a,b]

It scores exactly the weights it names: a run's exported ``policy.pt`` (or ``--step N``'s
checkpoint, or the newest checkpoint of a run still training), and ``results.json`` records the
file and its step. ``--out`` and ``--device`` are checked before the first rollout.

``--variants-from`` scores your own :class:`~mmil.envs.variants.Variant` objects of the
checkpoint's task in the built-in simulator; ``--env`` scores the policy in your own environment
(a TorchRL env, a gymnasium env or id; see :mod:`mmil.evaluation.external`).

Writes ``results.json`` (one record per variant, with per-episode records), ``results.md``
(the paper's table layout, stratified by initial distance for place_banana_on_plate),
``results.png`` (bars with Wilson 95 % intervals) and ``videos/*.mp4`` into ``RUN_DIR/eval/``
(or ``--out``). Trial i of a variant starts from the same state for every checkpoint under the
same ``--seed``, so two checkpoints' results are paired. The work is
:func:`mmil.evaluation.evaluate`; this module is its command line.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from typing import Any

import torch

from mmil.config.train_config import add_train_flags
from mmil.errors import ConfigError, run_cli
from mmil.evaluation.config import add_eval_flags, eval_config_from_args
from mmil.evaluation.external import (
    DEFAULT_SUCCESS_INFO_KEY,
    ExternalEnv,
    parse_key_map,
    variants_from,
)
from mmil.evaluation.scoring import evaluate
from mmil.evaluation.trial_seeds import TRIAL_SETS


def add_trial_flags(parser: argparse.ArgumentParser) -> None:
    """``--seed`` (the trials' base seed, ``TrainConfig.eval.seed``) and ``--device``
    (``TrainConfig.runtime.device``, default cpu): the evaluation's and the attribution's."""
    add_train_flags(
        parser,
        ("eval_seed", "device"),
        renames={"eval_seed": "seed"},
        values={"eval_seed": 0, "device": "cpu"},
        title="trials and device",
    )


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
        "--variants", default="", help="comma-separated variants (default: all of the task's)"
    )
    parser.add_argument(
        "--variants-from",
        default=None,
        metavar="PKG.MODULE:NAME",
        help="your own variants: a mmil.envs.Variant of the checkpoint's task, or a list, tuple "
        "or dict of them",
    )
    parser.add_argument(
        "--env",
        default=None,
        metavar="PKG.MODULE:FACTORY",
        help="your own environment: a factory (called with those of variant=, seed=, "
        "image_size= it accepts) returning a TorchRL env, a gymnasium.Env or a gymnasium id "
        "(default: the env the run was trained with, if any, else the built-in simulator)",
    )
    parser.add_argument(
        "--key-map",
        nargs="+",
        default=[],
        metavar="SRC=DST",
        help="with --env: rename the env's keys to mmil's, dotted, e.g. "
        "pixels=observation.head.rgb agent_pos=observation.proprio is_success=success",
    )
    parser.add_argument(
        "--success-key",
        default=DEFAULT_SUCCESS_INFO_KEY,
        help="with --env and a gymnasium env: the info entry that marks success "
        f"(default {DEFAULT_SUCCESS_INFO_KEY})",
    )
    parser.add_argument("--out", default=None, help="output folder (default RUN_DIR/eval)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument(
        "--trials",
        choices=tuple(TRIAL_SETS),
        default=None,
        help="named trials: test (--seed 0, the reported tables' initial states) or dev "
        "(--seed 1000, where settings are chosen); default: --seed as given",
    )
    # Every field of the evaluation's config is a flag, with its type, docs and choices.
    parser.set_defaults(eval_dests=add_eval_flags(parser))
    return parser


def _environment(
    args: argparse.Namespace, variants: list[str]
) -> tuple[ExternalEnv | None, list[Any] | None]:
    """The env factory and the variants the flags ask for (checked before any rollout)."""
    if args.key_map and args.env is None:
        raise ConfigError("--key-map renames the keys of --env's environment: give --env too")
    if args.env is not None:
        if args.variants_from is not None:
            raise ConfigError(
                "--variants-from names variants of the built-in simulator and --env replaces "
                "the simulator: give one of them"
            )
        return ExternalEnv(args.env, parse_key_map(args.key_map), args.success_key), variants
    if args.variants_from is not None:
        if variants:
            raise ConfigError("give --variants or --variants-from, not both")
        # evaluate() checks each variant's task against the checkpoint it loads.
        return None, variants_from(args.variants_from)
    return None, variants or None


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
        if args.trials is not None:
            if args.seed not in (0, TRIAL_SETS[args.trials]):
                raise ConfigError(
                    f"--trials {args.trials} is --seed {TRIAL_SETS[args.trials]}, and --seed is "
                    f"{args.seed}: give one of them"
                )
            args.seed = TRIAL_SETS[args.trials]
        env_fn, chosen = _environment(args, variants)
        config = eval_config_from_args(args, args.eval_dests)
        result = evaluate(args.checkpoint, chosen, config, out=args.out, env_fn=env_fn)
        from mmil.evaluation.report import markdown_report

        print(markdown_report([result]))
        return 0

    return run_cli(body, "no results were written")


if __name__ == "__main__":
    raise SystemExit(main())
