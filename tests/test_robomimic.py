"""Tests of mmil.data.robomimic: robomimic HDF5 files in (a file the test writes in its layout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mmil import keys
from mmil.data import load_demos
from mmil.data.__main__ import main as data_main
from mmil.data.imported import write_imported
from mmil.data.robomimic import RobomimicSource
from mmil.errors import DatasetError

h5py = pytest.importorskip("h5py")
LENGTHS = (6, 4)
H, W = 12, 16


def write_robomimic(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """A robomimic-layout file (``data/demo_<i>/{actions, obs, rewards, dones}``); its arrays."""
    rng = np.random.default_rng(0)
    demos = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = sum(LENGTHS)
        data.attrs["env_args"] = json.dumps(
            {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}
        )
        for i, length in enumerate(LENGTHS):
            arrays = {
                "actions": rng.normal(size=(length, 7)).astype(np.float32),
                "agentview_image": rng.integers(0, 256, (length, H, W, 3), dtype=np.uint8),
                "robot0_eye_in_hand_image": rng.integers(0, 256, (length, H, W, 3), dtype=np.uint8),
                "robot0_eef_pos": rng.normal(size=(length, 3)),
                "robot0_gripper_qpos": rng.normal(size=(length, 2)),
                "object": rng.normal(size=(length, 10)),
            }
            demo = data.create_group(f"demo_{i}")
            demo.attrs["num_samples"] = length
            demo.create_dataset("actions", data=arrays["actions"])
            demo.create_dataset("rewards", data=np.eye(length)[-1])
            demo.create_dataset("dones", data=np.eye(length, dtype=np.int64)[-1])
            for key, value in arrays.items():
                if key != "actions":
                    demo.create_dataset(f"obs/{key}", data=value)
            demos[f"demo_{i}"] = arrays
    return demos


def test_import_stores_images_actions_and_sorted_low_dim_proprio(tmp_path, caplog):
    caplog.set_level("INFO", logger="mmil.data.robomimic")
    demos = write_robomimic(tmp_path / "lift.hdf5")
    assert data_main(["import", "robomimic", str(tmp_path / "lift.hdf5"),
                      "--out", str(tmp_path / "out")]) == 0  # fmt: skip
    dataset = load_demos(tmp_path / "out")
    assert (dataset.meta.task, dataset.meta.variant) == ("Lift", "imported")
    assert dataset.meta.control_hz == 20.0 and dataset.meta.image_size == (H, W)
    assert [r.length for r in dataset.meta.episodes] == list(LENGTHS)
    source = dataset.meta.extra["source"]
    assert source["proprio"] == ["object", "robot0_eef_pos", "robot0_gripper_qpos"]
    assert f"proprio = concatenation of {source['proprio']}" in caplog.text  # said in the log
    for index, arrays in enumerate(demos.values()):
        steps = dataset.episode(index)
        np.testing.assert_array_equal(steps[keys.ACTION].numpy(), arrays["actions"])
        proprio = np.concatenate([arrays[k] for k in source["proprio"]], axis=1)
        np.testing.assert_allclose(steps[keys.PROPRIO].numpy(), proprio.astype(np.float32))
        rgb = steps[keys.rgb_key("agentview")].permute(0, 2, 3, 1).numpy()
        np.testing.assert_array_equal(rgb, arrays["agentview_image"])
        assert keys.rgb_key("robot0_eye_in_hand") in steps.keys(True)
        done = steps[(keys.NEXT, "done")][:, 0].tolist()
        assert done == [False] * (len(done) - 1) + [True]
        assert steps[(keys.NEXT, keys.SUCCESS)][-1].item()
        assert steps[(keys.NEXT, "reward")][-1].item() == 1.0


def test_import_takes_named_cameras_proprio_keys_and_image_size(tmp_path):
    demos = write_robomimic(tmp_path / "lift.hdf5")
    assert data_main(["import", "robomimic", str(tmp_path / "lift.hdf5"), "--out",
                      str(tmp_path / "out"), "--camera", "front=agentview_image",
                      "--proprio", "robot0_gripper_qpos,robot0_eef_pos",
                      "--image-size", "6", "8"]) == 0  # fmt: skip
    steps = load_demos(tmp_path / "out").episode(0)
    cameras = {k[1] for k in steps.keys(True) if k[0] == keys.OBSERVATION and k[-1] == "rgb"}
    assert cameras == {"front"}
    assert steps[keys.rgb_key("front")].shape == (LENGTHS[0], 3, 6, 8)
    arrays = demos["demo_0"]
    want = np.concatenate([arrays["robot0_gripper_qpos"], arrays["robot0_eef_pos"]], axis=1)
    np.testing.assert_allclose(steps[keys.PROPRIO].numpy(), want.astype(np.float32))


def test_unknown_camera_key_is_refused_with_the_valid_keys(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")
    with pytest.raises(DatasetError, match="'wrist_image' is not in .*Valid keys: agentview_image"):
        RobomimicSource(tmp_path / "lift.hdf5", cameras={"wrist": "wrist_image"})


def test_image_key_as_proprio_is_refused(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")
    with pytest.raises(DatasetError, match="'agentview_image' is not a low-dimensional"):
        RobomimicSource(tmp_path / "lift.hdf5", proprio=["agentview_image"])


def test_a_file_without_data_group_is_refused(tmp_path):
    with h5py.File(tmp_path / "other.hdf5", "w") as f:
        f.create_dataset("x", data=np.zeros(3))
    with pytest.raises(DatasetError, match="no 'data' group"):
        RobomimicSource(tmp_path / "other.hdf5")


def test_import_refuses_a_non_empty_out_and_leaves_it_untouched(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    with (
        RobomimicSource(tmp_path / "lift.hdf5") as source,
        pytest.raises(DatasetError, match="already exists and is not empty"),
    ):
        write_imported(tmp_path / "out", source.plan, source.episodes())
    assert (tmp_path / "out" / "keep.txt").read_text() == "mine"


def test_a_failed_import_leaves_no_dataset_behind(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")

    def broken(source):
        yield from source.episodes()
        raise DatasetError("source damaged")

    with RobomimicSource(tmp_path / "lift.hdf5") as source, pytest.raises(DatasetError):
        write_imported(tmp_path / "out", source.plan, broken(source))
    assert not (tmp_path / "out").exists()
    assert not list(tmp_path.glob(".tmp-out-*"))


def test_action_flag_is_refused_for_robomimic(tmp_path, capsys):
    write_robomimic(tmp_path / "lift.hdf5")
    code = data_main(["import", "robomimic", str(tmp_path / "lift.hdf5"), "--out",
                      str(tmp_path / "out"), "--action", "actions"])  # fmt: skip
    assert code == 2 and "--action is for LeRobot" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def _edit(path: Path, edit) -> Path:
    with h5py.File(path, "a") as f:
        edit(f["data"])
    return path


def _env_kwargs(value):
    def edit(data):
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "env_kwargs": value})

    return edit


def _drop(key):
    def edit(data):
        del data[key]

    return edit


def _replace(key, value):
    def edit(data):
        del data[key]
        data.create_dataset(key, data=value)

    return edit


@pytest.mark.parametrize(
    ("edit", "message", "when"),
    [
        (_env_kwargs({"control_freq": -5}), r"control_freq must be a positive number of Hz, got -5", "open"),
        (_env_kwargs({"control_freq": "fast"}), r"control_freq must be a positive number of Hz, got 'fast'", "open"),
        (_env_kwargs([20]), r"env_kwargs must be a JSON object, got list", "open"),
        (_drop("demo_1/actions"), r"data/demo_1 has no 'actions'", "open"),
        (_drop("demo_1/obs/robot0_eef_pos"), r"data/demo_1/obs lacks robot0_eef_pos", "open"),
        (_replace("demo_0/obs/robot0_eef_pos", np.zeros((2, 3))),
         r"data/demo_0/obs/robot0_eef_pos has 2 steps and data/demo_0/actions 6", "import"),
        (_replace("demo_1/actions", np.zeros((0, 7), np.float32)), r"data/demo_1 has no steps", "import"),
        (_drop("demo_0/obs/agentview_image"), None, "ok"),
    ],
)  # fmt: skip
def test_a_damaged_or_odd_file_is_refused_naming_what(tmp_path, edit, message, when):
    write_robomimic(tmp_path / "lift.hdf5")
    path = _edit(tmp_path / "lift.hdf5", edit)
    if when == "open":
        with pytest.raises(DatasetError, match=message):
            RobomimicSource(path)
        return
    with RobomimicSource(path) as source:
        if when == "ok":  # one camera less is still a dataset
            assert list(source.cameras) == ["robot0_eye_in_hand"]
            return
        with pytest.raises(DatasetError, match=message):
            write_imported(tmp_path / "out", source.plan, source.episodes())
    assert not (tmp_path / "out").exists()


def test_a_file_without_images_is_refused_instead_of_a_1x1_dataset(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")

    def no_images(data):
        for demo in ("demo_0", "demo_1"):
            del data[f"{demo}/obs/agentview_image"], data[f"{demo}/obs/robot0_eye_in_hand_image"]

    path = _edit(tmp_path / "lift.hdf5", no_images)
    with pytest.raises(DatasetError, match="no image obs key .* Its obs keys: object"):
        RobomimicSource(path)
