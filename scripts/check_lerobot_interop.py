"""lerobot's own dataset tools on an mmil export: merge it with its source, split it, delete an
episode, and check what each writes (episodes, frames, non-empty statistics, a readable frame).

Run it with the Python of an environment that has lerobot (not mmil's, whose torch lerobot does
not accept), e.g. lerobot 0.4.4, after importing a LeRobot dataset and exporting it again in
mmil's environment::

    python -m mmil.data import lerobot SRC --out DIR            # in mmil's environment
    python -m mmil.data export lerobot DIR --out ROOT
    /work/lerobot-env/bin/python scripts/check_lerobot_interop.py SRC ROOT --work TMP [--train]

``--work`` is an empty folder for what the tools write. It prints one line per check and exits 1
if any fails. Frames are decoded with PyAV (lerobot's default decoder, torchcodec, needs a
build that matches the installed torch; ``scripts/check_lerobot_export.py`` says more).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import traceback
from collections.abc import Callable
from pathlib import Path


def _stats_problems(root: Path, features: list[str]) -> list[str]:
    """What is missing or not finite in ``root/meta/stats.json`` for ``features``."""
    path = root / "meta" / "stats.json"
    if not path.is_file():
        return [f"{path} is missing"]
    stats = json.loads(path.read_text())
    problems = []
    for feature in features:
        mean = stats.get(feature, {}).get("mean")
        flat = json.dumps(mean)
        if mean is None:
            problems.append(f"no statistics of {feature}")
        elif any(word in flat for word in ("NaN", "Infinity")) or not flat.strip("[] "):
            problems.append(f"the mean of {feature} is {flat}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="the LeRobot dataset that was imported")
    parser.add_argument("export", type=Path, help="mmil's LeRobot export of that import")
    parser.add_argument("--work", type=Path, required=True, help="an empty folder to write in")
    parser.add_argument(
        "--train",
        action="store_true",
        help="also run lerobot-train (ACT, 2 steps, CPU, no pretrained weights) on the split's "
        "train part",
    )
    args = parser.parse_args(argv)

    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def load(root: Path, repo_id: str) -> LeRobotDataset:
        return LeRobotDataset(repo_id, root=root, video_backend="pyav")

    source = load(args.source, "local/source")
    export = load(args.export, "local/export")
    numeric = [k for k, ft in export.meta.features.items() if ft["dtype"] == "float32"]
    failures = 0

    def check(name: str, run: Callable[[], list[str]]) -> None:
        nonlocal failures
        try:
            problems = run()
        except Exception:  # a tool that raises is a failed check, reported with its traceback
            problems = [traceback.format_exc(limit=4).strip().splitlines()[-1]]
        failures += bool(problems)
        print(f"{'FAIL' if problems else 'ok'}  {name}" + "".join(f"\n      {p}" for p in problems))

    def merged() -> list[str]:
        out = merge_datasets([source, export], "local/merged", args.work / "merged")
        want = source.meta.total_episodes + export.meta.total_episodes
        problems = (
            []
            if out.meta.total_episodes == want
            else [f"{out.meta.total_episodes} episodes, expected {want}"]
        )
        _ = out[len(out) - 1]  # the last frame, which comes from the export
        return problems + _stats_problems(args.work / "merged", numeric)

    def split() -> list[str]:
        n = export.meta.total_episodes
        parts = split_dataset(
            export, {"train": list(range(n - 1)), "val": [n - 1]}, args.work / "split"
        )
        problems = []
        for name, part in parts.items():
            _ = part[0]
            problems += [f"{name}: {p}" for p in _stats_problems(Path(part.root), numeric)]
        return problems

    def deleted() -> list[str]:
        out = delete_episodes(export, [0], args.work / "deleted", "local/deleted")
        problems = (
            []
            if out.meta.total_episodes == export.meta.total_episodes - 1
            else [f"{out.meta.total_episodes} episodes left of {export.meta.total_episodes}"]
        )
        return problems + _stats_problems(args.work / "deleted", numeric)

    def same_metadata() -> list[str]:
        problems = []
        if export.meta.robot_type != source.meta.robot_type:
            problems.append(f"robot_type {export.meta.robot_type!r} != {source.meta.robot_type!r}")
        tasks = lambda ds: sorted(ds.meta.tasks.index)  # noqa: E731
        if tasks(export) != tasks(source):
            problems.append(f"tasks {tasks(export)} != {tasks(source)}")
        if not math.isclose(export.meta.fps, source.meta.fps):
            problems.append(f"fps {export.meta.fps} != {source.meta.fps}")
        return problems

    check("robot_type, tasks and fps as the source's", same_metadata)
    check("merge_datasets(source, export)", merged)
    check("split_dataset(export) keeps statistics", split)
    check("delete_episodes(export, [0]) keeps statistics", deleted)

    def trained() -> list[str]:
        import subprocess

        command = [
            str(Path(sys.executable).with_name("lerobot-train")),
            "--dataset.repo_id=local/train", f"--dataset.root={args.work / 'split' / 'train'}",
            "--dataset.video_backend=pyav", "--policy.type=act", "--policy.device=cpu",
            "--policy.pretrained_backbone_weights=null", "--policy.push_to_hub=false",
            "--steps=2", "--batch_size=2", "--num_workers=0", "--save_checkpoint=false",
            "--wandb.enable=false", f"--output_dir={args.work / 'train'}",
        ]  # fmt: skip
        done = subprocess.run(command, capture_output=True, text=True, timeout=1800)
        ended = "End of training" in done.stdout + done.stderr
        return [] if done.returncode == 0 and ended else [done.stderr[-1500:]]

    if args.train:
        check("lerobot-train on the split's train part", trained)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
