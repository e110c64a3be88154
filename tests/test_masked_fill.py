"""MaskedFill: the background masking of training batches and rollouts (beyond the paper)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose

from mmil.errors import ConfigError, TransformInputError
from mmil.keys import mask_key, rgb_key, robot_mask_key
from mmil.transforms import MaskedFill

HEAD, HAND = rgb_key("head"), rgb_key("in_hand")


def _batch(lead=(4,), size=(6, 8), seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(batch_size=lead)
    for cam in ("head", "in_hand"):
        td[rgb_key(cam)] = torch.randint(1, 255, (*lead, 3, *size), dtype=torch.uint8, generator=g)
        task = torch.zeros(*lead, 1, *size, dtype=torch.bool)
        task[..., :2, :] = True  # top two rows: the task object
        robot = torch.zeros_like(task)
        robot[..., -1, :] = True  # bottom row: the robot
        td[mask_key(cam)], td[robot_mask_key(cam)] = task, robot
    td["action"] = torch.randn(*lead, 7, generator=g)
    return td


@pytest.mark.parametrize("lead", [(), (3,), (2, 2)])
def test_fills_every_pixel_outside_task_and_robot_masks_and_keeps_the_rest_bit_exact(lead):
    td = _batch(lead)
    before = td.clone()
    fill = MaskedFill(
        in_keys=[HEAD, HAND],
        keep_keys=[robot_mask_key("head"), robot_mask_key("in_hand")],
        fill=(10, 20, 30),
    )
    out = fill(td)
    for cam, key in (("head", HEAD), ("in_hand", HAND)):
        kept = (before[mask_key(cam)] | before[robot_mask_key(cam)]).expand_as(before[key])
        assert torch.equal(out[key][kept], before[key][kept])
        background = out[key].movedim(-3, -1)[~kept[..., 0, :, :]]
        assert background.shape[-1] == 3 and (background == torch.tensor([10, 20, 30])).all()
    assert torch.equal(out["action"], before["action"])  # a key it does not name stays untouched


def test_without_keep_keys_the_robot_pixels_are_filled_too():
    td = _batch()
    out = MaskedFill(in_keys=[HEAD])(td.clone())
    assert int(out[HEAD][..., -1, :].max()) == 0  # the robot row is black
    assert torch.equal(out[HAND], td[HAND])  # the other camera is not named


def test_writes_to_out_keys_and_leaves_the_input():
    td = _batch()
    out_key = ("observation", "head", "rgb_masked")
    out = MaskedFill(in_keys=[HEAD], out_keys=[out_key], mask_keys=[mask_key("head")])(td.clone())
    assert torch.equal(out[HEAD], td[HEAD])
    assert int(out[out_key][..., 3, :].max()) == 0


def test_inside_compose_and_a_replay_buffer():
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(16),
        batch_size=4,
        transform=Compose(MaskedFill(in_keys=[HEAD, HAND])),
    )
    rb.extend(_batch((8,)))
    sample = rb.sample()
    assert int(sample[HEAD][..., 2:, :].max()) == 0
    assert int(sample[HEAD][..., :2, :].min()) >= 1


@pytest.mark.parametrize("fill", [(0, 0), (0, 0, 256), (0.5, 0, 0), (-1, 0, 0), (True, 0, 0)])
def test_refuses_a_fill_that_is_not_an_rgb_colour(fill):
    with pytest.raises(ConfigError, match="fill="):
        MaskedFill(in_keys=[HEAD], fill=fill)


def test_raises_if_mask_is_missing_or_does_not_fit_the_image():
    td = _batch()
    with pytest.raises(TransformInputError, match="mask"):
        MaskedFill(in_keys=[HEAD], mask_keys=[("observation", "head", "nope")])(td.clone())
    td[mask_key("head")] = torch.zeros(4, 1, 5, 8, dtype=torch.bool)
    with pytest.raises(TransformInputError, match="expected bool"):
        MaskedFill(in_keys=[HEAD])(td)


def test_on_an_env_masks_reset_and_step_and_keeps_the_specs():
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from mmil.envs import make_env

    cams = ("head", "in_hand")
    env = TransformedEnv(
        make_env("pick_bottle_from_shelf", "id", image_size=(28, 36), seed=0),
        MaskedFill(
            in_keys=[rgb_key(c) for c in cams],
            mask_keys=[("observation", c, "gt_mask") for c in cams],
            keep_keys=[robot_mask_key(c) for c in cams],
        ),
    )
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(3)
        for c in cams:
            for step in (td, td["next"]):  # the reset's and the steps' observations
                kept = step["observation", c, "gt_mask"] | step[robot_mask_key(c)]
                background = ~kept.expand_as(step[rgb_key(c)])
                assert background.any()
                assert int(step[rgb_key(c)][background].max()) == 0
    finally:
        env.close()
