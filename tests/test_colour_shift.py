"""The random colour shift of non-task pixels (beyond the paper): maps, masks, sharing, errors."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from mmil.errors import ConfigError, TransformInputError
from mmil.transforms import MaskedColourShift, apply_colour_matrices, colour_matrices

HEAD, HAND = ("observation", "head", "rgb"), ("observation", "in_hand", "rgb")
HEAD_MASK, HAND_MASK = ("observation", "head", "mask"), ("observation", "in_hand", "mask")


def _batch(lead=(4,), size=(6, 8), seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    image = torch.randint(20, 236, (*lead, 3, *size), dtype=torch.uint8, generator=g)
    mask = torch.zeros(*lead, 1, *size, dtype=torch.bool)
    mask[..., :, :2, :] = True  # the top two rows are task pixels
    return TensorDict(
        {HEAD: image, HAND: image.clone(), HEAD_MASK: mask, HAND_MASK: mask.clone()},
        batch_size=lead,
    )


def test_maps_rotate_hue_about_the_grey_axis_and_scale_chroma_and_brightness():
    g = torch.Generator().manual_seed(0)
    grey = torch.full((3,), 0.4)
    pure = colour_matrices(16, g, saturation=(1.0, 1.0), brightness=(1.0, 1.0))
    assert torch.allclose(pure @ grey, grey.expand(16, 3), atol=1e-6)
    # A pure rotation keeps a colour's distance from the grey axis (its chroma).
    red = torch.tensor([0.9, 0.1, 0.1])
    chroma = (red - red.mean()).norm()
    rotated = pure @ red
    assert torch.allclose((rotated - rotated.mean(1, keepdim=True)).norm(dim=1), chroma.expand(16))
    assert not torch.allclose(rotated, red.expand(16, 3), atol=1e-3)  # but changes the hue
    doubled = colour_matrices(1, g, hue=0.0, saturation=(2.0, 2.0), brightness=(0.5, 0.5))[0]
    expected = 0.5 * (red.mean() + 2 * (red - red.mean()))
    assert torch.allclose(doubled @ red, expected, atol=1e-6)
    assert torch.allclose(
        colour_matrices(3, g, hue=0.0, saturation=(1.0, 1.0), brightness=(1.0, 1.0)),
        torch.eye(3).expand(3, 3, 3),
        atol=1e-6,
    )


def test_apply_keeps_masked_pixels_and_clamps_the_rest():
    images = torch.full((2, 3, 2, 2), 200, dtype=torch.uint8)
    masks = torch.zeros(2, 1, 2, 2, dtype=torch.bool)
    masks[0, 0, 0, 0] = True
    out = apply_colour_matrices(images, masks, 2 * torch.eye(3).expand(2, 3, 3))
    assert out[0, :, 0, 0].tolist() == [200, 200, 200]
    assert int(out[~masks.expand_as(out)].min()) == 255


def test_transform_shifts_only_non_task_pixels_and_shares_a_map_across_cameras():
    td = _batch()
    orig = td.get(HEAD).clone()
    out = MaskedColourShift(in_keys=[HEAD, HAND], seed=0)(td)
    head, hand = out.get(HEAD), out.get(HAND)
    assert torch.equal(head[..., :2, :], orig[..., :2, :])
    assert (head[..., 2:, :] != orig[..., 2:, :]).float().mean() > 0.5
    assert torch.equal(head, hand)  # the same input in both cameras gets the same map


@pytest.mark.parametrize("sample_dims", [1, None])
def test_frames_of_a_window_share_their_map_only_with_sample_dims(sample_dims):
    td = _batch(lead=(5,))
    windows = torch.stack([td, td.clone()], dim=1)  # [5, 2]: both frames the same image
    out = MaskedColourShift(in_keys=[HEAD, HAND], seed=1, sample_dims=sample_dims)(windows)
    image = out.get(HEAD)
    assert torch.equal(image[:, 0], image[:, 1]) == (sample_dims == 1)
    assert not torch.equal(image[0, 0], image[1, 0])  # samples draw their own maps


def test_probability_zero_and_kept_pixels_leave_images_as_recorded():
    td = _batch()
    orig = td.get(HEAD).clone()
    assert torch.equal(MaskedColourShift(in_keys=[HEAD], p=0.0, seed=0)(td).get(HEAD), orig)
    td = _batch()
    td.set(("observation", "head", "robot"), torch.ones_like(td.get(HEAD_MASK)))
    keep = [("observation", "head", "robot")]
    assert torch.equal(
        MaskedColourShift(in_keys=[HEAD], keep_keys=keep, seed=0)(td).get(HEAD), orig
    )


def test_a_seed_gives_the_same_shift():
    first = MaskedColourShift(in_keys=[HEAD], seed=3)(_batch()).get(HEAD)
    again = MaskedColourShift(in_keys=[HEAD], seed=3)(_batch()).get(HEAD)
    other = MaskedColourShift(in_keys=[HEAD], seed=4)(_batch()).get(HEAD)
    assert torch.equal(first, again) and not torch.equal(first, other)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"p": 1.5}, r"p=1.5 is out of range \[0, 1\]"),
        ({"hue": 4.0}, r"hue=4.0 is out of range \[0, pi\]"),
        ({"saturation": (2.0, 1.0)}, r"saturation=\(2.0, 1.0\) needs 0 < low <= high"),
        ({"brightness": (0.0, 1.0)}, r"brightness=\(0.0, 1.0\) needs 0 < low <= high"),
        ({"mask_keys": [HEAD_MASK, HAND_MASK]}, "one out key and one mask key"),
        ({"sample_dims": -1}, "sample_dims must be >= 0 or None"),
    ],
)
def test_bad_settings_are_refused_with_the_value(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        MaskedColourShift(in_keys=[HEAD], **kwargs)


def test_bad_inputs_name_the_key():
    td = _batch().to_dict()
    td = TensorDict(td, batch_size=[])  # no shared batch: the cameras may disagree
    td.set(HAND, td.get(HAND)[:2])
    td.set(HAND_MASK, td.get(HAND_MASK)[:2])
    with pytest.raises(TransformInputError, match="shares its colour map"):
        MaskedColourShift(in_keys=[HEAD, HAND], seed=0)(td)
    with pytest.raises(TransformInputError, match="mask key .* is missing"):
        MaskedColourShift(in_keys=[HEAD], seed=0)(_batch().exclude(HEAD_MASK))
    with pytest.raises(TransformInputError, match="fewer than sample_dims=2"):
        MaskedColourShift(in_keys=[HEAD], sample_dims=2, seed=0)(_batch())


def test_full_hue_range_is_the_default():
    assert MaskedColourShift(in_keys=[HEAD]).hue == pytest.approx(math.pi)
