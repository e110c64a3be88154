"""GradCAM maps per camera, and the attribution strip CLI."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import numpy as np
import pytest
import torch

from mmil.attribution import main
from mmil.errors import UnknownVariantError
from mmil.evaluation.gradcam import gradcam
from mmil.keys import HEAD, IN_HAND, rgb_key
from mmil.policies import DiffusionPolicy, PolicyConfig, random_batch, save_policy


def _obs(policy, seed=0):
    torch.manual_seed(seed)
    return random_batch(policy.config, 1).exclude("action")


def test_maps_cover_every_view_at_image_size_in_unit_range():
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="am")).eval()
    maps = gradcam(policy, _obs(policy), torch.Generator().manual_seed(0))
    assert set(maps) == {HEAD, IN_HAND}
    for m in maps.values():
        assert tuple(m.shape) == policy.config.image_shape
        assert float(m.min()) >= 0 and float(m.max()) <= 1
    assert any(float(m.max()) == 1.0 for m in maps.values())


def test_camera_the_action_ignores_gets_no_attribution():
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="original")).eval()
    # Zero the head features' path into the UNet: the action then cannot depend on the head.
    with torch.no_grad():
        for p in policy.encoders[HEAD].pool.parameters():
            p.zero_()
    maps = gradcam(policy, _obs(policy), torch.Generator().manual_seed(0), positive_only=False)
    assert float(maps[HEAD].abs().sum()) == 0.0
    assert float(maps[IN_HAND].abs().max()) == pytest.approx(1.0)


def test_maps_follow_the_pixels_that_matter():
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="original")).eval()
    obs = _obs(policy)
    same = gradcam(policy, obs.clone(), torch.Generator().manual_seed(0))
    obs.set(rgb_key(HEAD), torch.flip(obs.get(rgb_key(HEAD)), dims=[-1]))
    flipped = gradcam(policy, obs, torch.Generator().manual_seed(0))
    again = gradcam(policy, _obs(policy), torch.Generator().manual_seed(0))
    assert torch.allclose(same[HEAD], again[HEAD])  # deterministic given the noise
    assert not torch.allclose(same[HEAD], flipped[HEAD])


def test_cli_writes_a_strip_with_one_row_per_camera(tmp_path):
    import cv2

    torch.manual_seed(0)
    extra = {"task": "place_banana_on_plate", "image_size": [28, 36]}
    cfg = PolicyConfig.preset("smoke", method="am", proprio_dim=9, extra=extra)
    ckpt = save_policy(tmp_path / "p.pt", DiffusionPolicy(cfg))
    out = tmp_path / "strip.png"
    args = [
        "--checkpoint",
        str(ckpt),
        "--variant",
        "id",
        "--trial",
        "0",
        "--every",
        "1",
        "--max-steps",
        "3",
    ]
    assert main([*args, "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    h, w = cfg.image_shape
    assert img.shape[0] == 22 + 2 * 3 * h  # caption + two camera rows at scale 3
    assert img.shape[1] % (3 * w) == 0 and img.shape[1] >= 3 * w
    assert np.isfinite(img).all()


def test_cli_stacks_several_policies_on_the_same_trial_and_checks_labels(tmp_path, capsys):
    import cv2

    torch.manual_seed(0)
    extra = {"task": "place_banana_on_plate", "image_size": [28, 36]}
    paths = []
    for i, method in enumerate(("am", "original")):
        cfg = PolicyConfig.preset("smoke", method=method, proprio_dim=9, extra=extra)
        paths.append(str(save_policy(tmp_path / f"p{i}.pt", DiffusionPolicy(cfg))))
    out = tmp_path / "compare.png"
    args = ["--checkpoint", *paths, "--every", "1", "--max-steps", "2", "--out", str(out)]
    assert main([*args, "--labels", "AM", "Aug"]) == 0
    h, _ = cfg.image_shape
    block = 22 + 2 * 3 * h  # caption + two camera rows at scale 3
    assert cv2.imread(str(out)).shape[0] == 2 * block + 4
    assert main([*args, "--labels", "AM"]) == 2
    assert "got 1 labels for 2 checkpoints" in capsys.readouterr().err


def test_cli_reports_unknown_variant(tmp_path, capsys):
    extra = {"task": "place_banana_on_plate", "image_size": [28, 36]}
    ckpt = save_policy(
        tmp_path / "p.pt", DiffusionPolicy(PolicyConfig.preset("smoke", proprio_dim=9, extra=extra))
    )
    assert main(["--checkpoint", str(ckpt), "--variant", "ood_shelf"]) == 2
    assert "Valid choices: id, ood_floor" in capsys.readouterr().err
    with pytest.raises(UnknownVariantError):
        from mmil.evaluation.attribution import attribution_strip

        attribution_strip(ckpt, "ood_shelf", 0)


def test_cli_checks_out_and_values_before_the_rollout(tmp_path, capsys, monkeypatch):
    import mmil.evaluation.attribution as attribution

    monkeypatch.setattr(attribution, "worker_env", None)  # a rollout would fail the test
    extra = {"task": "place_banana_on_plate", "image_size": [28, 36]}
    ckpt = save_policy(
        tmp_path / "p.pt", DiffusionPolicy(PolicyConfig.preset("smoke", proprio_dim=9, extra=extra))
    )
    assert main(["--checkpoint", str(ckpt), "--out", "/proc/mmil.png"]) == 2
    assert "--out '/proc/mmil.png': its folder cannot be created" in capsys.readouterr().err
    assert main(["--checkpoint", str(ckpt), "--max-steps", "0"]) == 2
    assert "max_steps must be >= 1, got 0" in capsys.readouterr().err
    assert main(["--checkpoint", str(ckpt), "--device", "gpu"]) == 2
    assert "unknown device 'gpu'. Valid choices" in capsys.readouterr().err
