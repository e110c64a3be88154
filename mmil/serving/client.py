"""The robot side: a policy client and an asynchronous chunk runner, without torch or MuJoCo.

:class:`PolicyClient` talks to ``python -m mmil.serve`` (one episode at a time per client):
``reset()``, ``observe(obs)`` for frames between chunks, ``act(obs)`` for the next chunk.
:class:`ChunkRunner` turns chunks into one action per control step; with ``refill_at=k`` it asks
for the next chunk while the current one still has ``k`` actions left, and installs it when it
arrives, time-aligned (actions for the steps that passed while it was computed are skipped), so
the robot waits only when a chunk takes longer than ``k`` control steps. ``refill_at=0`` is the
synchronous loop of ``mmil.eval``: the same actions, in the same order, as the in-process actor.

Imports numpy, pyzmq and msgpack only: on a robot computer install them and mmil without its
dependencies (``pip install --no-deps mmil && pip install numpy pyzmq msgpack``).

Examples:
    >>> client = PolicyClient("tcp://127.0.0.1:5555")      # doctest: +SKIP
    >>> runner = ChunkRunner(client, refill_at=4)          # doctest: +SKIP
    >>> runner.reset(episode_seed=0)                       # doctest: +SKIP
    >>> action = runner.step(observation)                  # doctest: +SKIP
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mmil.errors import ConfigError, MissingDependencyError, ProtocolError, ServerUnavailableError

from .contract import PolicyContract, check_observation
from .wire import PROTOCOL_VERSION, decode, encode

#: Observations one ``act`` request may carry (the server's limit).
MAX_FRAMES = 64


def _zmq() -> Any:
    try:
        import zmq
    except ImportError as exc:
        raise MissingDependencyError(
            "the policy client needs pyzmq and msgpack: pip install pyzmq msgpack numpy"
        ) from exc
    return zmq


@dataclass
class Chunk:
    """One reply to ``act``.

    Attributes:
        actions: float32 [n, A]: the actions from the time of the request's newest observation
            on; the first ``n_action_steps`` make the chunk.
        n_action_steps: Ta of the served policy.
        latency_s: the round trip the client measured.
        compute_s: the server's time from receiving the request to having the actions.
        index: the session's chunk count (0 for an episode's first).
    """

    actions: np.ndarray
    n_action_steps: int
    latency_s: float
    compute_s: float
    index: int


class PolicyClient:
    """A connection to a policy server, holding one episode (session) at a time.

    Args:
        endpoint: the server's ``tcp://host:port``.
        token: the server's shared token, if it has one.
        timeout_s: how long a request waits for its reply before
            :class:`~mmil.errors.ServerUnavailableError` (the socket is then rebuilt, so the
            next request reconnects to a server that is back).
        check: check observations against the contract before sending them.
    """

    def __init__(
        self,
        endpoint: str = "tcp://127.0.0.1:5555",
        token: str | None = None,
        timeout_s: float = 10.0,
        check: bool = True,
    ) -> None:
        if timeout_s <= 0:
            raise ConfigError(f"timeout_s must be > 0, got {timeout_s}")
        self.endpoint, self.token, self.timeout_s, self.check = endpoint, token, timeout_s, check
        self._context: Any = None
        self._socket: Any = None
        self._next_id = 0
        self._contract: PolicyContract | None = None
        self._frames: list[dict[str, Any]] = []
        self.session: str | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ transport
    def _connect(self) -> Any:
        zmq = _zmq()
        if self._context is None:
            self._context = zmq.Context()
        if self._socket is None:
            sock = self._context.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 0)
            sock.connect(self.endpoint)
            self._socket = sock
        return self._socket

    def _drop_socket(self) -> None:
        if self._socket is not None:
            self._socket.close(0)
            self._socket = None

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """Send one request and return its reply's fields (an error reply raises
        :class:`~mmil.errors.ProtocolError` with the server's field and expectation)."""
        with self._lock:  # one request at a time on the socket
            sock = self._connect()
            self._next_id += 1
            request_id = self._next_id
            message = {"v": PROTOCOL_VERSION, "id": request_id, "op": op, **fields}
            if self.token is not None:
                message["token"] = self.token
            start = time.perf_counter()
            sock.send(encode(message))
            deadline = start + self.timeout_s
            while True:
                left = deadline - time.perf_counter()
                if left <= 0 or not sock.poll(int(left * 1000) + 1):
                    self._drop_socket()
                    raise ServerUnavailableError(
                        f"no reply from the policy server at {self.endpoint} within "
                        f"{self.timeout_s:g} s to {op!r}: is `python -m mmil.serve` running "
                        "there? The next request reconnects"
                    )
                reply = decode(sock.recv())
                if reply.get("id") == request_id:  # an older, timed-out request's reply is skipped
                    break
            reply["latency_s"] = time.perf_counter() - start
        if not reply.get("ok"):
            error = reply.get("error") or {}
            raise ProtocolError(
                f"server: {error.get('message', 'error without a message')}",
                field=error.get("field", ""),
                expected=error.get("expected"),
            )
        return reply

    # ------------------------------------------------------------------ episode
    @property
    def contract(self) -> PolicyContract:
        """The served policy's contract (asked once)."""
        if self._contract is None:
            self._contract = PolicyContract.from_dict(self.request("contract")["contract"])
        return self._contract

    def reset(self, episode_seed: int | None = None) -> None:
        """Start a new episode (``episode_seed`` seeds its sampling noise, as in ``mmil.eval``)."""
        fields: dict[str, Any] = {"episode_seed": episode_seed}
        if self.session is not None:
            fields["session"] = self.session
        self.session = self.request("reset", **fields)["session"]
        self._frames = []

    def observe(self, observation: dict[str, Any]) -> None:
        """Buffer a frame between chunks (sent with the next :meth:`act`)."""
        if self.check:
            check_observation(observation, self.contract)
        self._frames.append(observation)
        contract = self.contract
        if not contract.every_frame:
            del self._frames[: -contract.n_obs_steps]
        elif len(self._frames) > MAX_FRAMES:
            raise ProtocolError(
                f"{len(self._frames)} frames buffered since the last chunk; this server tracks "
                f"masks and needs every frame, at most {MAX_FRAMES} per request: call act() "
                "at least every Ta steps",
                field="observations",
            )

    def take_frames(self) -> list[dict[str, Any]]:
        """The buffered frames, emptied (what the next ``act`` request carries)."""
        frames, self._frames = self._frames, []
        return frames

    def send_act(self, frames: list[dict[str, Any]]) -> Chunk:
        """The ``act`` request for ``frames`` (oldest first)."""
        if self.session is None:
            raise ConfigError("call reset() before act(): the client has no episode")
        reply = self.request("act", session=self.session, observations=frames)
        return Chunk(
            actions=np.asarray(reply["actions"], dtype=np.float32),
            n_action_steps=int(reply["n_action_steps"]),
            latency_s=float(reply["latency_s"]),
            compute_s=float(reply["compute_s"]),
            index=int(reply["chunk"]),
        )

    def act(self, observation: dict[str, Any] | None = None) -> Chunk:
        """The next chunk, from the buffered frames and ``observation`` (the newest)."""
        if observation is not None:
            self.observe(observation)
        frames = self.take_frames()
        if not frames:
            raise ConfigError("act() needs an observation: none given and none buffered")
        return self.send_act(frames)

    def close(self) -> None:
        """End the session on the server (if it is reachable) and close the socket."""
        if self.session is not None and self._socket is not None:
            with contextlib.suppress(ServerUnavailableError, ProtocolError):
                self.request("close", session=self.session)
        self.session = None
        self._drop_socket()
        if self._context is not None:
            self._context.term()
            self._context = None

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RunnerStats:
    """What a :class:`ChunkRunner` measured over its episode.

    Attributes:
        steps: control steps executed.
        chunks: chunks installed.
        waits: steps that waited for a chunk, the episode's first excluded.
        wait_s: seconds those waits took.
        latency_s: each chunk's round trip.
        stale_steps: each installed chunk's actions skipped because their steps had passed.
    """

    steps: int = 0
    chunks: int = 0
    waits: int = 0
    wait_s: float = 0.0
    latency_s: list[float] = field(default_factory=list)
    stale_steps: list[int] = field(default_factory=list)


class ChunkRunner:
    """One action per control step from a :class:`PolicyClient`'s chunks (module docstring).

    Args:
        client: the connection.
        refill_at: ask for the next chunk when this many actions of the current one are left
            (0: synchronous, ask when it is used up; default: Ta, i.e. ask as soon as a chunk
            is installed, so the robot never waits while a chunk takes less than Ta steps).
    """

    def __init__(self, client: PolicyClient, refill_at: int | None = None) -> None:
        ta = client.contract.n_action_steps
        self.refill_at = ta if refill_at is None else refill_at
        if not 0 <= self.refill_at <= ta:
            raise ConfigError(f"refill_at must be in 0..{ta} (Ta), got {self.refill_at}")
        self.client = client
        self.n_action_steps = ta
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mmil-client")
        self._future: Future[Chunk] | None = None
        self._requested_at = 0
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self.t = 0
        self.stats = RunnerStats()

    def reset(self, episode_seed: int | None = None) -> None:
        """Start an episode (waits for a chunk still in flight, and drops it)."""
        if self._future is not None:
            # The old episode's chunk is dropped, whether it arrived or failed.
            with contextlib.suppress(Exception):
                self._future.result()
        self._future = None
        self._queue.clear()
        self.t = 0
        self.stats = RunnerStats()
        self._executor.submit(self.client.reset, episode_seed).result()

    def _submit(self) -> None:
        frames = self.client.take_frames()
        self._requested_at = self.t
        self._future = self._executor.submit(self.client.send_act, frames)

    def _install(self, future: Future[Chunk]) -> None:
        chunk = future.result()
        self._future = None
        stale = self.t - self._requested_at
        self._queue = collections.deque(chunk.actions[stale : self.n_action_steps])
        self.stats.chunks += 1
        self.stats.latency_s.append(chunk.latency_s)
        self.stats.stale_steps.append(stale)

    def step(self, observation: dict[str, Any]) -> np.ndarray:
        """The action for this control step, given its observation."""
        self.client.observe(observation)
        if self._future is not None and self._future.done():
            self._install(self._future)
        if self._future is None and len(self._queue) <= self.refill_at:
            self._submit()
        while not self._queue:
            if self._future is None:  # a chunk that arrived entirely stale
                self._submit()
            start = time.perf_counter()
            self._install(self._future)
            if self.t > 0:
                self.stats.waits += 1
                self.stats.wait_s += time.perf_counter() - start
        self.t += 1
        self.stats.steps += 1
        return self._queue.popleft()

    def close(self) -> None:
        self._executor.shutdown(wait=True)
