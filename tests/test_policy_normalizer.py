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


def test_constant_action_dimension_decodes_to_its_value_whatever_the_model_samples():
    actions = torch.rand(20, 7)
    actions[:, 3:6] = 0.0  # demos that never rotate the hand
    norm = Normalizer.fit(actions, torch.rand(20, 3))
    sampled = torch.empty(2, 7).uniform_(-1, 1)
    sampled[0, 3:6], sampled[1, 3:6] = 1.0, -1.0
    decoded = norm.unnormalize_action(sampled)
    assert decoded[:, 3:6].abs().max() <= 1e-4 / 2 + 1e-7
    assert decoded[:, :3].abs().max() > 0.01  # the varying dims still follow the model


def test_proprio_dimension_with_a_tiny_range_is_not_magnified():
    proprio = torch.rand(50, 2)
    proprio[:, 1] = 0.003 * torch.rand(50)  # a joint the demos barely moved (3 mrad)
    norm = Normalizer.fit(torch.rand(50, 7), proprio)
    centre = (proprio[:, 1].min() + proprio[:, 1].max()) / 2
    drifted = torch.tensor([[0.5, centre + 0.01]])  # 10 mrad beyond the demos' centre
    out = norm.normalize_proprio(drifted)
    assert out[0, 1] == pytest.approx(0.01 * 2 / 0.05, rel=1e-4)  # 0.4, not ~7
    assert norm.normalize_proprio(proprio)[:, 0].abs().max() <= 1.0 + 1e-6  # wide dims unchanged
    torch.testing.assert_close(norm.unnormalize_proprio(norm.normalize_proprio(proprio)), proprio)
    with pytest.raises(DatasetError, match="proprio_min_span"):
        Normalizer.fit(torch.rand(5, 7), proprio[:5], proprio_min_span=0)
