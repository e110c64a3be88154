"""Benchmark the ONNX export against the torch policy: chunk latency at batch 1 and action error.

In one run, for one policy (a checkpoint's EMA policy, or by default an untrained cpu-preset
``am`` policy: latency does not depend on the weights):

- records observations of the built-in simulator (the task's scripted expert, ``--frames``
  steps of one episode at the policy's image size, centre-cropped as the evaluation does);
- exports the policy (``mmil.serving.onnx_export.export_onnx``) and compares its chunks with
  torch's from the same starting noise on every recorded To-step window: the largest and the
  median absolute action difference;
- times a batch-1 chunk (median of ``--repeats`` after a warm-up) with torch (fp32, the
  evaluation's path) and with onnxruntime + the numpy sampler, at each ``--threads`` count,
  with the encoder's and the denoising steps' share of each, and prints the ratio torch / ONNX.

Usage: ``python benchmarks/onnx_chunk.py [--checkpoint RUN] [--threads 1 2] [--repeats 50]``.
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (MUJOCO_GL before mujoco)

# isort: on

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from mmil.envs import make_env
from mmil.envs.experts import make_expert
from mmil.keys import PROPRIO, rgb_key
from mmil.policies import DiffusionPolicy, PolicyConfig
from mmil.serving.onnx_export import export_onnx
from mmil.serving.onnx_runtime import OnnxPolicy

PICK = "pick_bottle_from_shelf"


def median_s(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def record_windows(policy: DiffusionPolicy, task: str, image_size, frames: int) -> list[dict]:
    """To-step windows of cropped expert observations: {"rgb_<cam>": uint8 [1, To, 3, h, w],
    "proprio": float32 [1, To, P]}."""
    from mmil.evaluation.rollout import centre_crop

    cfg = policy.config
    env = make_env(task, "id", image_size=tuple(image_size), seed=0, masks=False)
    crop = centre_crop(tuple(cfg.image_shape), cfg.views)
    expert = make_expert(task)
    td = env.reset()
    expert.reset(env)
    steps = []
    for _ in range(frames):
        steps.append(crop._call(td.clone()))
        td.set("action", expert.act(env, td))
        td = env.step(td)["next"]
        if bool(td.get("done").any()):
            break
    env.close()
    windows = []
    to = cfg.n_obs_steps
    for end in range(to, len(steps) + 1):
        window = steps[end - to : end]
        item = {
            f"rgb_{c}": torch.stack([s.get(rgb_key(c)) for s in window])[None] for c in cfg.views
        }
        item["proprio"] = torch.stack([s.get(PROPRIO) for s in window])[None].float()
        windows.append(item)
    return windows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--checkpoint", default=None, help="a run or policy file (default: untrained cpu preset)"
    )
    parser.add_argument("--method", default="am", help="method of the untrained policy")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--frames", type=int, default=40, help="expert steps recorded")
    args = parser.parse_args()

    if args.checkpoint:
        from mmil.evaluation.loading import load_for_evaluation

        loaded = load_for_evaluation(args.checkpoint)
        policy, task, size = loaded.policy, loaded.task, loaded.image_size
    else:
        torch.manual_seed(0)
        cfg = PolicyConfig.preset("cpu", method=args.method, proprio_dim=9)
        policy, task, size = DiffusionPolicy(cfg), PICK, (96, 128)
    policy = policy.eval()
    cfg = policy.config
    print(
        f"policy: {args.checkpoint or 'untrained cpu preset'} ({cfg.method}, {cfg.sampler} x "
        f"{cfg.num_inference_steps}, input {cfg.image_shape[0]}x{cfg.image_shape[1]}, "
        f"{len(cfg.views)} cameras)"
    )
    windows = record_windows(policy, task, size, args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        folder = export_onnx(policy, Path(tmp) / "export", check_inputs=windows[0])
        print(f"export: {time.perf_counter() - start:.1f} s")
        diffs = []
        runtime = OnnxPolicy(folder, threads=1)
        for i, window in enumerate(windows):
            noise = torch.randn(
                1, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(i)
            )
            values = {rgb_key(c): window[f"rgb_{c}"] for c in cfg.views}
            obs = TensorDict({**values, PROPRIO: window["proprio"]}, batch_size=[1])
            expected = policy.predict_action_chunk(obs, noise=noise).numpy()
            got = runtime.predict_action_chunk(
                {c: window[f"rgb_{c}"].numpy() for c in cfg.views},
                window["proprio"].numpy(),
                noise.numpy(),
            )
            diffs.append(float(np.abs(got - expected).max()))
        print(
            f"action difference ONNX vs torch over {len(windows)} recorded windows: max "
            f"{max(diffs):.2e}, median {statistics.median(diffs):.2e} (env units)"
        )
        window = windows[len(windows) // 2]
        noise = torch.randn(1, cfg.horizon, cfg.action_dim)
        values = {rgb_key(c): window[f"rgb_{c}"] for c in cfg.views}
        obs = TensorDict({**values, PROPRIO: window["proprio"]}, batch_size=[1])
        images = {c: window[f"rgb_{c}"].numpy() for c in cfg.views}
        proprio = window["proprio"].numpy()
        print(
            "\n| threads | torch chunk (ms) | ONNX chunk (ms) | torch / ONNX | torch encoder | ONNX encoder |"
        )
        print("|---|---|---|---|---|---|")
        for threads in args.threads:
            torch.set_num_threads(threads)
            session = OnnxPolicy(folder, threads=threads)
            with torch.inference_mode():
                t_torch = median_s(
                    lambda: policy.predict_action_chunk(obs, noise=noise), args.repeats
                )
                t_torch_enc = median_s(lambda: policy.encode(obs), args.repeats)
            t_onnx = median_s(
                lambda: session.predict_action_chunk(images, proprio, noise.numpy()),  # noqa: B023
                args.repeats,
            )
            t_onnx_enc = median_s(lambda: session.encode(images, proprio), args.repeats)  # noqa: B023
            print(
                f"| {threads} | {t_torch * 1e3:.2f} | {t_onnx * 1e3:.2f} | {t_torch / t_onnx:.2f} | "
                f"{t_torch_enc * 1e3:.2f} | {t_onnx_enc * 1e3:.2f} |"
            )


if __name__ == "__main__":
    main()
