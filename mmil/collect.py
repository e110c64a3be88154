"""Collect scripted-expert demonstrations into a demonstration directory (:mod:`mmil.data`).

Usage::

    python -m mmil.collect --task pick_bottle_from_shelf --variant id --episodes 50 --seed 0
    python -m mmil.collect --env mmil.envs.metaworld:make_env --task pick-place-v3 --episodes 50

Episode ``i`` is the env episode of seed :func:`mmil.data.collection.episode_seed` ``(seed, i, attempt)``; a
failed expert episode is tried again with the next attempt's seed, and running the same command
again on the same ``--out`` resumes (:mod:`mmil.data.collection`, whose :func:`~mmil.data.collection.collect`
this module calls).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from mmil.data.collection import (
    DEFAULT_EPISODES,
    DEFAULT_IMAGE_SIZE,
    DEFAULT_MAX_ATTEMPTS,
    DEFAULT_TASK,
    DEFAULT_VARIANT,
    collect,
)
from mmil.errors import run_cli


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mmil.collect",
        description="Collect scripted-expert demonstrations into a TorchRL replay buffer on disk "
        "(resumes if --out already holds some episodes).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--task", default=DEFAULT_TASK, help="task name (see mmil.envs.TASKS)")
    p.add_argument("--variant", default=DEFAULT_VARIANT, help="variant of the task")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes to store")
    p.add_argument("--seed", type=int, default=0, help="collection seed")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="dataset folder (default: data/<task>-<variant>-<H>x<W>)",
    )
    p.add_argument(
        "--image-size", type=int, nargs=2, default=list(DEFAULT_IMAGE_SIZE), metavar=("H", "W")
    )
    p.add_argument(
        "--max-attempts",
        type=int,
        default=DEFAULT_MAX_ATTEMPTS,
        help="seeds tried per episode before giving up",
    )
    p.add_argument(
        "--env",
        default=None,
        metavar="PKG.MODULE:FACTORY",
        help="collect from another environment with a scripted expert instead of the built-in "
        "simulator, e.g. mmil.envs.metaworld:make_env (with a Meta-World --task)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the process exit status."""
    args = _parser().parse_args(argv)
    # torchrl logs each storage initialisation at INFO, which would break the progress bar.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    start = time.perf_counter()

    def body() -> int:
        dataset = collect(
            args.task, args.variant, episodes=args.episodes, seed=args.seed, out=args.out,
            image_size=args.image_size, max_attempts=args.max_attempts,
            progress=not args.no_progress, env=args.env,
        )  # fmt: skip
        print(f"{dataset} in {time.perf_counter() - start:.1f} s")
        return 0

    return run_cli(body, "the stored episodes are kept; rerun the command to resume")


if __name__ == "__main__":
    sys.exit(main())
