"""bf16 against fp32 training of the same recipe: loss curves and ID success on the same trials.

Takes two finished run directories of ``python -m mmil.train`` that differ only in
``--precision`` (same seed, same data), overlays their loss curves in one PNG, compares the final
loss (the mean of the last ``--tail`` logged values, since single logged values are noisy), and
evaluates both EMA policies on the same ``--episodes`` ID trials (``--seed``), printing the
success rates with Wilson 95 % intervals. The fp32 run is the baseline.

    python -m mmil.train --precision fp32 --run-dir runs/fp32 --no-final-eval
    python -m mmil.train --precision bf16 --run-dir runs/bf16 --no-final-eval
    python benchmarks/precision_numerics.py runs/fp32 runs/bf16 --out docs/figures/precision_loss.png
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import argparse
from pathlib import Path

from mmil.evaluation import evaluate
from mmil.evaluation.results import EvalResult
from mmil.trainers.logs import plot_runs, read_scalar_csv


def final_loss(run_dir: Path, tail: int) -> float:
    values = [v for _, v in read_scalar_csv(run_dir, "loss")][-tail:]
    return sum(values) / len(values)


def id_result(run_dir: Path, episodes: int, seed: int) -> EvalResult:
    """The run's ID evaluation on these trials, computed once and kept beside the run."""
    out = run_dir / f"eval-id-{episodes}-seed{seed}"
    if (out / "results.json").is_file():
        return EvalResult.load_json(out / "results.json")
    return evaluate(run_dir, ["id"], episodes=episodes, seed=seed, out=out, precision="fp32")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("fp32_run", type=Path, help="run trained with --precision fp32")
    parser.add_argument("bf16_run", type=Path, help="the same run with --precision bf16")
    parser.add_argument("--episodes", type=int, default=50, help="ID trials per run")
    parser.add_argument("--seed", type=int, default=1, help="seed of the trials")
    parser.add_argument("--tail", type=int, default=10, help="logged values averaged at the end")
    parser.add_argument("--out", type=Path, default=Path("precision_loss.png"), help="PNG")
    args = parser.parse_args(argv)

    runs = {"fp32": args.fp32_run, "bf16": args.bf16_run}
    plot_runs(runs, args.out, "loss", "training loss, same seed: fp32 vs bf16 autocast")
    print(f"wrote {args.out}")
    losses = {name: final_loss(run, args.tail) for name, run in runs.items()}
    change = losses["bf16"] / losses["fp32"] - 1
    print(
        f"final loss (mean of the last {args.tail} logged): fp32 {losses['fp32']:.5f}, "
        f"bf16 {losses['bf16']:.5f} ({100 * change:+.1f} % against fp32; goal within 10 %)"
    )
    results = {}
    for name, run in runs.items():
        variant = id_result(run, args.episodes, args.seed).variants[0]
        low, high = variant.interval
        results[name] = variant
        print(
            f"{name} ID success {100 * variant.rate:.1f} % [{100 * low:.1f}, {100 * high:.1f}] "
            f"({variant.successes}/{variant.episodes}, seed {args.seed})"
        )
    fp32_low = results["fp32"].interval[0]
    verdict = "not lower" if results["bf16"].interval[1] >= fp32_low else "LOWER"
    print(f"bf16 ID success is {verdict} than fp32 beyond the Wilson intervals")


if __name__ == "__main__":
    main()
