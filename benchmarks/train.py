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
- ``mask``: crop + MaskedFill of the non-task pixels (``--aug mask``, the default recipe, built
  by the trainer's own ``masked_fill_augmentation``; the synthetic demos record no robot mask,
  so only the task masks are kept);
- ``offline``: K augmented copies written once (``augment_dataset``), then
  ``SampleAugmentedCopy`` + crop at sample time.

Usage::

    python benchmarks/train.py                      # cpu preset, 2 threads
    python benchmarks/train.py --presets smoke cpu --steps 10 --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from mmil import keys
from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.core.precision import autocast, cpu_has_fast_bf16
from mmil.policies import DiffusionPolicy, Normalizer
from mmil.trainers.optim import make_ema, make_optimizer
from mmil.trainers.pipeline import make_train_buffer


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
    from mmil.transforms.augment.augmented_dataset import SampleAugmentedCopy, augment_dataset
    from mmil.transforms.augment.pixmix import FractalPixMix
    from mmil.transforms.crop import RandomCrop

    image_keys = [keys.rgb_key(c) for c in cfg.views]
    mask_keys = [keys.mask_key(c) for c in cfg.views]
    h, w = cfg.crop_size
    pixmix = FractalPixMix(
        in_keys=image_keys, mask_keys=mask_keys, num_fractals=cfg.augment.num_fractals,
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
    if mode == "mask":
        from mmil.trainers.augmentation import masked_fill_augmentation

        aug = masked_fill_augmentation(demos, cfg, masks, seed=0)
        return aug.extra_obs_keys, aug.sources, aug.transforms
    copies_dir = folder / f"augmented-{cfg.augment.copies}"
    if not copies_dir.exists():
        steps = demos.buffer.storage.get(slice(0, n)).select(*image_keys)
        source = steps.clone(False).update(masks.select(*mask_keys))
        augment_dataset(
            source, cfg.augment.copies, cameras=cfg.views, pixmix=pixmix, directory=copies_dir
        )
    from mmil.transforms.augment.augmented_dataset import load_augmented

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


def measure(
    preset: str, mode: str, steps: int, folder: Path, demos, masks, n, precision: str = "fp32"
) -> dict:
    cfg = TrainConfig.preset(preset)
    raw_ms = data_cost_ms(cfg, mode, max(steps, 5), folder, demos, masks, n)
    run, buffer = _buffer(cfg, mode, folder, demos, masks, n)
    steps_td = demos.buffer.storage.get(slice(0, n))
    policy = DiffusionPolicy(
        run.policy, Normalizer.fit(steps_td[keys.ACTION], steps_td[keys.PROPRIO])
    )
    optimizer = make_optimizer(policy, cfg)
    ema = make_ema(policy, cfg.optim.ema_power, cfg.optim.ema_max_decay)
    data_s = total_s = 0.0
    for i in range(steps + 2):  # two warm-up steps (allocations, fractal bank, kernel build)
        start = time.perf_counter()
        batch = buffer.sample()
        got = time.perf_counter()
        with autocast(torch.device("cpu"), precision):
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
        "precision": precision,
        "steps_per_s": steps / total_s,
        "samples_per_s": steps * cfg.optim.batch_size / total_s,
        "data_ms": 1000 * data_s / steps,
        "raw_data_ms": raw_ms,
        "step_ms": 1000 * total_s / steps,
        "data_share": data_s / total_s,
        "raw_share": raw_ms / (1000 * total_s / steps),
    }


def print_row(r: dict) -> None:
    print(
        f"{r['preset']:6s} {r['mode']:7s} {r['precision']:4s} {r['steps_per_s']:6.2f} steps/s "
        f"{r['samples_per_s']:8.1f} samples/s  step {r['step_ms']:7.1f} ms  "
        f"waited for data {r['data_ms']:6.1f} ms ({100 * r['data_share']:4.1f} %); "
        f"data work {r['raw_data_ms']:6.1f} ms ({100 * r['raw_share']:4.1f} % of the step)",
        flush=True,
    )


def data_section(args, tmp: Path) -> None:
    """Data paths against the crop-only baseline (fp32, as the baseline figures were taken)."""
    rows = []
    for preset in args.presets:
        folder = tmp / preset
        size = TrainConfig.preset(preset).image_size
        demos, masks, n = synthetic_demos(folder, size, episodes=args.episodes)
        for mode in args.modes:
            rows.append(measure(preset, mode, args.steps, folder, demos, masks, n))
            print_row(rows[-1])
    base = {r["preset"]: r for r in rows if r["mode"] == "crop"}
    for r in rows:
        if r["mode"] != "crop" and r["preset"] in base:
            b = base[r["preset"]]
            print(
                f"{r['preset']}: {r['mode']} data work costs {r['raw_data_ms'] / b['raw_data_ms']:.1f}x the "
                f"crop-only baseline; step time ratio {r['step_ms'] / b['step_ms']:.2f}x"
            )


def precision_section(args, tmp: Path) -> None:
    """The cpu preset's real step (online PixMix) in fp32 (baseline) and bf16, same run."""
    if not cpu_has_fast_bf16():
        print("precision: this CPU reports no AMX/AVX512 bfloat16; bf16 would be emulated")
    folder = tmp / "precision"
    demos, masks, n = synthetic_demos(folder, TrainConfig.preset("cpu").image_size, episodes=20)
    rows = {}
    for precision in ("fp32", "bf16"):
        rows[precision] = measure("cpu", "online", args.steps, folder, demos, masks, n, precision)
        print_row(rows[precision])
    ratio = rows["fp32"]["step_ms"] / rows["bf16"]["step_ms"]
    print(f"cpu preset step: bf16 {ratio:.2f}x the fp32 baseline's speed (goal >= 2.5x)")


# -- contention: the training step beside other processes ---------------------------------------
#: Thread policies compared: (name, extra environment of the worker); the worker picks its thread
#: setting from the name's start.
POLICIES: tuple[tuple[str, dict[str, str]], ...] = (
    ("2 threads (torch default)", {}),
    ("2 threads, OMP_WAIT_POLICY=PASSIVE", {"OMP_WAIT_POLICY": "PASSIVE"}),
    ("1 thread", {}),
    ("adaptive (mmil default)", {}),
)

_TORCH_COMPETITOR = """
import time, torch
torch.set_num_threads(2)
a, w = torch.randn(512, 512), torch.randn(32, 16, 3, 3)
x = torch.randn(8, 16, 64, 64)
end = time.monotonic() + {seconds}
while time.monotonic() < end:
    (a @ a).sum(); torch.nn.functional.conv2d(x, w).sum()
"""
_BUSY_COMPETITOR = """
import time
end = time.monotonic() + {seconds}
while time.monotonic() < end:
    pass
"""


def contention_worker(policy: str, seconds: float) -> None:
    """Subprocess: time cpu-preset training steps (random batch, auto precision) for ``seconds``."""
    from mmil.core.precision import resolve_precision
    from mmil.core.threads import AdaptiveThreads
    from mmil.policies import PolicyConfig, random_batch

    torch.set_flush_denormal(True)
    adaptive = AdaptiveThreads(window_s=2.0) if policy.startswith("adaptive") else None
    if adaptive is None:
        torch.set_num_threads(1 if policy.startswith("1 thread") else 2)
    cfg = PolicyConfig.preset("cpu", method="am", proprio_dim=10)
    torch.manual_seed(0)
    policy_net = DiffusionPolicy(cfg)
    optimizer = torch.optim.AdamW(policy_net.parameters(), lr=1e-4)
    batch = random_batch(cfg, 64)
    device = torch.device("cpu")
    precision = resolve_precision("auto", device)

    def step() -> None:
        with autocast(device, precision):
            loss = policy_net.compute_loss(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    for _ in range(2):
        step()
    done, start = 0, time.monotonic()
    while time.monotonic() - start < seconds:
        if adaptive is not None:
            adaptive.update()
        step()
        done += 1
    print(json.dumps({"steps_per_s": done / (time.monotonic() - start)}))


def _run_worker(policy: str, env: dict[str, str], seconds: float) -> float:
    out = subprocess.run(
        [sys.executable, __file__, "--worker", policy, "--seconds", str(seconds)],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
        timeout=seconds * 20 + 120,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["steps_per_s"]


def contention_report(seconds: float) -> None:
    """Each thread policy quiet, beside a 2-thread torch process, beside a busy loop."""
    competitors = {"quiet": None, "torch x2": _TORCH_COMPETITOR, "busy loop": _BUSY_COMPETITOR}
    print(
        f"contention: cpu preset step, batch 64, {seconds:.0f} s per figure; steps/s (share of quiet)"
    )
    for name, env in POLICIES:
        figures = {}
        for label, code in competitors.items():
            other = None
            if code is not None:
                # Bounded: it stops by itself even if this script dies.
                other = subprocess.Popen(
                    [sys.executable, "-c", code.format(seconds=seconds * 20 + 120)]
                )
                time.sleep(1.0)
            try:
                figures[label] = _run_worker(name, env, seconds)
            finally:
                if other is not None:
                    other.kill()
                    other.wait()
        quiet = figures["quiet"]
        shares = "  ".join(
            f"{label} {v:5.2f} ({100 * v / quiet:3.0f} %)" for label, v in figures.items()
        )
        print(f"{name:36s} {shares}", flush=True)
    print("goals: beside torch x2 >= 70 % of quiet, beside a busy loop >= 80 % (adaptive row)")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=("data", "precision", "contention"),
        default=["data", "precision", "contention"],
        help="what to measure",
    )
    parser.add_argument("--presets", nargs="+", default=["smoke", "cpu"], help="presets to time")
    parser.add_argument(
        "--modes", nargs="+", default=["crop", "online", "mask", "offline"], help="data paths"
    )
    parser.add_argument("--episodes", type=int, default=50, help="synthetic episodes of 60 steps")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per measurement")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="timed seconds per contention measurement"
    )
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        contention_worker(args.worker, args.seconds)
        return
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    with tempfile.TemporaryDirectory() as tmp:
        if "data" in args.sections:
            data_section(args, Path(tmp))
        if "precision" in args.sections:
            precision_section(args, Path(tmp))
    if "contention" in args.sections:
        contention_report(args.seconds)


if __name__ == "__main__":
    main()
