"""Synthetic episodes for the mask tests: a blue blob sliding over a textured background while a
grey "arm" (the robot mask) sweeps across and fully hides it for a few steps."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from mmil.keys import gt_mask_key, rgb_key, robot_mask_key

BLUE = (25, 90, 210)
ARM = (200, 200, 200)


def blob_episode(
    steps: int = 24,
    height: int = 48,
    width: int = 64,
    occlude: tuple[int, int] = (8, 13),
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """``rgb`` [T, H, W, 3] uint8, ``gt`` and ``robot`` [T, H, W] bool."""
    rng = np.random.default_rng(seed)
    background = rng.integers(90, 150, (height, width, 1), dtype=np.uint8).repeat(3, -1)
    background[..., 0] = background[..., 0] // 2 + 60  # brownish, like the shelf
    ys, xs = np.mgrid[0:height, 0:width]
    rgb, gt, robot = [], [], []
    for t in range(steps):
        cx, cy = 14 + t, height // 2
        obj = ((xs - cx) / 6.0) ** 2 + ((ys - cy) / 9.0) ** 2 <= 1.0
        arm = np.zeros_like(obj)
        if occlude[0] <= t < occlude[1]:
            arm[:, max(cx - 9, 0) : cx + 9] = True  # wider than the blob: fully hidden
        img = background.copy()
        img[obj] = BLUE
        img[arm] = ARM
        rgb.append(img)
        gt.append(obj & ~arm)
        robot.append(arm)
    return {"rgb": np.stack(rgb), "gt": np.stack(gt), "robot": np.stack(robot)}


def blob_tensordict(cameras: tuple[str, ...] = ("head",), **kwargs) -> TensorDict:
    """The same episode for every camera as a tensordict of batch [T] in the mmil key layout."""
    ep = blob_episode(**kwargs)
    steps = ep["rgb"].shape[0]
    data = {}
    for cam in cameras:
        data[rgb_key(cam)] = torch.from_numpy(ep["rgb"]).permute(0, 3, 1, 2).contiguous()
        data[gt_mask_key(cam)] = torch.from_numpy(ep["gt"]).unsqueeze(1)
        data[robot_mask_key(cam)] = torch.from_numpy(ep["robot"]).unsqueeze(1)
    return TensorDict(data, [steps])


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    union = (pred | truth).sum()
    return float((pred & truth).sum() / union) if union else 1.0
