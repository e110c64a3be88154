"""Sample-time augmentation of training batches: which pixels fractal PixMix may touch."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torchrl.envs import Compose

from mmil import keys
from mmil.config.train_config import TrainConfig
from mmil.data import load_demos
from mmil.trainers.augmentation import prepare_augmentation
from mmil.transforms.masks.mask_cache import compute_masks, load_masks

SIZE = (28, 36)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos") / "pick"
    from mmil.data.collection import collect

    collect("pick_bottle_from_shelf", episodes=1, out=out, image_size=SIZE, progress=False)
    return out


def _frames(directory: Path):
    """Every recorded step with images, robot masks and the cached task masks, as one batch."""
    steps = load_demos(directory).buffer.storage.get(slice(None)).clone()
    masks = load_masks(compute_masks(directory, cameras=keys.CAMERAS, progress=False))
    return steps.update(masks[: steps.shape[0]].to_tensordict())


@pytest.mark.parametrize("keep_robot", [True, False])
def test_online_pixmix_keeps_task_pixels_and_the_robot_only_when_asked(demos, keep_robot):
    # Crop = image size: the crop is the identity, so pixels can be compared in place.
    cfg = TrainConfig.preset(
        "smoke", aug="fractal", crop_size=SIZE, aug_keep_robot=keep_robot, progress=False
    )
    _, extra_keys, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    robot_keys = [keys.robot_mask_key(cam) for cam in cfg.views]
    assert all((key in extra_keys) == keep_robot for key in robot_keys)
    frames = _frames(demos)
    out = Compose(*transforms)(frames.clone())
    robot_changed = 0.0
    for cam in cfg.views:
        image, orig = out.get(keys.rgb_key(cam)), frames.get(keys.rgb_key(cam))
        task = frames.get(keys.mask_key(cam)).expand_as(orig)
        robot = frames.get(keys.robot_mask_key(cam)).expand_as(orig) & ~task
        assert robot.any(), "the demos should show the robot in every camera"
        assert torch.equal(image[task], orig[task])
        robot_changed += (image[robot] != orig[robot]).float().mean().item()
        background = ~task & ~robot
        assert (image[background] != orig[background]).float().mean() > 0.3
    if keep_robot:
        assert robot_changed == 0.0
    else:
        assert robot_changed > 0.3


def test_offline_copies_keep_the_robot_pixels(demos):
    cfg = TrainConfig.preset(
        "smoke",
        aug="fractal",
        crop_size=SIZE,
        aug_mode="offline",
        aug_keep_robot=True,
        progress=False,
    )
    sources, copy_keys, _ = prepare_augmentation(load_demos(demos), cfg, build=True)
    (copies,) = sources
    frames = _frames(demos)
    for cam, copy_key in zip(cfg.views, copy_keys):
        orig = frames.get(keys.rgb_key(cam))
        kept = frames.get(keys.mask_key(cam)) | frames.get(keys.robot_mask_key(cam))
        copy = copies.get(copy_key)[:, 0]  # the first of the K copies: [N, 3, H, W]
        assert torch.equal(copy[kept.expand_as(copy)], orig[kept.expand_as(orig)])
        assert not torch.equal(copy, orig)


def test_aug_p_out_of_range_is_rejected():
    from mmil.errors import ConfigError

    with pytest.raises(ConfigError, match="aug_p must lie in"):
        TrainConfig.preset("smoke", aug_p=1.5)


@pytest.mark.parametrize("same_window", [True, False])
def test_online_pixmix_gives_the_frames_of_a_window_one_plan_when_asked(demos, same_window):
    cfg = TrainConfig.preset(
        "smoke", aug="fractal", crop_size=SIZE, aug_same_window=same_window, progress=False
    )
    _, _, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    frames = _frames(demos)[:6]
    windows = torch.stack([frames, frames], dim=1)  # [6, To=2]: both frames show the same step
    out = Compose(*transforms)(windows)
    for cam in cfg.views:
        image = out.get(keys.rgb_key(cam))
        assert torch.equal(image[:, 0], image[:, 1]) == same_window


def test_colour_shift_follows_pixmix_on_the_same_masks_when_asked(demos):
    from mmil.transforms import FractalPixMix, MaskedColourShift

    cfg = TrainConfig.preset(
        "smoke", aug="fractal", crop_size=SIZE, aug_colour_p=1.0, progress=False
    )
    _, _, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    assert [type(t) for t in transforms[1:]] == [FractalPixMix, MaskedColourShift]
    assert transforms[2].mask_keys == transforms[1].mask_keys and transforms[2].sample_dims == 1
    frames = _frames(demos)
    out = Compose(*transforms)(frames.clone())
    for cam in cfg.views:
        image, orig = out.get(keys.rgb_key(cam)), frames.get(keys.rgb_key(cam))
        task = frames.get(keys.mask_key(cam)).expand_as(orig)
        assert torch.equal(image[task], orig[task])
    off = TrainConfig.preset("smoke", aug="fractal", crop_size=SIZE, progress=False)
    _, _, plain = prepare_augmentation(load_demos(demos), off, build=True)
    assert not any(isinstance(t, MaskedColourShift) for t in plain)


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"aug_colour_p": -0.1}, r"aug_colour_p must lie in \[0, 1\], got -0.1"),
        ({"aug_colour_p": 0.5, "aug": "none"}, "aug_colour_p=0.5 needs aug fractal"),
        ({"aug_colour_p": 0.5, "aug_mode": "offline", "aug": "fractal"}, "aug mode 'offline'"),
        ({"aug_colour_p": 0.5}, "needs aug fractal in the online mode"),  # the default is mask
    ],
)
def test_colour_shift_settings_that_cannot_run_are_refused(fields, match):
    from mmil.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        TrainConfig.preset("smoke", **fields)


def test_colour_shift_off_leaves_the_run_identity_unchanged():
    from mmil.config.identity import run_identity

    base = TrainConfig.preset("cpu", aug="fractal")
    assert run_identity(TrainConfig.preset("cpu", aug="fractal", aug_colour_p=0.0)) == run_identity(
        base
    )
    assert run_identity(TrainConfig.preset("cpu", aug="fractal", aug_colour_p=0.5)) != run_identity(
        base
    )


def test_mask_training_blacks_out_the_background_and_keeps_task_and_robot_pixels(demos):
    cfg = TrainConfig.preset("smoke", crop_size=SIZE, aug="mask", progress=False)
    _, extra_keys, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    assert all(keys.robot_mask_key(cam) in extra_keys for cam in cfg.views)
    frames = _frames(demos)
    out = Compose(*transforms)(frames.clone())
    for cam in cfg.views:
        image, orig = out.get(keys.rgb_key(cam)), frames.get(keys.rgb_key(cam))
        kept = (frames.get(keys.mask_key(cam)) | frames.get(keys.robot_mask_key(cam))).expand_as(
            orig
        )
        assert torch.equal(image[kept], orig[kept])
        assert (~kept).any() and int(image[~kept].max()) == 0


def test_object_surface_pixmix_rewrites_task_pixels_only_before_the_background_fill(demos):
    from mmil.transforms import FractalPixMix, MaskedFill

    cfg = TrainConfig.preset("smoke", crop_size=SIZE, aug="mask", aug_object_p=1.0, progress=False)
    _, _, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    assert [type(t) for t in transforms[1:]] == [FractalPixMix, MaskedFill]
    assert transforms[1].region == "task" and transforms[1].p == 1.0
    frames = _frames(demos)
    out = Compose(*transforms)(frames.clone())
    changed = 0
    for cam in cfg.views:
        image, orig = out.get(keys.rgb_key(cam)), frames.get(keys.rgb_key(cam))
        task = frames.get(keys.mask_key(cam)).expand_as(orig)
        robot = frames.get(keys.robot_mask_key(cam)).expand_as(orig)
        assert torch.equal(image[robot], orig[robot])  # the robot as recorded
        assert int(image[~(task | robot)].max()) == 0  # the background still black
        changed += int((image[task & ~robot] != orig[task & ~robot]).sum())
    assert changed > 0


def test_object_surface_pixmix_gives_the_frames_of_a_window_one_plan(demos):
    cfg = TrainConfig.preset("smoke", crop_size=SIZE, aug="mask", aug_object_p=1.0, progress=False)
    _, _, transforms = prepare_augmentation(load_demos(demos), cfg, build=True)
    frames = _frames(demos)[:6]
    out = Compose(*transforms)(torch.stack([frames, frames], dim=1))
    for cam in cfg.views:
        image = out.get(keys.rgb_key(cam))
        assert torch.equal(image[:, 0], image[:, 1])


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"aug_object_p": 1.5}, r"aug_object_p must lie in \[0, 1\], got 1.5"),
        ({"aug_object_p": 0.5, "aug": "fractal"}, "aug_object_p=0.5 needs aug mask"),
        ({"aug_object_p": 0.5, "aug": "none"}, "got aug 'none'"),
    ],
)
def test_object_surface_settings_that_cannot_run_are_refused(fields, match):
    from mmil.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        TrainConfig.preset("smoke", **fields)


def test_object_surface_off_leaves_the_run_identity_unchanged():
    from mmil.config.identity import run_identity

    base = TrainConfig.preset("cpu")
    assert run_identity(TrainConfig.preset("cpu", aug_object_p=0.0)) == run_identity(base)
    assert run_identity(TrainConfig.preset("cpu", aug_object_p=0.5)) != run_identity(base)
