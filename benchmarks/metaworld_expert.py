"""Meta-World tasks: the scripted expert's success rate and episode length, and the cost of a step.

For each task of :data:`mmil.envs.metaworld.TASKS`, runs Meta-World's scripted policy through
:class:`~mmil.envs.metaworld.MetaWorldEnv` on ``--seeds`` episode seeds (0, 1, ...) and reports its
success rate within the env's step limit and the mean and longest length of its successful
episodes; then times a step (physics + both cameras) with and without the mask pass, and a step
with the cameras' time taken out (the physics alone). The figures are noisy on a shared CPU.

Usage:
    python benchmarks/metaworld_expert.py [--seeds 20] [--image-size 96 128] [--time-steps 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tensordict import TensorDict

from mmil import keys
from mmil.data.collection import run_expert_episode
from mmil.envs.metaworld import TASKS, MetaWorldEnv


def expert_stats(task: str, seeds: int, image_size: tuple[int, int]) -> dict:
    env = MetaWorldEnv(task, image_size=image_size, masks=False)
    expert = env.scripted_expert()
    lengths, successes = [], 0
    for seed in range(seeds):
        rollout = run_expert_episode(env, expert, seed)
        ok = bool(rollout.get((keys.NEXT, keys.SUCCESS))[-1].any())
        successes += ok
        if ok:
            lengths.append(int(rollout.batch_size[0]))
    env.close()
    return {
        "success": successes / seeds,
        "mean_length": float(np.mean(lengths)) if lengths else float("nan"),
        "max_length": max(lengths, default=0),
        "max_steps": env.max_steps,
    }


def step_time(
    task: str, masks: bool, steps: int, image_size: tuple[int, int]
) -> tuple[float, float]:
    """Seconds per env step (all of it) and per camera render, median over ``steps``."""
    env = MetaWorldEnv(task, image_size=image_size, masks=masks)
    expert = env.scripted_expert()
    env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(0)}, []))
    total, render = [], []
    for _ in range(steps):
        td = TensorDict({keys.ACTION: expert.act(env)}, [])
        start = time.perf_counter()
        out = env.step(td)
        total.append(time.perf_counter() - start)
        start = time.perf_counter()
        env.cameras.render(env.data)
        render.append(time.perf_counter() - start)
        if out.get((keys.NEXT, "done")).item():
            env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(len(total))}, []))
    env.close()
    return float(np.median(total)), float(np.median(render))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--image-size", type=int, nargs=2, default=[96, 128], metavar=("H", "W"))
    parser.add_argument("--time-steps", type=int, default=100, help="0: no timing")
    parser.add_argument(
        "--stats-size",
        type=int,
        nargs=2,
        default=[24, 32],
        metavar=("H", "W"),
        help="image size of the success-rate episodes (the images do not change what the "
        "expert does, and small ones render faster)",
    )
    parser.add_argument("--tasks", default=",".join(TASKS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    size = (args.image_size[0], args.image_size[1])
    print(f"| task | expert success ({args.seeds} seeds) | mean length | longest | step limit |")
    print("|---|---|---|---|---|")
    tasks = args.tasks.split(",")
    for task in tasks if args.seeds > 0 else []:
        s = expert_stats(task, args.seeds, (args.stats_size[0], args.stats_size[1]))
        print(
            f"| {task} | {100 * s['success']:.0f} % | {s['mean_length']:.1f} | "
            f"{s['max_length']} | {s['max_steps']} |"
        )
    if args.time_steps <= 0:
        return
    print(f"\n{size[0]}x{size[1]} images, median over {args.time_steps} steps")
    print("| task | step, RGB + masks (ms) | of it cameras | step, RGB only (ms) | of it cameras |")
    print("|---|---|---|---|---|")
    for task in tasks:
        full, full_render = step_time(task, True, args.time_steps, size)
        rgb, rgb_render = step_time(task, False, args.time_steps, size)
        print(
            f"| {task} | {1e3 * full:.1f} | {1e3 * full_render:.1f} | {1e3 * rgb:.1f} | "
            f"{1e3 * rgb_render:.1f} |"
        )


if __name__ == "__main__":
    main()
