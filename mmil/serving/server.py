"""The policy server: a ZeroMQ ROUTER socket answering msgpack requests with action chunks.

Why ZeroMQ (pyzmq) rather than gRPC: one ROUTER socket serves any number of clients, each
reply routed back by the client's identity, with no schema compiler or generated code; the
client side is pyzmq + msgpack + numpy (a few MB, no torch), and libzmq and msgpack have
bindings in every language a robot stack uses (C++, Rust, Go, ...). The schema is the small,
versioned message set of :mod:`mmil.serving.wire` and docs/SERVING.md.

Requests are handled in the server's one thread, in arrival order; the ``act`` requests that
are waiting together (up to ``max_batch``, one per session) are run as one batch through the
policy, each session with its own noise, so several clients share the forward pass. With one
client the batch is 1 and the actions are exactly those of the in-process actor.

Faults: a malformed message, a wrong camera, shape, dtype, NaN, a missing key, an unknown
session or a bad token get an error reply naming the field and the contract; the server goes on
serving the others. SIGTERM or SIGINT stops it after answering every request it has received.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import signal
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mmil.core.precision import resolve_inference_precision
from mmil.errors import ConfigError, MissingDependencyError, MmilError, ProtocolError
from mmil.evaluation.input_masks import InputMasking, run_masking
from mmil.evaluation.loading import LoadedCheckpoint
from mmil.policies.config import ROLLOUT_SAMPLERS

from .contract import PolicyContract
from .session import Session
from .wire import PROTOCOL_VERSION, decode, encode, error_reply

log = logging.getLogger(__name__)

#: Requests the server answers.
OPS: tuple[str, ...] = ("contract", "ping", "reset", "act", "close")
#: Default limit of one request (a 4-camera 480x640 observation is 3.7 MB).
MAX_MESSAGE_BYTES = 16 * 2**20
#: Observations one ``act`` request may carry (the frames since the previous request).
MAX_FRAMES = 64


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (the only default the server binds to).

    Examples:
        >>> is_loopback("127.0.0.1"), is_loopback("localhost"), is_loopback("0.0.0.0")
        (True, True, False)
    """
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _zmq() -> Any:
    try:
        import zmq
    except ImportError as exc:
        raise MissingDependencyError(
            "the policy server needs pyzmq and msgpack: pip install 'mmil[serve]'"
        ) from exc
    return zmq


def _action_names(env: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(proprio names, action names) that the env's module declares, else empty."""
    if not env:
        from mmil.envs.env import PROPRIO_NAMES
        from mmil.envs.ik_action import ACTION_NAMES

        return tuple(PROPRIO_NAMES), tuple(ACTION_NAMES)
    import importlib

    module_name = env.split(":", 1)[0]
    try:
        module = importlib.import_module(module_name)
    except Exception:  # the contract still serves without names
        return (), ()
    return (
        tuple(getattr(module, "PROPRIO_NAMES", ())),
        tuple(getattr(module, "ACTION_NAMES", ())),
    )


def build_contract(
    loaded: LoadedCheckpoint, masking: InputMasking | None, n_action_steps: int
) -> PolicyContract:
    """The contract of a loaded checkpoint served with ``masking`` and Ta ``n_action_steps``."""
    cfg = loaded.policy.config
    proprio_names, action_names = _action_names(loaded.env)
    if len(proprio_names) != cfg.proprio_dim:
        proprio_names = ()
    if len(action_names) != cfg.action_dim:
        action_names = ()
    control_hz = 0.0
    if not loaded.env:
        from mmil.envs.sim import CONTROL_HZ

        control_hz = float(CONTROL_HZ)
    return PolicyContract(
        task=loaded.task,
        method=loaded.method,
        env=loaded.env,
        cameras=tuple(cfg.views),
        image_size=tuple(loaded.image_size),
        policy_input=tuple(cfg.image_shape),
        proprio_dim=cfg.proprio_dim,
        proprio_names=proprio_names,
        action_dim=cfg.action_dim,
        action_names=action_names,
        n_obs_steps=cfg.n_obs_steps,
        n_action_steps=n_action_steps,
        horizon=cfg.horizon,
        actions_per_reply=cfg.horizon - cfg.n_obs_steps + 1,
        control_hz=control_hz,
        input_masks="none" if masking is None else masking.mode,
        every_frame=masking is not None and masking.mode == "tracked",
        protocol=PROTOCOL_VERSION,
    )


class PolicyServer:
    """Serves one checkpoint's policy to any number of clients (see the module docstring).

    Args:
        loaded: the checkpoint (:func:`mmil.evaluation.load_for_evaluation`).
        host: address to bind (loopback unless told otherwise).
        port: TCP port (0: any free one, see :attr:`endpoint` after :meth:`bind`).
        token: shared secret every request must carry (required beyond loopback).
        seed: noise seed (``ChunkedActor``'s), with each episode's seed.
        input_masks: ``auto``, ``none``, ``tracked`` or ``gt`` (as ``mmil.eval --input-masks``).
        input_tracker: the tracker of tracked masks instead of the run's test-time one
            (``--input-tracker``: ``train``, ``auto`` or a spec).
        n_action_steps: Ta announced in the contract (default the policy's).
        num_inference_steps: denoising steps (default the policy's).
        sampler: ``ddim`` or ``dpm`` (default the policy's).
        precision: ``auto``, ``fp32`` or ``bf16`` (as the evaluation's).
        max_message_bytes: longer requests get an error reply unread (libzmq drops the
            connection of a peer sending more than twice this).
        max_sessions: sessions held at once; beyond, the one idle longest is dropped if it has
            been idle ``session_idle_s``, else the reset is refused.
        max_batch: ``act`` requests run through the policy together.

    Examples:
        >>> server = PolicyServer(loaded)            # doctest: +SKIP
        >>> server.bind(); server.serve()            # doctest: +SKIP
    """

    def __init__(
        self,
        loaded: LoadedCheckpoint,
        host: str = "127.0.0.1",
        port: int = 5555,
        token: str | None = None,
        seed: int = 0,
        input_masks: str = "auto",
        input_tracker: str | None = None,
        n_action_steps: int | None = None,
        num_inference_steps: int | None = None,
        sampler: str | None = None,
        precision: str = "auto",
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        max_sessions: int = 64,
        session_idle_s: float = 600.0,
        max_batch: int = 8,
    ) -> None:
        if not is_loopback(host) and not token:
            raise ConfigError(
                f"host {host!r} listens beyond loopback: give a shared --token (or set "
                "MMIL_SERVE_TOKEN) that every client must send, or bind 127.0.0.1"
            )
        if not 0 <= port <= 65535:
            raise ConfigError(f"port must be in 0..65535, got {port}")
        for name, value in (
            ("max_message_bytes", max_message_bytes),
            ("max_sessions", max_sessions),
            ("max_batch", max_batch),
        ):
            if value < 1:
                raise ConfigError(f"{name} must be >= 1, got {value}")
        policy = loaded.policy.eval()
        cfg = policy.config
        self.sampler = sampler or cfg.sampler
        if self.sampler not in ROLLOUT_SAMPLERS:
            raise ConfigError(
                f"unknown sampler {self.sampler!r}. Valid choices: {', '.join(ROLLOUT_SAMPLERS)}"
            )
        ta = cfg.n_action_steps if n_action_steps is None else n_action_steps
        max_ta = cfg.horizon - cfg.n_obs_steps + 1
        if not 1 <= ta <= max_ta:
            raise ConfigError(f"n_action_steps must be in 1..{max_ta}, got {ta}")
        self.num_inference_steps = num_inference_steps or cfg.num_inference_steps
        policy.scheduler.ddim_timesteps(self.num_inference_steps)  # its range check
        if resolve_inference_precision(precision, policy.device) == "bf16":
            import copy

            policy = copy.deepcopy(policy).to_compute_dtype(torch.bfloat16)
        self.policy = policy
        self.loaded = loaded
        self.masking = run_masking(input_masks, loaded, input_tracker)
        self.contract = build_contract(loaded, self.masking, ta)
        self.host, self.port, self.token, self.seed = host, port, token, seed
        self.max_message_bytes = max_message_bytes
        self.max_sessions, self.session_idle_s = max_sessions, session_idle_s
        self.max_batch = max_batch
        self.sessions: dict[str, Session] = {}
        self.stop_event = threading.Event()
        #: Requests answered and the error replies among them.
        self.answered = 0
        self.errors = 0
        self._socket: Any = None
        self._context: Any = None

    # ------------------------------------------------------------------ requests
    def _check_envelope(self, message: dict[str, Any]) -> str:
        if message.get("v") != PROTOCOL_VERSION:
            raise ProtocolError(
                f"protocol version {message.get('v')!r} is not served; this server speaks "
                f"version {PROTOCOL_VERSION}",
                field="v",
                expected=PROTOCOL_VERSION,
            )
        if self.token is not None:
            given = message.get("token")
            if not isinstance(given, str) or not hmac.compare_digest(given, self.token):
                raise ProtocolError("missing or wrong token", field="token")
        op = message.get("op")
        if op not in OPS:
            raise ProtocolError(
                f"unknown op {op!r}. Valid ops: {', '.join(OPS)}", field="op", expected=list(OPS)
            )
        return op

    def _session(self, message: dict[str, Any]) -> Session:
        name = message.get("session")
        if name not in self.sessions:
            raise ProtocolError(
                f"unknown session {name!r} (it was closed, dropped after "
                f"{self.session_idle_s:g} s idle, or the server restarted): send 'reset' first",
                field="session",
            )
        return self.sessions[name]

    def _reset(self, message: dict[str, Any]) -> dict[str, Any]:
        name = message.get("session")
        if name is None:
            name = uuid.uuid4().hex
        if not isinstance(name, str) or not 1 <= len(name) <= 64:
            raise ProtocolError(
                f"session must be a string of 1-64 characters, got {name!r}", field="session"
            )
        episode_seed = message.get("episode_seed")
        if episode_seed is not None and (
            not isinstance(episode_seed, int) or isinstance(episode_seed, bool)
        ):
            raise ProtocolError(
                f"episode_seed must be an int or nil, got {episode_seed!r}", field="episode_seed"
            )
        if name not in self.sessions and len(self.sessions) >= self.max_sessions:
            oldest = min(self.sessions.values(), key=lambda s: s.last_used)
            if time.monotonic() - oldest.last_used < self.session_idle_s:
                raise ProtocolError(
                    f"the server holds {len(self.sessions)} sessions (max_sessions); close one",
                    field="session",
                )
            del self.sessions[oldest.name]
        self.sessions[name] = Session(
            self.contract, self.loaded.crop, self.masking, self.seed, episode_seed, name
        )
        return {"session": name}

    def _ingest(self, message: dict[str, Any]) -> Session:
        """Check an ``act`` request and feed its observations to its session."""
        session = self._session(message)
        frames = message.get("observations")
        if not isinstance(frames, list) or not 1 <= len(frames) <= MAX_FRAMES:
            raise ProtocolError(
                f"observations must be a list of 1-{MAX_FRAMES} observations (oldest first), "
                f"got {type(frames).__name__}"
                + (f" of {len(frames)}" if isinstance(frames, list) else ""),
                field="observations",
                expected=self.contract.expected_observation(),
            )
        session.check(frames)  # every frame before any enters the episode
        for obs in frames:
            session.observe(obs)
        return session

    def _plan(self, sessions: list[Session]) -> list[np.ndarray]:
        """One batched chunk for ``sessions``: actions [actions_per_reply, A] each."""
        history = torch.stack([s.history for s in sessions]).to(self.policy.device)
        noise = torch.stack([s.noise() for s in sessions])
        chunk = self.policy.predict_action_chunk(
            history, sampler=self.sampler, num_steps=self.num_inference_steps, noise=noise
        )
        start = self.contract.n_obs_steps - 1
        out = chunk[:, start:].float().cpu().numpy()
        for s in sessions:
            s.chunks += 1
        return list(out)

    def handle_batch(self, messages: list[dict[str, Any] | Exception]) -> list[dict[str, Any]]:
        """Replies to decoded requests (an Exception stands for one that did not decode), in
        order; the valid ``act`` requests among them share one forward pass."""
        replies: list[dict[str, Any] | None] = [None] * len(messages)
        acts: list[tuple[int, Session, float]] = []
        for i, message in enumerate(messages):
            request_id = None
            try:
                if isinstance(message, Exception):
                    raise message
                request_id = message.get("id")
                op = self._check_envelope(message)
                start = time.perf_counter()
                if op == "act":
                    session = self._ingest(message)
                    if any(s is session for _, s, _ in acts):
                        raise ProtocolError(
                            f"session {session.name!r} sent a second act before the first was "
                            "answered; wait for each chunk",
                            field="session",
                        )
                    acts.append((i, session, start))
                    continue
                body = self._answer(op, message)
                replies[i] = {"v": PROTOCOL_VERSION, "id": request_id, "ok": True, **body}
            except MmilError as exc:
                replies[i] = error_reply(request_id, exc)
        if acts:
            try:
                chunks = self._plan([s for _, s, _ in acts])
            except Exception as exc:  # a server keeps serving; the log keeps the traceback
                log.exception("the policy failed on a batch of %d requests", len(acts))
                failure = (
                    exc
                    if isinstance(exc, MmilError)
                    else ProtocolError(
                        f"the policy failed on this request ({type(exc).__name__}: {exc}); "
                        "the server's log has the traceback"
                    )
                )
                for i, _, _ in acts:
                    replies[i] = error_reply(messages[i].get("id"), failure)
                acts = []
                chunks = []
            done = time.perf_counter()
            for (i, session, start), actions in zip(acts, chunks):
                replies[i] = {
                    "v": PROTOCOL_VERSION,
                    "id": messages[i].get("id"),
                    "ok": True,
                    "actions": actions,
                    "n_action_steps": self.contract.n_action_steps,
                    "chunk": session.chunks - 1,
                    "compute_s": done - start,
                    "batch": len(acts),
                }
        self.answered += len(replies)
        self.errors += sum(not r["ok"] for r in replies)
        return replies  # type: ignore[return-value]

    def _answer(self, op: str, message: dict[str, Any]) -> dict[str, Any]:
        if op == "contract":
            return {"contract": self.contract.to_dict()}
        if op == "ping":
            return {"sessions": len(self.sessions)}
        if op == "reset":
            return self._reset(message)
        if op == "close":
            self.sessions.pop(self._session(message).name)
            return {}
        raise AssertionError(op)  # _check_envelope admits OPS only

    def handle(self, message: dict[str, Any]) -> dict[str, Any]:
        """The reply to one decoded request (what a socket-free test calls)."""
        return self.handle_batch([message])[0]

    # ------------------------------------------------------------------ socket
    @property
    def endpoint(self) -> str:
        """``tcp://host:port`` the server listens on (the real port after :meth:`bind`)."""
        return f"tcp://{self.host}:{self.port}"

    def bind(self) -> str:
        """Open the socket (port 0 picks a free port) and return :attr:`endpoint`."""
        zmq = _zmq()
        self._context = zmq.Context()
        sock = self._context.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 1000)
        # libzmq drops a peer whose message exceeds this; up to it, the size check answers.
        sock.setsockopt(zmq.MAXMSGSIZE, 2 * self.max_message_bytes)
        try:
            if self.port == 0:
                self.port = sock.bind_to_random_port(f"tcp://{self.host}")
            else:
                sock.bind(self.endpoint)
        except zmq.ZMQError as exc:
            sock.close(0)
            raise ConfigError(f"cannot listen on {self.endpoint}: {exc}") from exc
        self._socket = sock
        return self.endpoint

    def _receive(self, timeout_ms: int) -> list[tuple[list[bytes], dict[str, Any] | Exception]]:
        zmq = _zmq()
        received: list[tuple[list[bytes], dict[str, Any] | Exception]] = []
        if not self._socket.poll(timeout_ms):
            return received
        while len(received) < self.max_batch:
            try:
                frames = self._socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            envelope, payload = frames[:-1], frames[-1]
            try:
                received.append((envelope, decode(payload, self.max_message_bytes)))
            except ProtocolError as exc:
                received.append((envelope, exc))
        return received

    def serve(self, on_ready: Callable[[str], None] | None = None) -> None:
        """Answer requests until :attr:`stop_event` is set or SIGTERM/SIGINT arrives, then
        answer what was received and close (binding first if :meth:`bind` was not called)."""
        if self._socket is None:
            self.bind()
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                previous[sig] = signal.signal(sig, lambda *_: self.stop_event.set())
        try:
            log.info("serving %s (%s) on %s", self.loaded.task, self.loaded.method, self.endpoint)
            if on_ready is not None:
                on_ready(self.endpoint)
            while not self.stop_event.is_set():
                self._answer_received(self._receive(100))
            # Drain: what arrived before the stop still gets its reply.
            while batch := self._receive(0):
                self._answer_received(batch)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.close()

    def _answer_received(self, batch: list[tuple[list[bytes], dict[str, Any] | Exception]]) -> None:
        if not batch:
            return
        replies = self.handle_batch([m for _, m in batch])
        for (envelope, _), reply in zip(batch, replies):
            self._socket.send_multipart([*envelope, encode(reply)])

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        if self._context is not None:
            self._context.term()
            self._context = None
