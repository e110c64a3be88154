"""mmil beside LeRobot's Diffusion Policy on this machine: training steps/s, chunk latency, memory.

Both policies are built to one architecture (``ARCH`` below: two cameras, a ResNet18 trunk with
GroupNorm and no pretrained weights per camera, a spatial softmax of 32 keypoints, the UNet1D
(256, 512, 1024) with kernel 5, 8 groups and a 128-d step embedding, FiLM scale and bias,
To/Ta/Tp 2/8/16, 96x128 frames randomly cropped to 88x116 in training and centre-cropped at
inference, DDPM with 100 squaredcos_cap_v2 steps and epsilon prediction, DDIM with 8 steps at
inference, batch 64, AdamW 1e-4 betas (0.95, 0.999)) and fed the same synthetic batches, written
once by this script to an ``.npz`` that both workers read. Each framework runs in its own process
(so each peak RSS is its own) with the same thread count:

- mmil in this interpreter: ``DiffusionPolicy`` with method ``original`` (no attention, no VIB:
  the plain Diffusion Policy), the training crop (``mmil.transforms.RandomCrop``) timed inside the
  step as LeRobot's crop is inside its forward;
- LeRobot 0.4.4 in its own virtual environment (its chunk timed as a rollout's first chunk:
  ``reset()`` then ``select_action``, which fills its observation queues and samples a chunk) (it pins torch < 2.11, mmil's venv has a newer
  one): ``--lerobot-python`` names its interpreter; without it the script creates
  ``--lerobot-env`` (default ``.venv-lerobot``) with ``pip install lerobot==0.4.4`` when absent.

Timed per framework, medians after warm-up: one training step (forward with the crop, backward,
AdamW step; no EMA in either), a chunk at batch 1 (``predict_action_chunk``, 8 DDIM steps,
``eval()``), the share of each that the cameras' encoders take (their forward and backward alone
in training, their forward at inference: the rest is the UNet, the sampler and the optimiser), and
the process's peak RSS (and its rise over the RSS after import). The ratios
mmil / LeRobot are printed; the table of what differs (architecture or implementation) is in
docs/PEERS.md. mmil's cpu preset (small CNN with attention, UNet (64, 128, 256), 8 DPM-Solver++
steps) is timed too, with no LeRobot counterpart (LeRobot's trunks are torchvision ResNets).

Usage::

    python benchmarks/peers.py [--threads 2] [--steps 5] [--chunks 20] [--rounds 3]
        [--lerobot-python PATH]...
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

#: The shared architecture and optimisation (names are this script's; each worker maps them).
ARCH: dict = {
    "cameras": ["head", "in_hand"],
    "frame": [96, 128],
    "crop": [88, 116],
    "state_dim": 8,
    "action_dim": 7,
    "n_obs_steps": 2,
    "n_action_steps": 8,
    "horizon": 16,
    "keypoints": 32,
    "down_dims": [256, 512, 1024],
    "kernel_size": 5,
    "n_groups": 8,
    "step_embed_dim": 128,
    "train_timesteps": 100,
    "inference_steps": 8,
    "batch": 64,
    "lr": 1e-4,
    "betas": [0.95, 0.999],
    "weight_decay": 1e-6,
}
LEROBOT_VERSION = "0.4.4"


def write_batches(path: Path, arch: dict, count: int, seed: int = 0) -> None:
    """``count`` training batches and one batch-1 observation, as numpy arrays."""
    rng = np.random.default_rng(seed)
    b, to, tp = arch["batch"], arch["n_obs_steps"], arch["horizon"]
    h, w = arch["frame"]
    arrays = {}
    for i in range(count):
        for cam in arch["cameras"]:
            arrays[f"{i}/rgb/{cam}"] = rng.integers(0, 256, (b, to, 3, h, w), dtype=np.uint8)
        arrays[f"{i}/state"] = rng.uniform(-1, 1, (b, to, arch["state_dim"])).astype(np.float32)
        arrays[f"{i}/action"] = rng.uniform(-1, 1, (b, tp, arch["action_dim"])).astype(np.float32)
    for cam in arch["cameras"]:
        arrays[f"obs/rgb/{cam}"] = rng.integers(0, 256, (1, to, 3, h, w), dtype=np.uint8)
    arrays["obs/state"] = rng.uniform(-1, 1, (1, to, arch["state_dim"])).astype(np.float32)
    np.savez(path, count=np.asarray(count), **arrays)


def peak_rss_mb() -> float:
    """Peak resident set of this process (Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def time_training(policy, step, vision_step, args: argparse.Namespace) -> tuple[list, list]:
    """Warm-up, then the timed steps and the encoders-only steps, in train mode; leaves the
    policy in eval mode for the chunks."""
    policy.train()
    timed(step, args.warmup)
    train = timed(step, args.steps)
    vision = timed(vision_step, max(1, args.steps // 2))
    policy.eval()
    return train, vision


# --- workers (each imports only its own framework) -------------------------------------------


def mmil_policy(arch: dict, preset: str):
    from mmil.policies import DiffusionPolicy, PolicyConfig

    if preset == "cpu":
        cfg = PolicyConfig.preset("cpu", method="am", proprio_dim=arch["state_dim"])
    else:
        cfg = PolicyConfig(
            method="original",
            views=tuple(arch["cameras"]),
            encoder="resnet18_gn",
            pooling="spatial_softmax",
            image_shape=tuple(arch["crop"]),
            proprio_dim=arch["state_dim"],
            action_dim=arch["action_dim"],
            n_obs_steps=arch["n_obs_steps"],
            n_action_steps=arch["n_action_steps"],
            horizon=arch["horizon"],
            feature_dim=2 * arch["keypoints"],
            num_keypoints=arch["keypoints"],
            down_dims=tuple(arch["down_dims"]),
            kernel_size=arch["kernel_size"],
            n_groups=arch["n_groups"],
            diffusion_step_embed_dim=arch["step_embed_dim"],
            num_train_timesteps=arch["train_timesteps"],
            num_inference_steps=arch["inference_steps"],
            sampler="ddim",
        )
    return DiffusionPolicy(cfg)


def run_mmil(arch: dict, data: np.lib.npyio.NpzFile, args: argparse.Namespace) -> dict:
    import torch
    from tensordict import TensorDict

    from mmil.keys import ACTION, PROPRIO, rgb_key
    from mmil.transforms import RandomCrop

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rss_import = current_rss_mb()
    policy = mmil_policy(arch, args.preset)
    cfg = policy.config
    cams = list(cfg.views)
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=arch["lr"], betas=tuple(arch["betas"]),
        weight_decay=arch["weight_decay"],
    )  # fmt: skip
    crop = RandomCrop(*cfg.image_shape, in_keys=[rgb_key(c) for c in cams], seed=0)
    count = int(data["count"])

    def batch(i: int) -> TensorDict:
        values = {rgb_key(c): torch.from_numpy(data[f"{i}/rgb/{c}"]) for c in cams}
        values[PROPRIO] = torch.from_numpy(data[f"{i}/state"])
        values[ACTION] = torch.from_numpy(data[f"{i}/action"])
        return TensorDict(values, batch_size=[arch["batch"]])

    batches = [batch(i) for i in range(count)]
    state = {"i": 0}

    def step() -> None:
        td = crop(batches[state["i"] % count].clone(False))
        state["i"] += 1
        loss = policy.compute_loss(td)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def vision_step() -> None:  # the encoders' forward and backward alone
        td = crop(batches[0].clone(False))
        policy.encode(td).global_cond.sum().backward()
        optimizer.zero_grad(set_to_none=True)

    train, vision = time_training(policy, step, vision_step, args)
    h, w = cfg.image_shape
    fh, fw = arch["frame"]
    top, left = (fh - h) // 2, (fw - w) // 2
    obs = {rgb_key(c): torch.from_numpy(data[f"obs/rgb/{c}"])[..., top : top + h, left : left + w]
           for c in cams}  # fmt: skip
    obs = TensorDict({**obs, PROPRIO: torch.from_numpy(data["obs/state"])}, batch_size=[1])
    gen = torch.Generator().manual_seed(0)
    timed(lambda: policy.predict_action_chunk(obs, gen), 2)
    chunk = timed(lambda: policy.predict_action_chunk(obs, gen), args.chunks)
    with torch.inference_mode():
        encode = timed(lambda: policy.encode(obs), args.chunks)
    return {
        "framework": f"mmil ({args.preset})",
        "torch": torch.__version__,
        "params": sum(p.numel() for p in policy.parameters()),
        "train_s": statistics.median(train),
        "chunk_s": statistics.median(chunk),
        "train_vision_s": statistics.median(vision),
        "chunk_vision_s": statistics.median(encode),
        "inference": f"{cfg.sampler}-{cfg.num_inference_steps}",
        "peak_rss_mb": peak_rss_mb(),
        "rss_after_import_mb": rss_import,
    }


def run_lerobot(arch: dict, data: np.lib.npyio.NpzFile, args: argparse.Namespace) -> dict:
    import lerobot
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rss_import = current_rss_mb()
    h, w = arch["frame"]
    image_keys = [f"observation.images.{c}" for c in arch["cameras"]]
    inputs = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)) for k in image_keys}
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(arch["state_dim"],))
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(arch["action_dim"],))}
    config = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        n_obs_steps=arch["n_obs_steps"],
        horizon=arch["horizon"],
        n_action_steps=arch["n_action_steps"],
        vision_backbone="resnet18",
        crop_shape=tuple(arch["crop"]),
        crop_is_random=True,
        pretrained_backbone_weights=None,
        use_group_norm=True,
        spatial_softmax_num_keypoints=arch["keypoints"],
        use_separate_rgb_encoder_per_camera=True,
        down_dims=tuple(arch["down_dims"]),
        kernel_size=arch["kernel_size"],
        n_groups=arch["n_groups"],
        diffusion_step_embed_dim=arch["step_embed_dim"],
        use_film_scale_modulation=True,
        noise_scheduler_type="DDIM",
        num_train_timesteps=arch["train_timesteps"],
        beta_schedule="squaredcos_cap_v2",
        prediction_type="epsilon",
        clip_sample=True,
        clip_sample_range=1.0,
        num_inference_steps=arch["inference_steps"],
    )
    policy = DiffusionPolicy(config)
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=arch["lr"], betas=tuple(arch["betas"]),
        weight_decay=arch["weight_decay"],
    )  # fmt: skip
    count = int(data["count"])

    def batch(i: int) -> dict:
        # LeRobot's processors hand the policy float images in [0, 1] (normalised by its
        # pre-processor, which is not timed here, as mmil's uint8 -> [-1, 1] is inside its step).
        out = {
            k: torch.from_numpy(data[f"{i}/rgb/{c}"]) for k, c in zip(image_keys, arch["cameras"])
        }
        out["observation.state"] = torch.from_numpy(data[f"{i}/state"])
        out["action"] = torch.from_numpy(data[f"{i}/action"])
        out["action_is_pad"] = torch.zeros(arch["batch"], arch["horizon"], dtype=torch.bool)
        return out

    batches = [batch(i) for i in range(count)]
    state = {"i": 0}

    def step() -> None:
        raw = batches[state["i"] % count]
        state["i"] += 1
        item = {k: (v.float() / 255 if k in image_keys else v) for k, v in raw.items()}
        loss, _ = policy.forward(item)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def stacked(item: dict) -> dict:  # what DiffusionPolicy.forward hands its model
        out = dict(item)
        out["observation.images"] = torch.stack([item[k] for k in image_keys], dim=-4)
        return out

    def vision_step() -> None:  # the encoders' forward and backward alone
        item = {k: (v.float() / 255 if k in image_keys else v) for k, v in batches[0].items()}
        policy.diffusion._prepare_global_conditioning(stacked(item)).sum().backward()
        optimizer.zero_grad(set_to_none=True)

    train, vision = time_training(policy, step, vision_step, args)
    # LeRobot 0.4.4's predict_action_chunk reads its observation queues, which select_action
    # fills (the first observation copied To times): a rollout's first chunk, as it runs.
    obs = {
        k: torch.from_numpy(data[f"obs/rgb/{c}"][:, -1]).float() / 255
        for k, c in zip(image_keys, arch["cameras"])
    }
    obs["observation.state"] = torch.from_numpy(data["obs/state"][:, -1])

    def chunk() -> None:
        policy.reset()
        policy.select_action(dict(obs))

    timed(chunk, 2)
    chunks = timed(chunk, args.chunks)
    window = {k: torch.from_numpy(data[f"obs/rgb/{c}"]).float() / 255
              for k, c in zip(image_keys, arch["cameras"])}  # fmt: skip
    window["observation.state"] = torch.from_numpy(data["obs/state"])
    with torch.inference_mode():
        encode = timed(lambda: policy.diffusion._prepare_global_conditioning(stacked(window)),
                       args.chunks)  # fmt: skip
    return {
        "framework": f"lerobot {lerobot.__version__}",
        "torch": torch.__version__,
        "params": sum(p.numel() for p in policy.parameters()),
        "train_s": statistics.median(train),
        "chunk_s": statistics.median(chunks),
        "train_vision_s": statistics.median(vision),
        "chunk_vision_s": statistics.median(encode),
        "inference": f"ddim-{arch['inference_steps']}",
        "peak_rss_mb": peak_rss_mb(),
        "rss_after_import_mb": rss_import,
    }


# --- the driver ------------------------------------------------------------------------------


def lerobot_pythons(args: argparse.Namespace) -> list[str]:
    """The LeRobot interpreters: ``--lerobot-python`` (each), or ``--lerobot-env`` (created if
    absent)."""
    if args.lerobot_python:
        return args.lerobot_python
    env = Path(args.lerobot_env)
    python = env / "bin" / "python"
    if not python.exists():
        print(f"creating {env} with lerobot=={LEROBOT_VERSION} (a few minutes) ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(env)], check=True)
        pip = [str(python), "-m", "pip", "install", "-q"]
        subprocess.run([*pip, f"lerobot=={LEROBOT_VERSION}"], check=True)
    return [str(python)]


def worker(python: str, name: str, batches: Path, args: argparse.Namespace, out: Path) -> dict:
    cmd = [
        python, __file__, "--worker", name, "--batches", str(batches), "--out", str(out),
        "--threads", str(args.threads), "--steps", str(args.steps), "--warmup",
        str(args.warmup), "--chunks", str(args.chunks), "--preset", args.preset,
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads)}
    subprocess.run(cmd, check=True, env=env)
    return json.loads(out.read_text())


def merge_rounds(rounds: list[dict]) -> dict:
    """One row from a worker's rounds: the median of each timing, the largest peak RSS, and the
    spread of the training step over the rounds."""
    row = dict(rounds[0])
    for key in ("train_s", "chunk_s", "train_vision_s", "chunk_vision_s"):
        row[key] = statistics.median(r[key] for r in rounds)
    row["train_spread"] = (min(r["train_s"] for r in rounds), max(r["train_s"] for r in rounds))
    row["chunk_spread"] = (min(r["chunk_s"] for r in rounds), max(r["chunk_s"] for r in rounds))
    row["peak_rss_mb"] = max(r["peak_rss_mb"] for r in rounds)
    row["rss_after_import_mb"] = min(r["rss_after_import_mb"] for r in rounds)
    return row


def print_table(rows: list[dict]) -> None:
    print(
        "| framework | torch | params (M) | train step (s) [rounds' range] | steps/s | "
        "chunk (ms) [range] | vision share of step / chunk | peak RSS (MB) (+ over import) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        (t0, t1), (c0, c1) = r["train_spread"], r["chunk_spread"]
        print(
            f"| {r['framework']} | {r['torch']} | {r['params'] / 1e6:.1f} | {r['train_s']:.2f} "
            f"[{t0:.2f}, {t1:.2f}] | {1 / r['train_s']:.2f} | {r['chunk_s'] * 1e3:.0f} "
            f"[{c0 * 1e3:.0f}, {c1 * 1e3:.0f}] ({r['inference']}) | "
            f"{r['train_vision_s'] / r['train_s']:.0%} / {r['chunk_vision_s'] / r['chunk_s']:.0%} | "
            f"{r['peak_rss_mb']:.0f} "
            f"(+{r['peak_rss_mb'] - r['rss_after_import_mb']:.0f}) |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch threads of both workers")
    parser.add_argument("--steps", type=int, default=5, help="timed training steps")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--chunks", type=int, default=20, help="timed chunks at batch 1")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of workers")
    parser.add_argument(
        "--lerobot-python",
        action="append",
        help="interpreter with lerobot (repeat it to time LeRobot under several torch builds, "
        "e.g. its own venv and one that reuses mmil's torch)",
    )
    parser.add_argument("--lerobot-env", default=".venv-lerobot", help="venv to create if needed")
    parser.add_argument("--skip-cpu-preset", action="store_true", help="no mmil cpu-preset row")
    parser.add_argument("--worker", choices=["mmil", "lerobot"], help=argparse.SUPPRESS)
    parser.add_argument("--batches", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--preset", default="arch", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        data = np.load(args.batches)
        run = run_mmil if args.worker == "mmil" else run_lerobot
        args.out.write_text(json.dumps(run(ARCH, data, args)))
        return 0

    pythons = lerobot_pythons(args)
    with tempfile.TemporaryDirectory() as tmp:
        batches = Path(tmp) / "batches.npz"
        write_batches(batches, ARCH, count=max(2, min(args.steps + args.warmup, 4)))
        jobs = [("mmil", sys.executable, "arch")]
        jobs += [("lerobot", python, "arch") for python in pythons]
        if not args.skip_cpu_preset:
            jobs.append(("mmil", sys.executable, "cpu"))
        # Rounds interleave the workers, so that a slow spell of a shared machine lands on
        # every framework alike; each row is the median over the rounds of its medians.
        results: list[list[dict]] = [[] for _ in jobs]
        for _ in range(args.rounds):
            for i, (name, python, preset) in enumerate(jobs):
                args.preset = preset
                out = Path(tmp) / f"{i}.json"
                results[i].append(worker(python, name, batches, args, out))
        rows = [merge_rounds(r) for r in results]
        ours, peers = rows[0], rows[1 : 1 + len(pythons)]
    print(f"\n{args.threads} thread(s), batch {ARCH['batch']}, {args.steps} timed steps and "
          f"{args.chunks} timed chunks per round, {args.rounds} rounds")  # fmt: skip
    print_table(rows)
    for theirs in peers:
        print(
            f"\nmmil / {theirs['framework']} (torch {theirs['torch']}) at the same architecture: "
            f"training steps/s {theirs['train_s'] / ours['train_s']:.2f}x, chunk latency "
            f"{ours['chunk_s'] / theirs['chunk_s']:.2f} of LeRobot's "
            f"({theirs['chunk_s'] / ours['chunk_s']:.2f}x faster), peak RSS "
            f"{ours['peak_rss_mb'] / theirs['peak_rss_mb']:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
