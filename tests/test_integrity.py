"""Tests of mmil.data.integrity: storage file sizes, episode rows and per-episode CRC-32 checksums."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
import pytest
from test_data import write

from mmil.data import META_FILE, STORAGE_DIR, read_meta
from mmil.data.integrity import check_storage, episode_checksums, read_rows, storage_files
from mmil.errors import DatasetError

LENGTHS = [3, 5, 4]  # steps 0-2, 3-7, 8-11


@pytest.fixture
def demo_dir(tmp_path) -> Path:
    write(tmp_path, LENGTHS)
    return tmp_path


def _check(directory: Path, checksums: bool = True):
    return check_storage(
        directory / STORAGE_DIR, read_meta(directory).episodes, checksums=checksums
    )


def test_storage_files_follow_the_tensordict_layout(demo_dir):
    files = {f.path: f for f in storage_files(demo_dir / STORAGE_DIR)}
    action = files["action.memmap"]
    assert action.key == ("action",) and action.rows == sum(LENGTHS) and action.row_bytes == 28
    assert files["observation/head/rgb.memmap"].key == ("observation", "head", "rgb")
    for f in files.values():
        assert (demo_dir / STORAGE_DIR / f.path).stat().st_size == f.rows * f.row_bytes


def test_an_intact_storage_has_no_damage_and_every_episode_a_checksum(demo_dir):
    report = _check(demo_dir)
    assert report.damages == [] and report.unchecked == []
    assert all(r.checksums for r in read_meta(demo_dir).episodes)


def test_checksum_is_the_crc32_of_the_episode_rows(demo_dir):
    (action,) = [f for f in storage_files(demo_dir / STORAGE_DIR) if f.path == "action.memmap"]
    raw = (demo_dir / STORAGE_DIR / "action.memmap").read_bytes()
    expected = f"{zlib.crc32(raw[3 * 28 : 8 * 28]):08x}"
    assert episode_checksums(demo_dir / STORAGE_DIR, [action], 3, 5)["action.memmap"] == expected
    assert read_meta(demo_dir).episodes[1].checksums["action.memmap"] == expected


def test_truncated_file_names_the_file_and_the_episodes_past_the_cut(demo_dir):
    path = demo_dir / STORAGE_DIR / "action.memmap"
    with open(path, "r+b") as handle:
        handle.truncate(100)  # 3 whole steps of 28 bytes: episode 0 survives
    (damage,) = _check(demo_dir).damages
    assert damage.file == "storage/action.memmap" and damage.episodes == (1, 2)
    assert "is 100 bytes but its 12 steps of 28 bytes need 336" in damage.problem
    assert path.stat().st_size == 100  # checking never grows a file


def test_missing_file_damages_every_episode(demo_dir):
    (demo_dir / STORAGE_DIR / "next" / "done.memmap").unlink()
    (damage,) = _check(demo_dir).damages
    assert damage.file == "storage/next/done.memmap" and "is missing" in damage.problem
    assert damage.episodes == (0, 1, 2)


def test_changed_byte_is_found_by_the_checksum_of_its_episode(demo_dir):
    path = demo_dir / STORAGE_DIR / "observation" / "head" / "rgb.memmap"
    row = 3 * 12 * 16
    with open(path, "r+b") as handle:
        handle.seek(9 * row + 5)  # a step of episode 2
        handle.write(b"\x07")
    (damage,) = _check(demo_dir).damages
    assert damage.file == "storage/observation/head/rgb.memmap" and damage.episodes == (2,)
    assert "content differs from the checksums" in damage.problem
    assert _check(demo_dir, checksums=False).damages == []


def test_rows_out_of_step_with_meta_are_found_without_checksums(demo_dir):
    raw = json.loads((demo_dir / META_FILE).read_text())
    for record in raw["episodes"]:
        record.pop("checksums")
    raw["episodes"][0]["length"], raw["episodes"][1]["length"] = 5, 3
    (demo_dir / META_FILE).write_text(json.dumps(raw))
    report = _check(demo_dir)
    assert report.unchecked == [0, 1, 2]
    assert {d.file for d in report.damages} == {"storage/episode.memmap", "storage/step.memmap"}
    assert report.damaged_episodes == [0, 1]


def test_storage_declaring_fewer_steps_than_meta_records(demo_dir):
    raw = json.loads((demo_dir / META_FILE).read_text())
    raw["episodes"][2]["length"] = 40
    raw["num_steps"] = 48
    (demo_dir / META_FILE).write_text(json.dumps(raw))
    damages = _check(demo_dir).damages
    assert any(d.file == "storage/meta.json" and d.episodes == (2,) for d in damages)


def test_unreadable_layout_damages_every_episode(demo_dir):
    (demo_dir / STORAGE_DIR / "meta.json").write_text("{")
    (damage,) = _check(demo_dir).damages
    assert damage.file == "storage/meta.json" and damage.episodes == (0, 1, 2)
    with pytest.raises(DatasetError, match="cannot read the storage layout"):
        storage_files(demo_dir / STORAGE_DIR)


def test_read_rows_reads_a_short_file_without_growing_it(demo_dir):
    files = storage_files(demo_dir / STORAGE_DIR)
    path = demo_dir / STORAGE_DIR / "action.memmap"
    with open(path, "r+b") as handle:
        handle.truncate(3 * 28)
    rows = read_rows(demo_dir / STORAGE_DIR, files, np.arange(3))
    assert rows["action"].shape == (3, 7) and (rows["action"] == 0).all()
    assert path.stat().st_size == 3 * 28
