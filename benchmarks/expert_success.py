"""Success rate of the scripted experts per task variant, and their episode speed.

For each (task, variant) the expert runs ``--episodes`` episodes from the collector's seeds
(:func:`mmil.data.collection.episode_seed` ``(seed, i, 0)``, first attempts only, so failures count).
Reported: successes, mean steps, steps/s, the failed env seeds, and for ``ood_distractor`` how
many episodes moved a distractor by more than 1 cm. Baseline in the same run: steps/s of the same
env with zero actions (the expert's own overhead is the difference).

Usage::

    python benchmarks/expert_success.py --episodes 100 --variants id        # the >= 95 % goal
    python benchmarks/expert_success.py --episodes 20                        # every variant
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from tqdm import tqdm

import mmil  # noqa: F401  (selects headless EGL before mujoco loads)
from mmil import keys
from mmil.data.collection import episode_seed, run_expert_episode
from mmil.envs import TASKS, make_env, privileged_state
from mmil.envs.experts import make_expert


def distractor_moved(env, threshold: float = 0.01) -> bool:
    """Whether a distractor ended more than ``threshold`` (m) from where the episode put it."""
    state = privileged_state(env)
    start = state["episode"].objects
    return any(
        np.linalg.norm(pos[:2] - start[name][0][:2]) > threshold
        for name, (pos, _) in state["objects"].items()
        if name.startswith("distractor")
    )


def evaluate(task: str, variant: str, episodes: int, seed: int, image_size) -> dict:
    env = make_env(task, variant, image_size=image_size)
    expert = make_expert(task)
    successes, lengths, failed, knocked = 0, [], [], 0
    start = time.perf_counter()
    for i in tqdm(range(episodes), desc=f"{task}/{variant}", leave=False):
        rollout = run_expert_episode(env, expert, episode_seed(seed, i, 0))
        ok = bool(rollout.get((keys.NEXT, keys.SUCCESS))[-1].any())
        successes += ok
        lengths.append(rollout.batch_size[0])
        if not ok:
            failed.append(int(rollout.get(keys.EPISODE_SEED)[0]))
        knocked += distractor_moved(env)
    elapsed = time.perf_counter() - start
    # Baseline: the same env and episode lengths with zero actions.
    t0 = time.perf_counter()
    n = 0
    zero = torch.zeros(keys.ACTION_DIM)
    for i in range(min(episodes, 5)):
        env.set_seed(episode_seed(seed, i, 0))
        td = env.reset()
        for _ in range(lengths[i]):
            td = env.step(td.set(keys.ACTION, zero))["next"]
            n += 1
    base_rate = n / (time.perf_counter() - t0)
    env.close()
    return {
        "task": task,
        "variant": variant,
        "episodes": episodes,
        "successes": successes,
        "success_rate": successes / episodes,
        "mean_steps": float(np.mean(lengths)),
        "steps_per_s": float(sum(lengths) / elapsed),
        "zero_action_steps_per_s": float(base_rate),
        "failed_env_seeds": failed,
        "episodes_moving_a_distractor": knocked,
    }


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--tasks", nargs="*", default=list(TASKS), help="tasks to run")
    p.add_argument(
        "--variants", nargs="*", default=None, help="variants (default: all of each task)"
    )
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="collection seed of the episode seeds")
    p.add_argument("--image-size", type=int, nargs=2, default=[96, 128], metavar=("H", "W"))
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = p.parse_args()
    torch.set_num_threads(1)
    results = []
    for task in args.tasks:
        for variant in args.variants or TASKS[task]:
            if variant not in TASKS[task]:
                continue
            r = evaluate(task, variant, args.episodes, args.seed, tuple(args.image_size))
            results.append(r)
            print(
                f"{task:24s} {variant:15s} success {r['successes']}/{r['episodes']} "
                f"({100 * r['success_rate']:.0f} %), {r['mean_steps']:.1f} steps/episode, "
                f"{r['steps_per_s']:.1f} steps/s (zero actions {r['zero_action_steps_per_s']:.1f}, "
                f"ratio {r['steps_per_s'] / r['zero_action_steps_per_s']:.2f}), "
                f"moved a distractor in {r['episodes_moving_a_distractor']}, "
                f"failed seeds {r['failed_env_seeds']}",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
