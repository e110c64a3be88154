"""EpisodeWindowSampler and WindowStorage: DP windows with edge padding, never across episodes."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

from mmil import keys
from mmil.errors import ConfigError, DatasetError
from mmil.trainers.sampler import EpisodeWindowSampler, WindowStorage, episode_table

TO, TA, TP = 2, 4, 8


def _steps(lengths, shuffle: bool = False) -> TensorDict:
    episode = torch.cat([torch.full((n,), e) for e, n in enumerate(lengths)])
    step = torch.cat([torch.arange(n) for n in lengths])
    n = len(episode)
    td = TensorDict(
        {
            keys.EPISODE: episode,
            keys.STEP: step,
            # The value encodes (episode, step) so windows can be checked exactly.
            keys.PROPRIO: (episode * 1000 + step).float()[:, None].expand(n, 3).clone(),
            keys.rgb_key("head"): torch.zeros(n, 3, 4, 5, dtype=torch.uint8),
            keys.ACTION: (episode * 1000 + step).float()[:, None].expand(n, 7).clone(),
        },
        [n],
    )
    if shuffle:
        td = td[torch.randperm(n, generator=torch.Generator().manual_seed(0))]
    return td


def _storage(td: TensorDict, tmp_path=None):
    storage = (
        LazyMemmapStorage(len(td), scratch_dir=tmp_path) if tmp_path else LazyTensorStorage(len(td))
    )
    storage.set(torch.arange(len(td)), td)
    return storage


def _buffer(td, batch=64, seed=0, tmp_path=None):
    storage = WindowStorage(
        _storage(td, tmp_path),
        [keys.rgb_key("head"), keys.PROPRIO, keys.EPISODE],
        [keys.ACTION],
        TO,
    )
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=EpisodeWindowSampler(TO, TA, TP, seed=seed),
        batch_size=batch,
        collate_fn=lambda x: x,
    )


def test_window_count_includes_padding_before_and_after():
    sampler = EpisodeWindowSampler(TO, TA, TP)
    sampler.index_storage(_storage(_steps([20, 5])))
    # L - Tp + (To-1) + (Ta-1) + 1 per episode, at least one.
    assert sampler.num_windows == (20 - 8 + 1 + 3 + 1) + (5 - 8 + 1 + 3 + 1)


def test_first_window_repeats_first_frame_to_minus_one_times():
    sampler = EpisodeWindowSampler(TO, TA, TP)
    sampler.index_storage(_storage(_steps([20])))
    index = sampler.window_index(torch.tensor([0]))
    assert index[0].tolist() == [0, 0, 1, 2, 3, 4, 5, 6]


def test_last_window_repeats_last_frame_ta_minus_one_times():
    sampler = EpisodeWindowSampler(TO, TA, TP)
    sampler.index_storage(_storage(_steps([20])))
    index = sampler.window_index(torch.tensor([sampler.num_windows - 1]))
    assert index[0].tolist() == [15, 16, 17, 18, 19, 19, 19, 19]


def test_windows_never_cross_episodes_even_when_shuffled():
    buffer = _buffer(_steps([9, 3, 30, 12], shuffle=True), batch=512)
    batch = buffer.sample()
    ids = batch[keys.ACTION][..., 0]
    episode, step = ids // 1000, ids % 1000
    assert (episode == episode[:, :1]).all()
    # Steps are non-decreasing and move by 0 (padding) or 1.
    assert set((step[:, 1:] - step[:, :-1]).unique().tolist()) <= {0, 1}


def test_episode_shorter_than_window_is_edge_padded():
    sampler = EpisodeWindowSampler(TO, TA, TP)
    sampler.index_storage(_storage(_steps([3])))
    rows = sampler.window_index(torch.arange(sampler.num_windows))
    assert rows.min() == 0 and rows.max() == 2
    assert rows.shape == (sampler.num_windows, TP)


def test_images_are_gathered_for_the_observation_steps_only(tmp_path):
    batch = _buffer(_steps([20, 20]), batch=16, tmp_path=tmp_path).sample()
    assert batch[keys.rgb_key("head")].shape == (16, TO, 3, 4, 5)
    assert batch[keys.PROPRIO].shape == (16, TO, 3)
    assert batch[keys.ACTION].shape == (16, TP, 7)
    # The observation steps are the first To steps of the action window.
    assert torch.equal(batch[keys.PROPRIO][..., 0], batch[keys.ACTION][:, :TO, 0])


def test_same_seed_same_windows_and_state_dict_restores_the_stream():
    td = _steps([20, 11])
    a, b = _buffer(td, seed=3), _buffer(td, seed=3)
    assert torch.equal(a.sample()["index"], b.sample()["index"])
    state = a.sampler.state_dict()
    expected = a.sample()["index"]
    b.sampler.load_state_dict(state)
    assert torch.equal(b.sample()["index"], expected)


def test_different_rank_seeds_give_different_windows():
    td = _steps([40, 40])
    assert not torch.equal(
        _buffer(td, seed=0).sample()["index"], _buffer(td, seed=1).sample()["index"]
    )


def test_every_window_is_reachable():
    buffer = _buffer(_steps([10, 6]), batch=4000)
    first = buffer.sample()["index"][:, 0]
    sampler = buffer.sampler
    all_first = sampler.window_index(torch.arange(sampler.num_windows))[:, 0]
    assert set(first.tolist()) == set(all_first.tolist())


def test_raises_if_steps_of_an_episode_are_not_consecutive():
    td = _steps([5])
    td[keys.STEP][2] = 7
    with pytest.raises(DatasetError, match="episode 0"):
        episode_table(td[keys.EPISODE], td[keys.STEP])


def test_raises_if_storage_is_empty():
    with pytest.raises(DatasetError, match="empty"):
        EpisodeWindowSampler(TO, TA, TP).sample(LazyTensorStorage(4), 2)


def test_raises_if_horizons_are_inconsistent():
    with pytest.raises(ConfigError, match="Tp=4"):
        EpisodeWindowSampler(obs_horizon=5, action_horizon=2, horizon=4)


def test_window_storage_raises_on_missing_key_and_refuses_writes():
    storage = _storage(_steps([4]))
    with pytest.raises(DatasetError, match="no keys"):
        WindowStorage(storage, [keys.rgb_key("in_hand")], [keys.ACTION], TO)
    window = WindowStorage(storage, [keys.PROPRIO], [keys.ACTION], TO)
    with pytest.raises(DatasetError, match="read-only"):
        window.set(0, _steps([1]))


def test_window_storage_length_limits_the_episodes_used():
    td = _steps([6, 6, 6])
    buffer = TensorDictReplayBuffer(
        storage=WindowStorage(_storage(td), [keys.EPISODE], [keys.ACTION], TO, length=12),
        sampler=EpisodeWindowSampler(TO, TA, TP),
        batch_size=500,
        collate_fn=lambda x: x,
    )
    assert buffer.sample()[keys.EPISODE].max() == 1
