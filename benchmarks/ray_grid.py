"""Benchmark the Ray launcher: two jobs at once on a loopback cluster against one quiet run.

In one run, on this machine:

1. **baseline**: one cpu-preset run (``--steps``, a few demos, one evaluation trial) trained by
   the local launcher with ``--quiet-threads`` torch threads (default: every core), alone;
2. **grid**: two runs of the same size (rows ``am`` and ``aug``, other seeds) as two Ray tasks
   on a cluster started here on loopback with ``--workers`` one-CPU slots, one thread each.

It prints each run's training step rate (its logged ``steps_per_s`` at the end), each grid
job's rate as a share of the quiet run's (the goal: >= 45 %), the wall time of both phases and
whether the two jobs' training overlapped in time. Needs the ray extra.

Usage: ``python benchmarks/ray_grid.py [--steps 60] [--demos 4] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PICK = "pick_bottle_from_shelf"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rate(run: Path) -> float:
    rows = (run / "logs" / "scalars" / "steps_per_s.csv").read_text().split()
    return float(rows[-1].split(",")[1])


def _window(run: Path) -> tuple[float, float]:
    stamps = []
    for line in (run / "logs" / "job-1.log").read_text().splitlines():
        try:
            stamps.append(time.mktime(time.strptime(line[:19], "%Y-%m-%d %H:%M:%S")))
        except ValueError:
            continue
    return min(stamps), max(stamps)


def _grid(work: Path, rows: str, seeds: str, runs: str, extra: list[str], env: dict) -> float:
    argv = [sys.executable, "-P", "-m", "mmil.experiment", "regions", "--task", PICK]
    argv += ["--rows", rows, "--seeds", seeds, "--episodes", "1", "--variants", "id"]
    argv += ["--set", f"steps={ARGS.steps}", "--set", f"n_demos={ARGS.demos}"]
    argv += ["--runs-dir", str(work / runs), "--out", str(work / f"out-{runs}"), *extra]
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(done.stdout[-3000:] + done.stderr[-3000:])
    return time.perf_counter() - start


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="mmil-ray-grid-"))
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(16), "RAY_ADDRESS": ""}
    threads = ARGS.quiet_threads or os.cpu_count() or 1
    try:
        # The demos first, so that neither phase pays for collecting them.
        collect = [sys.executable, "-P", "-m", "mmil.collect", "--task", PICK]
        collect += [
            "--episodes",
            str(ARGS.demos),
            "--out",
            str(work / "data" / f"{PICK}-id-96x128"),
        ]
        subprocess.run(collect, cwd=work, env=env, check=True, capture_output=True)
        wall_quiet = _grid(work, "am", "0", "quiet", ["--job-threads", str(threads)], env)
        (quiet,) = (work / "quiet").iterdir()
        ray = shutil.which("ray", path=str(Path(sys.executable).parent))
        port = _free_port()
        start = [ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port)]
        start += ["--num-cpus", str(ARGS.workers), "--include-dashboard", "false"]
        subprocess.run([*start, "--disable-usage-stats"], env=env, check=True, capture_output=True)
        try:
            launch = [
                "--launcher",
                "ray",
                "--job-threads",
                "1",
                "--ray-address",
                f"127.0.0.1:{port}",
            ]
            wall_grid = _grid(work, "am,aug", "1", "grid", launch, env)
        finally:
            subprocess.run([ray, "stop", "--force"], env=env, capture_output=True)
        jobs = sorted((work / "grid").iterdir())
        base = _rate(quiet)
        print(f"quiet run ({threads} threads, alone): {base:.2f} steps/s, {wall_quiet:.0f} s wall")
        for run in jobs:
            rate = _rate(run)
            print(
                f"grid job {run.name} (1 thread): {rate:.2f} steps/s = {rate / base:.0%} of the quiet run"
            )
        windows = sorted(_window(run) for run in jobs)
        overlap = all(b[0] < a[1] for a, b in zip(windows, windows[1:]))
        print(f"grid of {len(jobs)} jobs: {wall_grid:.0f} s wall; the jobs ran at once: {overlap}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--demos", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quiet-threads", type=int, default=0)
    ARGS = parser.parse_args()
    main()
