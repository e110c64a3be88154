"""Benchmark the diffusion policy: chunk latency (DDIM) and training-step time.

For each preset it measures, in the same run:

- chunk inference latency with 8 DDIM steps (the paper's, and the goal's: cpu chunk < 50 ms) and
  with the preset's own count where it differs (cpu: 16), batch 1, ``eval()`` mode;
- the baseline: ancestral DDPM sampling over all 100 training steps (what DP without DDIM does),
  reported as a ratio DDPM / DDIM;
- one training step (forward, backward, AdamW step) at the given batch size.

Medians of ``--repeats`` runs after one warm-up. On a shared CPU the figures are noisy; no GPU is
used here (the paper preset's GPU timing is not measured by this script unless ``--device cuda``).

Usage: ``python benchmarks/policy.py [--presets cpu paper] [--threads 2] [--batch 64]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from mmil.policies import METHODS, PRESETS, DiffusionPolicy, PolicyConfig, random_batch

#: DDIM steps of the paper's Table I, at which the chunk-latency goal is stated.
PAPER_DDIM_STEPS = 8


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


def bench_preset(
    name: str, method: str, batch: int, repeats: int, ddpm_repeats: int, device: torch.device
) -> dict[str, float]:
    cfg = PolicyConfig.preset(name, method=method)
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg).to(device)
    obs = random_batch(cfg, 1, with_action=False).to(device)
    gen = torch.Generator(device=device).manual_seed(0)

    policy.eval()
    ddim = median_seconds(
        lambda: policy.predict_action_chunk(obs, gen, num_steps=PAPER_DDIM_STEPS), repeats, device
    )
    own = ddim
    if cfg.num_inference_steps != PAPER_DDIM_STEPS:
        own = median_seconds(lambda: policy.predict_action_chunk(obs, gen), repeats, device)
    ddpm = median_seconds(
        lambda: policy.predict_action_chunk(obs, gen, sampler="ddpm"), ddpm_repeats, device
    )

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
    return {"params": params, "ddim": ddim, "own": own, "ddpm": ddpm, "train": step}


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
        result = bench_preset(name, args.method, batch, repeats, 1 if heavy else 2, device)
        cfg = PolicyConfig.preset(name)
        own = (
            f" (preset's DDIM-{cfg.num_inference_steps}: {result['own'] * 1e3:.1f} ms)"
            if cfg.num_inference_steps != PAPER_DDIM_STEPS
            else ""
        )
        print(
            f"[{name}] params {result['params'] / 1e6:.2f} M | chunk DDIM-{PAPER_DDIM_STEPS}"
            f" {result['ddim'] * 1e3:.1f} ms{own} | baseline DDPM-{cfg.num_train_timesteps}"
            f" {result['ddpm'] * 1e3:.1f} ms (ratio DDPM/DDIM {result['ddpm'] / result['ddim']:.1f}x)"
            f" | train step batch {batch} {result['train'] * 1e3:.0f} ms"
        )
    if device.type == "cpu":
        print("GPU timing of the paper preset: not measured (no GPU in this run)")


if __name__ == "__main__":
    main()
