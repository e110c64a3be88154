"""The ONNX export: graphs that match the torch policy, a torch-free runtime, the CLI."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from mmil.errors import CheckpointError, OutputPathError, PolicyInputError
from mmil.export import main
from mmil.keys import PROPRIO, rgb_key
from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy

pytest.importorskip("onnxruntime", reason="the onnx extra (pip install 'mmil[onnx]') is missing")
pytest.importorskip("onnxscript", reason="the onnx extra (pip install 'mmil[onnx]') is missing")

from mmil.serving.onnx_export import example_inputs, export_onnx  # noqa: E402
from mmil.serving.onnx_runtime import OnnxPolicy  # noqa: E402

PICK = "pick_bottle_from_shelf"


def _policy(method="am", seed=0):
    torch.manual_seed(seed)
    extra = {"task": PICK, "image_size": [28, 36], "aug": "fractal"}
    return DiffusionPolicy(PolicyConfig.preset("smoke", method=method, proprio_dim=9, extra=extra))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    policy = _policy()
    out = export_onnx(policy, tmp_path_factory.mktemp("export") / "am")
    return policy.eval(), out


def _torch_chunk(policy, inputs, noise, sampler=None):
    values = {rgb_key(c): inputs[f"rgb_{c}"] for c in policy.encoders}
    obs = TensorDict({**values, PROPRIO: inputs["proprio"]}, batch_size=[noise.shape[0]])
    return policy.predict_action_chunk(obs, noise=noise, sampler=sampler).numpy()


def _numpy_inputs(policy, inputs):
    return {c: inputs[f"rgb_{c}"].numpy() for c in policy.encoders}, inputs["proprio"].numpy()


@pytest.mark.parametrize("batch", [1, 3])
def test_exported_chunks_match_torch_at_any_batch(exported, batch):
    policy, folder = exported
    inputs = example_inputs(policy, batch=batch, seed=5)
    noise = torch.randn(batch, policy.config.horizon, policy.config.action_dim)
    expected = _torch_chunk(policy, inputs, noise)
    got = OnnxPolicy(folder).predict_action_chunk(*_numpy_inputs(policy, inputs), noise.numpy())
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=1e-4)
    assert json.loads((folder / "check.json").read_text())["max_abs_action_diff"] < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("method, sampler", [("vib_hf", "ddim"), ("original", "dpm")])
def test_vib_and_original_policies_export_under_either_sampler(tmp_path, method, sampler):
    policy = _policy(method, seed=1)
    folder = export_onnx(policy, tmp_path / "x", sampler=sampler, num_steps=4)
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["sampler"] == sampler and len(meta["timesteps"]) == 4
    inputs = example_inputs(policy, batch=2, seed=7)
    noise = torch.randn(2, policy.config.horizon, policy.config.action_dim)
    runtime = OnnxPolicy(folder)
    got = runtime.predict_action_chunk(*_numpy_inputs(policy, inputs), noise.numpy())
    policy.eval()
    values = {rgb_key(c): inputs[f"rgb_{c}"] for c in policy.encoders}
    obs = TensorDict({**values, PROPRIO: inputs["proprio"]}, batch_size=[2])
    expected = policy.predict_action_chunk(obs, noise=noise, sampler=sampler, num_steps=4)
    np.testing.assert_allclose(got, expected.numpy(), atol=1e-4)


def test_the_runtime_refuses_inputs_that_break_the_export(exported):
    policy, folder = exported
    runtime = OnnxPolicy(folder)
    images, proprio = _numpy_inputs(policy, example_inputs(policy))
    noise = np.zeros((1, policy.config.horizon, policy.config.action_dim), np.float32)
    with pytest.raises(PolicyInputError, match="lack camera 'head'"):
        runtime.predict_action_chunk({"in_hand": images["in_hand"]}, proprio, noise)
    with pytest.raises(PolicyInputError, match="the export takes uint8"):
        bad = {**images, "head": images["head"].astype(np.float32)}
        runtime.predict_action_chunk(bad, proprio, noise)
    with pytest.raises(PolicyInputError, match="noise must have shape"):
        runtime.predict_action_chunk(images, proprio, noise[:, :2])


def test_a_folder_that_is_no_export_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="has no policy.json"):
        OnnxPolicy(tmp_path)
    (tmp_path / "policy.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(CheckpointError, match="this code reads 'mmil-onnx-policy'"):
        OnnxPolicy(tmp_path)


def test_an_export_never_overwrites_a_folder(exported):
    policy, folder = exported
    with pytest.raises(OutputPathError):
        export_onnx(policy, folder)


def test_the_runtime_runs_without_torch(exported):
    policy, folder = exported
    inputs = example_inputs(policy, batch=1, seed=2)
    np.savez(folder.parent / "inputs.npz", **{k: v.numpy() for k, v in inputs.items()})
    noise = torch.randn(1, policy.config.horizon, policy.config.action_dim)
    expected = _torch_chunk(policy, inputs, noise)
    np.save(folder.parent / "noise.npy", noise.numpy())
    code = (
        "import sys\n"
        "for name in ('torch', 'torchrl', 'tensordict', 'mujoco'):\n"
        "    sys.modules[name] = None\n"
        "import numpy as np\n"
        "from mmil.serving.onnx_runtime import OnnxPolicy\n"
        f"d = np.load({str(folder.parent / 'inputs.npz')!r})\n"
        f"p = OnnxPolicy({str(folder)!r})\n"
        "images = {c: d['rgb_' + c] for c in p.cameras}\n"
        f"out = p.predict_action_chunk(images, d['proprio'], np.load({str(folder.parent / 'noise.npy')!r}))\n"
        f"np.save({str(folder.parent / 'out.npy')!r}, out)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    np.testing.assert_allclose(np.load(folder.parent / "out.npy"), expected, atol=1e-4)


def test_the_cli_exports_a_policy_file_and_refuses_a_used_folder(tmp_path, capsys):
    path = save_policy(tmp_path / "policy.pt", _policy())
    assert main(["onnx", str(path), "--out", str(tmp_path / "out")]) == 0
    assert "largest action difference from torch" in capsys.readouterr().out
    meta = json.loads((tmp_path / "out" / "policy.json").read_text())
    assert meta["notes"]["task"] == PICK and meta["notes"]["policy_input"] == [24, 32]
    assert main(["onnx", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "--out" in capsys.readouterr().err


def test_a_flow_head_exports_and_its_euler_loop_matches_torch(tmp_path):
    torch.manual_seed(2)
    extra = {"task": PICK, "image_size": [28, 36], "aug": "fractal"}
    cfg = PolicyConfig.preset(
        "smoke", head="flow", sampler="euler", proprio_dim=9, num_inference_steps=3, extra=extra
    )
    policy = DiffusionPolicy(cfg)
    folder = export_onnx(policy, tmp_path / "flow")
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["sampler"] == "euler" and meta["timesteps"] == pytest.approx([0, 1 / 3, 2 / 3])
    inputs = example_inputs(policy, batch=2, seed=3)
    noise = torch.randn(2, cfg.horizon, cfg.action_dim)
    got = OnnxPolicy(folder).predict_action_chunk(*_numpy_inputs(policy, inputs), noise.numpy())
    np.testing.assert_allclose(got, _torch_chunk(policy.eval(), inputs, noise), atol=1e-4)
