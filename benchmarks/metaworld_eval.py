"""Meta-World evaluation throughput: what rendering costs per rollout step, and what is saved.

Runs :func:`mmil.evaluation.rollout.run_variant` (the collector path ``python -m mmil.eval``
uses) on a Meta-World task with an untrained policy of the cpu preset (its chunks are computed;
the episodes last ``--max-steps``), the same trials for every setting, and prints env steps per
second with the ratio against the baseline measured in the same run:

- ``masks``: RGB and the segmentation renders of the task and robot masks at every step (what
  a Meta-World evaluation did before it passed the rendering hints: the baseline);
- ``rgb``: RGB only at every step;
- ``read``: RGB only for the frames the actor reads (``render_every=(Ta, To)``, black images
  between), what ``mmil.eval`` does now when no video and no test-time mask needs the others.

Needs the metaworld extra (``pip install -e ".[metaworld]"``).

    python benchmarks/metaworld_eval.py [--task pick-place-v3] [--episodes 3] [--max-steps 48]
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import argparse
import time

import torch

from mmil.envs import metaworld as mw
from mmil.evaluation.rollout import RolloutConfig, run_variant
from mmil.policies import ChunkedActor, DiffusionPolicy, PolicyConfig

SETTINGS = {"masks": (True, False), "rgb": (False, False), "read": (False, True)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pick-place-v3", choices=sorted(mw.TASKS))
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--max-steps", type=int, default=48)
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds of settings")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cameras = tuple(mw.CAMERAS)
    cfg = PolicyConfig.preset("cpu", views=cameras, proprio_dim=4, action_dim=4)
    policy = DiffusionPolicy(cfg).eval()
    rates: dict[str, list[float]] = {name: [] for name in SETTINGS}
    for _ in range(args.rounds):
        for name, (masks, read_only) in SETTINGS.items():
            kwargs = {
                "task": args.task,
                "variant": "id",
                "image_size": (96, 128),
                "max_steps": args.max_steps,
                "masks": masks,
                "render_every": (cfg.n_action_steps, cfg.n_obs_steps) if read_only else None,
            }
            actor = ChunkedActor(policy, seed=0)
            start = time.perf_counter()
            records, _ = run_variant(
                "id", mw.make_env, kwargs, actor, RolloutConfig(episodes=args.episodes),
                crop=cfg.image_shape, cameras=cameras,
            )  # fmt: skip
            rates[name].append(sum(r.length for r in records) / (time.perf_counter() - start))
    base = max(rates["masks"])
    print(f"{args.task}, {args.episodes} episodes of {args.max_steps} steps, best of {args.rounds}")
    for name, values in rates.items():
        print(
            f"{name:6s} {max(values):6.1f} steps/s  {max(values) / base:5.2f}x the masks baseline"
        )


if __name__ == "__main__":
    main()
