"""Benchmark the flow-matching head against the diffusion head at the same architecture.

Both heads share every network (``PolicyConfig.head`` only changes the loss and the sampling
loop), so the chunk latency is the number of UNet evaluations plus the loop's arithmetic. In one
run, at batch 1, ``eval()``, fp32, a fixed thread count:

- the baseline: the preset's diffusion chunk (cpu: DPM-Solver++(2M), 8 steps) and DDIM at 8;
- the flow head's Euler chunk at 1, 2, 4 and 8 steps, each as a ratio to the baseline;
- one training step (forward, backward, AdamW) of each head at ``--batch``.

Whether the flow head keeps the success is not measured here: that takes training runs scored on
paired trials (``python -m mmil.experiment ... --set policy.head=flow --set policy.sampler=euler``).

Usage: ``python benchmarks/flow_head.py [--preset cpu] [--threads 1] [--repeats 30]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from mmil.policies import PRESETS, DiffusionPolicy, PolicyConfig, random_batch

EULER_STEPS = (1, 2, 4, 8)


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls after one warm-up call (CPU only)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def chunk_seconds(policy: DiffusionPolicy, sampler: str, steps: int, repeats: int) -> float:
    obs = random_batch(policy.config, 1, with_action=False)
    gen = torch.Generator().manual_seed(0)
    return median_seconds(
        lambda: policy.predict_action_chunk(obs, gen, sampler=sampler, num_steps=steps), repeats
    )


def train_seconds(policy: DiffusionPolicy, batch: int, repeats: int) -> float:
    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    data = random_batch(policy.config, batch)

    def step() -> None:
        loss = policy.compute_loss(data)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    out = median_seconds(step, repeats)
    policy.eval()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=PRESETS, default="cpu")
    parser.add_argument("--method", default="am")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--train-repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    torch.manual_seed(0)
    diffusion = DiffusionPolicy(PolicyConfig.preset(args.preset, method=args.method)).eval()
    flow_cfg = PolicyConfig.preset(args.preset, method=args.method, head="flow", sampler="euler")
    flow = DiffusionPolicy(flow_cfg).eval()
    cfg = diffusion.config
    base = chunk_seconds(diffusion, cfg.sampler, cfg.num_inference_steps, args.repeats)
    ddim8 = chunk_seconds(diffusion, "ddim", 8, args.repeats)
    print(
        f"[{args.preset} {args.method}] batch 1, {args.threads} thread(s), median of "
        f"{args.repeats} chunks"
    )
    print(f"baseline diffusion {cfg.sampler}-{cfg.num_inference_steps}: {base * 1e3:.1f} ms")
    print(f"diffusion ddim-8: {ddim8 * 1e3:.1f} ms ({base / ddim8:.2f}x the baseline's speed)")
    for steps in EULER_STEPS:
        t = chunk_seconds(flow, "euler", steps, args.repeats)
        print(f"flow euler-{steps}: {t * 1e3:.1f} ms ({base / t:.2f}x the baseline's speed)")
    train_d = train_seconds(diffusion, args.batch, args.train_repeats)
    train_f = train_seconds(flow, args.batch, args.train_repeats)
    print(
        f"training step, batch {args.batch}: diffusion {train_d * 1e3:.0f} ms, flow "
        f"{train_f * 1e3:.0f} ms (flow / diffusion {train_f / train_d:.2f})"
    )


if __name__ == "__main__":
    main()
