"""``python -m mmil.compare``: two evaluations of one task on the same trials, paired
(:mod:`mmil.experiments.comparison`, whose docstring says what each side may be).

Usage::

    python -m mmil.compare runs/colour runs/default            # run dirs (their eval/results.json)
    python -m mmil.compare a/results.json results/regions_pick_bottle_from_shelf.json:am+aug
    python -m mmil.compare A B --names "colour shift" default --out compare.md
    python -m mmil.compare R.json:am+aug@all R.json:aug@all  # every training seed, pooled
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mmil.core.atomic import atomic_write_text, ensure_writable_file
from mmil.errors import run_cli
from mmil.experiments.comparison import POOLED, comparison_text


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.compare",
        description="Compare two evaluations of one task on the same trials (paired).",
    )
    for side in ("a", "b"):
        parser.add_argument(
            side,
            help=f"results.json, a run directory, or RECORDS.json:ROW[@SEED] (ROW@{POOLED}: "
            "every training seed of the row, paired seed by seed with the other side's)",
        )
    parser.add_argument("--names", nargs=2, metavar=("A", "B"), help="column names (default A B)")
    parser.add_argument("--variants", default="", help="comma-separated (default: all shared)")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mmil.compare``; returns the exit code (2 for a user error)."""
    args = _parser().parse_args(argv)

    def body() -> int:
        if args.out is not None:
            ensure_writable_file(args.out, "--out")
        text = comparison_text(
            args.a, args.b, [v for v in args.variants.split(",") if v] or None, args.names
        )
        if args.out is not None:
            atomic_write_text(args.out, text)
        print(text, end="")
        return 0

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main())
