"""Tests of mmil.collect: seeds, the collect() function, resume after interruption, the CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from tensordict import TensorDict

import mmil.data.collection as collect_module
from mmil import keys
from mmil.collect import main
from mmil.data import DemoMeta, DemoWriter, load_demos, read_meta, verify_demos
from mmil.data.collection import collect, default_out_dir, episode_seed
from mmil.errors import (
    ConfigError,
    DatasetError,
    OutputPathError,
    UnknownTaskError,
    UnknownVariantError,
)

SMALL = (24, 32)
PLACE = "place_banana_on_plate"  # shorter episodes than the pick


def test_episode_seed_is_deterministic_and_distinct_per_episode_and_attempt():
    seeds = {episode_seed(0, i, a) for i in range(50) for a in range(3)}
    assert len(seeds) == 150
    assert episode_seed(3, 7, 1) == episode_seed(3, 7, 1) != episode_seed(4, 7, 1)
    assert all(0 <= s < 2**31 for s in seeds)


def test_default_out_dir_names_task_variant_and_size():
    assert str(default_out_dir("pick_bottle_from_shelf", "id", (96, 128))) == (
        "data/pick_bottle_from_shelf-id-96x128"
    )


def test_unknown_task_lists_the_valid_tasks(tmp_path):
    with pytest.raises(UnknownTaskError, match="pick_bottle_from_shelf, place_banana_on_plate"):
        collect("pour_tea", out=tmp_path)


def test_unknown_variant_lists_the_task_variants(tmp_path):
    with pytest.raises(UnknownVariantError, match="id, ood_floor"):
        collect(PLACE, "ood_shelf", out=tmp_path)


def _one_episode_dataset(directory, seed: int = 0) -> None:
    with DemoWriter(directory, DemoMeta(PLACE, "id", SMALL, 10.0, seed=seed), capacity=2) as w:
        w.add_episode(TensorDict({keys.ACTION: torch.zeros(2, 7)}, [2]), seed=5)


def test_refuses_to_append_to_a_dataset_of_another_variant(tmp_path):
    _one_episode_dataset(tmp_path)
    with pytest.raises(DatasetError, match="variant 'id' \\(requested 'ood_floor'\\)"):
        collect(PLACE, "ood_floor", out=tmp_path, image_size=SMALL)


def test_appending_with_another_collection_seed_is_refused(tmp_path):
    _one_episode_dataset(tmp_path)
    with pytest.raises(DatasetError, match="seed 0 \\(requested 1\\)"):
        collect(PLACE, episodes=2, seed=1, out=tmp_path, image_size=SMALL)


def test_negative_seed_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ConfigError, match="seed must be >= 0.*got -1"):
        collect(PLACE, seed=-1, out=tmp_path / "demos", image_size=SMALL)
    assert not (tmp_path / "demos").exists()


def test_a_meta_json_without_episodes_does_not_pin_the_seed(tmp_path, monkeypatch):
    # What a collection that died before its first episode leaves behind.
    DemoWriter(tmp_path, DemoMeta(PLACE, "id", SMALL, 10.0, seed=7), capacity=1).close()
    monkeypatch.setattr(collect_module, "_collect_one", _fake_collect_one)
    demos = collect(PLACE, episodes=1, seed=0, out=tmp_path, image_size=SMALL, progress=False)
    assert demos.meta.seed == 0 and demos.num_episodes == 1


def _fake_collect_one(env, expert, writer, index, seed, max_steps, max_attempts):
    rollout = TensorDict({keys.ACTION: torch.zeros(3, 7)}, [3])
    writer.add_episode(rollout, seed=episode_seed(seed, index, 0))
    return rollout


def test_existing_complete_dataset_is_returned_without_simulating(tmp_path, monkeypatch):
    collect(PLACE, episodes=1, out=tmp_path, image_size=SMALL, progress=False)

    def no_env(*args, **kwargs):
        raise AssertionError("collect built an env although the dataset was complete")

    monkeypatch.setattr(collect_module, "make_env", no_env)
    assert collect(PLACE, episodes=1, out=tmp_path, image_size=SMALL).num_episodes == 1


def test_failed_attempt_is_not_stored_and_retried_with_the_next_seed(tmp_path, monkeypatch):
    calls = []
    real = collect_module._episode_success

    def fail_first(rollout):
        calls.append(1)
        return len(calls) > 1 and real(rollout)

    monkeypatch.setattr(collect_module, "_episode_success", fail_first)
    demos = collect(PLACE, episodes=1, out=tmp_path, image_size=SMALL, progress=False)
    assert demos.num_episodes == 1 and demos.meta.episodes[0].attempt == 1
    failures = demos.meta.extra["failed_attempts"]
    assert [(f["episode"], f["attempt"]) for f in failures] == [(0, 0)]
    assert failures[0]["seed"] == episode_seed(0, 0, 0)
    assert demos.meta.episodes[0].seed == episode_seed(0, 0, 1)
    assert len(demos) == demos.meta.episodes[0].length


def test_interrupted_collection_keeps_finished_episodes_and_resumes(tmp_path, monkeypatch):
    real_add = DemoWriter.add_episode

    def add_then_interrupt(self, *args, **kwargs):
        real_add(self, *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(DemoWriter, "add_episode", add_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        collect(PLACE, episodes=2, out=tmp_path, image_size=SMALL, progress=False)
    monkeypatch.undo()
    assert load_demos(tmp_path).num_episodes == 1
    demos = collect(PLACE, episodes=2, out=tmp_path, image_size=SMALL, progress=False)
    assert demos.num_episodes == 2
    assert [r.attempt for r in demos.meta.episodes] == [0, 0]
    assert [r.seed for r in demos.meta.episodes] == [episode_seed(0, i, 0) for i in range(2)]
    assert all(r.success and 0.4 <= r.initial_distance <= 1.1 for r in demos.meta.episodes)
    ep = demos.episode(1)
    assert ep[keys.EPISODE].tolist() == [1] * demos.meta.episodes[1].length
    assert ep[keys.STEP].tolist() == list(range(demos.meta.episodes[1].length))
    assert int(ep[keys.EPISODE_SEED][0]) == demos.meta.episodes[1].seed
    assert ep[(keys.NEXT, keys.SUCCESS)][-1].item()


def test_cli_help_exits_zero():
    out = subprocess.run(
        [sys.executable, "-m", "mmil.collect", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and "--episodes" in out.stdout and "--max-attempts" in out.stdout


def test_cli_reports_a_bad_variant_and_exits_2(tmp_path, capsys):
    assert main(["--variant", "nope", "--out", str(tmp_path)]) == 2
    assert "Valid choices: id, ood_distractor, ood_shelf" in capsys.readouterr().err


@pytest.mark.slow
def test_killed_subprocess_collection_resumes_to_the_uninterrupted_dataset(tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "mmil.collect", "--task", PLACE, "--episodes", "3",
           "--image-size", "24", "32", "--no-progress", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        meta = out / "meta.json"
        if meta.is_file() and json.loads(meta.read_text())["num_steps"] > 0:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = read_meta(out)
    assert 1 <= partial.num_episodes <= 3
    assert len(load_demos(out)) == partial.num_steps  # only whole episodes are visible
    resumed = collect(PLACE, episodes=3, out=out, image_size=SMALL, progress=False)
    fresh = collect(PLACE, episodes=3, out=tmp_path / "fresh", image_size=SMALL, progress=False)
    assert resumed.meta.episodes == fresh.meta.episodes
    for i in range(3):
        assert (resumed.episode(i)[keys.ACTION] == fresh.episode(i)[keys.ACTION]).all()


def test_out_that_is_a_file_is_refused_before_any_simulation(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(collect_module, "make_env", None)  # calling it would fail the test
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        collect(PLACE, out=tmp_path / "file", image_size=SMALL)


def test_collection_after_a_repair_collects_the_dropped_episodes_from_their_seeds(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(collect_module, "_collect_one", _fake_collect_one)
    collect(PLACE, episodes=3, out=tmp_path, image_size=SMALL, progress=False)
    with open(tmp_path / "storage" / "action.memmap", "r+b") as handle:
        handle.seek(4 * 28)  # episode 1 (steps 3-5)
        handle.write(b"\x01")
    verify_demos(tmp_path, repair=True)
    demos = collect(PLACE, episodes=3, out=tmp_path, image_size=SMALL, progress=False)
    assert [(r.episode, r.seed) for r in demos.meta.episodes] == [
        (i, episode_seed(0, i, 0)) for i in (0, 2, 1)
    ]
