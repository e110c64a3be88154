"""Collector rollouts: per-trial seeds, outcomes and failure reasons, frames, crashing workers."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import pytest
import torch
from _eval_fakes import FakePolicy, FakeTaskEnv, expected_outcome, make_fake_env
from tensordict import TensorDict

from mmil.errors import ConfigError, PolicyInputError
from mmil.evaluation.rollout import RolloutConfig, run_variant, worker_env
from mmil.evaluation.trial_seeds import TrialSeeds, trial_seed
from mmil.keys import CAMERAS, EPISODE_SEED, rgb_key


def _run(episodes=4, num_envs=2, backend="serial", env_kwargs=None, **cfg):
    return run_variant(
        "id",
        make_fake_env,
        env_kwargs or {},
        FakePolicy(attention=True),
        RolloutConfig(episodes=episodes, num_envs=num_envs, backend=backend, **cfg),
        crop=(8, 10),
        cameras=CAMERAS,
    )


def test_every_trial_runs_once_with_its_own_seed_and_outcome():
    records, _ = _run(episodes=5, num_envs=2)
    assert [r.trial for r in records] == list(range(5))
    for r in records:
        assert r.seed == trial_seed(0, "id", r.trial)
        success, length = expected_outcome(r.seed)
        assert (r.success, r.length) == (success, length)
        assert r.reason == (None if success else "timeout")
        assert r.initial_distance == pytest.approx(0.5 + (r.seed % 5) / 10)


def test_trial_seeds_do_not_depend_on_the_number_of_envs():
    one, _ = _run(episodes=3, num_envs=1)
    three, _ = _run(episodes=3, num_envs=3)
    assert [(r.seed, r.success, r.length) for r in one] == [
        (r.seed, r.success, r.length) for r in three
    ]


def test_diverging_episodes_are_failures_with_reason_and_evaluation_goes_on():
    records, _ = _run(episodes=3, env_kwargs={"diverge": True})
    assert len(records) == 3
    assert all(not r.success and r.reason == "diverged" and r.length == 2 for r in records)


def test_env_raising_fails_only_that_trial_after_isolated_retries():
    bad = trial_seed(0, "id", 1)
    records, _ = _run(episodes=4, num_envs=2, env_kwargs={"raise_seed": bad})
    assert [r.trial for r in records] == [0, 1, 2, 3]
    assert (records[1].success, records[1].reason) == (False, "diverged")
    for r in records[:1] + records[2:]:
        assert (r.success, r.length) == expected_outcome(r.seed)


def test_recorded_trials_keep_cropped_frames_and_attention_per_step():
    records, traces = _run(episodes=3, videos=2)
    assert set(traces) == {0, 1}
    for trial, trace in traces.items():
        assert trace.record == records[trial]
        for cam in CAMERAS:
            assert len(trace.frames[cam]) == records[trial].length
            assert trace.frames[cam][0].shape == (8, 10, 3)
            assert trace.attention[cam][0].shape == (3, 4)


def test_policy_errors_propagate_instead_of_becoming_env_failures():
    class Broken(torch.nn.Module):
        def forward(self, td):
            raise PolicyInputError("bad observation")

    with pytest.raises(PolicyInputError, match="bad observation"):
        run_variant("id", make_fake_env, {}, Broken(), RolloutConfig(episodes=1))


def test_trial_seeds_transform_feeds_queue_then_spares_to_resets():
    env = worker_env(make_fake_env, {}, [11, 12], "t", None, ())
    seeds = [int(env.reset().get(EPISODE_SEED)) for _ in range(3)]
    assert seeds[:2] == [11, 12]
    assert seeds[2] not in (11, 12)
    assert int(TrialSeeds([5], "x")._reset_env_preprocess(TensorDict()).get(EPISODE_SEED)) == 5


def test_worker_env_crops_to_height_and_width():
    env = worker_env(make_fake_env, {"image_size": (12, 16)}, [1], "t", (8, 10), CAMERAS)
    assert env.reset().get(rgb_key("head")).shape == (3, 8, 10)
    assert env.observation_spec[rgb_key("head")].shape == (3, 8, 10)


@pytest.mark.parametrize(
    ("field", "value"), [("backend", "threads"), ("episodes", 0), ("num_envs", 0)]
)
def test_raises_if_rollout_config_is_invalid(field, value):
    with pytest.raises(ConfigError, match=field if field != "backend" else "serial"):
        RolloutConfig(**{field: value})


@pytest.mark.slow
def test_parallel_workers_give_the_same_records_as_serial():
    serial, _ = _run(episodes=4, num_envs=2, backend="serial")
    parallel, _ = _run(episodes=4, num_envs=2, backend="parallel")
    assert serial == parallel


@pytest.mark.slow
def test_dead_worker_fails_only_its_trial_and_the_rest_complete():
    crash = trial_seed(0, "id", 2)
    records, _ = _run(
        episodes=4,
        num_envs=2,
        backend="parallel",
        env_kwargs={"crash_seed": crash},
        worker_timeout_s=30,
    )
    assert [r.trial for r in records] == [0, 1, 2, 3]
    assert records[2].reason == "worker_died" and not records[2].success
    for r in records[:2] + records[3:]:
        assert (r.success, r.length) == expected_outcome(r.seed)


def test_fake_env_follows_the_env_contract():
    from torchrl.envs.utils import check_env_specs

    check_env_specs(FakeTaskEnv())


def test_rollout_leaves_the_torch_thread_count_as_it_found_it():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _run(episodes=2, num_envs=2)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


class _ActionLog(torch.nn.Module):
    """Wraps a ChunkedActor and keeps every action it takes (batch [K])."""

    def __init__(self, actor) -> None:
        super().__init__()
        self.actor, self.actions = actor, []
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

    def forward(self, td):
        td = self.actor(td)
        self.actions.append(td.get("action").clone())
        return td


@pytest.mark.parametrize("ta, to", [(4, 2), (3, 1)])
def test_rendering_only_the_frames_the_actor_reads_changes_no_action(ta, to):
    from mmil.envs import make_env
    from mmil.policies import ChunkedActor, DiffusionPolicy, PolicyConfig

    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        "smoke", proprio_dim=9, n_obs_steps=to, n_action_steps=ta, image_shape=(24, 32)
    )
    policy = DiffusionPolicy(cfg).eval()
    runs = []
    for render_every in (None, (ta, to)):
        log = _ActionLog(ChunkedActor(policy, seed=0))
        kwargs = {"task": "place_banana_on_plate", "variant": "id", "image_size": (28, 36),
                  "max_steps": 11, "masks": False, "render_every": render_every}  # fmt: skip
        records, _ = run_variant(
            "id", make_env, kwargs, log, RolloutConfig(episodes=2, num_envs=1),
            crop=(24, 32), cameras=CAMERAS,
        )  # fmt: skip
        runs.append((records, torch.stack(log.actions)))
    (full, actions_full), (lazy, actions_lazy) = runs
    assert [(r.trial, r.success, r.length) for r in full] == [
        (r.trial, r.success, r.length) for r in lazy
    ]
    assert torch.equal(actions_full, actions_lazy)
