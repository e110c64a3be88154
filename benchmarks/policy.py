"""Benchmark the diffusion policy: chunk latency (DDIM) and training-step time.

For each preset it measures, in the same run:

- chunk inference latency with 8 DDIM steps (the paper's) and with the preset's own count where
  it differs (cpu: 16), batch 1, ``eval()`` mode, fp32, at 1 and 2 threads;
- the same chunk through the old sampling path, the baseline of the speed-up: a copy of the
  policy whose UNet convolutions are plain ``nn.Conv1d`` again (torch's generic CPU path), called
  step by step with the step MLP and every FiLM layer recomputed at each denoising step;
- the chunk with the networks cast to bfloat16 once (``ChunkedActor(precision="bf16")``);
- the baseline: ancestral DDPM sampling over all 100 training steps (what DP without DDIM does),
  reported as a ratio DDPM / DDIM;
- one training step (forward, backward, AdamW step) at the given batch size.

Medians of ``--repeats`` runs after one warm-up. On a shared CPU the figures are noisy; no GPU is
used here (the paper preset's GPU timing is not measured by this script unless ``--device cuda``).

Usage: ``python benchmarks/policy.py [--presets cpu paper] [--threads 2] [--batch 64]``.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from mmil.policies import METHODS, PRESETS, DiffusionPolicy, PolicyConfig, random_batch
from mmil.policies.unet import SequenceConv1d

#: DDIM steps of the paper's Table I, at which the chunk-latency goal is stated.
PAPER_DDIM_STEPS = 8
#: DDIM steps of each preset's chunk before the dpm sampler (the baseline of the speed-up).
BASELINE_DDIM_STEPS = {"smoke": 8, "cpu": 16, "paper": 8}


def median_seconds(fn: Callable[[], object], repeats: int, device: torch.device) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def legacy_copy(policy: DiffusionPolicy) -> DiffusionPolicy:
    """The same weights with the UNet's convolutions back to plain ``nn.Conv1d`` (old path)."""
    legacy = copy.deepcopy(policy)
    for module in legacy.modules():
        if isinstance(module, SequenceConv1d):
            module.__class__ = nn.Conv1d  # same parameters and attributes, the parent's forward
    return legacy


@torch.inference_mode()
def stepwise_chunk(policy: DiffusionPolicy, obs, gen, num_steps: int) -> torch.Tensor:
    """The sampling path before the FiLM conditions were batched: one full UNet call per step."""
    cond = policy.encode(obs).global_cond
    cfg = policy.config
    x = torch.randn(cond.shape[0], cfg.horizon, cfg.action_dim, generator=gen)
    steps = policy.scheduler.ddim_timesteps(num_steps).tolist()
    for t, prev_t in zip(steps, [*steps[1:], -1]):
        eps = policy.unet(x, torch.tensor(t), cond)
        x = policy.scheduler.ddim_step(eps, t, prev_t, x)
    return policy.normalizer.unnormalize_action(x)


def bench_preset(
    name: str, method: str, batch: int, repeats: int, ddpm_repeats: int, device: torch.device,
    threads: int,
) -> dict[str, float]:  # fmt: skip
    cfg = PolicyConfig.preset(name, method=method)
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg).to(device)
    obs = random_batch(cfg, 1, with_action=False).to(device)
    gen = torch.Generator(device=device).manual_seed(0)
    own_steps = cfg.num_inference_steps

    policy.eval()
    legacy = legacy_copy(policy)
    out: dict[str, float] = {}
    for n in sorted({1, threads}):
        torch.set_num_threads(n)
        out[f"ddim_t{n}"] = median_seconds(
            lambda: policy.predict_action_chunk(
                obs, gen, sampler="ddim", num_steps=PAPER_DDIM_STEPS
            ),
            repeats,
            device,
        )
        out[f"own_t{n}"] = median_seconds(
            lambda: policy.predict_action_chunk(obs, gen, num_steps=own_steps), repeats, device
        )
        if device.type == "cpu":
            out[f"old_t{n}"] = median_seconds(
                lambda: stepwise_chunk(legacy, obs, gen, BASELINE_DDIM_STEPS[name]),
                repeats,
                device,
            )
    torch.set_num_threads(threads)
    ddim, own = out[f"ddim_t{threads}"], out[f"own_t{threads}"]
    ddpm = median_seconds(
        lambda: policy.predict_action_chunk(obs, gen, sampler="ddpm"), ddpm_repeats, device
    )
    cast = copy.deepcopy(policy).to_compute_dtype(torch.bfloat16)
    for n in sorted({1, threads}):
        torch.set_num_threads(n)
        out[f"bf16_t{n}"] = median_seconds(
            lambda: cast.predict_action_chunk(obs, gen, num_steps=own_steps), repeats, device
        )
    torch.set_num_threads(threads)

    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, weight_decay=1e-6)
    train_batch = random_batch(cfg, batch).to(device)

    def train_step() -> None:
        loss = policy.compute_loss(train_batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step = median_seconds(train_step, max(1, repeats // 4), device)
    params = sum(p.numel() for p in policy.parameters())
    return {"params": params, "ddim": ddim, "own": own, "ddpm": ddpm, "train": step, **out}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", choices=PRESETS, default=["cpu", "paper"])
    parser.add_argument("--method", choices=METHODS, default="am")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--batch", type=int, default=64, help="training batch (cpu preset)")
    parser.add_argument(
        "--paper-batch", type=int, default=8, help="training batch for the paper preset on CPU"
    )
    parser.add_argument("--repeats", type=int, default=8, help="timed runs per figure")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    print(
        f"device={device} threads={args.threads} method={args.method} "
        "(shared machine: figures are noisy)"
    )
    for name in args.presets:
        heavy = name == "paper" and device.type == "cpu"
        batch = args.paper_batch if heavy else args.batch
        repeats = 2 if heavy else args.repeats
        result = bench_preset(
            name, args.method, batch, repeats, 1 if heavy else 2, device, args.threads
        )
        cfg = PolicyConfig.preset(name)
        own = (
            f" (preset's {cfg.sampler}-{cfg.num_inference_steps}: {result['own'] * 1e3:.1f} ms)"
            if (cfg.sampler, cfg.num_inference_steps) != ("ddim", PAPER_DDIM_STEPS)
            else ""
        )
        print(
            f"[{name}] params {result['params'] / 1e6:.2f} M | chunk DDIM-{PAPER_DDIM_STEPS}"
            f" {result['ddim'] * 1e3:.1f} ms{own} | baseline DDPM-{cfg.num_train_timesteps}"
            f" {result['ddpm'] * 1e3:.1f} ms (ratio DDPM/DDIM {result['ddpm'] / result['ddim']:.1f}x)"
            f" | train step batch {batch} {result['train'] * 1e3:.0f} ms"
        )
        steps = cfg.num_inference_steps
        for n in sorted({1, args.threads}):
            old = result.get(f"old_t{n}")
            fastest = min(result[f"own_t{n}"], result[f"bf16_t{n}"])
            line = (
                f"[{name}] {n} thread(s), {cfg.sampler}-{steps} chunk: fp32 "
                f"{result[f'own_t{n}'] * 1e3:.1f}"
                f" ms, bf16 weights {result[f'bf16_t{n}'] * 1e3:.1f} ms"
            )
            if old is not None:
                line += (
                    f", baseline (old path: DDIM-{BASELINE_DDIM_STEPS[name]}, thnn conv1d, UNet "
                    f"step by step, fp32) {old * 1e3:.1f} ms: fastest "
                    f"{old / fastest:.2f}x the baseline"
                )
            print(line)
    if device.type == "cpu":
        print("GPU timing of the paper preset: not measured (no GPU in this run)")


if __name__ == "__main__":
    main()
