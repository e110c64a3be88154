"""Write/load speed and disk size of a demonstration directory (mmil.data), synthetic episodes.

Baseline, measured in the same run: the same episodes in a ``LazyMemmapStorage`` preallocated with
the same capacity in a temporary scratch folder and then ``dumps()``-ed into the dataset folder,
the pattern docs/CALIBRATION.md measured copying the whole preallocated capacity.

Usage::

    python benchmarks/demo_io.py --episodes 50 --length 60 --image-size 96 128
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from mmil import keys
from mmil.data import DemoMeta, DemoWriter, load_demos


def synthetic_episode(length: int, height: int, width: int, proprio: int = 12) -> TensorDict:
    """Random images and masks with the layout of an env rollout (incl. next images)."""
    td = TensorDict({}, [length])
    for cam in keys.CAMERAS:
        td[keys.rgb_key(cam)] = torch.randint(0, 256, (length, 3, height, width), dtype=torch.uint8)
        td[keys.gt_mask_key(cam)] = torch.rand(length, 1, height, width) > 0.8
        td[keys.robot_mask_key(cam)] = torch.rand(length, 1, height, width) > 0.8
        td[(keys.NEXT, *keys.rgb_key(cam))] = td[keys.rgb_key(cam)]
    td[keys.PROPRIO] = torch.randn(length, proprio)
    td[keys.ACTION] = torch.randn(length, 7)
    td[(keys.NEXT, "reward")] = torch.zeros(length, 1)
    for flag in ("done", "terminated", "truncated", keys.SUCCESS):
        td[(keys.NEXT, flag)] = torch.zeros(length, 1, dtype=torch.bool)
    return td


def du_mb(path: Path) -> float:
    """Allocated size on disk (MB), which counts sparse preallocated files correctly."""
    out = subprocess.run(["du", "-sk", str(path)], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[0]) / 1024


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--length", type=int, default=60, help="steps per episode")
    p.add_argument("--max-steps", type=int, default=200, help="capacity hint per episode")
    p.add_argument("--image-size", type=int, nargs=2, default=[96, 128], metavar=("H", "W"))
    args = p.parse_args()
    torch.set_num_threads(1)
    height, width = args.image_size
    episodes = [synthetic_episode(args.length, height, width) for _ in range(args.episodes)]
    capacity = args.episodes * args.max_steps
    root = Path(tempfile.mkdtemp(prefix="mmil_demo_io_"))
    try:
        out = root / "demos"
        meta = DemoMeta("pick_bottle_from_shelf", "id", (height, width), 10.0, seed=0)
        t0 = time.perf_counter()
        writer = DemoWriter(out, meta, capacity=capacity)
        for i, ep in enumerate(episodes):
            writer.add_episode(ep, seed=i)
        t1 = time.perf_counter()
        writer.close()
        t2 = time.perf_counter()
        demos = load_demos(out)
        t3 = time.perf_counter()
        for _ in range(20):
            demos.buffer.sample(64)
        t4 = time.perf_counter()
        size = du_mb(out)

        base_dir = root / "baseline"
        t5 = time.perf_counter()
        storage = LazyMemmapStorage(capacity, scratch_dir=root / "scratch")
        cursor = 0
        for ep in episodes:
            steps = ep.exclude(keys.NEXT)
            storage.set(range(cursor, cursor + args.length), steps)
            cursor += args.length
        t6 = time.perf_counter()
        storage.dumps(base_dir)
        t7 = time.perf_counter()
        base_size = du_mb(base_dir)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    steps = args.episodes * args.length
    write_s, close_s = t1 - t0, t2 - t1
    print(f"{args.episodes} episodes x {args.length} steps ({steps} steps) at {height}x{width}")
    print(
        f"mmil DemoWriter: add_episode {1e3 * write_s / args.episodes:.1f} ms/episode "
        f"(incl. atomic meta.json), close/compact {close_s:.2f} s, total {write_s + close_s:.2f} s"
    )
    print(
        f"  load_demos {1e3 * (t3 - t2):.1f} ms, sample(64) {1e3 * (t4 - t3) / 20:.1f} ms, "
        f"on disk {size:.0f} MB ({1e3 * size / steps:.1f} kB/step)"
    )
    print(
        f"baseline (temp scratch + dumps elsewhere): fill {t6 - t5:.2f} s, dumps {t7 - t6:.2f} s, "
        f"on disk {base_size:.0f} MB"
    )
    print(f"ratio: baseline save time / mmil save time = {(t7 - t5) / (write_s + close_s):.2f}x, "
          f"disk {base_size / size:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
