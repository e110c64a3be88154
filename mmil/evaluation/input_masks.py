"""Test-time background masking of the rollouts: which masks, and the env transforms that apply them.

A policy trained with ``--aug mask`` (:class:`mmil.transforms.MaskedFill` on its training
batches) has never seen a background, so its rollouts must mask theirs the same way; a policy
trained otherwise (e.g. with fractal PixMix) may be masked at test time too. The masks of a
rollout come from one of two places:

- ``tracked``: what a real robot would have. A :class:`mmil.transforms.MaskTracker` runs online
  on the evaluation env: the run's t=0 detector at reset, its tracker at every step, exactly the
  detection and tracking that made the training masks (``TrainConfig.detector``/``tracker``);
- ``gt``: the simulator's ground-truth masks of the task objects, to measure what tracking
  errors cost the same checkpoint.

Both keep the robot's own pixels where the env renders them (``robot_mask``), as in training.
``auto`` is ``tracked`` for a run trained with ``--aug mask`` and ``none`` otherwise.

Tracked masks follow the run's *test-time* tracker (:func:`mmil.config.sections.rollout_tracker`, the training field
``eval.tracker``): by default (``auto``) the rigid-part tracker ``flow:rigid`` for a run whose
training masks came from the default ``flow``, since on pick's unseen shelf it kept the masks
where the plain tracker lost them (chosen on the development trials, docs/LAB_NOTES.md), and
the training tracker for any other; ``train`` keeps the training tracker. A policy file written
before the field existed says no test-time tracker and keeps its training one.

The transforms are built inside each worker (:func:`masking_transforms`, called by
:func:`mmil.evaluation.rollout.worker_env`) from the picklable :class:`InputMasking`, so the
parallel backend's spawned workers build their own trackers.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

from torchrl.envs import EnvBase, Transform

from mmil.config.sections import TEST_TRACKERS, rollout_tracker
from mmil.errors import ConfigError, check_choice
from mmil.keys import gt_mask_key, mask_key, rgb_key, robot_mask_key

#: ``--input-masks`` choices of :func:`mmil.evaluation.evaluate`.
INPUT_MASKS: tuple[str, ...] = ("auto", "none", "tracked", "gt")
#: The augmentation whose runs are masked at test time by default (``auto``).
MASK_AUG = "mask"


def check_tracker_choice(choice: str) -> None:
    """Refuse a test-time tracker that is neither ``auto``, ``train`` nor a valid tracker spec.

    Raises:
        ConfigError: naming the value and the valid choices.
    """
    if choice in TEST_TRACKERS:
        return
    from mmil.transforms.masks.selection import TRACKER_FORMS, check_spec

    try:
        check_spec("tracker", choice)
    except ConfigError as exc:
        detail = f" ({exc})" if choice.startswith("flow:") else ""  # which option is wrong
        raise ConfigError(
            f"test-time tracker {choice!r} is neither auto, train nor a tracker spec{detail}; "
            f"valid: auto, train, {TRACKER_FORMS}"
        ) from None


def resolve_input_masks(mode: str, aug: str) -> str:
    """The masks a rollout uses: ``mode`` itself, or for ``auto`` what the run was trained with.

    Examples:
        >>> resolve_input_masks("auto", "mask"), resolve_input_masks("auto", "fractal")
        ('tracked', 'none')
        >>> resolve_input_masks("gt", "fractal")
        'gt'
    """
    check_choice("input masks", mode, INPUT_MASKS)
    if mode != "auto":
        return mode
    return "tracked" if aug == MASK_AUG else "none"


@dataclass(frozen=True)
class InputMasking:
    """What each rollout worker builds to mask its env's camera images.

    Attributes:
        mode: ``tracked`` or ``gt`` (see the module docstring).
        task: the task whose t=0 detector prompts ``color`` uses.
        detector: the run's detector spec (``mmil.transforms.masks.selection``).
        tracker: the run's tracker spec.
    """

    mode: str
    task: str
    detector: str = "color"
    tracker: str = "flow"

    def __post_init__(self) -> None:
        check_choice("input masks", self.mode, ("tracked", "gt"))


def run_masking(mode: str, loaded: Any, tracker: str | None = None) -> InputMasking | None:
    """The test-time masking of a loaded checkpoint's rollouts (``mode`` as in
    :func:`resolve_input_masks`, against the run's training augmentation), None for none.
    ``tracker``: the tracker of tracked masks instead of the run's test-time one
    (``loaded.rollout_tracker``): ``train`` (its training tracker), ``auto`` (:func:`~mmil.config.sections.rollout_tracker`
    of its training tracker) or a spec (checked here).

    Raises:
        ConfigError: ``tracker`` is given for rollouts that track nothing, or is no valid choice.
    """
    resolved = resolve_input_masks(mode, loaded.aug)
    if tracker is not None:
        if resolved != "tracked":
            raise ConfigError(
                f"--input-tracker {tracker!r} tracks test-time masks, and these rollouts use "
                f"input masks {resolved!r}; valid with --input-masks tracked (or auto for a run "
                "trained with --aug mask)"
            )
        check_tracker_choice(tracker)
        tracker = rollout_tracker(loaded.tracker, tracker)
    if resolved == "none":
        return None
    return InputMasking(resolved, loaded.task, loaded.detector, tracker or loaded.rollout_tracker)


def recorded_tracker(masking: InputMasking | None, train_tracker: str) -> str:
    """What an evaluation records as its ``input_tracker``: the tracker of its tracked masks
    where it is not the run's training tracker, else empty (as every record of rollouts with the
    training tracker has it).

    Examples:
        >>> recorded_tracker(InputMasking("tracked", "t", tracker="flow:rigid"), "flow")
        'flow:rigid'
        >>> recorded_tracker(InputMasking("tracked", "t"), "flow"), recorded_tracker(None, "flow")
        ('', '')
    """
    if masking is None or masking.mode != "tracked" or masking.tracker == train_tracker:
        return ""
    return masking.tracker


def masking_transforms(
    masking: InputMasking, source: EnvBase | Collection[Any], cameras: Sequence[str]
) -> list[Transform]:
    """The transforms that mask ``cameras`` (to run before any crop) of ``source``: an env, or
    the keys its observations have (the policy server's clients send no spec).

    Raises:
        ConfigError: the source lacks a key the masks need (the ground-truth masks for ``gt``).
    """
    from mmil.transforms import MaskedFill, MaskTracker
    from mmil.transforms.masks.selection import make_detector, make_tracker

    present = (
        set(source.observation_spec.keys(True, True))
        if isinstance(source, EnvBase)
        else set(source)
    )
    robot = [robot_mask_key(c) for c in cameras]
    keep = robot if all(k in present for k in robot) else None
    images = [rgb_key(c) for c in cameras]
    if masking.mode == "gt":
        gt = [gt_mask_key(c) for c in cameras]
        missing = [k for k in gt if k not in present]
        if missing:
            raise ConfigError(
                f"input masks 'gt' need the env's ground-truth masks {missing}, which it does not "
                "render; valid input masks for it: tracked, none"
            )
        return [MaskedFill(in_keys=images, mask_keys=gt, keep_keys=keep)]
    tracker = MaskTracker(
        cameras=list(cameras),
        detector=make_detector(masking.detector, masking.task),
        tracker=make_tracker(masking.tracker),
        # An empty t=0 detection leaves the policy only its own arm to see: the trial is run
        # and scored (it will likely fail), not counted as an env error.
        allow_empty=True,
    )
    masks = [mask_key(c) for c in cameras]
    return [tracker, MaskedFill(in_keys=images, mask_keys=masks, keep_keys=keep)]
