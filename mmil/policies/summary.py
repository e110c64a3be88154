"""Print a policy preset's parameter counts per component.

Usage: ``python -m mmil.policies.summary --preset paper [--method am] [--pooling avgpool
--feature-dim 512]``. Nothing is trained or downloaded; the network is only built.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from torch import nn

from mmil.policies.config import METHODS, POOLINGS, PRESETS, PolicyConfig
from mmil.policies.policy import DiffusionPolicy


def count(module: nn.Module | None) -> int:
    """Number of parameters of ``module`` (0 for None)."""
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def component_counts(policy: DiffusionPolicy) -> dict[str, int]:
    """Parameter count per component: each camera's trunk/attention/pooling/VIB, UNet, total."""
    counts: dict[str, int] = {}
    for cam, encoder in policy.encoders.items():
        counts[f"{cam}.trunk"] = count(encoder.trunk)
        counts[f"{cam}.attention"] = count(encoder.attention)
        counts[f"{cam}.pooling"] = count(encoder.pool)
        counts[f"{cam}.vib"] = count(encoder.vib)
    counts["vision (trunks)"] = sum(count(e.trunk) for e in policy.encoders.values())
    counts["vision (all encoders)"] = count(policy.encoders)
    counts["unet"] = count(policy.unet)
    counts["total"] = count(policy)
    return counts


def format_counts(config: PolicyConfig, counts: dict[str, int]) -> str:
    lines = [
        f"method={config.method} views={','.join(config.views)} encoder={config.encoder} "
        f"pooling={config.pooling} feature_dim={config.feature_dim} image={config.image_shape} "
        f"down_dims={config.down_dims} global_cond={config.global_cond_dim}",
    ]
    lines += [f"  {name:<24} {n:>12,d}  ({n / 1e6:7.2f} M)" for name, n in counts.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.policies.summary", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--preset", choices=PRESETS, default="paper")
    parser.add_argument("--method", choices=METHODS, default="am")
    parser.add_argument("--pooling", choices=POOLINGS, default=None)
    parser.add_argument("--feature-dim", type=int, default=None)
    parser.add_argument("--proprio-dim", type=int, default=None)
    args = parser.parse_args(argv)
    overrides: dict[str, object] = {"method": args.method}
    for name in ("pooling", "feature_dim", "proprio_dim"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    config = PolicyConfig.preset(args.preset, **overrides)
    print(format_counts(config, component_counts(DiffusionPolicy(config))))


if __name__ == "__main__":
    main()
