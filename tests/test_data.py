"""Tests of mmil.data: demonstration directories (writer, loader, crash safety, errors)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from mmil import keys
from mmil.data import (
    META_FILE,
    NEXT_FLAGS,
    STORAGE_DIR,
    DemoMeta,
    DemoWriter,
    load_demos,
    read_meta,
    verify_demos,
    write_meta_atomic,
)
from mmil.data.__main__ import main as data_main
from mmil.errors import DatasetError

H, W = 12, 16


def make_episode(length: int, fill: int = 0) -> TensorDict:
    """A fake env rollout with the env's keys, including next images the writer must drop."""
    td = TensorDict({}, [length])
    for cam in keys.CAMERAS:
        td[keys.rgb_key(cam)] = torch.full((length, 3, H, W), fill, dtype=torch.uint8)
        td[keys.gt_mask_key(cam)] = torch.zeros(length, 1, H, W, dtype=torch.bool)
        td[keys.robot_mask_key(cam)] = torch.ones(length, 1, H, W, dtype=torch.bool)
        td[(keys.NEXT, *keys.rgb_key(cam))] = torch.zeros(length, 3, H, W, dtype=torch.uint8)
    td[keys.PROPRIO] = torch.arange(length, dtype=torch.float32)[:, None].expand(length, 5)
    td[keys.ACTION] = torch.full((length, 7), float(fill))
    td[(keys.NEXT, "reward")] = torch.zeros(length, 1)
    for flag in ("done", "terminated", "truncated", keys.SUCCESS):
        td[(keys.NEXT, flag)] = torch.zeros(length, 1, dtype=torch.bool)
    td[(keys.NEXT, "done")][-1] = True
    return td


def header(**overrides) -> DemoMeta:
    fields = dict(task="pick_bottle_from_shelf", variant="id", image_size=(H, W), control_hz=10.0)
    fields.update(overrides)
    return DemoMeta(seed=0, **fields)


def write(directory: Path, lengths: list[int], capacity: int = 100) -> None:
    with DemoWriter(directory, header(), capacity=capacity) as writer:
        for i, length in enumerate(lengths):
            writer.add_episode(make_episode(length, fill=i), seed=10 + i, initial_distance=0.5)


def test_round_trip_keeps_steps_episode_ids_and_metadata(tmp_path):
    write(tmp_path, [3, 5, 4])
    demos = load_demos(tmp_path)
    assert len(demos) == 12 and demos.num_episodes == 3
    assert [r.seed for r in demos.meta.episodes] == [10, 11, 12]
    assert demos.meta.episodes[1].initial_distance == 0.5
    ep = demos.episode(1)
    assert ep[keys.EPISODE].tolist() == [1] * 5
    assert ep[keys.STEP].tolist() == list(range(5))
    assert (ep[keys.rgb_key(keys.HEAD)] == 1).all()
    assert ep[keys.gt_mask_key(keys.IN_HAND)].dtype == torch.bool
    assert demos.episode_slices() == [slice(0, 3), slice(3, 8), slice(8, 12)]


def test_stores_next_flags_but_not_next_images(tmp_path):
    write(tmp_path, [3])
    step = load_demos(tmp_path).episode(0)
    for flag in NEXT_FLAGS:
        assert (keys.NEXT, flag) in step.keys(True)
    assert (keys.NEXT, *keys.rgb_key(keys.HEAD)) not in step.keys(True)


def test_buffer_samples_from_valid_steps_only(tmp_path):
    write(tmp_path, [3, 4])
    demos = load_demos(tmp_path, batch_size=32)
    assert len(demos.buffer) == 7
    batch = demos.buffer.sample()
    assert batch.batch_size == (32,) and set(batch[keys.EPISODE].tolist()) <= {0, 1}


def test_close_compacts_storage_to_stored_steps(tmp_path):
    write(tmp_path, [3, 4], capacity=1000)
    stored = (tmp_path / STORAGE_DIR / "action.memmap").stat().st_size
    assert stored == 7 * 7 * 4


def test_grows_past_the_capacity_hint(tmp_path):
    write(tmp_path, [4, 4, 4], capacity=5)
    assert len(load_demos(tmp_path)) == 12


def test_resume_appends_after_existing_episodes(tmp_path):
    write(tmp_path, [3, 2])
    with DemoWriter(tmp_path, header(), capacity=10) as writer:
        assert writer.num_episodes == 2
        writer.add_episode(make_episode(4, fill=7), seed=99)
    demos = load_demos(tmp_path)
    assert demos.num_episodes == 3 and len(demos) == 9
    assert demos.episode(2)[keys.EPISODE].tolist() == [2] * 4
    assert (demos.episode(0)[keys.ACTION] == 0).all() and (demos.episode(2)[keys.ACTION] == 7).all()


def test_resume_rejects_another_task_naming_the_mismatch(tmp_path):
    write(tmp_path, [3])
    with pytest.raises(DatasetError, match="variant 'id' \\(requested 'ood_shelf'\\)"):
        DemoWriter(tmp_path, header(variant="ood_shelf"), capacity=10)
    with pytest.raises(DatasetError, match="image_size"):
        DemoWriter(tmp_path, header(image_size=(24, 32)), capacity=10)
    with pytest.raises(DatasetError, match="seed 0 \\(requested 5\\)"):
        DemoWriter(
            tmp_path, DemoMeta("pick_bottle_from_shelf", "id", (H, W), 10.0, seed=5), capacity=1
        )
    DemoWriter(tmp_path, header(), capacity=1).close()  # the refused opens released the lock


def test_steps_beyond_meta_are_invisible_and_overwritten_on_resume(tmp_path):
    write(tmp_path, [3])
    # Simulate a crash after an episode's steps were written but before meta.json was replaced.
    writer = DemoWriter(tmp_path, header(), capacity=10)
    committed = read_meta(tmp_path)
    writer.add_episode(make_episode(5, fill=9), seed=1)
    write_meta_atomic(tmp_path, committed)
    writer._lock.release()  # the process "dies" holding its lock; the kernel releases it
    demos = load_demos(tmp_path)
    assert demos.num_episodes == 1 and len(demos) == 3
    with DemoWriter(tmp_path, header(), capacity=10) as resumed:
        resumed.add_episode(make_episode(2, fill=4), seed=2)
    demos = load_demos(tmp_path)
    assert len(demos) == 5 and (demos.episode(1)[keys.ACTION] == 4).all()


def test_half_written_meta_never_replaces_the_valid_one(tmp_path, monkeypatch):
    write(tmp_path, [3])

    def crash(*args, **kwargs):
        raise OSError("disk full")

    # Crash after the new bytes were written but before they reached the disk and the rename.
    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError):
        write_meta_atomic(tmp_path, header())
    monkeypatch.undo()
    assert load_demos(tmp_path).num_episodes == 1
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_loads_while_a_storage_rebuild_was_interrupted(tmp_path):
    write(tmp_path, [3, 2])
    # State between the two renames of _rebuild_storage: storage.new complete, storage gone.
    shutil.copytree(tmp_path / STORAGE_DIR, tmp_path / "storage.new")
    os.replace(tmp_path / STORAGE_DIR, tmp_path / "storage.old")
    assert len(load_demos(tmp_path)) == 5
    with DemoWriter(tmp_path, header(), capacity=10) as writer:
        writer.add_episode(make_episode(1), seed=3)
    assert not (tmp_path / "storage.old").exists() and len(load_demos(tmp_path)) == 6


def test_second_writer_on_the_same_directory_is_refused(tmp_path):
    with (
        DemoWriter(tmp_path, header(), capacity=10),
        pytest.raises(DatasetError, match="another process"),
    ):
        DemoWriter(tmp_path, header(), capacity=10)


def test_rejects_episode_whose_keys_differ_from_stored_ones(tmp_path):
    with DemoWriter(tmp_path, header(), capacity=10) as writer:
        writer.add_episode(make_episode(2), seed=0)
        bad = make_episode(2)
        bad[keys.PROPRIO] = torch.zeros(2, 6)
        with pytest.raises(DatasetError, match="differ"):
            writer.add_episode(bad, seed=1)
    assert load_demos(tmp_path).num_episodes == 1


@pytest.mark.parametrize(
    "episode, message",
    [
        (make_episode(3).exclude(keys.ACTION), "action"),
        (make_episode(3)[:0], "T > 0"),
        (make_episode(3).unsqueeze(0), "batch size"),
    ],
)
def test_rejects_malformed_episodes(tmp_path, episode, message):
    with (
        DemoWriter(tmp_path, header(), capacity=10) as writer,
        pytest.raises(DatasetError, match=message),
    ):
        writer.add_episode(episode, seed=0)


def test_rejects_images_of_another_size(tmp_path):
    with (
        DemoWriter(tmp_path, header(image_size=(24, 32)), capacity=10) as writer,
        pytest.raises(DatasetError, match="image_size"),
    ):
        writer.add_episode(make_episode(2), seed=0)


def test_load_raises_on_missing_directory(tmp_path):
    with pytest.raises(DatasetError, match="meta.json is missing"):
        load_demos(tmp_path / "nope")


def test_load_raises_on_empty_dataset(tmp_path):
    DemoWriter(tmp_path, header(), capacity=10).close()
    with pytest.raises(DatasetError, match="no episodes"):
        load_demos(tmp_path)


def test_load_raises_on_corrupt_meta(tmp_path):
    write(tmp_path, [2])
    (tmp_path / META_FILE).write_text('{"task": "pick_bo')
    with pytest.raises(DatasetError, match="corrupt"):
        load_demos(tmp_path)


def test_load_raises_on_meta_claiming_more_steps_than_stored(tmp_path):
    write(tmp_path, [2])
    raw = json.loads((tmp_path / META_FILE).read_text())
    raw["episodes"][0]["length"] = 50
    raw["num_steps"] = 50
    (tmp_path / META_FILE).write_text(json.dumps(raw))
    with pytest.raises(
        DatasetError, match="declares 2 steps but the dataset.s meta.json records 50"
    ):
        load_demos(tmp_path)


def test_load_raises_on_missing_storage(tmp_path):
    write(tmp_path, [2])
    shutil.rmtree(tmp_path / STORAGE_DIR)
    with pytest.raises(DatasetError, match="no storage"):
        load_demos(tmp_path)


def test_load_raises_on_unknown_format_version(tmp_path):
    write(tmp_path, [2])
    raw = json.loads((tmp_path / META_FILE).read_text())
    raw["format_version"] = 99
    (tmp_path / META_FILE).write_text(json.dumps(raw))
    with pytest.raises(DatasetError, match="format version 99"):
        load_demos(tmp_path)


def test_episode_index_out_of_range_names_the_count(tmp_path):
    write(tmp_path, [2])
    with pytest.raises(DatasetError, match="has 1"):
        load_demos(tmp_path).episode(1)


def test_in_memory_load_matches_memmap_load(tmp_path):
    write(tmp_path, [2, 3])
    mapped, in_ram = load_demos(tmp_path), load_demos(tmp_path, in_memory=True)
    assert (mapped.episode(1) == in_ram.episode(1)).all()


def _truncate(path: Path, size: int) -> None:
    with open(path, "r+b") as handle:
        handle.truncate(size)


def test_load_refuses_a_truncated_file_naming_it_and_the_episodes_and_never_grows_it(tmp_path):
    write(tmp_path, [3, 5, 4])
    action = tmp_path / STORAGE_DIR / "action.memmap"
    _truncate(action, 100)
    with pytest.raises(DatasetError, match=r"storage/action.memmap is 100 bytes.*\(episodes 1-2\)"):
        load_demos(tmp_path)
    assert action.stat().st_size == 100  # torch.from_file would have zero-filled it back


def test_load_refuses_content_damage_found_by_the_checksums(tmp_path):
    write(tmp_path, [3, 5])
    with open(tmp_path / STORAGE_DIR / "action.memmap", "r+b") as handle:
        handle.seek(4 * 28)
        handle.write(b"\xff\xff\xff\xff")
    with pytest.raises(DatasetError, match=r"action.memmap content differs.*\(episodes 1\)"):
        load_demos(tmp_path)


def _drop_checksums(directory: Path) -> None:
    raw = json.loads((directory / META_FILE).read_text())
    for record in raw["episodes"]:
        del record["checksums"]
    (directory / META_FILE).write_text(json.dumps(raw))


def test_old_dataset_without_checksums_loads_with_the_size_check_and_says_so(tmp_path, caplog):
    write(tmp_path, [3, 5])
    _drop_checksums(tmp_path)
    with caplog.at_level("INFO", logger="mmil.data"):
        assert len(load_demos(tmp_path)) == 8
    assert "2 of 2 episodes" in caplog.text and "only their file sizes and rows" in caplog.text
    _truncate(tmp_path / STORAGE_DIR / "step.memmap", 8)
    with pytest.raises(DatasetError, match="step.memmap is 8 bytes"):
        load_demos(tmp_path)


def test_resuming_a_damaged_dataset_is_refused_before_copying_it(tmp_path):
    write(tmp_path, [3, 5])
    _truncate(tmp_path / STORAGE_DIR / "action.memmap", 10)
    with pytest.raises(DatasetError, match="--repair"):
        DemoWriter(tmp_path, header(), capacity=10)
    # The refused open released the lock: a second try fails on the damage again, not the lock.
    with pytest.raises(DatasetError, match="damaged"):
        DemoWriter(tmp_path, header(), capacity=10)


def test_repair_drops_damaged_episodes_keeps_ids_and_the_next_episode_refills_the_gap(tmp_path):
    write(tmp_path, [3, 5, 4])
    with open(tmp_path / STORAGE_DIR / "observation" / "proprio.memmap", "r+b") as handle:
        handle.seek(4 * 20)  # a step of episode 1 (proprio is float32 [5])
        handle.write(b"\x01\x02\x03\x04")
    report = verify_demos(tmp_path, repair=True)
    assert report.damaged_episodes == [1]
    meta = read_meta(tmp_path)
    assert [r.episode for r in meta.episodes] == [0, 2]
    assert meta.extra["dropped_episodes"] == [{"episode": 1, "seed": 11, "attempt": 0}]
    demos = load_demos(tmp_path)
    assert len(demos) == 7 and (demos.episode(1)[keys.ACTION] == 2).all()
    assert demos.episode(1)[keys.EPISODE].tolist() == [2] * 4
    with DemoWriter(tmp_path, header(), capacity=10) as writer:
        assert writer.next_index == 1
        writer.add_episode(make_episode(2, fill=7), seed=11)
    assert [r.episode for r in load_demos(tmp_path).meta.episodes] == [0, 2, 1]


def test_repair_of_an_intact_dataset_changes_nothing(tmp_path):
    write(tmp_path, [3])
    before = (tmp_path / META_FILE).read_text()
    assert verify_demos(tmp_path, repair=True).damages == []
    assert (tmp_path / META_FILE).read_text() == before


def test_repair_interrupted_after_the_storage_swap_is_finished_by_the_next_writer(
    tmp_path, monkeypatch
):
    write(tmp_path, [3, 5])
    _truncate(tmp_path / STORAGE_DIR / "action.memmap", 3 * 28)
    real_replace = os.replace

    def crash_on_meta(src, dst):
        if Path(dst).name == META_FILE:
            raise OSError("killed")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_meta)
    with pytest.raises(OSError, match="killed"):
        verify_demos(tmp_path, repair=True)
    monkeypatch.undo()
    with pytest.raises(DatasetError, match="damaged"):  # storage and meta.json disagree
        load_demos(tmp_path)
    verify_demos(tmp_path, repair=True)  # finishes the interrupted repair, loses nothing more
    assert [r.episode for r in load_demos(tmp_path).meta.episodes] == [0]


def test_repair_waits_for_no_writer(tmp_path):
    write(tmp_path, [3])
    with DemoWriter(tmp_path, header(), capacity=10), pytest.raises(DatasetError, match="pid"):
        verify_demos(tmp_path, repair=True)


def test_verify_cli_reports_damage_with_exit_1_and_repairs_with_exit_0(tmp_path, capsys):
    write(tmp_path, [3, 5])
    assert data_main(["verify", str(tmp_path)]) == 0
    assert "intact" in capsys.readouterr().out
    _truncate(tmp_path / STORAGE_DIR / "action.memmap", 3 * 28)
    assert data_main(["verify", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert (
        "damaged: storage/action.memmap is 84 bytes" in out and "1 of 2 episodes damaged: 1" in out
    )
    assert data_main(["verify", str(tmp_path), "--repair"]) == 0
    out = capsys.readouterr().out
    assert "repaired: kept 1 episodes, 3 steps" in out
    # The way back: the collection of the same seeds (an imported dataset: its source instead).
    assert (
        "to collect the 1 dropped episodes again from their own seeds: python -m mmil.collect"
        in out
    )
    assert "--episodes 2 --seed 0 --image-size" in out and f"--out {tmp_path}" in out


def test_verify_cli_on_a_folder_without_dataset_exits_2_on_stderr(tmp_path, capsys):
    assert data_main(["verify", str(tmp_path / "nowhere")]) == 2
    out = capsys.readouterr()
    assert "meta.json is missing" in out.err and not out.out


def test_no_room_for_an_episode_is_a_clear_error_that_keeps_the_stored_ones(tmp_path):
    import resource

    from mmil.errors import OutputPathError

    writer = DemoWriter(tmp_path, header(), capacity=3)
    writer.add_episode(make_episode(3), seed=10)
    largest = max(p.stat().st_size for p in (tmp_path / STORAGE_DIR).rglob("*.memmap"))
    before = resource.getrlimit(resource.RLIMIT_FSIZE)
    # ulimit -f: the storage cannot grow past its files' present size (for 3 steps).
    resource.setrlimit(resource.RLIMIT_FSIZE, (largest + 1, before[1]))
    try:
        with pytest.raises(OutputPathError, match=r"no room to store episode 1 .* the 1 episodes"):
            writer.add_episode(make_episode(50, fill=1), seed=11)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, before)
        writer.close()
    demos = load_demos(tmp_path)
    assert demos.num_episodes == 1 and len(demos) == 3
