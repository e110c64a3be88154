"""Export a trained policy for runtimes without torch: ``python -m mmil.export onnx RUN_DIR --out DIR``.

Usage::

    python -m mmil.export onnx RUN_DIR --out DIR [--step N] [--sampler dpm] [--inference-steps 8]

Writes the encoder and one denoising step as ONNX graphs, ``policy.json`` (the sampler's
constants, the action normaliser, the run's task, cameras and crop) and ``check.json`` (the
export's largest action difference from the torch policy on random inputs, which must stay
under ``--tolerance``); :class:`mmil.serving.onnx_runtime.OnnxPolicy` runs it with onnxruntime
and numpy. The folder must be new and appears complete or not at all. See docs/SERVING.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from mmil.errors import ConfigError, run_cli
from mmil.policies.config import ROLLOUT_SAMPLERS

#: Export formats.
FORMATS: tuple[str, ...] = ("onnx",)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.export",
        description="Export a checkpoint's EMA policy for a runtime without torch (ONNX).",
    )
    parser.add_argument("format", choices=FORMATS, help="export format")
    parser.add_argument("checkpoint", help="training run directory or a checkpoint/policy .pt")
    parser.add_argument("--out", required=True, help="new folder to write the export into")
    parser.add_argument("--step", type=int, default=None, help="of a run directory, the step")
    parser.add_argument(
        "--sampler", choices=ROLLOUT_SAMPLERS, default=None, help="default: the policy's"
    )
    parser.add_argument(
        "--inference-steps", type=int, default=None, help="denoising steps (default the policy's)"
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help="largest action difference from torch the check accepts (default 1e-3)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for a user error, printed on stderr)."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        import json

        from mmil.evaluation.loading import load_for_evaluation
        from mmil.serving.onnx_export import DEFAULT_TOLERANCE, export_onnx

        tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
        if not tolerance > 0:
            raise ConfigError(f"--tolerance must be > 0, got {args.tolerance}")
        loaded = load_for_evaluation(args.checkpoint, step=args.step)
        notes = {
            "checkpoint": str(loaded.weights or args.checkpoint),
            "step": loaded.step,
            "task": loaded.task,
            "method": loaded.method,
            "env": loaded.env,
            "image_size": list(loaded.image_size),
            "policy_input": list(loaded.crop),
            "aug": loaded.aug,
        }
        out = export_onnx(
            loaded.policy,
            args.out,
            sampler=args.sampler,
            num_steps=args.inference_steps,
            tolerance=tolerance,
            notes=notes,
        )
        check = json.loads((out / "check.json").read_text())
        print(
            f"wrote {out}: encoder.onnx, films.onnx, denoiser.onnx, policy.json; largest action difference "
            f"from torch {check['max_abs_action_diff']:.2g} (tolerance {tolerance:g})"
        )
        return 0

    return run_cli(body, interrupted="nothing was written")


if __name__ == "__main__":
    raise SystemExit(main())
