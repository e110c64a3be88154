"""The policy server and its client: the wire, the contract, faults, sessions, chunks in time."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
from torchrl.envs import Compose

from mmil.envs import make_env
from mmil.errors import ConfigError, ProtocolError, ServerUnavailableError
from mmil.evaluation import evaluate
from mmil.evaluation.input_masks import masking_transforms
from mmil.evaluation.loading import load_for_evaluation
from mmil.evaluation.rollout import centre_crop
from mmil.evaluation.trial_seeds import trial_seed
from mmil.keys import EPISODE_SEED
from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy
from mmil.policies.actor import ChunkedActor
from mmil.serving.client import ChunkRunner, PolicyClient
from mmil.serving.contract import PolicyContract
from mmil.serving.server import PolicyServer
from mmil.serving.sim_robot import observation_message, run_trials
from mmil.serving.wire import PROTOCOL_VERSION, decode, encode

PICK = "pick_bottle_from_shelf"
SIZE = (28, 36)


def _policy(tmp_path, aug="fractal", seed=0):
    torch.manual_seed(seed)
    extra = {"task": PICK, "image_size": list(SIZE), "aug": aug}
    cfg = PolicyConfig.preset("smoke", method="am", proprio_dim=9, extra=extra)
    return save_policy(tmp_path / f"policy_{aug}.pt", DiffusionPolicy(cfg))


class _Running:
    """A server serving in a thread (stopped and joined on exit)."""

    def __init__(self, server: PolicyServer) -> None:
        self.server = server
        self.endpoint = server.bind()
        self.thread = threading.Thread(target=server.serve, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.server.stop_event.set()
        self.thread.join(10)


@pytest.fixture
def served(tmp_path):
    running = _Running(PolicyServer(load_for_evaluation(_policy(tmp_path)), port=0))
    yield running
    running.stop()


def _obs(contract: PolicyContract, value: int = 0) -> dict:
    h, w = contract.image_size
    cams = {c: {"rgb": np.full((3, h, w), value, np.uint8)} for c in contract.cameras}
    return {"cameras": cams, "proprio": np.zeros(contract.proprio_dim, np.float32)}


# ---------------------------------------------------------------------------- wire
@pytest.mark.parametrize("dtype", ["uint8", "bool", "int32", "int64", "float16", "float32"])
def test_wire_round_trips_arrays_with_their_dtype_and_shape(dtype):
    value = (np.arange(24) % 2).astype(dtype).reshape(2, 3, 4)
    out = decode(encode({"a": {"b": [value]}}))["a"]["b"][0]
    assert out.dtype == value.dtype and out.shape == value.shape
    np.testing.assert_array_equal(out, value)


def _packed(message) -> bytes:
    import msgpack

    return msgpack.packb(message, use_bin_type=True)


@pytest.mark.parametrize(
    "array, match",
    [
        ({"dtype": "float32", "shape": [2, 2], "data": b"123"}, "needs 16 bytes, got 3"),
        ({"dtype": "object", "shape": [], "data": b""}, "dtype 'object' is not allowed"),
        ({"dtype": "uint8", "shape": [-1], "data": b""}, "non-negative ints"),
        ({"dtype": "uint8", "shape": [1], "data": "x"}, "data must be bytes"),
    ],
)
def test_wire_refuses_an_array_that_is_not_what_it_says(array, match):
    with pytest.raises(ProtocolError, match=match):
        decode(_packed({"x": {"__nd__": 1, **array}}))


@pytest.mark.parametrize(
    "blob, match", [(b"\xc1garbage", "not valid msgpack"), (b"\x92\x01\x02", "must be a map")]
)
def test_wire_refuses_what_is_not_a_message(blob, match):
    with pytest.raises(ProtocolError, match=match):
        decode(blob)


def test_wire_refuses_a_message_over_the_limit_before_parsing_it():
    with pytest.raises(ProtocolError, match="exceeds the limit of 10 bytes"):
        decode(bytes(11), max_bytes=10)


def test_client_imports_without_torch_mujoco_or_torchrl():
    code = (
        "import sys\n"
        "for name in ('torch', 'mujoco', 'torchrl', 'tensordict', 'cv2', 'mink'):\n"
        "    sys.modules[name] = None\n"
        "from mmil.serving.client import ChunkRunner, PolicyClient\n"
        "from mmil.serving.wire import encode, decode\n"
        "import numpy as np\n"
        "assert decode(encode({'a': np.ones(2, np.float32)}))['a'].sum() == 2\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# ---------------------------------------------------------------------------- contract, actions
def test_contract_states_cameras_sizes_chunks_and_the_action_meaning(served):
    with PolicyClient(served.endpoint) as client:
        c = client.contract
    assert c.cameras == ("head", "in_hand") and c.image_size == SIZE
    assert c.policy_input == (24, 32) and c.proprio_dim == 9 and c.action_dim == 7
    assert (c.n_obs_steps, c.n_action_steps, c.horizon, c.actions_per_reply) == (2, 4, 8, 7)
    assert c.action_names[0] == "dx" and c.action_names[-1] == "gripper"
    assert c.input_masks == "none" and not c.every_frame and c.protocol == PROTOCOL_VERSION


@pytest.mark.parametrize("aug", ["fractal", "mask"])
def test_served_actions_equal_the_in_process_actor_step_by_step(tmp_path, aug):
    loaded = load_for_evaluation(_policy(tmp_path, aug))
    running = _Running(PolicyServer(loaded, port=0))
    env = make_env(PICK, "id", image_size=SIZE, seed=3)
    try:
        client = PolicyClient(running.endpoint)
        runner = ChunkRunner(client, refill_at=0)
        assert client.contract.every_frame == (aug == "mask")
        td = env.reset()
        runner.reset(episode_seed=int(td[EPISODE_SEED]))
        actor = ChunkedActor(loaded.policy, seed=0)
        cams = list(loaded.views)
        masks = (
            []
            if running.server.masking is None
            else masking_transforms(running.server.masking, env, cams)
        )
        pipeline = Compose(*masks, centre_crop(loaded.crop, cams))
        seen = pipeline._reset(td.empty(), td.clone())
        for _ in range(10):
            served_action = runner.step(observation_message(td, client.contract))
            local_action = actor(seen.clone())["action"].numpy()
            np.testing.assert_array_equal(served_action, local_action)
            td.set("action", torch.from_numpy(served_action))
            td = env.step(td)["next"]
            seen = pipeline._call(td.clone())
        assert runner.stats.chunks == 3 and runner.stats.stale_steps == [0, 0, 0]
        runner.close()
        client.close()
    finally:
        env.close()
        running.stop()


def test_sim_robot_trials_match_mmil_eval_records(tmp_path):
    path = _policy(tmp_path)
    loaded = load_for_evaluation(path)
    result = evaluate(
        path, ["id"], episodes=2, seed=0, out=tmp_path / "eval", env_kwargs={"max_steps": 8}
    )
    records = result.variants[0].records
    running = _Running(PolicyServer(loaded, port=0))
    env = make_env(PICK, "id", image_size=SIZE, seed=0, max_steps=8)
    try:
        with PolicyClient(running.endpoint) as client:
            runner = ChunkRunner(client, refill_at=0)
            seeds = [trial_seed(0, "id", i) for i in range(2)]
            outcomes = run_trials(runner, env, seeds)
            runner.close()
    finally:
        env.close()
        running.stop()
    assert [o.seed for o in outcomes] == [r.seed for r in records]
    assert [(o.success, o.length) for o in outcomes] == [(r.success, r.length) for r in records]


def test_two_clients_keep_their_own_episodes(served):
    alone = []
    with PolicyClient(served.endpoint) as client:
        for seed in (1, 2):
            client.reset(episode_seed=seed)
            alone.append(client.act(_obs(client.contract, seed)).actions)
    a, b = PolicyClient(served.endpoint), PolicyClient(served.endpoint)
    a.reset(episode_seed=1)
    b.reset(episode_seed=2)
    both = {}

    def ask(name, client, value):
        both[name] = client.act(_obs(client.contract, value)).actions

    threads = [
        threading.Thread(target=ask, args=("a", a, 1)),
        threading.Thread(target=ask, args=("b", b, 2)),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    np.testing.assert_allclose(both["a"], alone[0], atol=1e-5)
    np.testing.assert_allclose(both["b"], alone[1], atol=1e-5)
    assert not np.allclose(both["a"], both["b"])
    a.close()
    b.close()


# ---------------------------------------------------------------------------- faults
def _bad_observations(contract):
    h, w = contract.image_size
    wrong_camera = _obs(contract)
    wrong_camera["cameras"]["wrist"] = wrong_camera["cameras"].pop("head")
    wrong_shape = _obs(contract)
    wrong_shape["cameras"]["head"]["rgb"] = np.zeros((3, h + 1, w), np.uint8)
    wrong_dtype = _obs(contract)
    wrong_dtype["cameras"]["in_hand"]["rgb"] = np.zeros((3, h, w), np.float32)
    nan = _obs(contract)
    nan["proprio"][2] = np.nan
    missing = _obs(contract)
    del missing["proprio"]
    return {
        "observations[0].cameras": wrong_camera,
        "observations[0].cameras.head.rgb": wrong_shape,
        "observations[0].cameras.in_hand.rgb": wrong_dtype,
        "observations[0].proprio": nan,
        "observations[0].proprio ": missing,
    }


def test_every_bad_observation_is_answered_with_its_field_and_the_server_keeps_serving(served):
    with PolicyClient(served.endpoint, check=False) as client:
        client.reset(episode_seed=0)
        for field, obs in _bad_observations(client.contract).items():
            with pytest.raises(ProtocolError) as err:
                client.act(obs)
            assert err.value.field == field.strip(), str(err.value)
            assert err.value.expected is not None
        assert client.act(_obs(client.contract)).actions.shape == (7, 7)


def test_the_client_checks_observations_before_sending_them(served):
    with PolicyClient(served.endpoint) as client:
        client.reset()
        bad = _obs(client.contract)
        bad["proprio"] = bad["proprio"].astype(np.float64)
        with pytest.raises(ProtocolError, match="float64 \\[9\\], the policy takes float32"):
            client.act(bad)


@pytest.mark.parametrize(
    "message, field",
    [
        ({"v": 99, "id": 1, "op": "ping"}, "v"),
        ({"v": PROTOCOL_VERSION, "id": 1, "op": "fly"}, "op"),
        ({"v": PROTOCOL_VERSION, "id": 1, "op": "act", "session": "nope"}, "session"),
        ({"v": PROTOCOL_VERSION, "id": 1, "op": "reset", "episode_seed": "x"}, "episode_seed"),
    ],
)
def test_bad_requests_are_answered_with_the_field_at_fault(served, message, field):
    reply = served.server.handle(message)
    assert not reply["ok"] and reply["error"]["field"] == field and reply["id"] == 1


def test_raw_garbage_and_oversized_messages_are_answered(tmp_path):
    import zmq

    server = PolicyServer(load_for_evaluation(_policy(tmp_path)), port=0, max_message_bytes=1000)
    running = _Running(server)
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.connect(running.endpoint)
    try:
        for blob, match in ((b"\xc1\xc1", "not valid msgpack"), (bytes(1500), "exceeds the limit")):
            sock.send(blob)
            assert sock.poll(5000)
            reply = decode(sock.recv())
            assert not reply["ok"] and match in reply["error"]["message"]
        sock.send(encode({"v": PROTOCOL_VERSION, "id": 7, "op": "ping"}))
        assert sock.poll(5000) and decode(sock.recv())["ok"]
    finally:
        sock.close(0)
        ctx.term()
        running.stop()


def test_beyond_loopback_the_server_needs_a_token_and_checks_it(tmp_path):
    loaded = load_for_evaluation(_policy(tmp_path))
    with pytest.raises(ConfigError, match="listens beyond loopback: give a shared --token"):
        PolicyServer(loaded, host="0.0.0.0", port=0)
    server = PolicyServer(loaded, port=0, token="s3cret")
    reply = server.handle({"v": PROTOCOL_VERSION, "id": 1, "op": "ping", "token": "guess"})
    assert not reply["ok"] and reply["error"]["field"] == "token"
    assert server.handle({"v": PROTOCOL_VERSION, "id": 1, "op": "ping", "token": "s3cret"})["ok"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_client_whose_server_is_down_gets_a_clear_error_and_reconnects_when_it_is_back(
    tmp_path,
):
    port = _free_port()
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=0.5)
    with pytest.raises(ServerUnavailableError, match=f"127.0.0.1:{port} within 0.5 s"):
        client.request("ping")
    running = _Running(PolicyServer(load_for_evaluation(_policy(tmp_path)), port=port))
    try:
        assert client.request("ping")["ok"]
    finally:
        client.close()
        running.stop()


def test_sigterm_answers_what_was_received_and_exits_zero(tmp_path):
    path = _policy(tmp_path)
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "mmil.serve", "--checkpoint", str(path), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        line = proc.stdout.readline()
        assert f"on tcp://127.0.0.1:{port}" in line, line
        with PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=30) as client:
            client.reset(episode_seed=0)
            assert client.act(_obs(client.contract)).actions.shape == (7, 7)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert "stopped after" in out and "(0 error replies)" in out


# ---------------------------------------------------------------------------- chunks in time
class _TimedClient:
    """A client whose chunk for a request at step t holds the values t, t+1, ... (so an
    executed action says which step it was planned for), after ``latency_s``."""

    def __init__(self, latency_s: float, ta: int = 4) -> None:
        self.contract = PolicyContract(
            PICK,
            "am",
            "",
            ("head",),
            (2, 2),
            (2, 2),
            1,
            (),
            1,
            (),
            2,
            ta,
            8,
            7,
            10.0,
            "none",
            False,
            PROTOCOL_VERSION,
        )
        self.latency_s, self.step, self.frames = latency_s, 0, []

    def reset(self, episode_seed=None):
        self.step = 0

    def observe(self, obs):
        self.frames.append(obs)

    def take_frames(self):
        frames, self.frames = self.frames, []
        return frames

    def send_act(self, frames):
        from mmil.serving.client import Chunk

        asked_at = frames[-1]
        time.sleep(self.latency_s)
        actions = np.arange(asked_at, asked_at + 7, dtype=np.float32)[:, None]
        return Chunk(actions, self.contract.n_action_steps, self.latency_s, 0.0, 0)


@pytest.mark.parametrize("refill_at", [1, 2, 4])
def test_asynchronous_chunks_are_time_aligned_and_the_robot_never_waits(refill_at):
    period, latency = 0.02, 0.005
    runner = ChunkRunner(_TimedClient(latency), refill_at=refill_at)
    runner.reset()
    for t in range(40):
        assert float(runner.step(t)[0]) == t  # every action was planned for its own step
        time.sleep(period)
    assert runner.stats.waits == 0 and runner.stats.chunks >= 40 // 4
    runner.close()


def test_synchronous_chunks_wait_every_ta_steps_and_skip_nothing():
    runner = ChunkRunner(_TimedClient(0.001), refill_at=0)
    runner.reset()
    executed = [float(runner.step(t)[0]) for t in range(12)]
    assert executed == list(range(12))
    assert runner.stats.chunks == 3 and runner.stats.waits == 2
    assert runner.stats.stale_steps == [0, 0, 0]
    runner.close()


def test_a_chunk_slower_than_refill_at_steps_makes_the_robot_wait():
    runner = ChunkRunner(_TimedClient(0.1), refill_at=1)
    runner.reset()
    for t in range(12):
        assert float(runner.step(t)[0]) == t
        time.sleep(0.01)
    assert runner.stats.waits > 0
    runner.close()


def test_refill_at_beyond_ta_is_refused():
    with pytest.raises(ConfigError, match="refill_at must be in 0..4"):
        ChunkRunner(_TimedClient(0.0), refill_at=5)


def test_a_request_with_one_bad_frame_leaves_the_episode_unchanged(served):
    with PolicyClient(served.endpoint, check=False) as client:
        client.reset(episode_seed=3)
        good = _obs(client.contract, 5)
        bad = _obs(client.contract)
        bad["proprio"][0] = np.inf
        with pytest.raises(ProtocolError, match="observations\\[1\\].proprio has 1 NaN"):
            client.send_act([good, bad])
        after = client.act(good).actions
        client.reset(episode_seed=3)
        assert np.array_equal(client.act(good).actions, after)  # the bad request left no frame
