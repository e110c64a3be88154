import copy

import numpy as np
import pytest
from _mask_scenes import blob_episode, iou

from mmil.errors import ConfigError
from mmil.transforms import CameraFrame, FlowColorTracker, Tracker


def _run(tracker, ep):
    frames = lambda t: {"head": CameraFrame(ep["rgb"][t], ep["robot"][t])}  # noqa: E731
    tracker.start(frames(0), {"head": ep["gt"][0]})
    return [ep["gt"][0]] + [tracker.track(frames(t))["head"] for t in range(1, len(ep["rgb"]))]


def test_tracker_interface_requires_all_methods():
    with pytest.raises(TypeError):
        Tracker()


def test_flow_color_tracker_follows_moving_blob_and_recovers_after_full_occlusion():
    ep = blob_episode(occlude=(8, 13))
    masks = _run(FlowColorTracker(), ep)
    before = [iou(masks[t], ep["gt"][t]) for t in range(1, 8)]
    hidden = [masks[t].sum() for t in range(8, 13)]
    after = [iou(masks[t], ep["gt"][t]) for t in range(14, len(masks))]
    assert min(before) > 0.9
    assert max(hidden) == 0  # fully hidden: the visible part is empty
    assert min(after) > 0.85


def test_flow_color_tracker_masks_exclude_robot_pixels():
    ep = blob_episode(occlude=(4, 30))
    ep["robot"][:, :, :20] = False  # the arm covers only part of the blob's path
    masks = _run(FlowColorTracker(), ep)
    assert not any((m & r).any() for m, r in zip(masks[1:], ep["robot"][1:]))


def test_flow_color_tracker_picks_up_object_unseen_at_t0_from_other_camera_colours():
    ep = blob_episode(occlude=(0, 0))
    empty = np.zeros_like(ep["gt"][0])
    blank = np.full_like(ep["rgb"][0], 120)
    tracker = FlowColorTracker()
    tracker.start(
        {"head": CameraFrame(ep["rgb"][0], ep["robot"][0]), "in_hand": CameraFrame(blank, empty)},
        {"head": ep["gt"][0], "in_hand": empty},
    )
    out = tracker.track(
        {
            "head": CameraFrame(ep["rgb"][1], ep["robot"][1]),
            "in_hand": CameraFrame(ep["rgb"][1], empty),
        }
    )
    assert iou(out["in_hand"], ep["gt"][1]) > 0.9


def test_flow_color_tracker_reset_forgets_the_episode():
    ep = blob_episode()
    tracker = FlowColorTracker()
    _run(tracker, ep)
    tracker.reset()
    with pytest.raises(KeyError):
        tracker.track({"head": CameraFrame(ep["rgb"][1], ep["robot"][1])})


def test_flow_color_tracker_deepcopy_is_independent_and_equivalent():
    ep = blob_episode()
    a, b = FlowColorTracker(search_radius=5), None
    b = copy.deepcopy(a)
    assert b.search_radius == 5 and b is not a
    assert all((x == y).all() for x, y in zip(_run(a, ep), _run(b, ep)))


def test_flow_color_tracker_grabcut_refinement_tracks_too():
    ep = blob_episode(occlude=(30, 30))
    masks = _run(FlowColorTracker(refine="grabcut"), ep)
    assert np.mean([iou(m, g) for m, g in zip(masks, ep["gt"])]) > 0.85


@pytest.mark.parametrize(
    "kwargs", [{"refine": "xmem"}, {"prior_inside": 1.0}, {"background_memory": 1.5}]
)
def test_flow_color_tracker_rejects_bad_config(kwargs):
    with pytest.raises(ConfigError):
        FlowColorTracker(**kwargs)


_BLUE_OBJECT = (25, 90, 210)


def _entry_scene(second_in_head, second_in_hand):
    """The head camera sees a blue object and a second one; the hand camera sees the blue one
    fill part of its view while the second slides in from the right over steps 1-5.

    Returns ``(head image, hand(t) image factory)``.
    """
    h, w = 48, 64
    background = np.full((h, w, 3), 110, np.uint8)
    head = background.copy()
    head[10:20, 10:20] = _BLUE_OBJECT
    head[30:40, 40:56] = second_in_head

    def hand(t):
        img = background.copy()
        img[5:40, 5:25] = _BLUE_OBJECT  # the tracked object fills part of the view
        img[10:30, max(w - 4 * t, 30) :] = second_in_hand  # the second one slides in
        return img

    return head, hand


def _track_entry(tracker, head, hand):
    """Start on both cameras (the hand camera showing only the blue object), track 5 steps and
    return the hand camera's last mask."""
    none = np.zeros(head.shape[:2], bool)
    tracker.start(
        {"head": CameraFrame(head, none), "in_hand": CameraFrame(hand(0), none)},
        {"head": (head != 110).any(-1), "in_hand": (hand(0) == _BLUE_OBJECT).all(-1)},
    )
    for t in range(1, 6):
        out = tracker.track(
            {"head": CameraFrame(head, none), "in_hand": CameraFrame(hand(t), none)}
        )
    return out["in_hand"]


def test_flow_color_tracker_finds_a_second_object_entering_a_view_that_tracks_the_first():
    head, hand = _entry_scene((240, 240, 240), (240, 240, 240))
    results = {
        mode: _track_entry(FlowColorTracker(redetect=mode), head, hand)
        for mode in ("always", "collapse")
    }
    truth = (hand(5) != 110).any(-1)
    assert iou(results["always"], truth) > 0.9
    assert iou(results["collapse"], truth) < 0.8


def test_flow_color_tracker_leaves_a_same_colour_lookalike_beside_the_object_alone():
    from _mask_scenes import BLUE

    ep = blob_episode(occlude=(100, 100))  # no occlusion; the blob moves right by 1 px a step
    lookalike = np.zeros(ep["gt"].shape[1:], bool)
    lookalike[16:32, 4:7] = True  # static, 1 px left of the blob at t=0, same blue
    ep["rgb"][:, lookalike] = BLUE
    masks = _run(FlowColorTracker(), ep)
    assert not any((m & lookalike).any() for m in masks[1:])
    assert min(iou(m, g) for m, g in zip(masks[1:], ep["gt"][1:])) > 0.85


def test_flow_color_tracker_re_detects_an_object_it_has_seen_only_near_its_last_place():
    from _mask_scenes import BLUE

    ep = blob_episode(occlude=(8, 13))  # the arm hides the blob fully for 5 steps
    far = np.zeros(ep["gt"].shape[1:], bool)
    far[2:10, 52:60] = True  # a blue look-alike in a far corner, from step 9 on
    ep["rgb"][9:, far] = BLUE
    masks = _run(FlowColorTracker(), ep)
    assert not any((m & far).any() for m in masks[1:])
    assert min(iou(masks[t], ep["gt"][t]) for t in range(14, len(masks))) > 0.85


def test_flow_color_tracker_runs_without_a_robot_mask():
    ep = blob_episode(occlude=(100, 100))
    tracker = FlowColorTracker()
    none = np.zeros(ep["gt"].shape[1:], bool)
    frames = lambda t: {"head": CameraFrame(ep["rgb"][t], none, robot_known=False)}  # noqa: E731
    tracker.start(frames(0), {"head": ep["gt"][0]})
    masks = [tracker.track(frames(t))["head"] for t in range(1, len(ep["rgb"]))]
    assert min(iou(m, g) for m, g in zip(masks, ep["gt"][1:])) > 0.85


def _arm_scene(t: int) -> tuple[np.ndarray, np.ndarray]:
    """A blue bottle with a small grey cap; the robot's grey wrist (one shade off the cap's grey)
    on a white arm moves from the bottom left, far from the bottle at t=0, to right under it by
    step 8 and stays there: image and object mask."""
    h, w = 48, 64
    rgb = np.full((h, w, 3), (150, 140, 120), np.uint8)
    body = np.zeros((h, w), bool)
    body[14:30, 28:36] = True
    cap = np.zeros((h, w), bool)
    cap[11:14, 30:34] = True
    rgb[body], rgb[cap] = (25, 90, 210), (175, 175, 180)
    k = min(t, 8) / 8
    y, x = round(28 + 2 * k), round(24 * k)
    wrist = np.zeros((h, w), bool)
    wrist[y : y + 8, x : x + 16] = True
    arm = np.zeros((h, w), bool)
    arm[y + 8 :, x + 2 : x + 14] = True
    rgb[wrist], rgb[arm] = (160, 160, 168), (235, 235, 235)
    return rgb, (body | cap) & ~wrist


@pytest.mark.parametrize(("memory", "joins"), [(0.0, True), (0.5, False)])
def test_without_a_robot_mask_the_wrist_joins_the_cap_unless_the_background_is_remembered(
    memory, joins
):
    # With no robot mask the wrist seen at t=0 is background evidence; once the wrist only
    # shows next to the bottle, the freely relearned background forgets its colour.
    tracker = FlowColorTracker(background_memory=memory)
    none = np.zeros((48, 64), bool)
    rgb, mask = _arm_scene(0)
    tracker.start({"c": CameraFrame(rgb, none, robot_known=False)}, {"c": mask})
    strays = []
    for t in range(1, 16):
        rgb, mask = _arm_scene(t)
        out = tracker.track({"c": CameraFrame(rgb, none, robot_known=False)})["c"]
        strays.append(int((out & ~mask).sum()))
    assert (max(strays) > 60) is joins
    assert copy.deepcopy(tracker).background_memory == memory


@pytest.mark.parametrize(("saturation", "found"), [(False, False), (True, True)])
def test_an_object_clipping_to_white_in_a_brighter_camera_is_found_with_saturation(
    saturation, found
):
    # The head camera sees the plate cream at t=0; the brighter hand camera sees it clip to
    # white as it slides in: colours no camera showed at t=0 (place ood_light, episode 4001).
    head, hand = _entry_scene((231, 224, 206), (255, 252, 242))
    tracker = FlowColorTracker(saturation=saturation)
    mask = _track_entry(tracker, head, hand)
    plate = (hand(5) == (255, 252, 242)).all(-1)
    assert (iou(mask & plate, plate) > 0.9) is found
    assert iou(mask & ~plate, (hand(5) == _BLUE_OBJECT).all(-1)) > 0.9
    assert copy.deepcopy(tracker).saturation is saturation


@pytest.mark.parametrize(("lookalikes", "joins"), [(False, True), (True, False)])
def test_a_lookalike_touching_the_object_at_t0_stays_out_only_when_remembered(lookalikes, joins):
    from _mask_scenes import BLUE

    ep = blob_episode(occlude=(100, 100))  # the blob moves right by 1 px a step
    cols = np.flatnonzero(ep["gt"][0].any(0))
    lookalike = np.zeros(ep["gt"].shape[1:], bool)
    lookalike[16:32, cols[0] - 4 : cols[0]] = True  # static, against the blob's left side
    ep["rgb"][:, lookalike] = BLUE
    masks = _run(FlowColorTracker(lookalikes=lookalikes), ep)
    assert any((m & lookalike).sum() > 20 for m in masks[1:]) is joins
    if not joins:
        assert min(iou(m, g) for m, g in zip(masks[1:], ep["gt"][1:])) > 0.85
