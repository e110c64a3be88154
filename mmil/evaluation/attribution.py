"""``python -m mmil.attribution``: GradCAM strips over one evaluation episode, per camera.

Usage::

    python -m mmil.attribution --checkpoint RUN_DIR --variant id --trial 3 [--out strip.png]
        [--every 8] [--max-columns 12] [--seed S]
    python -m mmil.attribution --checkpoint AM_RUN AUG_RUN AM_AUG_RUN --labels AM Aug "AM + Aug"
        --variant ood_shelf --trial 3 --out compare.png

Replays trial ``--trial`` of ``--variant`` as ``python -m mmil.eval --seed S`` ran it: from the same
initial state and with the same sampling noise (``--noise episode``, the evaluation's default), so
the motion is the evaluated one up to floating-point differences between batch sizes. Evaluations
with ``--noise shared`` (and the results written before that flag) drew other noise: their replay
starts from the same state but may move differently. At every ``--every``-th step (default: each replanning, Ta steps) computes the GradCAM map of
the predicted action for each camera. The PNG has one row per camera, time left to right, each
tile the camera image with the map blended over it. Given several checkpoints (the paper's
attribution figure: AM, Aug and AM + Aug), each replays the same trial from the same initial
state and their strips are stacked, one block per policy, columns at the same time steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp
from tqdm import tqdm

from mmil.config import layout
from mmil.core.atomic import atomic_write_png, ensure_writable_file
from mmil.core.devices import resolve_device
from mmil.core.locks import output_lock
from mmil.errors import ConfigError
from mmil.evaluation.gradcam import gradcam
from mmil.evaluation.input_masks import run_masking
from mmil.evaluation.loading import load_for_evaluation
from mmil.evaluation.rollout import worker_env
from mmil.evaluation.scoring import resolve_variants
from mmil.evaluation.trial_seeds import trial_seed
from mmil.evaluation.video import overlay_attention
from mmil.keys import CAMERAS, observation_keys, rgb_key


def attribution_strip(
    checkpoint: str | Path | Sequence[str | Path],
    variant: str,
    trial: int,
    out: str | Path | None = None,
    *,
    seed: int = 0,
    every: int | None = None,
    max_columns: int = 12,
    max_steps: int | None = None,
    scale: int = 3,
    device: str = "cpu",
    labels: Sequence[str] | None = None,
) -> Path:
    """Roll trial ``trial`` of ``variant`` out and save its GradCAM strip; returns the PNG path.

    Args:
        checkpoint: a run directory or policy file, or several to compare (stacked strips,
            default ``out`` inside the first one's run).
        labels: one title per checkpoint (default: each one's method).

    Raises:
        CheckpointError: bad checkpoint. UnknownVariantError: bad variant.
        ConfigError: negative trial, non-positive ``every`` / ``max_columns``, checkpoints of
            different tasks, or a labels count that differs from the checkpoints'.
    """
    checkpoints = [checkpoint] if isinstance(checkpoint, (str, Path)) else list(checkpoint)
    if not checkpoints:
        raise ConfigError("attribution needs at least one checkpoint")
    if labels is not None and len(labels) != len(checkpoints):
        raise ConfigError(
            f"got {len(labels)} labels for {len(checkpoints)} checkpoints; give one per checkpoint"
        )
    device = str(resolve_device(device))
    loaded = [load_for_evaluation(c, device) for c in checkpoints]
    tasks = sorted({ck.task for ck in loaded})
    if len(tasks) > 1:
        raise ConfigError(
            f"checkpoints of different tasks cannot share a trial: {', '.join(tasks)}"
        )
    resolve_variants(loaded[0].task, [variant])
    every = loaded[0].policy.config.n_action_steps if every is None else every
    if trial < 0 or every < 1 or max_columns < 1 or seed < 0:
        raise ConfigError(
            f"need trial >= 0, every >= 1, max_columns >= 1, seed >= 0; got {trial}, {every}, "
            f"{max_columns}, {seed}"
        )
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
    path = (
        Path(out)
        if out is not None
        else layout.eval_dir(loaded[0].run_dir) / f"gradcam_{variant}_trial{trial:02d}.png"
    )
    ensure_writable_file(path, "--out")
    with output_lock(path, "attribution --out"):
        blocks = [
            _strip(
                ck,
                variant,
                trial,
                seed,
                every,
                max_columns,
                max_steps,
                scale,
                labels[i] if labels is not None else ck.method,
            )
            for i, ck in enumerate(loaded)
        ]
        width = max(b.shape[1] for b in blocks)
        padded = [np.pad(b, ((0, 4), (0, width - b.shape[1]), (0, 0))) for b in blocks]
        atomic_write_png(path, np.concatenate(padded, axis=0)[:-4])
    return path


def _strip(
    loaded: Any,
    variant: str,
    trial: int,
    seed: int,
    every: int,
    max_columns: int,
    max_steps: int | None,
    scale: int,
    title: str,
) -> np.ndarray:
    """One policy's strip: a title bar, then one row of tiles per camera."""
    from mmil.envs import make_env
    from mmil.policies import ChunkedActor

    cfg = loaded.policy.config
    kwargs = {
        "task": loaded.task,
        "variant": variant,
        "image_size": loaded.image_size,
        "seed": seed,
    }
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
    # A run trained on masked backgrounds is replayed as it was evaluated: masked, tracked.
    masking = run_masking("auto", loaded)
    if masking is not None:
        kwargs["masks"] = True
    env = worker_env(
        make_env,
        kwargs,
        [trial_seed(seed, variant, trial)],
        f"attribution/{variant}",
        loaded.crop,
        CAMERAS,
        masking,
    )
    actor = ChunkedActor(loaded.policy, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    obs_keys = observation_keys(cfg.views)
    td = env.reset()
    history = [td.select(*obs_keys).clone()] * cfg.n_obs_steps
    columns: list[list[np.ndarray]] = []
    step, done = 0, False
    bar = tqdm(desc=f"attribution {variant}#{trial}", unit="step")
    while not done:
        if step % every == 0 and len(columns) < max_columns:
            window = TensorDict.maybe_dense_stack(history[-cfg.n_obs_steps :], dim=0).unsqueeze(0)
            maps = gradcam(loaded.policy, window.to(loaded.policy.device), generator)
            tiles = []
            for cam in cfg.views:
                rgb = td.get(rgb_key(cam)).permute(1, 2, 0).cpu().numpy()
                tile = overlay_attention(rgb, maps[cam].cpu().numpy())
                tile = cv2.resize(
                    tile,
                    (tile.shape[1] * scale, tile.shape[0] * scale),
                    interpolation=cv2.INTER_NEAREST,
                )
                cv2.putText(
                    tile,
                    f"{cam} t={step}",
                    (3, 12),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.4,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
                tiles.append(tile)
            columns.append(tiles)
        td = actor(td)
        td = env.step(td)
        done = bool(td.get(("next", "done")).any())
        success = bool(td.get(("next", "success"), torch.zeros(1)).any())
        td = step_mdp(td)
        history.append(td.select(*obs_keys).clone())
        step += 1
        bar.update()
    bar.close()
    rows = [np.concatenate([col[r] for col in columns], axis=1) for r in range(len(cfg.views))]
    strip = np.concatenate(rows, axis=0)
    label = (
        f"{title} {variant} trial {trial}: {'success' if success else 'failure'} after {step} steps"
    )
    bar_img = np.zeros((22, strip.shape[1], 3), np.uint8)
    cv2.putText(
        bar_img,
        label,
        (4, 16),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (40, 200, 40) if success else (220, 40, 40),
        1,
        cv2.LINE_AA,
    )
    env.close()
    return np.concatenate([bar_img, strip], axis=0)
