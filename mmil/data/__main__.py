"""``python -m mmil.data verify DIR [--repair]``: check (and repair) a demonstration dataset."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from mmil.data.meta import read_meta
from mmil.data.verify import format_report, verify_demos
from mmil.errors import run_cli


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.data",
        description="Check demonstration datasets written by python -m mmil.collect.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    verify = commands.add_parser(
        "verify",
        help="check file sizes, episode rows and checksums; exit 1 if anything is damaged",
        description="Check every storage file's size, every episode's rows and its checksums.",
    )
    verify.add_argument("directory", type=Path, metavar="DIR", help="the dataset folder")
    verify.add_argument(
        "--repair",
        action="store_true",
        help="drop the damaged episodes (python -m mmil.collect with the same arguments then "
        "collects them again)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mmil.data``: 0 intact (or repaired), 1 damaged, 2 error."""
    args = _parser().parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    def body() -> int:
        before = read_meta(args.directory)
        report = verify_demos(args.directory, repair=args.repair)
        print(format_report(args.directory, before, report))
        if args.repair and report.damages:
            after = read_meta(args.directory)
            report = verify_demos(args.directory)
            print(f"repaired: kept {after.num_episodes} episodes, {after.num_steps} steps")
            print(format_report(args.directory, after, report))
        return 1 if report.damages else 0

    return run_cli(body, "a repair in progress is finished or undone by the next writer")



if __name__ == "__main__":
    sys.exit(main())
