import numpy as np
import pytest
from _mask_scenes import blob_episode, iou

from mmil.errors import TransformInputError
from mmil.transforms import (
    COLOR_PRIORS,
    TASK_PROMPTS,
    CameraFrame,
    ColorPromptDetector,
    Detector,
    GroundTruthDetector,
)


def _frame(ep, t=0, with_gt=True):
    return CameraFrame(ep["rgb"][t], ep["robot"][t], ep["gt"][t] if with_gt else None)


def test_detector_interface_requires_detect():
    with pytest.raises(TypeError):
        Detector()


def test_ground_truth_detector_returns_a_copy_of_the_gt_mask():
    ep = blob_episode()
    frame = _frame(ep)
    masks = GroundTruthDetector().detect({"head": frame, "in_hand": frame})
    assert set(masks) == {"head", "in_hand"}
    assert (masks["head"] == ep["gt"][0]).all()
    masks["head"][:] = False
    assert frame.gt_mask.any()


def test_ground_truth_detector_raises_without_gt_mask():
    with pytest.raises(TransformInputError, match="ground-truth"):
        GroundTruthDetector().detect({"head": _frame(blob_episode(), with_gt=False)})


def test_color_prompt_detector_finds_the_blue_blob_without_gt():
    ep = blob_episode()
    mask = ColorPromptDetector(["blue bottle"]).detect({"head": _frame(ep, with_gt=False)})["head"]
    assert mask.dtype == bool and mask.shape == ep["gt"][0].shape
    assert iou(mask, ep["gt"][0]) > 0.95


def test_color_prompt_detector_gives_empty_mask_when_colour_absent():
    ep = blob_episode()
    mask = ColorPromptDetector(["red box"]).detect({"head": _frame(ep)})["head"]
    assert not mask.any()


def test_color_prompt_detector_never_marks_robot_pixels():
    ep = blob_episode()
    rgb = ep["rgb"][0].copy()
    robot = np.zeros(rgb.shape[:2], bool)
    robot[:, :16] = True
    rgb[robot] = (25, 90, 210)  # a blue robot part
    mask = ColorPromptDetector(["blue bottle"]).detect({"head": CameraFrame(rgb, robot)})["head"]
    assert mask.any() and not (mask & robot).any()


def test_color_prompt_detector_accepts_task_names():
    for task in TASK_PROMPTS:
        assert ColorPromptDetector(task).prompts == TASK_PROMPTS[task]


def test_color_prompt_detector_rejects_unknown_task_and_colourless_prompt():
    with pytest.raises(TransformInputError, match="pick_bottle_from_shelf"):
        ColorPromptDetector("stack_cups")
    with pytest.raises(TransformInputError, match=next(iter(COLOR_PRIORS))):
        ColorPromptDetector(["shiny bottle"])


def test_color_prompt_detector_reads_the_colour_word_of_hyphenated_prompts():
    detector = ColorPromptDetector(["dark-blue bottle", "white plate"])
    assert detector.boxes == [COLOR_PRIORS["blue"], COLOR_PRIORS["white"]]


def test_color_prompt_detector_adds_an_attached_cap_but_not_a_shelf_band_beside_the_base():
    rgb = np.full((48, 64, 3), (150, 100, 60), np.uint8)  # brown shelf
    rgb[10:40, 28:36] = (25, 90, 210)  # blue bottle body
    rgb[7:10, 30:34] = (130, 130, 130)  # grey cap on top (within reach: 6 % of the height)
    rgb[38:42, 18:28] = (130, 130, 130)  # grey board band left of the base
    frame = CameraFrame(rgb, np.zeros((48, 64), bool))
    mask = ColorPromptDetector(["blue bottle with grey cap"]).detect({"head": frame})["head"]
    assert mask[7:10, 30:34].all()
    assert not mask[38:42, 18:27].any()
    assert mask[10:40, 28:36].all()


def _bottle_and_lookalike():
    """A capped blue bottle with a shorter blue box standing against its lower left side."""
    rgb = np.full((48, 64, 3), (150, 100, 60), np.uint8)
    rgb[10:40, 30:38] = (25, 90, 210)  # bottle body
    rgb[6:10, 32:36] = (130, 130, 130)  # its grey cap
    rgb[22:40, 22:30] = (30, 100, 220)  # the look-alike, touching the body
    bottle = np.zeros((48, 64), bool)
    bottle[6:40, 30:38] = True
    bottle[6:10, 30:32] = bottle[6:10, 36:38] = False
    return CameraFrame(rgb, np.zeros((48, 64), bool)), bottle


@pytest.mark.parametrize(("split", "good"), [(False, False), (True, True)])
def test_the_cap_splits_a_same_coloured_lookalike_off_the_bottle(split, good):
    frame, bottle = _bottle_and_lookalike()
    detector = ColorPromptDetector(["blue bottle with grey cap"], split=split)
    mask = detector.detect({"head": frame})["head"]
    assert (iou(mask, bottle) > 0.95) is good
    assert mask[6:10, 32:36].all()  # the cap either way


def test_the_split_leaves_a_body_that_does_not_bulge_alone():
    frame, bottle = _bottle_and_lookalike()
    frame.rgb[22:40, 22:30] = (150, 100, 60)  # no look-alike: a plain capped bottle
    rgb = frame.rgb.copy()
    rgb[30:40, 28:40] = (25, 90, 210)  # a base 1.5 times the width: not more, kept whole
    for image, truth in ((frame.rgb, bottle), (rgb, bottle | (rgb == (25, 90, 210)).all(-1))):
        mask = ColorPromptDetector(["blue bottle with grey cap"]).detect(
            {"head": CameraFrame(image, frame.robot_mask)}
        )["head"]
        assert iou(mask, truth) > 0.97


def test_task_prompts_cover_every_task_of_the_envs():
    from mmil.envs import TASKS
    from mmil.envs.metaworld import TASKS as METAWORLD_TASKS

    assert set(TASK_PROMPTS) == set(TASKS) | set(METAWORLD_TASKS)
