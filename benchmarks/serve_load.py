"""Benchmark the policy server on loopback: round trip against the in-process chunk, and load.

In one run, with one policy (a checkpoint, or by default an untrained cpu-preset ``am`` policy
at 96x128: the timing does not depend on the weights), torch at ``--threads`` threads on both
sides:

1. **in process**: the server's own work for one ``act`` request without sockets
   (``PolicyServer.handle``: the observation check, the centre crop, the history and the
   chunk), median over ``--requests`` calls;
2. **round trip**: the same request from a :class:`~mmil.serving.client.PolicyClient` to
   ``python -m mmil.serve`` in another process over 127.0.0.1: p50 / p99, p50 minus (1), and
   per request the round trip minus the server's own compute time (its ``compute_s``: the
   wire, the codecs and the server's loop, free of the two processes' speed differences);
3. **load**: ``--clients`` clients (threads, each its own session and socket) sending
   ``--requests`` requests each at once: latency p50 / p95 / p99, throughput, failed requests,
   the batch sizes the server formed, and the server's resident memory after the warm-up and at
   the end (from /proc).

Usage: ``python benchmarks/serve_load.py [--checkpoint RUN] [--clients 4] [--requests 200]``.
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401

# isort: on

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch

from mmil.evaluation.loading import load_for_evaluation
from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy
from mmil.serving.client import PolicyClient
from mmil.serving.server import PolicyServer
from mmil.serving.wire import PROTOCOL_VERSION


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _observation(contract, rng: np.random.Generator) -> dict:
    h, w = contract.image_size
    cams = {c: {"rgb": rng.integers(0, 256, (3, h, w), dtype=np.uint8)} for c in contract.cameras}
    return {
        "cameras": cams,
        "proprio": rng.standard_normal(contract.proprio_dim).astype(np.float32),
    }


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--requests", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the server")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint
        if checkpoint is None:
            torch.manual_seed(0)
            extra = {"task": "pick_bottle_from_shelf", "image_size": [96, 128], "aug": "fractal"}
            cfg = PolicyConfig.preset("cpu", method="am", proprio_dim=9, extra=extra)
            checkpoint = str(save_policy(Path(tmp) / "policy.pt", DiffusionPolicy(cfg)))
        print(
            f"policy: {args.checkpoint or 'untrained cpu preset (am, 96x128)'}; torch threads {args.threads}"
        )

        # 1. In process: the server's work without sockets.
        local = PolicyServer(load_for_evaluation(checkpoint), port=0)
        rng = np.random.default_rng(0)
        session = local.handle({"v": PROTOCOL_VERSION, "id": 0, "op": "reset"})["session"]
        obs = _observation(local.contract, rng)
        request = {
            "v": PROTOCOL_VERSION,
            "id": 1,
            "op": "act",
            "session": session,
            "observations": [obs],
        }
        local.handle(request)
        times = []
        for _ in range(args.requests):
            start = time.perf_counter()
            reply = local.handle(request)
            times.append(time.perf_counter() - start)
            assert reply["ok"], reply
        in_process = statistics.median(times)
        print(f"in process: p50 {in_process * 1e3:.2f} ms, p99 {_pct(times, 99) * 1e3:.2f} ms")
        del local

        # 2. and 3. Over loopback, the server in its own process.
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
        server = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "mmil.serve",
                "--checkpoint",
                checkpoint,
                "--port",
                "0",  # any free port: the server prints the one it bound
                "--threads",
                str(args.threads),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        try:
            line = server.stdout.readline()
            found = re.search(r" on (tcp://\S+):", line)
            if found is None:
                raise SystemExit(f"the server did not start: {line}{server.stdout.read()}")
            endpoint = found.group(1)
            with PolicyClient(endpoint, timeout_s=60) as client:
                client.reset(episode_seed=0)
                client.act(obs)
                rtts, overheads = [], []
                for _ in range(args.requests):
                    chunk = client.act(obs)
                    rtts.append(chunk.latency_s)
                    overheads.append(chunk.latency_s - chunk.compute_s)
            p50 = statistics.median(rtts)
            print(
                f"round trip, 1 client: p50 {p50 * 1e3:.2f} ms, p99 {_pct(rtts, 99) * 1e3:.2f} ms; "
                f"p50 - in process = {(p50 - in_process) * 1e3:.2f} ms (two processes' timings); "
                f"per request, round trip - the server's compute: p50 "
                f"{statistics.median(overheads) * 1e3:.2f} ms, p99 {_pct(overheads, 99) * 1e3:.2f} ms"
            )
            rss_start = _rss_mb(server.pid)
            latencies: list[list[float]] = [[] for _ in range(args.clients)]
            batches: list[int] = []
            failures = []

            def run(i: int) -> None:
                gen = np.random.default_rng(i + 1)
                try:
                    with PolicyClient(endpoint, timeout_s=60) as c:
                        c.reset(episode_seed=i)
                        for _ in range(args.requests):
                            reply = c.request(
                                "act",
                                session=c.session,
                                observations=[_observation(c.contract, gen)],
                            )
                            latencies[i].append(reply["latency_s"])
                            batches.append(int(reply["batch"]))
                except Exception as exc:  # counted, the run goes on
                    failures.append(repr(exc))

            threads = [threading.Thread(target=run, args=(i,)) for i in range(args.clients)]
            start = time.perf_counter()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            wall = time.perf_counter() - start
            rss_end = _rss_mb(server.pid)
            every = [x for per in latencies for x in per]
            q50, q95, q99 = (_pct(every, q) for q in (50, 95, 99))
            counts = {b: batches.count(b) for b in sorted(set(batches))}
            print(
                f"load, {args.clients} clients x {args.requests} requests: {len(every)} answered, "
                f"{len(failures)} failed; p50 {q50 * 1e3:.2f} ms, p95 {q95 * 1e3:.2f} ms, "
                f"p99 {q99 * 1e3:.2f} ms (p99 / p50 {q99 / q50:.2f}); "
                f"{len(every) / wall:.1f} requests/s; batch sizes {counts}"
            )
            print(f"server memory: {rss_start:.0f} MB after warm-up, {rss_end:.0f} MB at the end")
            for failure in failures[:5]:
                print("failure:", failure)
        finally:
            server.terminate()
            server.wait(30)


if __name__ == "__main__":
    main()
