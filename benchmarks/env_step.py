"""Env steps/s with both cameras, and what bounds a step (render, physics, IK, TorchRL).

Runs the TorchRL env from ``mmil.envs.make_env`` with small random relative actions at 128x96 and
320x240, and times each part of a step in the same run: the cameras (RGB + segmentation for
``head`` and ``in_hand``), the 50 physics substeps, the IK solve, and the rest (TorchRL
bookkeeping, tensor conversion). Settings: the full observation (RGB + masks), RGB only
(``masks=False``), the same env with rendering switched off (how much of a step the cameras
take), and the baseline of the renderer's speed-up: the same two settings through the previous
camera rig (``mujoco.Renderer`` for RGB plus a second one in segmentation mode, two OpenGL
contexts).

The figures are noisy on a shared CPU; rerun on a quiet machine for the record.

Usage:
    python benchmarks/env_step.py [--task pick_bottle_from_shelf] [--steps 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from mmil import keys
from mmil.envs import TASKS, make_env

GOAL_STEPS_PER_S = 100.0
GOAL_RGB_STEPS_PER_S = 150.0


class TwoRendererRig:
    """The camera rig before one context served both passes: the baseline of the speed-up."""

    def __init__(self, rig) -> None:
        self.rig = rig
        self.rgb = self.seg = None

    def render(self, data):
        import mujoco

        rig = self.rig
        if self.rgb is None:
            self.rgb = mujoco.Renderer(rig.model, rig.height, rig.width)
            if rig.masks:
                self.seg = mujoco.Renderer(rig.model, rig.height, rig.width)
                self.seg.enable_segmentation_rendering()
        out = {}
        for cam in rig.cameras:
            self.rgb.update_scene(data, cam)
            rgb = np.ascontiguousarray(self.rgb.render().transpose(2, 0, 1))
            if self.seg is None:
                out[cam] = (rgb, None, None)
                continue
            self.seg.update_scene(data, cam)
            seg = self.seg.render()
            ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0] + 1, 0)
            labels = rig._labels[ids]
            out[cam] = (rgb, (labels == 1)[None], (labels == 2)[None])
        return out

    def close(self) -> None:
        for renderer in (self.rgb, self.seg):
            if renderer is not None:
                renderer.close()


def _actions(n: int, seed: int) -> list[torch.Tensor]:
    rng = np.random.default_rng(seed)
    scale = np.array([0.01, 0.01, 0.01, 0.03, 0.03, 0.03, 1.0])
    return [torch.tensor(rng.uniform(-1, 1, 7) * scale, dtype=torch.float32) for _ in range(n)]


def _run(env, steps: int, render: bool) -> dict[str, float]:
    """Step ``env`` ``steps`` times; per-part mean ms and overall steps/s."""
    base, transform = env.base_env, env.transform
    original = base.cameras.render
    if not render:
        cached = original(base.sim.data)
        base.cameras.render = lambda data: cached
    parts = {"render": 0.0, "ik": 0.0}
    timed_render = base.cameras.render

    def render_and_time(data):
        start = time.perf_counter()
        out = timed_render(data)
        parts["render"] += time.perf_counter() - start
        return out

    base.cameras.render = render_and_time
    td = env.reset()
    parts["render"] = 0.0
    physics_before = 0.0
    step_physics = base.sim.step

    def physics_and_time(*args, **kw):
        nonlocal physics_before
        start = time.perf_counter()
        out = step_physics(*args, **kw)
        physics_before += time.perf_counter() - start
        return out

    base.sim.step = physics_and_time
    done_steps = 0
    start = time.perf_counter()
    for action in _actions(steps, 0):
        td[keys.ACTION] = action
        td = env.step(td)
        parts["ik"] += transform.ik.last_solve_ms / 1e3
        done_steps += 1
        td = td["next"]
        if td["done"].item():
            td = env.reset()
    wall = time.perf_counter() - start
    base.cameras.render = original
    base.sim.step = step_physics
    ms = {k: v / done_steps * 1e3 for k, v in parts.items()}
    ms["physics"] = physics_before / done_steps * 1e3
    ms["step"] = wall / done_steps * 1e3
    ms["other"] = ms["step"] - ms["render"] - ms["ik"] - ms["physics"]
    ms["steps_per_s"] = done_steps / wall
    return ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick_bottle_from_shelf", choices=list(TASKS))
    parser.add_argument("--variant", default="id")
    parser.add_argument("--steps", type=int, default=200, help="timed env steps per setting")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    print(f"task {args.task} / {args.variant}, {args.steps} steps per setting (shared CPU: noisy)")
    header = f"{'setting':>22} {'steps/s':>8} {'step ms':>8} {'render':>7} {'physics':>8} {'IK':>6} {'other':>6}"
    print(header)
    results = {}
    settings = (
        ("no render", True, False, False),
        ("old rig rgb", False, True, True),
        ("old rig", True, True, True),
        ("2 cams rgb", False, True, False),
        ("2 cams", True, True, False),
    )
    for height, width in ((96, 128), (240, 320)):
        for name, masks, render, old in settings:
            env = make_env(args.task, args.variant, image_size=(height, width), seed=0, masks=masks)
            if old:
                env.base_env.cameras = TwoRendererRig(env.base_env.cameras)
            _run(env, 10, render)  # warm-up: GL context, shader compile, caches
            r = _run(env, args.steps, render)
            label = f"{width}x{height} {name}"
            results[(width, name)] = r
            print(
                f"{label:>22} {r['steps_per_s']:8.1f} {r['step']:8.2f} {r['render']:7.2f} "
                f"{r['physics']:8.2f} {r['ik']:6.2f} {r['other']:6.2f}"
            )
            env.close()
    for width in (128, 320):
        for new, old in (("2 cams rgb", "old rig rgb"), ("2 cams", "old rig")):
            ratio = results[(width, new)]["steps_per_s"] / results[(width, old)]["steps_per_s"]
            print(f"{width}: {new}: {ratio:.2f}x the steps/s of the old two-renderer rig")
        without = results[(width, "no render")]["steps_per_s"]
        full, rgb = (
            results[(width, "2 cams")]["steps_per_s"],
            results[(width, "2 cams rgb")]["steps_per_s"],
        )
        print(
            f"{width}: steps/s with cameras+masks / without rendering = {full / without:.2f}x, "
            f"RGB only / without = {rgb / without:.2f}x"
        )
    rgb = results[(128, "2 cams rgb")]["steps_per_s"]
    print(
        f"128x96 RGB only: {rgb:.1f} steps/s ({rgb / GOAL_RGB_STEPS_PER_S:.2f}x the "
        f"{GOAL_RGB_STEPS_PER_S:.0f} steps/s goal)"
    )
    small = results[(128, "2 cams")]
    bound = max(("render", "physics", "ik", "other"), key=lambda k: small[k])
    print(
        f"128x96 with both cameras: {small['steps_per_s']:.1f} steps/s "
        f"({small['steps_per_s'] / GOAL_STEPS_PER_S:.2f}x the {GOAL_STEPS_PER_S:.0f} steps/s goal); "
        f"largest part: {bound} ({small[bound]:.2f} ms of {small['step']:.2f} ms); "
        f"IK solve {small['ik']:.2f} ms"
    )


if __name__ == "__main__":
    main()
