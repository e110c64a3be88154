"""PolicyConfig: presets, validation messages, JSON round trip."""

import json

import pytest

from mmil.errors import ConfigError
from mmil.policies import METHODS, PRESETS, PolicyConfig


@pytest.mark.parametrize("name", PRESETS)
def test_presets_build_and_round_trip_through_json(name):
    cfg = PolicyConfig.preset(name)
    restored = PolicyConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert restored == cfg


def test_cpu_preset_matches_the_calibration():
    cfg = PolicyConfig.preset("cpu")
    assert cfg.encoder == "small_cnn" and cfg.pooling == "spatial_softmax"
    assert cfg.cnn_channels == (16, 32, 64, 64) and cfg.cnn_strides == (2, 2, 2, 1)
    assert (cfg.num_keypoints, cfg.feature_dim, cfg.down_dims) == (32, 64, (64, 128, 256))
    assert cfg.image_shape == (88, 116)


def test_paper_preset_matches_table_one():
    cfg = PolicyConfig.preset("paper")
    assert cfg.encoder == "resnet18_gn" and cfg.image_shape == (216, 288)
    assert cfg.down_dims == (256, 512, 1024)
    assert (cfg.kernel_size, cfg.n_groups, cfg.diffusion_step_embed_dim) == (5, 8, 128)
    assert (cfg.n_obs_steps, cfg.n_action_steps, cfg.horizon) == (2, 8, 16)
    assert (cfg.num_train_timesteps, cfg.num_inference_steps) == (100, 8)


def test_preset_overrides_apply():
    assert PolicyConfig.preset("cpu", method="vib_f", proprio_dim=3).proprio_dim == 3


def test_raises_on_unknown_method_listing_choices():
    with pytest.raises(ConfigError, match="unknown method 'dp'.*original, vib_h"):
        PolicyConfig(method="dp")


def test_raises_on_unknown_preset():
    with pytest.raises(ConfigError, match="unknown preset 'gpu'"):
        PolicyConfig.preset("gpu")


def test_raises_if_horizon_not_divisible_as_unet_needs():
    with pytest.raises(ConfigError, match="horizon=18 is not divisible by 4"):
        PolicyConfig(horizon=18, n_action_steps=8)


def test_raises_if_action_steps_exceed_horizon_minus_obs_plus_one():
    with pytest.raises(ConfigError, match="n_action_steps=16 exceeds"):
        PolicyConfig(horizon=16, n_obs_steps=2, n_action_steps=16)
    # The boundary Ta = Tp - To + 1 is valid.
    assert PolicyConfig(horizon=16, n_obs_steps=2, n_action_steps=15).n_action_steps == 15


def test_raises_on_empty_or_malformed_views():
    with pytest.raises(ConfigError, match="at least one camera"):
        PolicyConfig(views=())
    # Any robot's camera names are views (a dataset's own, e.g. wrist); a name that cannot be
    # a key level or a module name is not.
    assert PolicyConfig(views=("wrist",)).views == ("wrist",)
    with pytest.raises(ConfigError, match="camera in views 'wrist.rgb' is not a valid camera name"):
        PolicyConfig(views=("wrist.rgb",))
    with pytest.raises(ConfigError, match="must not repeat"):
        PolicyConfig(views=("head", "head"))


def test_raises_if_vib_camera_not_among_views():
    with pytest.raises(ConfigError, match="VIB on camera 'in_hand'"):
        PolicyConfig(method="vib_h", views=("head",))
    assert PolicyConfig(method="vib_f", views=("head",)).vib_views == ("head",)


def test_method_decides_where_attention_and_vib_go():
    assert PolicyConfig(method="am").attention_views == ("head", "in_hand")
    assert PolicyConfig(method="original").attention_views == ()
    assert PolicyConfig(method="vib_h").vib_views == ("in_hand",)
    assert PolicyConfig(method="vib_hf").vib_views == ("head", "in_hand")
    assert set(METHODS) == {"original", "vib_h", "vib_f", "vib_hf", "am"}


def test_to_one_observation_step_is_valid():
    assert PolicyConfig(n_obs_steps=1, n_action_steps=16).n_obs_steps == 1


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("encoder", "vit", "unknown encoder 'vit'"),
        ("pooling", "max", "unknown pooling 'max'"),
        ("beta_schedule", "cosine", "unknown beta_schedule 'cosine'"),
        ("kernel_size", 4, "kernel_size must be odd"),
        ("n_obs_steps", 0, "n_obs_steps must be a positive integer"),
        ("down_dims", (60, 128), "divisible by n_groups=8"),
        ("num_inference_steps", 200, "num_inference_steps=200 exceeds"),
        ("vib_beta", -1.0, "vib_beta must be >= 0"),
        ("cnn_strides", (2, 2), "equal length"),
    ],
)
def test_raises_on_bad_field_naming_it(field, value, match):
    with pytest.raises(ConfigError, match=match):
        PolicyConfig(**{field: value})


def test_from_dict_rejects_unknown_fields():
    with pytest.raises(ConfigError, match="unknown PolicyConfig fields \\['lr'\\]"):
        PolicyConfig.from_dict({"lr": 1e-4})
