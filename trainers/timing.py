"""Wall time of a training run by phase, kept in ``RUN_DIR/timing.json``.

What a run costs decides how many training seeds a study can afford, so ``python -m mmil.train``
records it: a figure such as "the default run takes 20 minutes on this CPU" is then read from
the run, not from a stopwatch or from file modification times. Each training session (the first
one and every ``--resume``) appends one entry::

    {"format": 1, "sessions": [
        {"started": "2026-12-25T14:00:00+00:00", "resumed": false, "status": "finished",
         "steps": [0, 3000], "steps_per_s": 3.12,
         "phases_s": {"data": 95.1, "training": 961.4, "evaluation": 288.0}, "total_s": 1351.2}]}

``data`` is collection, mask tracking and opening the demonstrations; ``training`` the gradient
steps with their checkpoints and periodic evaluations; ``evaluation`` the final one.
``total_s`` is the session's wall time from the start of the data work to the write, so it also
holds what no phase names (building the policy, exporting it). A session stopped by a signal or
an error is recorded with ``status`` ``interrupted`` or ``failed`` and the phases it reached.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mmil.config.layout import TIMING_FILE
from mmil.core.atomic import atomic_write_json

_log = logging.getLogger(__name__)

TIMING_FORMAT = 1
#: The phases of a session, in the order they run.
PHASES = ("data", "training", "evaluation")
#: How a session ended.
STATUSES = ("finished", "interrupted", "failed")


class PhaseClock:
    """Accumulates the wall seconds of one training session per phase.

    Examples:
        >>> ticks = iter([0.0, 0.0, 10.0, 10.0, 70.0, 75.0])
        >>> clock = PhaseClock(now=lambda: next(ticks))
        >>> with clock.phase("data"):
        ...     pass
        >>> with clock.phase("training"):
        ...     pass
        >>> entry = clock.session(steps=(0, 120), resumed=False, status="finished")
        >>> entry["phases_s"], entry["total_s"], entry["steps_per_s"]
        ({'data': 10.0, 'training': 60.0}, 75.0, 2.0)
    """

    def __init__(self, now: Callable[[], float] = time.perf_counter) -> None:
        self._now = now
        self._start = now()
        self._started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.phases: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Count the block's wall time towards ``name`` (one of :data:`PHASES`), even if it raises."""
        if name not in PHASES:
            raise ValueError(f"unknown phase {name!r}; valid: {', '.join(PHASES)}")
        start = self._now()
        try:
            yield
        finally:
            self.phases[name] = self.phases.get(name, 0.0) + self._now() - start

    def session(self, *, steps: tuple[int, int], resumed: bool, status: str) -> dict[str, Any]:
        """The entry of this session: ``steps`` is (the step it started from, the step it reached)."""
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; valid: {', '.join(STATUSES)}")
        training = self.phases.get("training", 0.0)
        done = steps[1] - steps[0]
        return {
            "started": self._started,
            "resumed": resumed,
            "status": status,
            "steps": [int(steps[0]), int(steps[1])],
            "steps_per_s": round(done / training, 3) if training > 0 and done > 0 else None,
            "phases_s": {k: round(self.phases[k], 1) for k in PHASES if k in self.phases},
            "total_s": round(self._now() - self._start, 1),
        }


def read_sessions(run_dir: str | Path) -> list[dict[str, Any]]:
    """The sessions recorded in ``RUN_DIR/timing.json``, oldest first ([] when it is absent)."""
    path = Path(run_dir) / TIMING_FILE
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    if not isinstance(data, dict) or not isinstance(data.get("sessions"), list):
        raise ValueError(f"{path} is not a timing record (no 'sessions' list)")
    return data["sessions"]


def record_session(run_dir: str | Path, session: dict[str, Any]) -> Path:
    """Append ``session`` to ``RUN_DIR/timing.json`` (atomically).

    An unreadable file is renamed to ``timing.json.unreadable`` and a new record begun, with a
    warning: a timing record is never worth failing a finished training for, nor silently lost.
    """
    path = Path(run_dir) / TIMING_FILE
    try:
        sessions = read_sessions(run_dir)
    except (OSError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
        aside = path.with_name(path.name + ".unreadable")
        path.replace(aside)
        _log.warning("%s was unreadable (%s); moved it to %s and began a new one", path, exc, aside)
        sessions = []
    return atomic_write_json(path, {"format": TIMING_FORMAT, "sessions": [*sessions, session]})


def describe_session(session: dict[str, Any]) -> str:
    """One line for the log: ``data 1.6 min, training 16.0 min (3000 steps, 3.12 steps/s), ...``.

    Examples:
        >>> describe_session({"status": "finished", "steps": [0, 3000], "steps_per_s": 3.12,
        ...     "phases_s": {"data": 95.1, "training": 961.4, "evaluation": 288.0},
        ...     "total_s": 1351.2})
        'data 1.6 min, training 16.0 min (3000 steps, 3.12 steps/s), evaluation 4.8 min; total 22.5 min'
    """
    parts = []
    for name, seconds in session["phases_s"].items():
        text = f"{name} {seconds / 60:.1f} min"
        if name == "training":
            first, last = session["steps"]
            rate = session.get("steps_per_s")
            text += f" ({last - first} steps" + (f", {rate:.2f} steps/s)" if rate else ")")
        parts.append(text)
    line = ", ".join(parts) + f"; total {session['total_s'] / 60:.1f} min"
    return line if session["status"] == "finished" else f"{line} ({session['status']})"
