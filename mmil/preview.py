"""``python -m mmil.preview``: what the policy is trained on, as a PNG grid
(:func:`mmil.transforms.preview.preview`: camera images, tracked task masks, PixMix output).

Usage::

    python -m mmil.preview --task pick_bottle_from_shelf --variant id --seed 0 --out preview.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mmil.errors import run_cli
from mmil.transforms.preview import preview


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.preview",
        description="PNG grid of camera images, tracked task masks and FractalPixMix output.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--task", default="pick_bottle_from_shelf", help="see mmil.envs.TASKS")
    parser.add_argument(
        "--variant",
        default="id",
        help="variant of the task, or a mask variant such as lookalike_blue (same-colour look-alikes)",
    )
    parser.add_argument("--seed", type=int, default=0, help="env seed")
    parser.add_argument(
        "--steps",
        type=int,
        nargs="+",
        default=None,
        help="steps to show (default: 5 spread over the episode)",
    )
    parser.add_argument("--image-size", type=int, nargs=2, default=(96, 128), metavar=("H", "W"))
    parser.add_argument("--scale", type=int, default=2, help="pixel upscaling in the grid")
    parser.add_argument("--out", type=Path, default=Path("preview.png"), help="PNG to write")
    parser.add_argument(
        "--detector",
        default="color",
        help="t=0 detector of the masks: color, color:PROMPT[;...], gt or package.module:Class",
    )
    parser.add_argument(
        "--tracker",
        default="flow",
        help="mask tracker: flow, flow:OPTION[+OPTION] (grabcut, rigid, memory), sam2:CHECKPOINT[@CONFIG] or "
        "package.module:Class",
    )
    parser.add_argument(
        "--colour-p",
        type=float,
        default=0.0,
        help="probability of the colour shift after PixMix (training's --aug-colour-p)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mmil.preview``; returns the exit code (2 for a user error)."""
    args = _parser().parse_args(argv)

    def body() -> int:
        path, steps, length = preview(
            args.task, args.variant, seed=args.seed, steps=args.steps,
            image_size=args.image_size, scale=args.scale, out=args.out,
            detector=args.detector, tracker=args.tracker, colour_p=args.colour_p,
        )  # fmt: skip
        print(f"wrote {path} ({len(steps)} steps of a {length}-step episode)")
        return 0

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main())
