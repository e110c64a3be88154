"""RUN_DIR/timing.json: the wall time of each training session by phase."""

from __future__ import annotations

import json
import logging

import pytest

from mmil.trainers.timing import (
    PhaseClock,
    describe_session,
    read_sessions,
    record_session,
)


def _clock(*ticks: float) -> PhaseClock:
    it = iter(ticks)
    return PhaseClock(now=lambda: next(it))


def test_a_phase_accumulates_over_blocks_and_counts_a_block_that_raises():
    clock = _clock(0.0, 1.0, 3.0, 10.0, 14.0, 20.0)
    with clock.phase("training"):
        pass
    with pytest.raises(RuntimeError), clock.phase("training"):
        raise RuntimeError("boom")
    entry = clock.session(steps=(100, 160), resumed=True, status="failed")
    assert entry["phases_s"] == {"training": 6.0}
    assert (entry["steps"], entry["steps_per_s"], entry["total_s"]) == ([100, 160], 10.0, 20.0)
    assert (entry["resumed"], entry["status"]) == (True, "failed")


def test_phases_are_listed_in_run_order_and_no_steps_give_no_rate():
    clock = _clock(0.0, 0.0, 5.0, 5.0, 7.0, 9.0)
    with clock.phase("evaluation"):
        pass
    with clock.phase("data"):
        pass
    entry = clock.session(steps=(3, 3), resumed=False, status="interrupted")
    assert list(entry["phases_s"]) == ["data", "evaluation"]
    assert entry["steps_per_s"] is None
    assert describe_session(entry).endswith("total 0.1 min (interrupted)")


def test_unknown_phase_or_status_names_the_valid_ones():
    clock = PhaseClock()
    phase = "unknown phase 'eval'; valid: data, training, evaluation"
    with pytest.raises(ValueError, match=phase), clock.phase("eval"):
        pass
    with pytest.raises(ValueError, match="unknown status 'done'; valid: finished, interrupted"):
        clock.session(steps=(0, 1), resumed=False, status="done")


def test_sessions_are_appended_oldest_first(tmp_path):
    assert read_sessions(tmp_path) == []
    first = {"status": "interrupted", "steps": [0, 7]}
    second = {"status": "finished", "steps": [7, 9]}
    record_session(tmp_path, first)
    path = record_session(tmp_path, second)
    assert json.loads(path.read_text()) == {"format": 1, "sessions": [first, second]}
    assert read_sessions(tmp_path) == [first, second]


@pytest.mark.parametrize("content", ["{not json", '{"sessions": 3}', "[]"])
def test_an_unreadable_record_is_moved_aside_with_a_warning_not_lost(tmp_path, caplog, content):
    (tmp_path / "timing.json").write_text(content)
    with caplog.at_level(logging.WARNING, logger="mmil.trainers.timing"):
        record_session(tmp_path, {"status": "finished"})
    assert (tmp_path / "timing.json.unreadable").read_text() == content
    assert read_sessions(tmp_path) == [{"status": "finished"}]
    assert "timing.json was unreadable" in caplog.text


def test_the_training_phase_line_names_its_steps_and_rate():
    line = describe_session(
        {
            "status": "finished",
            "steps": [1000, 3000],
            "steps_per_s": 4.0,
            "phases_s": {"data": 30.0, "training": 500.0},
            "total_s": 540.0,
        }
    )
    assert line == "data 0.5 min, training 8.3 min (2000 steps, 4.00 steps/s); total 9.0 min"
