"""Normalizer: min-max to [-1, 1], constant dims, images."""

import pytest
import torch

from mmil.errors import DatasetError, PolicyInputError
from mmil.policies import Normalizer


def test_round_trip_restores_actions_and_proprio():
    actions = torch.randn(50, 7) * torch.arange(1, 8)
    proprio = torch.randn(50, 5) + 3
    norm = Normalizer.fit(actions, proprio)
    torch.testing.assert_close(norm.unnormalize_action(norm.normalize_action(actions)), actions)
    torch.testing.assert_close(norm.unnormalize_proprio(norm.normalize_proprio(proprio)), proprio)


def test_fitted_range_maps_to_minus_one_one():
    actions = torch.rand(100, 7) * 4 - 1
    norm = Normalizer.fit(actions, torch.rand(100, 2))
    out = norm.normalize_action(actions)
    torch.testing.assert_close(out.amin(0), -torch.ones(7))
    torch.testing.assert_close(out.amax(0), torch.ones(7))


def test_constant_dimension_maps_to_zero_and_round_trips():
    actions = torch.rand(20, 7)
    actions[:, 6] = 1.0  # gripper never closes in these demos
    norm = Normalizer.fit(actions, torch.zeros(20, 3))
    out = norm.normalize_action(actions)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out[:, 6], torch.zeros(20))
    torch.testing.assert_close(norm.unnormalize_action(out), actions)
    torch.testing.assert_close(norm.normalize_proprio(torch.zeros(4, 3)), torch.zeros(4, 3))


def test_statistics_live_in_the_state_dict():
    norm = Normalizer.fit(torch.rand(10, 7), torch.rand(10, 4))
    fresh = Normalizer(7, 4)
    fresh.load_state_dict(norm.state_dict())
    x = torch.rand(3, 7)
    torch.testing.assert_close(fresh.normalize_action(x), norm.normalize_action(x))


def test_images_scale_uint8_to_minus_one_one_once():
    image = torch.tensor([0, 255, 51], dtype=torch.uint8).view(1, 3, 1, 1)
    out = Normalizer.normalize_image(image)
    torch.testing.assert_close(out.flatten(), torch.tensor([-1.0, 1.0, -0.6]))


def test_raises_on_float_images_so_they_are_not_scaled_twice():
    with pytest.raises(PolicyInputError, match="uint8"):
        Normalizer.normalize_image(torch.zeros(1, 3, 4, 4))


def test_fit_raises_on_empty_or_nan_data():
    with pytest.raises(DatasetError, match="non-empty"):
        Normalizer.fit(torch.zeros(0, 7), torch.zeros(0, 2))
    bad = torch.zeros(4, 7)
    bad[0, 0] = float("nan")
    with pytest.raises(DatasetError, match="NaN"):
        Normalizer.fit(bad, torch.zeros(4, 2))
