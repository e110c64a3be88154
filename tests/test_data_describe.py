"""Tests of ``python -m mmil.data describe``: the shares are the ones counted by hand."""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict import TensorDict

from mmil import keys
from mmil.data import DemoMeta, DemoWriter
from mmil.data.__main__ import main as data_main
from mmil.data.describe import describe_demos, format_summary
from mmil.errors import DatasetError

H, W = 4, 4  # 16 pixels: a mask of k pixels covers k/16
HEAD, HAND = keys.CAMERAS


def episode(
    length: int, head: list[int], hand: list[int], action: float, size: tuple[int, int] = (H, W)
) -> TensorDict:
    """An episode whose head/in-hand simulator masks have ``head[t]``/``hand[t]`` pixels at t."""
    h, w = size
    td = TensorDict({}, [length])
    for cam, counts in ((HEAD, head), (HAND, hand)):
        td[keys.rgb_key(cam)] = torch.zeros(length, 3, h, w, dtype=torch.uint8)
        mask = torch.zeros(length, h * w, dtype=torch.bool)
        for t, k in enumerate(counts):
            mask[t, :k] = True
        td[keys.gt_mask_key(cam)] = mask.reshape(length, 1, h, w)
        td[keys.robot_mask_key(cam)] = torch.zeros(length, 1, h, w, dtype=torch.bool)
    td[keys.robot_mask_key(HAND)][:, :, :2] = True  # half the in-hand image is the robot
    td[keys.PROPRIO] = torch.zeros(length, 3)
    td[keys.ACTION] = torch.tensor([[action, -action]]).expand(length, 2).clone()
    td[(keys.NEXT, "reward")] = torch.zeros(length, 1)
    for flag in ("done", "terminated", "truncated", keys.SUCCESS):
        td[(keys.NEXT, flag)] = torch.zeros(length, 1, dtype=torch.bool)
    td[(keys.NEXT, "done")][-1] = True
    td[(keys.NEXT, keys.SUCCESS)][-1] = True
    return td


@pytest.fixture
def dataset(tmp_path):
    """Episode 0: 4 steps, head task pixels 0, 4, 4, 4, in-hand none; episode 1: 2 steps, head
    8, 8, in-hand 16, 0."""
    meta = DemoMeta(task="pick_bottle_from_shelf", variant="id", image_size=(H, W),
                    control_hz=10.0, seed=0)  # fmt: skip
    with DemoWriter(tmp_path / "demos", meta, capacity=10) as writer:
        writer.add_episode(episode(4, [0, 4, 4, 4], [0, 0, 0, 0], 0.5), seed=1, initial_distance=0)
        writer.add_episode(episode(2, [8, 8], [16, 0], -2.0), seed=2, initial_distance=0)
    return tmp_path / "demos"


def write_cache(dataset, key: str, head: torch.Tensor, hand: torch.Tensor, lengths) -> None:
    """A tracked-mask cache in the layout of mmil.transforms.compute_masks."""
    folder = dataset / "masks" / key
    TensorDict({keys.mask_key(HEAD): head, keys.mask_key(HAND): hand}, [head.shape[0]]).memmap(
        folder / "steps"
    )
    params = {"cameras": [HAND, HEAD], "episode_lengths": lengths,
              "detector": {"class": "x.GroundTruthDetector"}, "tracker": {"class": "x.Flow"}}  # fmt: skip
    (folder / "params.json").write_text(json.dumps(params))


@pytest.mark.parametrize("chunk", [1, 3, 100])  # chunks that split episodes must not matter
def test_coverage_of_the_simulator_masks_is_counted_per_step_and_per_first_step(dataset, chunk):
    s = describe_demos(dataset, chunk=chunk)
    assert (s.episodes, s.steps, s.length_min, s.length_max, s.length_mean) == (2, 6, 2, 4, 3.0)
    assert s.successful == 1.0 and s.proprio_dim == 3
    assert s.action_min == [-2.0, -0.5] and s.action_max == [0.5, 2.0]
    head, hand = (c for c in s.cameras)
    assert (head.name, hand.name) == (HEAD, HAND) and head.image_size == (H, W)
    assert head.task.in_view == pytest.approx(5 / 6)
    assert head.task.area == pytest.approx((3 * 4 / 16 + 2 * 8 / 16) / 6)
    assert head.task.first_step == pytest.approx(1 / 2)  # episode 0 starts without the task
    assert hand.task.in_view == pytest.approx(1 / 6) and hand.task.area == pytest.approx(1 / 6)
    assert hand.task.first_step == pytest.approx(1 / 2)
    assert head.robot_area == 0.0 and hand.robot_area == pytest.approx(0.5)
    assert head.task.iou is None and s.tracked == []


def test_tracked_masks_get_their_coverage_and_iou_and_a_stale_cache_is_named(dataset):
    gt_head = torch.zeros(6, 16, dtype=torch.bool)
    for t, k in enumerate([0, 4, 4, 4, 8, 8]):
        gt_head[t, :k] = True
    tracked_head = gt_head.clone()
    tracked_head[1, 2:4] = False  # 2 of the 4 pixels: IoU 0.5 at that step, 1 at the other four
    empty = torch.zeros(6, 1, H, W, dtype=torch.bool)  # misses the full in-hand step: IoU 0
    write_cache(dataset, "a", tracked_head.reshape(6, 1, H, W), empty, [4, 2])
    write_cache(dataset, "b", tracked_head.reshape(6, 1, H, W), empty, [4, 3])
    fresh, stale = describe_demos(dataset, chunk=2).tracked
    assert (fresh.key, fresh.detector, fresh.tracker, fresh.stale) == ("a", "GroundTruthDetector",
                                                                      "Flow", False)  # fmt: skip
    assert fresh.cameras[HEAD].iou == pytest.approx((4 * 1.0 + 0.5) / 5)
    assert fresh.cameras[HEAD].in_view == pytest.approx(5 / 6)
    assert fresh.cameras[HAND].iou == 0.0 and fresh.cameras[HAND].in_view == 0.0
    assert stale.key == "b" and stale.stale and stale.cameras == {}


def test_a_cache_written_by_compute_masks_is_read(tmp_path):
    from mmil.transforms import compute_masks
    from mmil.transforms.masks.detectors import GroundTruthDetector

    meta = DemoMeta(
        task="pick_bottle_from_shelf", variant="id", image_size=(12, 16), control_hz=10.0, seed=0
    )  # fmt: skip  (the flow needs 12 pixels or more)
    with DemoWriter(tmp_path / "d", meta, capacity=3) as writer:  # the task in view at t=0
        ep = episode(3, [40, 40, 40], [0, 0, 0], 1.0, size=(12, 16))
        writer.add_episode(ep, seed=0, initial_distance=0)
    folder = compute_masks(tmp_path / "d", detector=GroundTruthDetector(), progress=False)
    (tracked,) = describe_demos(tmp_path / "d").tracked
    assert tracked.key == folder.name and not tracked.stale
    assert tracked.detector == "GroundTruthDetector" and set(tracked.cameras) == {HEAD, HAND}
    assert 0.0 <= tracked.cameras[HEAD].iou <= 1.0
    # Neither in-hand mask has a pixel: no step to average over, NaN, written to JSON as null.
    assert math.isnan(tracked.cameras[HAND].iou)
    summary = describe_demos(tmp_path / "d").to_json()
    json.dumps(summary, allow_nan=False)
    assert summary["tracked"][0]["cameras"][HAND]["iou"] is None


def test_cli_prints_the_table_and_writes_json_and_refuses_a_missing_dataset(
    dataset, tmp_path, capsys
):
    out = tmp_path / "summary.json"
    assert data_main(["describe", str(dataset), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "83.3 %" in text  # the head camera's task in view
    assert "in view of in_hand in under half the steps" in text
    assert json.loads(out.read_text())["cameras"][0]["task"]["in_view"] == pytest.approx(5 / 6)
    assert data_main(["describe", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_an_imported_dataset_without_simulator_masks_is_described_without_them(tmp_path):
    meta = DemoMeta(task="lift", variant="imported", image_size=(H, W), control_hz=10.0, seed=0)
    td = episode(3, [1, 1, 1], [0, 0, 0], 1.0)
    for cam in keys.CAMERAS:
        del td[keys.gt_mask_key(cam)]
        del td[keys.robot_mask_key(cam)]
    with DemoWriter(tmp_path / "d", meta, capacity=3) as writer:
        writer.add_episode(td, seed=0, initial_distance=0)
    s = describe_demos(tmp_path / "d")
    assert all(c.task is None and c.robot_area is None for c in s.cameras)
    assert "no simulator masks stored" in format_summary(s)
    with pytest.raises(DatasetError, match="chunk"):
        describe_demos(tmp_path / "d", chunk=0)
