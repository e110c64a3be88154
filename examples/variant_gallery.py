"""Draw the first frame of both cameras in every variant of a task: ``docs/figures/variants_<task>.png``.

One row per variant (the paper's first, then the visual-shift suite), the head camera (o_f) and
the in-hand camera (o_h) side by side, all from the same episode seed, so the rows differ only in
what the variant changes.

Usage:
    python examples/variant_gallery.py [--task pick_bottle_from_shelf] [--seed 4] [--size 144 192]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

import mmil  # noqa: F401  (chooses headless rendering before mujoco loads)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from mmil import keys  # noqa: E402
from mmil.envs import TASKS, make_env  # noqa: E402


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pick_bottle_from_shelf", choices=list(TASKS))
    parser.add_argument("--seed", type=int, default=4, help="episode seed shared by every row")
    parser.add_argument("--size", type=int, nargs=2, default=(144, 192), help="H W of a frame")
    parser.add_argument("--out", type=Path, default=None, help="PNG (default docs/figures/...)")
    args = parser.parse_args(argv)
    out = args.out or Path("docs/figures") / f"variants_{args.task}.png"
    names = TASKS[args.task]
    fig, axes = plt.subplots(len(names), 2, figsize=(6.4, 2.45 * len(names)), dpi=100)
    for row, name in enumerate(names):
        env = make_env(args.task, name, seed=0, image_size=tuple(args.size), masks=False)
        td = env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(args.seed)}, []))
        env.close()
        for col, cam in enumerate(keys.CAMERAS):
            ax = axes[row, col]
            ax.imshow(td[keys.rgb_key(cam)].permute(1, 2, 0).numpy())
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(name, fontsize=10)
            if row == 0:
                ax.set_title({"head": "head (o_f)", "in_hand": "in-hand (o_h)"}[cam], fontsize=10)
    fig.suptitle(f"{args.task}: every variant, episode seed {args.seed}", fontsize=11)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
