"""The SAM 2 adapter on the real model code: a small randomly initialised SAM 2 built from the
package's own config, prompted from a t=0 mask, propagated over a short clip (shapes, dtypes and
the key contract; random weights say nothing about quality)."""

from __future__ import annotations

import numpy as np
import pytest
from _mask_scenes import blob_tensordict

from mmil.errors import ConfigError, TransformInputError
from mmil.keys import mask_key, robot_mask_key
from mmil.transforms import CameraFrame, GroundTruthDetector, MaskTracker, Sam2Tracker

PICK = "pick_bottle_from_shelf"


def test_needs_weights_unless_told_and_names_a_missing_checkpoint(tmp_path):
    with pytest.raises(ConfigError, match="needs SAM 2 weights"):
        Sam2Tracker()
    with pytest.raises(ConfigError, match="nowhere.pt"):
        Sam2Tracker(checkpoint=tmp_path / "nowhere.pt")
    with pytest.raises(ConfigError, match="'lasso'"):
        Sam2Tracker(prompt="lasso", allow_random_weights=True)


def test_refuses_to_step_inside_an_environment():
    tracker = Sam2Tracker(allow_random_weights=True)
    frame = CameraFrame(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), bool))
    tracker.start({"head": frame}, {"head": np.ones((8, 8), bool)})
    with pytest.raises(TransformInputError, match="whole clips"):
        tracker.track({"head": frame})


@pytest.mark.parametrize("prompt", ["box", "mask", "point"])
def test_real_sam2_propagates_a_short_clip_through_mask_tracker(prompt):
    pytest.importorskip("sam2", reason="the sam2 extra is not installed")
    import torch

    torch.manual_seed(0)
    tracker = Sam2Tracker(
        prompt=prompt, image_size=128, apply_postprocessing=False, allow_random_weights=True
    )
    td = blob_tensordict(("head", "in_hand"), steps=4, occlude=(2, 3))
    td["observation", "in_hand"] = td["observation", "in_hand"].exclude("robot_mask")
    out = MaskTracker(detector=GroundTruthDetector(), tracker=tracker)(td)
    for cam in ("head", "in_hand"):
        mask = out[mask_key(cam)]
        assert mask.dtype == torch.bool and tuple(mask.shape) == (4, 1, 48, 64)
        assert (mask[0] == td["observation", cam, "gt_mask"][0]).all()  # t=0 is the detection
    robot = td[robot_mask_key("head")]
    assert not (out[mask_key("head")] & robot).any()  # robot pixels are never object
