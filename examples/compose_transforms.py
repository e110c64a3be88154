"""Compose mmil's transforms in user code: on a demo replay buffer and on a live TorchRL env.

1. Demonstrations -> tracked task masks (cached beside the demos) -> a replay buffer whose
   sample-time transform crops and overwrites the non-task pixels with fractal PixMix, so every
   epoch sees new textures.
2. The same two transforms on a ``TransformedEnv``: ``MaskTracker`` tracks the task objects online
   from the t=0 detection and ``FractalPixMix`` shows what the policy would see in training.

Run it from the repository root (it collects two demonstrations into a temporary folder)::

    python examples/compose_transforms.py --out /tmp/compose.png
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv

from mmil.data import load_demos
from mmil.data.collection import collect
from mmil.envs import make_env
from mmil.keys import CAMERAS, mask_key, rgb_key
from mmil.transforms import FractalPixMix, MaskTracker, RandomCrop, compute_masks, load_masks

TASK = "pick_bottle_from_shelf"


def augmented_demo_buffer(directory: Path, seed: int) -> TensorDictReplayBuffer:
    """Demo steps + tracked masks in one buffer, cropped and fractal-PixMixed at sample time."""
    demos = load_demos(directory)
    masks = load_masks(compute_masks(directory, progress=False))
    steps = demos.buffer.storage.get(slice(0, len(demos))).to_tensordict()
    for cam in CAMERAS:
        steps.set(mask_key(cam), masks.get(mask_key(cam)).clone())
    image_and_mask_keys = [k for cam in CAMERAS for k in (rgb_key(cam), mask_key(cam))]
    transform = Compose(
        RandomCrop(88, 116, in_keys=image_and_mask_keys, sample_dims=1, seed=seed),
        FractalPixMix(in_keys=[rgb_key(cam) for cam in CAMERAS], seed=seed),
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(len(steps)), transform=transform, batch_size=4
    )
    buffer.extend(steps)
    return buffer


def preview_env(seed: int) -> TransformedEnv:
    """A live env whose observations carry tracked masks and their PixMix-augmented images."""
    env = make_env(TASK, "ood_distractor", seed=seed)
    return TransformedEnv(
        env,
        Compose(
            MaskTracker(task=TASK),
            FractalPixMix(
                in_keys=[rgb_key(cam) for cam in CAMERAS],
                out_keys=[(*rgb_key(cam)[:-1], "rgb_pixmix") for cam in CAMERAS],
                seed=seed,
            ),
        ),
    )


def _row(td: TensorDict, keys: list) -> np.ndarray:
    tiles = []
    for key in keys:
        image = td.get(key)
        if image.dtype == torch.bool:
            image = image.expand(3, *image.shape[-2:]).to(torch.uint8) * 255
        tiles.append(image.permute(1, 2, 0).numpy())
    return np.concatenate(tiles, axis=1)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("compose_transforms.png"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import cv2

    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp) / "demos"
        collect(TASK, "id", episodes=2, seed=args.seed, out=directory, progress=False)
        batch = augmented_demo_buffer(directory, args.seed).sample()
        print("replay-buffer sample:", batch.batch_size, batch.get(rgb_key("head")).shape)

    env = preview_env(args.seed)
    rollout = env.rollout(3, break_when_any_done=False)
    env.close()
    keys = [
        k
        for cam in CAMERAS
        for k in (rgb_key(cam), mask_key(cam), (*rgb_key(cam)[:-1], "rgb_pixmix"))
    ]
    grid = np.concatenate([_row(rollout[t], keys) for t in range(rollout.shape[0])], axis=0)
    cv2.imwrite(str(args.out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"env preview (image | mask | PixMix per camera, one row per step) -> {args.out}")
    return args.out


if __name__ == "__main__":
    main()
