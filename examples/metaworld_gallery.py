"""Draw the first frame of both cameras of a Meta-World task in every visual factor variant.

Writes ``docs/figures/metaworld_<task>.png``: one row per variant of
:data:`mmil.envs.metaworld.VARIANTS` (``id``, then each factor at strength 1 and 2), the
``scene`` and ``gripper`` cameras side by side, all from the same episode seed, so the rows
differ only in what the factor changes. Needs the metaworld extra (``pip install -e
".[metaworld]"``).

Usage:
    python examples/metaworld_gallery.py [--task pick-place-v3 | --all] [--seed 4] [--size 96 128]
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
from mmil.envs.metaworld import CAMERAS, TASKS, VARIANTS, make_env  # noqa: E402


def draw(task: str, seed: int, size: tuple[int, int], out: Path) -> None:
    fig, axes = plt.subplots(len(VARIANTS), len(CAMERAS), figsize=(4.4, 1.75 * len(VARIANTS)))
    for row, name in enumerate(VARIANTS):
        env = make_env(task, name, image_size=size, masks=False)
        td = env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(seed)}, []))
        env.close()
        for col, cam in enumerate(CAMERAS):
            ax = axes[row, col]
            ax.imshow(td[keys.rgb_key(cam)].permute(1, 2, 0).numpy())
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(name, fontsize=8)
            if row == 0:
                ax.set_title(cam, fontsize=9)
    fig.suptitle(f"{task}: visual factors, episode seed {seed}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.985))  # room for the title above the column names
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    print(f"wrote {out}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pick-place-v3", choices=list(TASKS))
    parser.add_argument("--all", action="store_true", help="every task (ignores --task)")
    parser.add_argument("--seed", type=int, default=4, help="episode seed shared by every row")
    parser.add_argument("--size", type=int, nargs=2, default=(96, 128), help="H W of a frame")
    parser.add_argument("--out-dir", type=Path, default=Path("docs/figures"))
    args = parser.parse_args(argv)
    for task in TASKS if args.all else [args.task]:
        draw(task, args.seed, (args.size[0], args.size[1]), args.out_dir / f"metaworld_{task}.png")


if __name__ == "__main__":
    main()
