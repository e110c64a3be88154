"""RandomCrop (shared offset across time and image/mask keys) and torchrl's CenterCrop on our keys."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from mmil.errors import ConfigError, TransformInputError
from mmil.keys import mask_key, rgb_key
from mmil.transforms import RandomCrop, make_center_crop

H, W, CH, CW = 10, 14, 7, 9
RGB, MASK = rgb_key("head"), mask_key("head")


def coordinate_batch(batch: tuple[int, ...], t: int = 2) -> TensorDict:
    """Images whose pixel values encode (row, col), so a crop's offset can be read back."""
    rows = torch.arange(H).view(H, 1).expand(H, W)
    cols = torch.arange(W).view(1, W).expand(H, W)
    image = torch.stack([rows, cols, rows * 0], 0).to(torch.uint8)
    image = image.expand(*batch, t, 3, H, W).clone()
    mask = (rows > cols).view(1, H, W).expand(*batch, t, 1, H, W).clone()
    return TensorDict({RGB: image, MASK: mask, "untouched": torch.ones(batch)}, batch)


@pytest.mark.parametrize("batch", [(5,), (2, 3)])
def test_offset_is_shared_across_time_and_between_image_and_mask(batch):
    td = coordinate_batch(batch)
    out = RandomCrop(CH, CW, in_keys=[RGB, MASK], sample_dims=len(batch), seed=0)(td)
    image, mask = out[RGB], out[MASK]
    assert image.shape == (*batch, 2, 3, CH, CW) and mask.shape == (*batch, 2, 1, CH, CW)
    top, left = image[..., 0, 0, 0].long(), image[..., 1, 0, 0].long()
    assert torch.equal(top[..., 0], top[..., 1]) and torch.equal(left[..., 0], left[..., 1])
    rows = top[..., None, None] + torch.arange(CH).view(CH, 1)
    cols = left[..., None, None] + torch.arange(CW).view(1, CW)
    assert torch.equal(mask[..., 0, :, :], rows > cols)
    assert torch.equal(out["untouched"], torch.ones(batch))


def test_offsets_vary_between_samples_and_repeat_under_seed():
    a = RandomCrop(CH, CW, in_keys=[RGB], seed=1)(coordinate_batch((32,)))[RGB]
    b = RandomCrop(CH, CW, in_keys=[RGB], seed=1)(coordinate_batch((32,)))[RGB]
    assert torch.equal(a, b)
    assert a[:, 0, 0, 0, 0].unique().numel() > 1 and a[:, 0, 1, 0, 0].unique().numel() > 1


def test_inside_compose_and_replay_buffer():
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(8),
        transform=Compose(RandomCrop(CH, CW, in_keys=[RGB, MASK], seed=0)),
        batch_size=4,
    )
    rb.extend(coordinate_batch((8,)))
    sample = rb.sample()
    assert sample[RGB].shape == (4, 2, 3, CH, CW)
    assert rb.storage[:][RGB].shape == (8, 2, 3, H, W)


def test_center_crop_is_height_by_width_centred_on_windows_and_masks():
    out = make_center_crop(CH, CW, in_keys=[RGB, MASK])(coordinate_batch((3,)))
    assert out[RGB].shape == (3, 2, 3, CH, CW) and out[MASK].shape == (3, 2, 1, CH, CW)
    assert out[MASK].dtype == torch.bool
    assert int(out[RGB][0, 0, 0, 0, 0]) == round((H - CH) / 2)
    assert int(out[RGB][0, 0, 1, 0, 0]) == round((W - CW) / 2)


class ImageEnv(EnvBase):
    def __init__(self):
        super().__init__(batch_size=[])
        self.observation_spec = Composite(
            {
                RGB: Bounded(0, 255, (3, H, W), dtype=torch.uint8),
                MASK: Bounded(0, 1, (1, H, W), dtype=torch.bool),
            }  # fmt: skip
        )
        self.action_spec = Bounded(-1, 1, (1,))
        self.reward_spec = Unbounded((1,))

    def _obs(self):
        td = coordinate_batch((), t=1)
        return TensorDict({RGB: td[RGB][0], MASK: td[MASK][0]}, [])

    def _reset(self, tensordict=None):
        return self._obs().update({"done": torch.zeros(1, dtype=torch.bool),
                                   "terminated": torch.zeros(1, dtype=torch.bool)})  # fmt: skip

    def _step(self, tensordict):
        return self._obs().update({"reward": torch.zeros(1), "done": torch.zeros(1, dtype=torch.bool),
                                   "terminated": torch.zeros(1, dtype=torch.bool)})  # fmt: skip

    def _set_seed(self, seed):
        return None


def test_env_spec_shrinks_and_check_env_specs_passes():
    env = TransformedEnv(ImageEnv(), RandomCrop(CH, CW, in_keys=[RGB, MASK], sample_dims=0, seed=0))
    assert env.observation_spec[RGB].shape == (3, CH, CW)
    check_env_specs(env)


def test_raises_if_crop_larger_than_image():
    with pytest.raises(TransformInputError, match=r"H >= 20"):
        RandomCrop(20, CW, in_keys=[RGB])(coordinate_batch((2,)))


def test_raises_if_key_missing_or_size_invalid():
    with pytest.raises(TransformInputError, match="missing"):
        RandomCrop(CH, CW, in_keys=[("observation", "nope", "rgb")])(coordinate_batch((2,)))
    with pytest.raises(ConfigError):
        RandomCrop(0, CW, in_keys=[RGB])
