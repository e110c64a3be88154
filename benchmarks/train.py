"""Training throughput per preset and the share of step time spent in data work.

For each preset it builds a synthetic demo storage of the preset's image size on disk
(LazyMemmapStorage, 50 episodes x 60 steps like the real default; random images and masks, so no
collection is needed), the real training buffer (window sampler + window storage + transforms)
and the real policy, then times ``buffer.sample()`` (sampling, gathering, crop, PixMix) and the
full step (data + forward + backward + AdamW + EMA). "Waited for data" is what the loop waits
with the preset's prefetch threads; "data work" is the same pipeline timed alone (no overlap), as
a share of the step. Data paths compared in the same run:

- ``crop``: random crop only (``--aug none``), the baseline;
- ``online``: crop + FractalPixMix of the non-task pixels on every batch (``--aug fractal``);
- ``offline``: K augmented copies written once (``augment_dataset``), then
  ``SampleAugmentedCopy`` + crop at sample time.

Usage::

    python benchmarks/train.py                      # cpu preset, 2 threads
    python benchmarks/train.py --presets smoke cpu --steps 10 --threads 2
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from mmil.trainers.config import RunConfig, TrainConfig
from mmil.trainers.optim import make_ema, make_optimizer
from mmil.trainers.pipeline import make_train_buffer
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from mmil import keys
from mmil.policies import DiffusionPolicy, Normalizer


class _Demos:
    """The two attributes of ``mmil.data.DemoDataset`` that the buffer builder reads."""

    def __init__(self, storage: LazyMemmapStorage) -> None:
        self.buffer = type("B", (), {"storage": storage})()


def synthetic_demos(folder: Path, image_size, episodes: int = 50, length: int = 60):
    n = episodes * length
    h, w = image_size
    gen = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            keys.EPISODE: torch.arange(episodes).repeat_interleave(length),
            keys.STEP: torch.arange(length).repeat(episodes),
            keys.PROPRIO: torch.randn(n, 10, generator=gen),
            keys.ACTION: torch.randn(n, 7, generator=gen),
        },
        [n],
    )
    masks = TensorDict({}, [n])
    for cam in keys.CAMERAS:
        td[keys.rgb_key(cam)] = torch.randint(
            0, 256, (n, 3, h, w), dtype=torch.uint8, generator=gen
        )
        mask = torch.zeros(n, 1, h, w, dtype=torch.bool)
        mask[..., h // 3 : 2 * h // 3, w // 3 : 2 * w // 3] = True
        masks[keys.mask_key(cam)] = mask
    storage = LazyMemmapStorage(n, scratch_dir=folder / "storage")
    storage.set(torch.arange(n), td)
    return _Demos(storage), masks.memmap(folder / "masks"), n


def transforms_for(mode: str, cfg: TrainConfig, folder: Path, demos, masks, n):
    """(extra keys, aligned step tables, transforms) of a data path, as the trainer builds them."""
    from mmil.transforms.augmented_dataset import SampleAugmentedCopy, augment_dataset
    from mmil.transforms.crop import RandomCrop
    from mmil.transforms.pixmix import FractalPixMix

    image_keys = [keys.rgb_key(c) for c in cfg.views]
    mask_keys = [keys.mask_key(c) for c in cfg.views]
    h, w = cfg.crop_size
    pixmix = FractalPixMix(
        in_keys=image_keys, mask_keys=mask_keys, num_fractals=cfg.num_fractals,
        cache_dir=str(folder / "fractals"), seed=1,
    )  # fmt: skip
    if mode == "crop":
        return [], [], [RandomCrop(h, w, in_keys=image_keys, seed=0)]
    if mode == "online":
        return (
            mask_keys,
            [masks],
            [RandomCrop(h, w, in_keys=image_keys + mask_keys, seed=0), pixmix],
        )
    copies_dir = folder / f"augmented-{cfg.aug_copies}"
    if not copies_dir.exists():
        steps = demos.buffer.storage.get(slice(0, n)).select(*image_keys)
        source = steps.clone(False).update(masks.select(*mask_keys))
        augment_dataset(
            source, cfg.aug_copies, cameras=cfg.views, pixmix=pixmix, directory=copies_dir
        )
    from mmil.transforms.augmented_dataset import load_augmented

    copy_keys = [keys.rgb_aug_key(c) for c in cfg.views]
    copies = load_augmented(copies_dir, n).storage.get(slice(0, n)).select(*copy_keys)
    picker = SampleAugmentedCopy(cameras=cfg.views, seed=1)
    return copy_keys, [copies], [picker, RandomCrop(h, w, in_keys=image_keys, seed=0)]


def _buffer(cfg: TrainConfig, mode: str, folder: Path, demos, masks, n):
    run = RunConfig.resolve(cfg, proprio_dim=10)
    extra, sources, transforms = transforms_for(mode, cfg, folder, demos, masks, n)
    return run, make_train_buffer(
        demos, n, run, seed=0, transforms=transforms, extra_obs_keys=extra, sources=sources
    )


def data_cost_ms(cfg: TrainConfig, mode: str, batches: int, folder: Path, demos, masks, n) -> float:
    """Milliseconds of sampling + gathering + transforms per batch, nothing overlapped."""
    _, buffer = _buffer(
        TrainConfig.preset(cfg.preset_name, num_workers=0), mode, folder, demos, masks, n
    )
    buffer.sample()  # warm-up: fractal bank, kernel build
    start = time.perf_counter()
    for _ in range(batches):
        buffer.sample()
    return 1000 * (time.perf_counter() - start) / batches


def measure(preset: str, mode: str, steps: int, folder: Path, demos, masks, n) -> dict:
    cfg = TrainConfig.preset(preset)
    raw_ms = data_cost_ms(cfg, mode, max(steps, 5), folder, demos, masks, n)
    run, buffer = _buffer(cfg, mode, folder, demos, masks, n)
    steps_td = demos.buffer.storage.get(slice(0, n))
    policy = DiffusionPolicy(
        run.policy, Normalizer.fit(steps_td[keys.ACTION], steps_td[keys.PROPRIO])
    )
    optimizer = make_optimizer(policy, cfg)
    ema = make_ema(policy, cfg.ema_power, cfg.ema_max_decay)
    data_s = total_s = 0.0
    for i in range(steps + 2):  # two warm-up steps (allocations, fractal bank, kernel build)
        start = time.perf_counter()
        batch = buffer.sample()
        got = time.perf_counter()
        loss = policy.compute_loss(batch)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        ema.update_parameters(policy)
        if i >= 2:
            data_s += got - start
            total_s += time.perf_counter() - start
    return {
        "preset": preset,
        "mode": mode,
        "steps_per_s": steps / total_s,
        "samples_per_s": steps * cfg.batch_size / total_s,
        "data_ms": 1000 * data_s / steps,
        "raw_data_ms": raw_ms,
        "step_ms": 1000 * total_s / steps,
        "data_share": data_s / total_s,
        "raw_share": raw_ms / (1000 * total_s / steps),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["smoke", "cpu"], help="presets to time")
    parser.add_argument(
        "--modes", nargs="+", default=["crop", "online", "offline"], help="data paths"
    )
    parser.add_argument("--episodes", type=int, default=50, help="synthetic episodes of 60 steps")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per measurement")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets:
            folder = Path(tmp) / preset
            size = TrainConfig.preset(preset).image_size
            demos, masks, n = synthetic_demos(folder, size, episodes=args.episodes)
            for mode in args.modes:
                rows.append(measure(preset, mode, args.steps, folder, demos, masks, n))
                r = rows[-1]
                print(
                    f"{r['preset']:6s} {r['mode']:7s} {r['steps_per_s']:6.2f} steps/s "
                    f"{r['samples_per_s']:8.1f} samples/s  step {r['step_ms']:7.1f} ms  "
                    f"waited for data {r['data_ms']:6.1f} ms ({100 * r['data_share']:4.1f} %); "
                    f"data work {r['raw_data_ms']:6.1f} ms ({100 * r['raw_share']:4.1f} % of the step)",
                    flush=True,
                )
    base = {r["preset"]: r for r in rows if r["mode"] == "crop"}
    for r in rows:
        if r["mode"] != "crop" and r["preset"] in base:
            b = base[r["preset"]]
            print(
                f"{r['preset']}: {r['mode']} data work costs {r['raw_data_ms'] / b['raw_data_ms']:.1f}x the "
                f"crop-only baseline; step time ratio {r['step_ms'] / b['step_ms']:.2f}x"
            )


if __name__ == "__main__":
    main()
