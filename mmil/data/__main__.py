"""``python -m mmil.data``: check, describe, import and export demonstration datasets.

    python -m mmil.data verify DIR [--repair]
    python -m mmil.data describe DIR [--json FILE]
    python -m mmil.data import lerobot ROOT --out DIR [--camera NAME=KEY ...] [--image-size H W]
                                                      [--action KEY] [--proprio KEY]
    python -m mmil.data import robomimic FILE.hdf5 --out DIR [--camera NAME=KEY ...]
                                                             [--image-size H W] [--proprio K,K]
    python -m mmil.data export lerobot DIR --out ROOT
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from mmil.data.imported import IMPORTED_VARIANT
from mmil.data.meta import DemoMeta, read_meta
from mmil.data.verify import format_report, verify_demos
from mmil.errors import ConfigError, run_cli


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.data",
        description="Check and describe demonstration datasets, import them from LeRobot or "
        "robomimic, export them to LeRobot.",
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
        help="drop the damaged episodes (and print how to get them back: the mmil.collect "
        "command that collects them again, or, for an imported dataset, its source)",
    )
    describe = commands.add_parser(
        "describe",
        help="episodes, action ranges and what each camera sees of the task",
        description="Summarise a dataset: episodes and lengths, action and proprio ranges, and per "
        "camera how often the task is in view (from the simulator's masks stored with the demos "
        "and from each cache of tracked masks, with its IoU against them).",
    )
    describe.add_argument("directory", type=Path, metavar="DIR", help="the dataset folder")
    describe.add_argument(
        "--json", type=Path, metavar="FILE", help="also write the summary as JSON to FILE"
    )
    _add_import(commands)
    export = commands.add_parser(
        "export",
        help="write an mmil dataset in another library's format (LeRobot v3.0)",
        description="Write an mmil dataset as a LeRobot v3.0 dataset (meta/, data/, videos/) that "
        "lerobot's LeRobotDataset(repo_id, root=ROOT) loads. Needs pip install 'mmil[lerobot]'.",
    )
    export.add_argument("format", choices=["lerobot"], help="the format to write")
    export.add_argument("directory", type=Path, metavar="DIR", help="the mmil dataset folder")
    export.add_argument("--out", type=Path, required=True, metavar="ROOT", help="a new folder")
    return parser


def _add_import(commands: argparse._SubParsersAction) -> None:
    command = commands.add_parser(
        "import",
        help="convert a LeRobot (v2.1, v3.0) or robomimic (HDF5) dataset into an mmil dataset",
        description="Convert another library's demonstrations into a new mmil dataset. Every "
        "episode is taken as a successful demonstration: next.done and next.success are True on "
        "its last step. Needs pip install 'mmil[lerobot]' or 'mmil[robomimic]'.",
    )
    command.add_argument("format", choices=["lerobot", "robomimic"], help="the source's format")
    command.add_argument(
        "source", type=Path, metavar="SOURCE", help="LeRobot dataset root or robomimic .hdf5 file"
    )
    command.add_argument("--out", type=Path, required=True, metavar="DIR", help="a new folder")
    command.add_argument(
        "--camera",
        action="append",
        metavar="NAME=KEY",
        help="store the source's KEY as camera NAME (repeatable); default: every video/image "
        "feature (LeRobot: NAME is the part after observation.images.) or *_image obs key "
        "(robomimic: NAME is the key without _image)",
    )
    command.add_argument(
        "--image-size",
        nargs="+",
        metavar="H W",
        help="resize every camera to this size, H W (as mmil.collect and mmil.train take it) or "
        "HxW (default: the first camera's size)",
    )
    command.add_argument(
        "--action", metavar="KEY", help="LeRobot only: the action feature (default: action)"
    )
    command.add_argument(
        "--proprio",
        metavar="KEY[,KEY...]",
        help="LeRobot: the state feature (default: observation.state; none for a dataset "
        "without one, the proprio then a constant 0); robomimic: obs keys concatenated in this "
        "order (default: every low-dimensional obs key, sorted)",
    )


def _import(args: argparse.Namespace) -> int:
    from mmil.data.imported import parse_camera_map, parse_image_size, write_imported

    logging.basicConfig(level=logging.INFO, format="%(message)s")  # which keys go where
    cameras = parse_camera_map(args.camera)
    image_size = parse_image_size(args.image_size)
    if args.format == "lerobot":
        from mmil.data.lerobot import LeRobotSource

        source = LeRobotSource(args.source, cameras=cameras, image_size=image_size,
                               action=args.action or "action",
                               proprio=args.proprio or "observation.state")  # fmt: skip
        meta = write_imported(args.out, source.plan, source.episodes())
    else:
        from mmil.data.robomimic import RobomimicSource

        if args.action is not None:
            raise ConfigError("--action is for LeRobot datasets; robomimic's action is 'actions'")
        proprio = [k for k in args.proprio.split(",") if k] if args.proprio else None
        with RobomimicSource(args.source, cameras=cameras, proprio=proprio,
                             image_size=image_size) as source:  # fmt: skip
            meta = write_imported(args.out, source.plan, source.episodes())
    cameras = ", ".join(meta.extra["source"]["cameras"]) or "none"
    print(f"imported {meta.num_episodes} episodes, {meta.num_steps} steps (cameras: {cameras}, "
          f"image size {meta.image_size[0]}x{meta.image_size[1]}) into {args.out}")  # fmt: skip
    return 0


def _export(args: argparse.Namespace) -> int:
    from mmil.data.lerobot_export import export_lerobot

    info = export_lerobot(args.directory, args.out)
    print(f"wrote LeRobot {info['codebase_version']} dataset: {info['total_episodes']} episodes, "
          f"{info['total_frames']} frames, {info['fps']} fps into {args.out}")  # fmt: skip
    return 0


def _describe(args: argparse.Namespace) -> int:
    from mmil.core.atomic import atomic_write_json, ensure_writable_file
    from mmil.data.describe import describe_demos, format_summary

    if args.json is not None:
        ensure_writable_file(args.json, "--json")
    summary = describe_demos(args.directory)
    print(format_summary(summary))
    if args.json is not None:
        atomic_write_json(args.json, summary.to_json())
        print(f"wrote {args.json}")
    return 0


def refill_advice(directory: Path, before: DemoMeta, after: DemoMeta) -> str:
    """How to get the episodes a repair dropped back: collect them again (the same seeds) for a
    dataset mmil collected, import the source again for an imported one.

    Examples:
        >>> from mmil.data.meta import DemoMeta
        >>> meta = DemoMeta("lift", "imported", (84, 84), 20.0, 0,
        ...                 extra={"source": {"format": "robomimic", "path": "/d/lift.hdf5"}})
        >>> print(refill_advice(Path("data/lift"), meta, meta))
        data/lift was imported from robomimic /d/lift.hdf5: import it again into a new folder to get the dropped episodes back (mmil.collect cannot: it collects from a simulator)
    """
    source = before.extra.get("source")
    if before.variant == IMPORTED_VARIANT or source is not None:
        where = (
            f"{source.get('format', 'another format')} {source.get('path', '')}".rstrip()
            if isinstance(source, dict)
            else "another format"
        )
        return (
            f"{directory} was imported from {where}: import it again into a new folder to get the "
            "dropped episodes back (mmil.collect cannot: it collects from a simulator)"
        )
    env = before.extra.get("env")
    h, w = before.image_size
    command = (
        f"python -m mmil.collect{f' --env {env}' if env else ''} --task {before.task} "
        f"--variant {before.variant} --episodes {before.num_episodes} --seed {before.seed} "
        f"--image-size {h} {w} --out {directory}"
    )
    dropped = before.num_episodes - after.num_episodes
    return f"to collect the {dropped} dropped episodes again from their own seeds: {command}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mmil.data``: 0 intact (or repaired), 1 damaged, 2 error."""
    args = _parser().parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    if args.command == "import":
        return run_cli(lambda: _import(args), "nothing was written to --out")
    if args.command == "export":
        return run_cli(lambda: _export(args), "nothing was written to --out")
    if args.command == "describe":
        return run_cli(lambda: _describe(args), "the dataset is only read")

    def body() -> int:
        before = read_meta(args.directory)
        report = verify_demos(args.directory, repair=args.repair)
        print(format_report(args.directory, before, report))
        if args.repair and report.damages:
            after = read_meta(args.directory)
            report = verify_demos(args.directory)
            print(f"repaired: kept {after.num_episodes} episodes, {after.num_steps} steps")
            print(format_report(args.directory, after, report))
            print(refill_advice(args.directory, before, after))
        return 1 if report.damages else 0

    return run_cli(body, "a repair in progress is finished or undone by the next writer")


if __name__ == "__main__":
    sys.exit(main())
