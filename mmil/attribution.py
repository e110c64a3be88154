"""``python -m mmil.attribution``: GradCAM strips over one evaluation episode, per camera
(:func:`mmil.evaluation.attribution.attribution_strip`, whose module says how a trial is
replayed).

Usage::

    python -m mmil.attribution --checkpoint RUN_DIR --variant id --trial 3 [--out strip.png]
        [--every 8] [--max-columns 12] [--seed S]
    python -m mmil.attribution --checkpoint AM_RUN AUG_RUN AM_AUG_RUN --labels AM Aug "AM + Aug"
        --variant ood_shelf --trial 3 --out compare.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mmil.errors import run_cli
from mmil.eval import add_trial_flags
from mmil.evaluation.attribution import attribution_strip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.attribution",
        description="GradCAM pixel attribution per camera over one evaluation episode, saved as a PNG strip.",
    )
    parser.add_argument(
        "--checkpoint",
        required=True,
        nargs="+",
        help="training run directory (or checkpoint/policy file); several are stacked, each "
        "replaying the same trial",
    )
    parser.add_argument(
        "--labels", nargs="+", default=None, help="one title per checkpoint (default: the method)"
    )
    parser.add_argument(
        "--variant", default="id", help="variant of the checkpoint's task (default id)"
    )
    parser.add_argument(
        "--trial", type=int, default=0, help="trial index (same initial state as in mmil.eval)"
    )
    parser.add_argument(
        "--out", default=None, help="PNG path (default RUN_DIR/eval/gradcam_<variant>_trial<i>.png)"
    )
    parser.add_argument(
        "--every",
        type=int,
        default=None,
        help="steps between columns (default: Ta, each replanning)",
    )
    parser.add_argument(
        "--max-columns", type=int, default=12, help="at most this many time steps in the strip"
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="episode step limit (default: the task's)"
    )
    add_trial_flags(parser)  # the evaluation's --seed and --device
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        path = attribution_strip(
            args.checkpoint,
            args.variant,
            args.trial,
            args.out,
            seed=args.seed,
            every=args.every,
            max_columns=args.max_columns,
            max_steps=args.max_steps,
            device=args.device,
            labels=args.labels,
        )
        print(path)
        return 0

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main())
