"""Tests of mmil.data.lerobot and mmil.data.lerobot_export: LeRobot datasets in and out.

``fixtures/lerobot/v30/`` was written by lerobot 0.4.4 itself (``fixtures/lerobot/make_fixture.py``
says how); the v2.1 dataset is built here in that layout by these tests, not by lerobot (lerobot
0.4.4 writes v3.0 only).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mmil import keys
from mmil.data import load_demos
from mmil.data.__main__ import main as data_main
from mmil.data.imported import ImportPlan, SourceEpisode, write_imported
from mmil.data.lerobot import LeRobotSource
from mmil.errors import DatasetError, MissingDependencyError

pa = pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402 (after the skip)

from mmil.data.lerobot_export import export_lerobot  # noqa: E402
from mmil.data.video import Mp4Writer  # noqa: E402

FIXTURES = Path(__file__).parent / "fixtures" / "lerobot"
_spec = importlib.util.spec_from_file_location("make_fixture", FIXTURES / "make_fixture.py")
fixture = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fixture)
#: Mean absolute difference (levels of 255) that lossy video may leave in an image.
VIDEO_TOLERANCE = 4.0


def rgb(steps, camera: str) -> np.ndarray:
    return steps[keys.rgb_key(camera)].permute(0, 2, 3, 1).numpy().astype(np.int64)


def expected(episode: int, length: int, key: str, size: tuple[int, int] | None = None):
    frames = np.stack([fixture.expected_frame(episode, f)[key] for f in range(length)])
    if size is not None and frames.shape[1:3] != size:
        frames = np.stack(
            [cv2.resize(f, size[::-1], interpolation=cv2.INTER_LINEAR) for f in frames]
        )
    return frames


def test_import_of_a_dataset_lerobot_wrote_keeps_values(tmp_path):
    assert (
        data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "out")]) == 0
    )
    demos = load_demos(tmp_path / "out")
    meta = demos.meta
    assert (meta.task, meta.variant, meta.control_hz) == (fixture.TASK, "imported", fixture.FPS)
    assert meta.image_size == fixture.CAMERAS["top"]  # the first camera's size
    assert [r.length for r in meta.episodes] == list(fixture.LENGTHS)
    assert meta.extra["source"]["codebase_version"] == "v3.0"
    for episode, length in enumerate(fixture.LENGTHS):
        steps = demos.episode(episode)
        for key, name in (("action", keys.ACTION), ("observation.state", keys.PROPRIO)):
            np.testing.assert_array_equal(steps[name].numpy(), expected(episode, length, key))
        top = expected(episode, length, "observation.images.top")
        assert np.abs(rgb(steps, "top") - top).mean() < VIDEO_TOLERANCE
        wrist = expected(episode, length, "observation.images.wrist", meta.image_size)
        assert rgb(steps, "wrist").shape == wrist.shape  # 32x40 resized to 48x64
        assert np.abs(rgb(steps, "wrist") - wrist).mean() < VIDEO_TOLERANCE
        done = steps[(keys.NEXT, "done")][:, 0].tolist()
        assert done == [False] * (length - 1) + [True]
        assert steps[(keys.NEXT, keys.SUCCESS)][:, 0].tolist() == done
        assert not steps[(keys.NEXT, "truncated")].any()


def test_import_takes_named_cameras_and_image_size(tmp_path):
    assert data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "out"),
                      "--camera", "hand=observation.images.wrist", "--image-size", "32x40"]) == 0  # fmt: skip
    steps = load_demos(tmp_path / "out").episode(2)
    cameras = {k[1] for k in steps.keys(True, True) if k[-1] == "rgb"}
    assert cameras == {"hand"}
    wrist = expected(2, fixture.LENGTHS[2], "observation.images.wrist")
    assert np.abs(rgb(steps, "hand") - wrist).mean() < VIDEO_TOLERANCE


def write_v21(root: Path, lengths=(5, 7)) -> None:
    """A LeRobot v2.1 dataset in lerobot's v2.1 layout (``meta/episodes.jsonl``, one parquet
    and one mp4 per episode), written by this test with the fixture's values: ``top`` as video,
    ``wrist`` as PNG images in the parquet (``datasets.Image`` cells). Not written by lerobot."""
    chunk = "chunk-000"
    top, wrist = "observation.images.top", "observation.images.wrist"
    features = {
        top: {"dtype": "video", "shape": [48, 64, 3], "names": ["height", "width", "channel"]},
        wrist: {"dtype": "image", "shape": [32, 40, 3], "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": [5], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        **{k: {"dtype": "int64", "shape": [1], "names": None}
           for k in ("frame_index", "episode_index", "index", "task_index")},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    }  # fmt: skip
    info = {"codebase_version": "v2.1", "fps": 10, "chunks_size": 1000, "features": features,
            "total_episodes": len(lengths), "total_frames": sum(lengths),
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"}  # fmt: skip
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "stack"}))
    rows = [{"episode_index": e, "tasks": ["stack"], "length": n} for e, n in enumerate(lengths)]
    (root / "meta" / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    start = 0
    for episode, length in enumerate(lengths):
        frames = [fixture.expected_frame(episode, f) for f in range(length)]
        (root / "videos" / chunk / top).mkdir(parents=True, exist_ok=True)
        with Mp4Writer(root / "videos" / chunk / top / f"episode_{episode:06d}.mp4", fps=10,
                       height=48, width=64) as video:  # fmt: skip
            video.add(np.stack([f[top] for f in frames]))
        pngs = [{"bytes": cv2.imencode(".png", f[wrist][..., ::-1])[1].tobytes(), "path": None}
                for f in frames]  # fmt: skip
        order = np.arange(length)[::-1]  # rows out of order: the reader sorts by frame_index
        table = pa.table({
            "observation.state": [frames[i]["observation.state"].tolist() for i in order],
            "action": [frames[i]["action"].tolist() for i in order],
            "next.reward": [float(i == length - 1) for i in order],
            wrist: [pngs[i] for i in order],
            "timestamp": pa.array([i / 10 for i in order], pa.float32()),
            "frame_index": order, "episode_index": np.full(length, episode),
            "index": start + order, "task_index": np.zeros(length, dtype=np.int64),
        })  # fmt: skip
        (root / "data" / chunk).mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / "data" / chunk / f"episode_{episode:06d}.parquet")
        start += length


def test_import_of_a_v21_dataset_reads_videos_images_and_rewards(tmp_path):
    write_v21(tmp_path / "v21")
    assert (
        data_main(["import", "lerobot", str(tmp_path / "v21"), "--out", str(tmp_path / "out")]) == 0
    )
    demos = load_demos(tmp_path / "out")
    assert demos.meta.task == "stack" and demos.meta.extra["source"]["codebase_version"] == "v2.1"
    for episode, length in enumerate((5, 7)):
        steps = demos.episode(episode)
        np.testing.assert_array_equal(
            steps[keys.ACTION].numpy(), expected(episode, length, "action")
        )
        top = expected(episode, length, "observation.images.top")
        assert np.abs(rgb(steps, "top") - top).mean() < VIDEO_TOLERANCE
        wrist = expected(episode, length, "observation.images.wrist", (48, 64))
        assert np.abs(rgb(steps, "wrist") - wrist).mean() < 1.0  # PNG is lossless; only resizing
        assert steps[(keys.NEXT, "reward")][:, 0].tolist() == [0.0] * (length - 1) + [1.0]


def test_export_names_what_lerobot_has_no_feature_for(tmp_path, caplog):
    from test_data import write

    write(tmp_path / "mmil", [3, 2])
    with caplog.at_level("INFO", logger="mmil.data.lerobot_export"):
        export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    left = [r.getMessage() for r in caplog.records if "leaves out" in r.getMessage()]
    assert left and "episode" in left[0]


def test_export_writes_the_v30_layout_and_imports_back(tmp_path):
    data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "mmil")])
    assert (
        data_main(["export", "lerobot", str(tmp_path / "mmil"), "--out", str(tmp_path / "lr")]) == 0
    )
    root = tmp_path / "lr"
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == fixture.FPS
    assert (info["total_episodes"], info["total_frames"]) == (3, sum(fixture.LENGTHS))
    assert info["features"]["observation.images.top"]["shape"] == [48, 64, 3]
    assert info["features"]["action"]["names"] == [f"motor_{i}" for i in range(4)]
    for path in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet",
                 "videos/observation.images.wrist/chunk-000/file-000.mp4", "meta/stats.json"):  # fmt: skip
        assert (root / path).is_file(), path
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert episodes.column("dataset_to_index").to_pylist() == [8, 18, 30]
    assert episodes.column("videos/observation.images.top/from_timestamp").to_pylist() == [
        0,
        0.8,
        1.8,
    ]
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert tasks.column(pandas_meta["index_columns"][0]).to_pylist() == [fixture.TASK]
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert np.array(stats["observation.images.top"]["mean"]).shape == (3, 1, 1)
    actions = np.concatenate([expected(e, n, "action") for e, n in enumerate(fixture.LENGTHS)])
    np.testing.assert_allclose(stats["action"]["max"], actions.max(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], actions.astype(np.float64).std(0), rtol=1e-6)

    data_main(["import", "lerobot", str(root), "--out", str(tmp_path / "again")])
    first, again = load_demos(tmp_path / "mmil"), load_demos(tmp_path / "again")
    for episode in range(3):
        a, b = first.episode(episode), again.episode(episode)
        np.testing.assert_array_equal(a[keys.ACTION].numpy(), b[keys.ACTION].numpy())
        np.testing.assert_array_equal(a[keys.PROPRIO].numpy(), b[keys.PROPRIO].numpy())
        assert np.abs(rgb(a, "top") - rgb(b, "top")).mean() < VIDEO_TOLERANCE


def test_unknown_codebase_version_is_refused_with_the_valid_ones(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v1.6",
                                                             "features": {}}))  # fmt: skip
    with pytest.raises(DatasetError, match="'v1.6'.*Valid choices: v2.0, v2.1, v3.0"):
        LeRobotSource(tmp_path)


def test_unknown_action_feature_is_refused_with_the_valid_ones():
    with pytest.raises(DatasetError, match="feature 'actions' is not in .*Valid choices: .*action"):
        LeRobotSource(FIXTURES / "v30", action="actions")


def test_a_folder_without_info_json_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="is not a LeRobot dataset: meta/info.json is missing"):
        LeRobotSource(tmp_path)


def test_bad_camera_spec_is_an_error_exit(tmp_path, capsys):
    code = data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "o"),
                      "--camera", "top"])  # fmt: skip
    assert code == 2 and "NAME=KEY" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_export_refuses_a_non_empty_out(tmp_path):
    data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "mmil")])
    (tmp_path / "lr").mkdir()
    (tmp_path / "lr" / "x").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        export_lerobot(tmp_path / "mmil", tmp_path / "lr")


def test_a_missing_extra_names_the_pip_command(monkeypatch):
    import mmil.data.imported as imported

    def no_module(name):
        raise ImportError(f"No module named '{name}'")

    monkeypatch.setattr(imported.importlib, "import_module", no_module)
    with pytest.raises(MissingDependencyError, match=r"pip install 'mmil\[lerobot\]'"):
        LeRobotSource(FIXTURES / "v30")


def test_import_mmil_data_loads_none_of_the_extras():
    code = (
        "import sys, mmil.data; print([m for m in ('pyarrow', 'av', 'h5py') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_export_of_odd_sized_cameras_and_a_list_of_proprio_keys_imports_back(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [
        SourceEpisode(
            index=i,
            images={
                "front": np.tile(np.arange(21, dtype=np.uint8) * 12, (n, 15, 1))[..., None].repeat(
                    3, -1
                )
            },  # fmt: skip
            proprio=rng.normal(size=(n, 3)),
            action=rng.normal(size=(n, 2)),
        )
        for i, n in enumerate((4, 6))
    ]
    plan = ImportPlan("stack", 5.0, (15, 21), 10, {"proprio": ["a", "b"], "action": "actions"})
    write_imported(tmp_path / "mmil", plan, episodes)
    info = export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    assert info["features"]["observation.images.front"]["info"]["video.pix_fmt"] == "yuv444p"
    assert info["features"]["observation.state"]["names"] == ["state_0", "state_1", "state_2"]
    data_main(["import", "lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "again")])
    again = load_demos(tmp_path / "again")
    assert again.meta.image_size == (15, 21) and again.meta.control_hz == 5.0
    steps = again.episode(1)
    np.testing.assert_array_equal(steps[keys.ACTION].numpy(), episodes[1].action.astype(np.float32))
    assert np.abs(rgb(steps, "front") - episodes[1].images["front"]).mean() < VIDEO_TOLERANCE


def test_proprio_that_is_the_action_and_bad_camera_names_are_refused():
    with pytest.raises(DatasetError, match="--action and --proprio both name feature 'action'"):
        LeRobotSource(FIXTURES / "v30", proprio="action")
    with pytest.raises(DatasetError, match="--camera 'my cam' is not a valid camera name"):
        LeRobotSource(FIXTURES / "v30", cameras={"my cam": "observation.images.top"})


def test_a_single_camera_key_becomes_a_valid_camera_name():
    from mmil.data.lerobot import _camera_name
    from mmil.keys import check_camera_name

    for key in ("observation.image", "observation.images.top", "observation.images.wrist/left"):
        check_camera_name("camera", _camera_name(key))  # pusht's observation.image -> image


def test_an_incomplete_v30_folder_is_refused_naming_what_its_metadata_lacks(tmp_path):
    import shutil

    pq = pytest.importorskip("pyarrow.parquet")
    root = tmp_path / "v30"
    shutil.copytree(FIXTURES / "v30", root)
    (path,) = (root / "meta" / "episodes").glob("chunk-*/file-*.parquet")
    table = pq.read_table(path)
    lacking = next(c for c in table.column_names if c.endswith("/chunk_index") and "videos" in c)
    pq.write_table(table.drop_columns([lacking]), path)
    with pytest.raises(DatasetError, match=rf"is incomplete: .* lacks '{lacking}'"):
        LeRobotSource(root)


def test_a_string_action_column_is_refused_naming_the_episode_and_feature(tmp_path):
    import shutil

    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    root = tmp_path / "v30"
    shutil.copytree(FIXTURES / "v30", root)
    (path,) = (root / "data").glob("chunk-*/file-*.parquet")
    table = pq.read_table(path)
    words = pa.array([["left"] * 2] * table.num_rows, type=pa.list_(pa.string()))
    pq.write_table(table.set_column(table.column_names.index("action"), "action", words), path)
    source = LeRobotSource(root)
    with pytest.raises(DatasetError, match="episode 0: feature 'action' is not numeric"):
        next(source.episodes())


def test_every_exported_episode_carries_the_stats_lerobot_aggregates(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "mmil")])
    export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    stats = json.loads((tmp_path / "lr" / "meta" / "stats.json").read_text())
    (path,) = (tmp_path / "lr" / "meta" / "episodes").glob("chunk-*/file-*.parquet")
    rows = pq.read_table(path).to_pylist()
    for feature, whole in stats.items():
        for name in whole:
            assert all(f"stats/{feature}/{name}" in row for row in rows), (feature, name)
        counts = np.array([row[f"stats/{feature}/count"][0] for row in rows])
        assert counts.sum() == whole["count"][0]
        # What lerobot's aggregate_stats computes from the rows: the count-weighted mean.
        means = np.array([np.asarray(row[f"stats/{feature}/mean"], float) for row in rows])
        pooled = (means * counts.reshape(-1, *[1] * (means.ndim - 1))).sum(0) / counts.sum()
        np.testing.assert_allclose(pooled, np.asarray(whole["mean"]), rtol=1e-6, atol=1e-9)
        assert np.allclose(np.min([row[f"stats/{feature}/min"] for row in rows], 0), whole["min"])


def test_a_round_trip_keeps_per_episode_tasks_and_the_robot_type(tmp_path):
    import shutil

    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    root = tmp_path / "v30"
    shutil.copytree(FIXTURES / "v30", root)
    (path,) = (root / "meta" / "episodes").glob("chunk-*/file-*.parquet")
    table = pq.read_table(path)
    tasks = [["open the drawer"] if i == 1 else [fixture.TASK] for i in range(table.num_rows)]
    column = table.column_names.index("tasks")
    pq.write_table(table.set_column(column, "tasks", pa.array(tasks)), path)
    data_main(["import", "lerobot", str(root), "--out", str(tmp_path / "mmil")])
    export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["robot_type"] == "toy" and info["total_tasks"] == 2
    (episodes,) = (tmp_path / "lr" / "meta" / "episodes").glob("chunk-*/file-*.parquet")
    assert pq.read_table(episodes).column("tasks").to_pylist() == tasks
    table = pq.read_table(tmp_path / "lr" / "meta" / "tasks.parquet")
    assert table.column("__index_level_0__").to_pylist() == [fixture.TASK, "open the drawer"]
    frames = pq.read_table(next((tmp_path / "lr" / "data").glob("chunk-*/file-*.parquet")))
    by_episode = dict(zip(frames.column("episode_index").to_pylist(),
                          frames.column("task_index").to_pylist()))  # fmt: skip
    assert by_episode == {0: 0, 1: 1, 2: 0}


def test_a_dataset_without_a_state_imports_with_proprio_none(tmp_path):
    import shutil

    root = tmp_path / "v30"
    shutil.copytree(FIXTURES / "v30", root)
    info = json.loads((root / "meta" / "info.json").read_text())
    del info["features"]["observation.state"]
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"'observation.state' is not in .*\(or --proprio none"):
        LeRobotSource(root)
    assert data_main(["import", "lerobot", str(root), "--out", str(tmp_path / "mmil"),
                      "--proprio", "none"]) == 0  # fmt: skip
    steps = load_demos(tmp_path / "mmil").episode(0)
    assert steps[keys.PROPRIO].shape == (fixture.LENGTHS[0], 1) and not steps[keys.PROPRIO].any()


def test_the_export_of_an_import_has_its_sources_features_so_lerobot_merges_them(tmp_path):
    # lerobot's merge_datasets (aggregate_datasets) accepts only datasets of equal fps,
    # robot_type and features (video info included): scripts/check_lerobot_interop.py runs the
    # real merge, split, delete and lerobot-train on such an export.
    data_main(["import", "lerobot", str(FIXTURES / "v30"), "--out", str(tmp_path / "mmil")])
    export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    source = json.loads((FIXTURES / "v30" / "meta" / "info.json").read_text())
    ours = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert ours["features"] == source["features"]
    assert (ours["fps"], ours["robot_type"]) == (source["fps"], source["robot_type"])
    # The import resized the wrist camera to the first camera's size; the export gives it back.
    wrist = source["features"]["observation.images.wrist"]["shape"]
    (video,) = (tmp_path / "lr" / "videos" / "observation.images.wrist").rglob("*.mp4")
    from mmil.data.video import read_frames

    assert read_frames(video, [0.0]).shape[1:] == tuple(wrist)


def test_cameras_a_source_stores_as_images_go_back_as_images(tmp_path):
    # v30_images: the v3.0 fixture written by lerobot with its cameras as PNG images
    # (make_fixture.py v30_images image).
    pq = pytest.importorskip("pyarrow.parquet")
    source_root = FIXTURES / "v30_images"
    data_main(["import", "lerobot", str(source_root), "--out", str(tmp_path / "mmil")])
    export_lerobot(tmp_path / "mmil", tmp_path / "lr")
    source = json.loads((source_root / "meta" / "info.json").read_text())
    ours = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert ours["features"] == source["features"]
    assert not (tmp_path / "lr" / "videos").exists()
    table = pq.read_table(next((tmp_path / "lr" / "data").glob("chunk-*/file-*.parquet")))
    assert (
        table.schema.field("observation.images.wrist").type
        == pq.read_table(next((source_root / "data").glob("chunk-*/file-*.parquet")))
        .schema.field("observation.images.wrist")
        .type
    )
    # Lossless PNG both ways: the top camera (at the dataset's size) comes back exactly.
    back = LeRobotSource(tmp_path / "lr")
    first = next(back.episodes())
    np.testing.assert_array_equal(
        first.images["top"], expected(0, fixture.LENGTHS[0], "observation.images.top")
    )
