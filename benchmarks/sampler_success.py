"""ID success of one checkpoint under several samplers and step counts, on the same trials.

A cheaper sampler is only a speed-up if it keeps the success rate. This evaluates a run's EMA
policy with each ``SAMPLER:STEPS`` setting on the same ``--episodes`` trials of one variant
(paired: the same initial states and noise seeds) and prints success with Wilson 95 % intervals
and the chunk latency of each setting at batch 1 (median of 20, measured in the same run; the
first setting is the baseline of the ratios).

``--no-room`` evaluates on the variant without the room that every scene has since 2026-12-15,
i.e. on the scene a checkpoint trained before then saw.

    python benchmarks/sampler_success.py runs/precision-fp32 --settings ddim:16 dpm:8 ddim:8
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import torch

from mmil.envs import make_env
from mmil.envs.variants import get_variant
from mmil.evaluation import evaluate, load_for_evaluation
from mmil.policies import random_batch


def env_without_room(*, task: str, variant: str, **kwargs):
    """``make_env`` on the built-in variant with its room taken out."""
    return make_env(task, dataclasses.replace(get_variant(task, variant), room=None), **kwargs)


def chunk_ms(policy, sampler: str, steps: int) -> float:
    obs = random_batch(policy.config, 1, with_action=False)
    gen = torch.Generator().manual_seed(0)
    times = []
    for i in range(22):
        start = time.perf_counter()
        policy.predict_action_chunk(obs, gen, sampler=sampler, num_steps=steps)
        if i >= 2:
            times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="training run directory")
    parser.add_argument("--settings", nargs="+", default=["ddim:16", "dpm:8", "ddim:8"])
    parser.add_argument("--variant", default="id")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1, help="seed of the trials")
    parser.add_argument("--no-room", action="store_true", help="the scene without its room")
    args = parser.parse_args(argv)
    loaded = load_for_evaluation(args.run, "cpu")
    rows = []
    for setting in args.settings:
        sampler, steps = setting.split(":")
        out = args.run / f"eval-{args.variant}-{sampler}{steps}-seed{args.seed}"
        result = evaluate(
            loaded,
            [args.variant],
            episodes=args.episodes,
            seed=args.seed,
            out=out,
            sampler=sampler,
            num_inference_steps=int(steps),
            env_fn=env_without_room if args.no_room else None,
            env_kwargs={"masks": False} if args.no_room else None,
            progress=False,
        ).variants[0]
        rows.append((setting, result, chunk_ms(loaded.policy, sampler, int(steps))))
    base_ms = rows[0][2]
    for setting, result, ms in rows:
        low, high = result.interval
        print(
            f"{setting:8s} success {100 * result.rate:5.1f} % [{100 * low:.1f}, {100 * high:.1f}] "
            f"({result.successes}/{result.episodes})  chunk {ms:6.1f} ms "
            f"({base_ms / ms:.2f}x the {rows[0][0]} chunk's speed)"
        )


if __name__ == "__main__":
    main()
