"""Evaluation throughput: episodes/minute with 1 and 2 env workers (serial and parallel).

Runs :func:`mmil.evaluation.rollout.run_variant` (the collector path ``python -m mmil.eval``
uses) with an untrained policy of the chosen preset on the real env (its chunks are computed, but
by default the robot holds still so that every episode lasts ``--max-steps``), the same trials
for every setting, and prints episodes/minute, env steps/second and the ratio against one serial env
measured in the same run. docs/CALIBRATION.md found SerialEnv as fast as ParallelEnv on 2 cores.
A setting ``backend:num_envs:MASKS`` also masks the rollouts' backgrounds (``tracked``: the mask
tracker online, ``gt``: the simulator's masks; :mod:`mmil.evaluation.input_masks`), which measures
what test-time masking costs per step; ``backend:num_envs:lazy`` renders only the frames the
actor reads (``render_every=(Ta, To)``, what ``mmil.eval`` does when nothing else reads the frames).

    python benchmarks/eval.py [--task place_banana_on_plate] [--preset cpu] [--episodes 6]
        [--max-steps 30] [--settings serial:1,serial:2,parallel:2,serial:1:tracked]
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import argparse
import time

import torch
from tensordict.nn import TensorDictModuleBase

from mmil.config.train_config import TrainConfig
from mmil.envs import make_env
from mmil.evaluation.input_masks import InputMasking
from mmil.evaluation.rollout import RolloutConfig, run_variant
from mmil.keys import ACTION, CAMERAS
from mmil.policies import ChunkedActor, DiffusionPolicy, PolicyConfig


class HoldStill(TensorDictModuleBase):
    """Runs the diffusion actor (so its cost counts) but commands no motion, gripper closed, so
    every episode lasts the step limit: throughput then measures steady stepping, not resets."""

    def __init__(self, actor: ChunkedActor) -> None:
        super().__init__()
        self.actor = actor
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

    def forward(self, td):
        td = self.actor(td)
        still = torch.zeros_like(td.get(ACTION))
        still[..., -1] = -1.0  # closed: the place task starts with the banana in the hand
        td.set(ACTION, still)
        return td


def measure(
    task: str,
    preset: str,
    backend: str,
    num_envs: int,
    episodes: int,
    max_steps: int,
    still: bool,
    masks: str = "none",
) -> tuple[float, float, int]:
    """(episodes per minute, env steps per second, steps) of one setting."""
    train = TrainConfig.preset(preset, task=task)
    torch.manual_seed(0)
    policy = DiffusionPolicy(
        PolicyConfig.preset(preset, proprio_dim=9, image_shape=train.crop_size)
    ).eval()
    actor = ChunkedActor(policy, seed=0)
    actor = HoldStill(actor) if still else actor
    cfg = RolloutConfig(episodes=episodes, num_envs=num_envs, backend=backend)
    kwargs = {
        "task": task,
        "variant": "id",
        "image_size": train.data.image_size,
        "max_steps": max_steps,
    }
    masking = None if masks in ("none", "lazy") else InputMasking(masks, task)
    kwargs["masks"] = masking is not None  # as mmil.eval: segmentation only for masked rollouts
    if masks == "lazy":
        inner = actor.actor if still else actor
        kwargs["render_every"] = (inner.n_action_steps, policy.config.n_obs_steps)
    start = time.perf_counter()
    records, _ = run_variant(
        "id", make_env, kwargs, actor, cfg, crop=train.crop_size, cameras=CAMERAS, masking=masking
    )
    elapsed = time.perf_counter() - start
    steps = sum(r.length for r in records)
    return 60 * len(records) / elapsed, steps / elapsed, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="place_banana_on_plate")
    parser.add_argument("--preset", default="cpu", help="policy/image preset (smoke, cpu)")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--max-steps", type=int, default=30, help="episode step limit")
    parser.add_argument(
        "--settings",
        default="serial:1,serial:1:lazy,serial:2,parallel:2",
        help="backend:num_envs[:none|tracked|gt|lazy] list",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads of the policy process"
    )
    parser.add_argument(
        "--policy-actions",
        action="store_true",
        help="execute the untrained policy's actions (episodes then end early) instead of holding still",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    settings = []
    for item in args.settings.split(","):
        backend, n, *masks = item.split(":")
        settings.append((backend, int(n), masks[0] if masks else "none"))
    print(
        f"task {args.task}, preset {args.preset}, {args.episodes} episodes of <= {args.max_steps} steps, {torch.get_num_threads()} torch threads"
    )
    print(
        f"{'setting':18s} {'episodes/min':>12s} {'steps/s':>8s} {'steps':>6s} {'vs serial:1':>11s}"
    )
    base = None
    for backend, n, masks in settings:
        epm, sps, steps = measure(
            args.task,
            args.preset,
            backend,
            n,
            args.episodes,
            args.max_steps,
            not args.policy_actions,
            masks,
        )
        base = base or sps
        name = f"{backend}:{n}" + ("" if masks == "none" else f":{masks}")
        print(f"{name:18s} {epm:12.1f} {sps:8.1f} {steps:6d} {sps / base:10.2f}x")


if __name__ == "__main__":
    main()
