"""Load an mmil export with lerobot's own ``LeRobotDataset`` and compare values with the mmil dataset.

Run it with the Python of an environment that has lerobot (not mmil's, whose torch lerobot does
not accept), e.g. lerobot 0.4.4::

    python -m mmil.data export lerobot DIR --out ROOT          # in mmil's environment
    /work/lerobot-env/bin/python scripts/check_lerobot_export.py ROOT [--mmil DIR]

lerobot's default video decoder, torchcodec, needs the system's FFmpeg libraries (Debian:
``apt-get install ffmpeg``) and a torchcodec built for the installed torch: 0.8.1 for torch
2.9.1 (``pip install torchcodec==0.8.1``; the 0.10.0 that pip picks for lerobot 0.4.4 does not
load there). ``--backend pyav`` needs neither.

It prints the episodes, frames and features lerobot sees, then a few frames' values. With
``--mmil DIR`` it also reads the mmil dataset's memory-mapped files (numpy only, no mmil import)
and compares every frame's action and state exactly and a few frames' images within
video-codec tolerance; it exits 1 if
anything differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _mmil_steps(directory: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """meta.json and the steps of an mmil dataset, read from its tensordict memmap files."""
    meta = json.loads((directory / "meta.json").read_text())
    storage = directory / "storage"
    arrays = {}
    for path in storage.rglob("*.memmap"):
        rel = path.relative_to(storage).with_suffix("")
        info = json.loads((path.parent / "meta.json").read_text())[path.stem]
        data = np.memmap(path, dtype=info["dtype"].removeprefix("torch."), mode="r")
        arrays["/".join(rel.parts)] = data.reshape(info["shape"])
    return meta, arrays


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="the exported LeRobot dataset folder")
    parser.add_argument("--mmil", type=Path, help="the mmil dataset it was exported from")
    parser.add_argument(
        "--backend",
        choices=["pyav", "torchcodec"],
        help="lerobot's video decoder (default: its own choice)",
    )
    args = parser.parse_args()

    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("mmil/export", root=args.root, video_backend=args.backend)
    print(
        f"lerobot {lerobot.__version__}: {dataset.meta.info['codebase_version']} at {args.root}, "
        f"video backend {dataset.video_backend}"
    )
    print(f"episodes {dataset.num_episodes}, frames {dataset.num_frames}, fps {dataset.fps}")
    for key, ft in dataset.features.items():
        print(f"  {key}: {ft['dtype']} {list(ft['shape'])}")
    print(f"tasks: {list(dataset.meta.tasks.index)}; camera keys: {dataset.meta.camera_keys}")
    picks = sorted({0, len(dataset) // 2, len(dataset) - 1})
    items = {i: dataset[i] for i in picks}
    for i, item in items.items():
        shapes = {k: tuple(v.shape) for k, v in item.items() if k.startswith("observation.images")}
        print(
            f"frame {i}: episode {int(item['episode_index'])} frame {int(item['frame_index'])} "
            f"t={float(item['timestamp']):.3f} task={item['task']!r} images {shapes}"
        )
        print(f"  action {np.round(item['action'].numpy(), 4).tolist()}")
        print(f"  state  {np.round(item['observation.state'].numpy(), 4).tolist()}")
    # Windows across frames, as a policy's training reads them (video frames at other times).
    step = 1 / dataset.fps
    deltas = {key: [-step, 0.0] for key in dataset.meta.camera_keys}
    deltas["action"] = [k * step for k in range(4)]
    windows = LeRobotDataset(
        "mmil/export", root=args.root, video_backend=args.backend, delta_timestamps=deltas
    )
    item = windows[len(windows) // 2]
    print("window at the middle frame:",
          {k: tuple(item[k].shape) for k in deltas}, "pads", {k: item[f"{k}_is_pad"].tolist()
                                                            for k in deltas if k == "action"})  # fmt: skip
    if args.mmil is None:
        return 0
    _, arrays = _mmil_steps(args.mmil)
    failures = 0
    table = dataset.hf_dataset.with_format("numpy")  # every frame's non-video columns
    for name, key in (("action", "action"), ("observation.state", "observation/proprio")):
        theirs, mine = np.stack(table[name]), arrays[key][: len(dataset)]
        same = np.array_equal(theirs, mine)
        print(f"{name}: all {len(theirs)} frames {'equal' if same else 'DIFFER'} (exact)")
        failures += not same
    for i, item in items.items():
        for cam in dataset.meta.camera_keys:
            mine = arrays[f"observation/{cam.removeprefix('observation.images.')}/rgb"][i]
            theirs = np.round(item[cam].numpy() * 255)  # lerobot gives float [3, H, W] in [0, 1]
            if theirs.shape != mine.shape:
                # The export gave a camera its LeRobot source's size back: compare at the
                # dataset's size (area filter, as the import resized it).
                import cv2

                size = (mine.shape[2], mine.shape[1])
                theirs = cv2.resize(theirs.transpose(1, 2, 0), size, interpolation=cv2.INTER_AREA)
                theirs = theirs.transpose(2, 0, 1)
            diff = np.abs(theirs - mine.astype(np.float64)).mean()
            print(f"frame {i} {cam}: mean |lerobot - mmil| = {diff:.2f} levels of 255")
            failures += diff > 6
    print("all compared values agree" if not failures else f"{failures} mismatches")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
