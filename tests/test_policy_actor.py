"""ChunkedActor: history, Ta-step execution from index To - 1, replanning, resets, rollouts."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

from mmil.errors import ConfigError, PolicyInputError
from mmil.keys import ACTION, EPISODE_SEED, PROPRIO, attention_key, rgb_key
from mmil.policies import ChunkedActor, DiffusionPolicy, PolicyConfig

CFG = PolicyConfig.preset("smoke", method="am", proprio_dim=3)  # To=2, Ta=4, Tp=8


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return DiffusionPolicy(CFG).eval()


def _step_obs(seed, batch=()):
    gen = torch.Generator().manual_seed(seed)
    data = {
        rgb_key(cam): torch.randint(0, 256, (*batch, 3, *CFG.image_shape), generator=gen).to(
            torch.uint8
        )
        for cam in CFG.views
    }
    data[PROPRIO] = torch.randn(*batch, CFG.proprio_dim, generator=gen)
    return TensorDict(data, batch_size=batch)


def test_replans_every_ta_steps_for_each_env(policy):
    actor = ChunkedActor(policy, seed=0)
    counts = []
    for step in range(9):
        actor(_step_obs(step, (3,)))
        counts.append(actor.num_replans)
    # Replans (all 3 envs at once) at steps 0, 4 and 8.
    assert counts == [3, 3, 3, 3, 6, 6, 6, 6, 9]


def test_executes_the_chunk_from_index_to_minus_one(policy):
    actor = ChunkedActor(policy, seed=11, noise="shared")
    obs = _step_obs(0)
    actions = [actor(obs.clone())[ACTION] for _ in range(CFG.n_action_steps)]
    history = obs.unsqueeze(0).unsqueeze(0).expand(1, CFG.n_obs_steps)
    chunk = policy.predict_action_chunk(history, torch.Generator().manual_seed(11))[0]
    start = CFG.n_obs_steps - 1
    torch.testing.assert_close(torch.stack(actions), chunk[start : start + CFG.n_action_steps])


def test_num_inference_steps_sets_the_ddim_steps_of_each_chunk(policy):
    obs = _step_obs(0)
    history = obs.unsqueeze(0).unsqueeze(0).expand(1, CFG.n_obs_steps)
    start = CFG.n_obs_steps - 1
    for steps in (1, CFG.num_inference_steps + 2):
        actor = ChunkedActor(policy, seed=5, num_inference_steps=steps, noise="shared")
        action = actor(obs.clone())[ACTION]
        chunk = policy.predict_action_chunk(
            history, torch.Generator().manual_seed(5), num_steps=steps
        )
        torch.testing.assert_close(action, chunk[0, start])
    default = ChunkedActor(policy, seed=5, noise="shared")(obs.clone())[ACTION]
    assert not torch.allclose(default, action)


def test_replanning_conditions_on_the_last_to_observations(policy):
    actor = ChunkedActor(policy, seed=3, noise="shared")
    steps = [_step_obs(i) for i in range(CFG.n_action_steps + 1)]
    actions = [actor(o.clone())[ACTION] for o in steps]
    gen = torch.Generator().manual_seed(3)
    first = torch.stack([steps[0], steps[0]]).unsqueeze(0)
    policy.predict_action_chunk(first, gen)
    last = torch.stack(steps[-CFG.n_obs_steps :]).unsqueeze(0)
    second = policy.predict_action_chunk(last, gen)[0]
    torch.testing.assert_close(actions[-1], second[CFG.n_obs_steps - 1])


def test_resets_only_the_envs_flagged_by_is_init(policy):
    actor = ChunkedActor(policy, seed=0)
    td = _step_obs(0, (2,))
    td["is_init"] = torch.tensor([[True], [True]])
    actor(td)
    td = _step_obs(1, (2,))
    td["is_init"] = torch.tensor([[False], [True]])
    actor(td)
    assert actor.num_replans == 3  # both at the start, then env 1 again
    td = _step_obs(2, (2,))
    td["is_init"] = torch.tensor([[False], [False]])
    actor(td)
    assert actor.num_replans == 3


def test_reset_reseeds_and_repeats_the_actions(policy):
    actor = ChunkedActor(policy, seed=5)
    run = [actor(_step_obs(i))[ACTION] for i in range(6)]
    actor.reset()
    again = [actor(_step_obs(i))[ACTION] for i in range(6)]
    torch.testing.assert_close(torch.stack(run), torch.stack(again))
    other = ChunkedActor(policy, seed=6)
    assert not torch.equal(other(_step_obs(0))[ACTION], run[0])


def _with_seeds(td, seeds):
    td.set(EPISODE_SEED, torch.tensor(seeds, dtype=torch.int64))
    return td


def test_episode_noise_follows_the_episode_not_its_batch_position(policy):
    # The same episode (env seed 9, same observations) alone, and beside another in slot 1.
    obs = [_step_obs(i) for i in range(CFG.n_action_steps + 1)]
    alone = ChunkedActor(policy, seed=4)
    solo = [alone(_with_seeds(o.unsqueeze(0), [9]))[ACTION][0] for o in obs]
    beside = ChunkedActor(policy, seed=4)
    pair = [
        beside(_with_seeds(torch.stack([_step_obs(100 + i), o]), [3, 9]))[ACTION][1]
        for i, o in enumerate(obs)
    ]
    torch.testing.assert_close(torch.stack(pair), torch.stack(solo))
    # The shared generator hands slot 1 the batch's second draw: other noise, other actions.
    shared = ChunkedActor(policy, seed=4, noise="shared")
    moved = shared(_with_seeds(torch.stack([_step_obs(100), obs[0]]), [3, 9]))[ACTION][1]
    assert not torch.allclose(moved, solo[0])


def test_episode_noise_is_reseeded_by_each_new_episode(policy):
    actor = ChunkedActor(policy, seed=4)
    first = actor(_with_seeds(_step_obs(0, (1,)), [9]))[ACTION]
    # A new episode with another env seed in the same slot draws other noise ...
    td = _with_seeds(_step_obs(0, (1,)), [10])
    td["is_init"] = torch.tensor([[True]])
    other = actor(td)[ACTION]
    assert not torch.allclose(other, first)
    # ... and one with the first seed again draws the first noise.
    td = _with_seeds(_step_obs(0, (1,)), [9])
    td["is_init"] = torch.tensor([[True]])
    torch.testing.assert_close(actor(td)[ACTION], first)
    # Without env seeds, episodes in a slot still draw different noise from each other.
    blind = ChunkedActor(policy, seed=4)
    one = blind(_step_obs(0, (1,)))[ACTION]
    td = _step_obs(0, (1,))
    td["is_init"] = torch.tensor([[True]])
    assert not torch.allclose(blind(td)[ACTION], one)


def test_sample_starts_from_the_given_noise(policy):
    history = _step_obs(0, (2,)).unsqueeze(1).expand(2, CFG.n_obs_steps)
    noise = torch.randn(2, CFG.horizon, CFG.action_dim, generator=torch.Generator().manual_seed(1))
    by_noise = policy.predict_action_chunk(history, noise=noise)
    by_generator = policy.predict_action_chunk(history, torch.Generator().manual_seed(1))
    torch.testing.assert_close(by_noise, by_generator)
    with pytest.raises(PolicyInputError, match=r"noise must have shape \[2, 8, 7\]"):
        policy.predict_action_chunk(history, noise=noise[:1])


def test_writes_attention_maps_of_the_last_replanning(policy):
    actor = ChunkedActor(policy, write_attention=True)
    out = actor(_step_obs(0, (2,)))
    for cam in CFG.views:
        maps = out[attention_key(cam)]
        assert maps.shape == (2, 1, 3, 4)
        assert maps.min() >= 0 and maps.max() <= 1
    single = ChunkedActor(policy, write_attention=True)(_step_obs(0))
    assert single[attention_key("head")].shape == (1, 3, 4)


def test_raises_on_bad_settings_and_inputs(policy):
    with pytest.raises(ConfigError, match="n_action_steps must be in 1..7"):
        ChunkedActor(policy, n_action_steps=8)
    with pytest.raises(ConfigError, match="num_inference_steps must be in 1.."):
        ChunkedActor(policy, num_inference_steps=0)
    original = DiffusionPolicy(PolicyConfig.preset("smoke", method="original")).eval()
    with pytest.raises(ConfigError, match="write_attention needs an attention method"):
        ChunkedActor(original, write_attention=True)
    with pytest.raises(ConfigError, match="noise.*'batch'.*episode, shared"):
        ChunkedActor(policy, noise="batch")
    actor = ChunkedActor(policy)
    with pytest.raises(PolicyInputError, match="lacks keys"):
        actor(_step_obs(0).exclude(PROPRIO))
    with pytest.raises(PolicyInputError, match="batch \\[\\] or \\[K\\]"):
        actor(_step_obs(0, (2, 2)))


class _ToyEnv(EnvBase):
    """Random camera images and proprio; the episode ends after ``length`` steps."""

    def __init__(self, batch_size=(), length=6):
        super().__init__(batch_size=torch.Size(batch_size))
        b = self.batch_size
        h, w = CFG.image_shape
        self.length = length
        self.observation_spec = Composite(
            {rgb_key(c): Bounded(0, 255, (*b, 3, h, w), dtype=torch.uint8) for c in CFG.views}
            | {PROPRIO: Unbounded((*b, CFG.proprio_dim))},
            shape=b,
        )
        self.action_spec = Unbounded((*b, 7))
        self.reward_spec = Unbounded((*b, 1))
        self._t = torch.zeros(b, dtype=torch.long)

    def _obs(self):
        return self.observation_spec.rand()

    def _reset(self, tensordict=None):
        self._t = torch.zeros(self.batch_size, dtype=torch.long)
        return self._obs()

    def _step(self, tensordict):
        self._t = self._t + 1
        out = self._obs()
        done = (self._t >= self.length).reshape(*self.batch_size, 1)
        out.update({"reward": torch.zeros(*self.batch_size, 1), "done": done, "terminated": done})
        return out

    def _set_seed(self, seed):
        torch.manual_seed(seed)


@pytest.mark.parametrize("batch", [(), (2,)], ids=["unbatched", "batched"])
def test_drives_a_torchrl_rollout_with_init_tracker(policy, batch):
    env = TransformedEnv(_ToyEnv(batch, length=6), InitTracker())
    actor = ChunkedActor(policy, seed=0)
    rollout = env.rollout(12, actor, break_when_any_done=False)
    assert rollout[ACTION].shape == (*batch, 12, 7)
    envs = batch[0] if batch else 1
    # Episodes of 6 steps with Ta = 4: replans at steps 0, 4 | 6, 10 of each env.
    assert actor.num_replans == 4 * envs


def test_serves_as_the_policy_of_a_torchrl_collector(policy):
    env = TransformedEnv(_ToyEnv((2,), length=6), InitTracker())
    actor = ChunkedActor(policy, seed=0)
    collector = Collector(env, actor, frames_per_batch=24, total_frames=48)
    replans = []
    try:
        for batch in collector:
            assert batch[ACTION].shape == (2, 12, 7)
            replans.append(actor.num_replans)
    finally:
        collector.shutdown()
    # 12 steps per env per batch = two 6-step episodes, each replanned at steps 0 and 4.
    assert replans[1] - replans[0] == 2 * 4


def test_bf16_actor_runs_a_cast_copy_and_leaves_the_policy_float32(policy):
    actor = ChunkedActor(policy, seed=0, precision="bf16")
    action = actor(_step_obs(0))[ACTION]
    assert action.dtype == torch.float32 and action.shape == (7,)
    assert actor.policy is not policy and actor.policy.compute_dtype == torch.bfloat16
    assert policy.compute_dtype == torch.float32
    assert ChunkedActor(policy, seed=0).precision == "fp32"  # auto on a CPU
    with pytest.raises(ConfigError, match="unknown precision 'half'"):
        ChunkedActor(policy, precision="half")
