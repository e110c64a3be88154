"""Drive the built-in simulator through a policy server, as a robot's control loop would.

Start a server, then run trials against it::

    python -m mmil.serve --checkpoint runs/RUN &
    python examples/serve_robot.py --trials 30                       # asynchronous, real time
    python examples/serve_robot.py --trials 30 --refill-at 0         # synchronous (mmil.eval's)

Each control step sends the cameras and proprio and executes the action that comes back; with
``--realtime`` (the default with asynchronous chunks) the loop keeps the policy's control rate,
so a chunk that is late makes the robot wait, and the waits are counted. The trials are
``mmil.eval``'s (``--seed``, ``--variant``, index), so ``--refill-at 0`` retraces
``python -m mmil.eval --checkpoint RUN --episodes N --variants VARIANT`` trial for trial.
``--server CHECKPOINT`` starts the server in this process's child instead.
``--compare`` runs the same trials in process (``mmil.evaluate``) too and prints both.
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (MUJOCO_GL before mujoco)

# isort: on

import argparse
import dataclasses
import json
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--endpoint", default="tcp://127.0.0.1:5555")
    parser.add_argument("--token", default=None)
    parser.add_argument("--server", default=None, metavar="CHECKPOINT", help="start one here")
    parser.add_argument("--variant", default="id")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0, help="trial set (mmil.eval's --seed)")
    parser.add_argument(
        "--refill-at",
        type=int,
        default=None,
        help="ask for the next chunk when this many actions are left (0: synchronous; default Ta)",
    )
    parser.add_argument("--realtime", choices=("auto", "yes", "no"), default="auto")
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--compare", action="store_true", help="also run mmil.evaluate")
    parser.add_argument("--out", default=None, help="write the outcomes as JSON here")
    args = parser.parse_args()

    from mmil.envs import make_env
    from mmil.evaluation.trial_seeds import trial_seed
    from mmil.serving.client import ChunkRunner, PolicyClient
    from mmil.serving.sim_robot import run_trials

    server = None
    endpoint = args.endpoint
    if args.server is not None:
        command = [sys.executable, "-m", "mmil.serve", "--checkpoint", args.server]
        server = subprocess.Popen(
            [*command, "--port", "0", "--threads", "1"],  # any free port, printed when bound
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        line = server.stdout.readline()
        print(line.strip())
        found = re.search(r" on (tcp://\S+):", line)
        if found is None:
            raise SystemExit(f"the server did not start: {line}{server.stdout.read()}")
        endpoint = found.group(1)
    try:
        client = PolicyClient(endpoint, token=args.token, timeout_s=120)
        contract = client.contract
        runner = ChunkRunner(client, refill_at=args.refill_at)
        realtime = args.realtime == "yes" or (args.realtime == "auto" and runner.refill_at > 0)
        kwargs = {"max_steps": args.max_steps} if args.max_steps else {}
        env = make_env(
            contract.task, args.variant, image_size=contract.image_size, seed=0, **kwargs
        )
        seeds = [trial_seed(args.seed, args.variant, i) for i in range(args.trials)]
        outcomes = run_trials(runner, env, seeds, realtime=realtime)
        env.close()
        runner.close()
        client.close()
    finally:
        if server is not None:
            server.terminate()
            server.wait(30)
    successes = sum(o.success for o in outcomes)
    latencies = [x for o in outcomes for x in o.latency_s]
    waits = sum(o.waits for o in outcomes)
    steps = sum(o.length for o in outcomes)
    mode = (
        "synchronous" if runner.refill_at == 0 else f"asynchronous (refill at {runner.refill_at})"
    )
    print(
        f"served, {mode}{', real time' if realtime else ''}: {successes}/{len(outcomes)} "
        f"successes on {contract.task}/{args.variant}; chunk round trip p50 "
        f"{statistics.median(latencies) * 1e3:.1f} ms; {waits} of {steps} steps waited for a "
        f"chunk (the first of each episode excluded)"
    )
    summary = {
        "mode": mode,
        "realtime": realtime,
        "successes": successes,
        "trials": [o.to_dict() for o in outcomes],
    }
    if args.compare:
        from mmil.evaluation import evaluate

        if args.server is None:
            raise SystemExit("--compare needs --server CHECKPOINT (the checkpoint to evaluate)")
        with tempfile.TemporaryDirectory() as tmp:  # not the run's own eval/ folder
            result = evaluate(
                args.server,
                [args.variant],
                episodes=args.trials,
                seed=args.seed,
                out=Path(tmp) / "eval",
                env_kwargs=kwargs or None,
            )
        records = result.variants[0].records
        local = sum(r.success for r in records)
        same = sum(r.success == o.success for r, o in zip(records, outcomes))
        print(
            f"in process (mmil.evaluate): {local}/{len(records)} successes; the same outcome on "
            f"{same} of {len(records)} trials"
        )
        summary["in_process"] = [dataclasses.asdict(r) for r in records]
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
