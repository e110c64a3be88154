"""``python -m mmil.train``: demonstrations -> masks -> training -> checkpoint -> evaluation.

With no arguments it runs the embedded default: task ``pick_bottle_from_shelf``, method ``am``
with the background masked (``--aug mask``: in training and, from masks tracked online, in the
rollouts; ``--aug fractal`` is the paper's PixMix), the ``cpu`` preset. It collects the
demonstrations first if the default dataset directory is empty, computes task masks (cached
beside the demos), trains, saves ``RUN_DIR/policy.pt`` (the EMA weights) and evaluates on every
variant of the task.

``--data DIR`` trains on any mmil dataset (:class:`mmil.data.DemoWriter`), also one of another
robot: the task and image size come from its ``meta.json``, the cameras (every one unless
``--views`` picks some), proprio and action sizes from its steps. Nothing is collected; when the
task is not a built-in one, or the cameras or action size are not the simulated robot's, the
simulator does not evaluate the policy either (the log says so). Task masks for ``--aug
mask`` and ``--aug fractal`` come from ``--detector`` (``color:PROMPT``, ``gt`` or
``package.module:Class``: a task of your own has no built-in colour prompts); ``--aug none``
needs none.

Every field of :class:`mmil.trainers.TrainConfig` is a flag (``--help`` lists them with their
defaults), every field of :class:`mmil.policies.PolicyConfig` a ``--policy-*`` flag. Examples::

    python -m mmil.train
    python -m mmil.train --method original --aug none --views head
    python -m mmil.train --preset paper --device cuda
    python -m mmil.train --data data/my_robot --aug none
    python -m mmil.train --data data/my_robot --detector "color:red cup" --views left,wrist
    python -m mmil.train --resume runs/20261212-230000-pick_bottle_from_shelf-am
    python -m mmil.train --config runs/20261212-230000-pick_bottle_from_shelf-am --seed 1
    torchrun --nproc-per-node 2 -m mmil.train --preset smoke --device cpu
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from typing import Any

from mmil.config.layout import read_config_file
from mmil.config.sections import SECTIONS
from mmil.config.train_config import (
    POLICY_ALIASES,
    POLICY_FIELDS_FROM_TRAINING,
    PRESETS,
    TrainConfig,
)
from mmil.core.flags import add_dataclass_flags, collect_overrides
from mmil.errors import ConfigError, run_cli
from mmil.policies.config import PolicyConfig


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, str], dict[str, str]]:
    """The argument parser and the flag -> field maps of the training and policy configs."""
    parser = argparse.ArgumentParser(
        prog="python -m mmil.train",
        description=(
            "Train a multi-view diffusion policy from demonstrations. With no arguments: "
            "pick_bottle_from_shelf, method am, background masked (aug mask), cpu preset (collects the "
            "demos first if needed, then evaluates on every variant)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="start a new run from the resolved config of another (RUN_DIR/config.json, or the "
        "run directory): the flags given beside it override its values; the run directory is a "
        "new one unless --run-dir names it",
    )
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="train on the mmil dataset in DIR as it is: its task, image size, cameras, proprio "
        "and action sizes; nothing is collected, and only a built-in task's policy is evaluated",
    )
    parser.add_argument(
        "--resume",
        metavar="RUN_DIR",
        default=None,
        help="continue the run in RUN_DIR from its newest checkpoint (same step, optimiser, RNG)",
    )
    parser.add_argument(
        "--resume-on-changed-data",
        action="store_true",
        help="with --resume: continue also when the run's dataset changed since it started "
        "(refused otherwise, naming what changed: RUN_DIR/dataset.json)",
    )
    cpu = TrainConfig.preset("cpu")
    train_dests = add_dataclass_flags(
        parser,
        TrainConfig,
        renames={"preset_name": "preset"},
        skip=("policy", *SECTIONS),
        defaults=cpu,
    )
    # One group per section: each field as --SECTION.FIELD and by its short name (--steps).
    for name, section in SECTIONS.items():
        train_dests.update(
            add_dataclass_flags(
                parser,
                section,
                section=name,
                defaults=getattr(cpu, name),
                title=f"TrainConfig.{name} ({section.__name__})",
            )
        )
    # The policy fields users set by their own names (--method, --views, --crop-size): the
    # training config takes them by those names too (POLICY_ALIASES).
    aliases = add_dataclass_flags(
        parser,
        PolicyConfig,
        only=tuple(POLICY_ALIASES.values()),
        renames={field: alias for alias, field in POLICY_ALIASES.items()},
        defaults=cpu.policy,
        title="TrainConfig.policy",
    )
    train_dests.update({dest: dest for dest in aliases})
    policy_dests = add_dataclass_flags(
        parser,
        PolicyConfig,
        prefix="policy-",
        skip=POLICY_FIELDS_FROM_TRAINING,
        defaults=PolicyConfig.preset("cpu"),
    )
    parser.epilog = (
        f"Presets: {', '.join(PRESETS)}; defaults shown are the cpu preset's, and any flag "
        "overrides the chosen preset's value."
    )
    return parser, train_dests, policy_dests


def parse_args(argv: Sequence[str] | None = None):
    """Parse ``argv`` into (train config or None on resume, policy overrides, resume dir, overrides)."""
    return _parse(argv)[1]


def _parse(argv: Sequence[str] | None):
    """The parsed flags and what :func:`parse_args` returns."""
    parser, train_dests, policy_dests = build_parser()
    ns = parser.parse_args(argv)
    return ns, _configs(ns, train_dests, policy_dests)


def _configs(ns: argparse.Namespace, train_dests: dict[str, str], policy_dests: dict[str, str]):
    overrides = collect_overrides(ns, train_dests)
    policy_overrides = collect_overrides(ns, policy_dests)
    if ns.resume_on_changed_data and not ns.resume:
        raise ConfigError("--resume-on-changed-data continues a run: give --resume RUN_DIR too")
    if ns.resume:
        if ns.config or ns.data:
            raise ConfigError(
                f"{'--config' if ns.config else '--data'} starts a new run; --resume continues "
                "RUN_DIR under its own config.json"
            )
        return None, policy_overrides, ns.resume, overrides
    if ns.data:
        if "dataset_dir" in overrides:
            raise ConfigError("--data and --dataset-dir both name the dataset; give one")
        from mmil.trainers.pipeline import dataset_fields

        overrides = {**dataset_fields(ns.data), **overrides}
    if ns.config:
        return (*_from_config_file(ns.config, overrides, policy_overrides), None, {})
    preset = overrides.pop("preset_name", "cpu")
    return TrainConfig.preset(preset, **overrides), policy_overrides, None, {}


def _from_config_file(
    path: str, overrides: dict[str, Any], policy_overrides: dict[str, Any]
) -> tuple[TrainConfig, dict[str, Any]]:
    """The training config (its policy included) that reproduces the run config in ``path``,
    with the flags given beside it on top."""
    if "preset_name" in overrides:
        raise ConfigError("--preset and --config both choose the starting values; give one")
    saved = read_config_file(path)
    return saved.train.replace(**{"run_dir": "", **overrides}), policy_overrides


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 for a user error, printed on stderr;
    128 + the signal's number when SIGTERM/SIGINT stopped training after a checkpoint)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from mmil.trainers.run import train

    def body() -> int:
        ns, (cfg, policy_overrides, resume, resume_overrides) = _parse(argv)
        outcome = train(
            cfg,
            policy_overrides=policy_overrides,
            resume=resume,
            resume_overrides=resume_overrides,
            resume_on_changed_data=ns.resume_on_changed_data,
        )
        if outcome.policy_path is not None:
            print(f"run directory: {outcome.run_dir}  ({outcome.steps} steps)")
            print(f"EMA policy:    {outcome.policy_path}")
        return 0

    return run_cli(body, "outside the training loop (no checkpoint of this session)")


if __name__ == "__main__":
    sys.exit(main())
