"""save_policy / load_policy: identical actions, atomic files, clear errors."""

import json

import pytest
import torch

from mmil.errors import CheckpointError
from mmil.policies import (
    DiffusionPolicy,
    Normalizer,
    PolicyConfig,
    load_policy,
    random_batch,
    read_policy,
    save_policy,
)


def _trained_like_policy(method="vib_hf"):
    cfg = PolicyConfig.preset("smoke", method=method, proprio_dim=3)
    norm = Normalizer.fit(torch.rand(30, 7) * 3, torch.rand(30, 3) - 2)
    torch.manual_seed(0)
    return DiffusionPolicy(cfg, norm).eval()


@pytest.mark.parametrize("method", ["original", "vib_hf", "am"])
def test_loaded_policy_gives_identical_actions(tmp_path, method):
    policy = _trained_like_policy(method)
    path = save_policy(tmp_path / "ckpt" / "policy.pt", policy)
    loaded = load_policy(path).eval()
    assert loaded.config == policy.config
    obs = random_batch(policy.config, 2, with_action=False)
    a = policy.predict_action_chunk(obs, torch.Generator().manual_seed(1))
    b = loaded.predict_action_chunk(obs, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    torch.testing.assert_close(loaded.normalizer.action_scale, policy.normalizer.action_scale)


def test_save_leaves_no_temporary_files_and_overwrites(tmp_path):
    policy = _trained_like_policy()
    save_policy(tmp_path / "p.pt", policy)
    save_policy(tmp_path / "p.pt", policy)
    assert [p.name for p in tmp_path.iterdir()] == ["p.pt"]


def test_file_holds_json_config_and_tensors_only(tmp_path):
    policy = _trained_like_policy()
    path = save_policy(tmp_path / "p.pt", policy)
    payload = torch.load(path, weights_only=True)
    assert json.loads(payload["config"])["method"] == "vib_hf"
    assert all(isinstance(v, torch.Tensor) for v in payload["state_dict"].values())


def test_load_maps_to_a_device(tmp_path):
    path = save_policy(tmp_path / "p.pt", _trained_like_policy())
    assert load_policy(path, map_location="cpu").device == torch.device("cpu")


def test_raises_checkpoint_error_on_missing_or_corrupt_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_policy(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not an mmil policy checkpoint"):
        load_policy(foreign)


def test_raises_checkpoint_error_when_weights_do_not_match_config(tmp_path):
    path = save_policy(tmp_path / "p.pt", _trained_like_policy())
    payload = torch.load(path, weights_only=True)
    config = json.loads(payload["config"])
    config["feature_dim"] = 8
    payload["config"] = json.dumps(config)
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_policy(path)
    config["method"] = "unknown"
    payload["config"] = json.dumps(config)
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="invalid policy config"):
        load_policy(path)


def test_step_saved_with_the_weights_is_read_back(tmp_path):
    policy = _trained_like_policy()
    assert read_policy(save_policy(tmp_path / "a.pt", policy, step=250))[1] == 250
    assert read_policy(save_policy(tmp_path / "b.pt", policy))[1] is None
