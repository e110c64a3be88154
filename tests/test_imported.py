"""What every import (LeRobot, robomimic) refuses, naming the episode, the step and the value:
the shared conversion of a source episode (``mmil.data.imported.episode_steps``)."""

from __future__ import annotations

import numpy as np
import pytest

from mmil.data.imported import SourceEpisode, episode_steps
from mmil.errors import DatasetError

SIZE = (8, 10)


def _episode(**fields) -> SourceEpisode:
    steps = 3
    values = {
        "index": 7,
        "images": {"front": np.zeros((steps, 12, 16, 3), np.uint8)},
        "proprio": np.zeros((steps, 2)),
        "action": np.zeros((steps, 4)),
        **fields,
    }
    return SourceEpisode(**values)


def test_a_clean_episode_converts():
    steps = episode_steps(_episode(), SIZE)
    assert steps["action"].shape == (3, 4) and steps["observation", "front", "rgb"].shape == (
        3,
        3,
        8,
        10,
    )


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"action": np.array([[0.0] * 4, [np.nan] * 4, [0.0] * 4])},
         r"episode 7: action holds 4 NaN or inf values \(the first at step 1, value 0: nan\)"),
        ({"proprio": np.array([[0.0, 0.0], [0.0, np.inf], [0.0, 0.0]])},
         r"episode 7: proprio holds 1 NaN or inf values \(the first at step 1, value 1: inf\)"),
        ({"action": np.array([["a"] * 4] * 3)}, r"episode 7: action is not a numeric"),
        ({"action": np.array([[0.0] * 4, [0.0] * 3, [0.0] * 4], dtype=object)},
         r"episode 7: action is not a numeric"),
        ({"action": np.zeros((0, 4)), "proprio": np.zeros((0, 2)),
          "images": {"front": np.zeros((0, 12, 16, 3), np.uint8)}}, r"episode 7 has no steps"),
        ({"reward": np.array([0.0, np.nan, 1.0])}, r"episode 7: reward holds 1 NaN"),
    ],
)  # fmt: skip
def test_what_a_policy_cannot_learn_from_is_refused_naming_where(fields, message):
    with pytest.raises(DatasetError, match=message):
        episode_steps(_episode(**fields), SIZE)
