"""LeRobot datasets in (codebase v2.0, v2.1, v3.0): ``python -m mmil.data import lerobot ROOT``.

Read the way lerobot's own reader reads them (``src/lerobot/datasets/lerobot_dataset.py``,
``utils.py``, ``video_utils.py``): ``meta/info.json`` gives ``codebase_version``, ``fps``,
``features`` (``dtype`` ``video``/``image``/numeric, ``shape``, ``names``), ``chunks_size``,
``data_path`` and ``video_path``. Frames carry ``timestamp``, ``frame_index``, ``episode_index``,
``index`` and ``task_index``; a video frame is the one shown at the episode's video start plus
the frame's ``timestamp``.

- v3.0: ``meta/episodes/chunk-*/file-*.parquet`` has one row per episode (``episode_index``,
  ``tasks``, ``length``, ``data/chunk_index``, ``data/file_index``,
  ``videos/<key>/chunk_index``, ``videos/<key>/file_index``, ``videos/<key>/from_timestamp``);
  ``data_path`` and ``video_path`` are formatted with ``chunk_index``/``file_index`` and one
  file holds many episodes.
- v2.x: ``meta/episodes.jsonl`` (``episode_index``, ``tasks``, ``length``); one data file and
  one video per episode, formatted with ``episode_chunk`` (= ``episode_index // chunks_size``),
  ``episode_index`` and ``video_key``; each video starts at 0 s.

Cameras default to every feature of dtype ``video`` or ``image`` (the name is the part after
``observation.images.``); ``image`` features are PNG/JPEG bytes in the parquet
(``datasets.Image``). The task is the one task string of the episodes' ``tasks``, or the
dataset folder's (repo) name when there are several.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmil.data.imported import ImportPlan, SourceEpisode, require
from mmil.data.video import read_frames
from mmil.errors import ConfigError, DatasetError, format_choices
from mmil.keys import check_camera_name

INFO_PATH = "meta/info.json"
EPISODES_DIR = "meta/episodes"
LEGACY_EPISODES_PATH = "meta/episodes.jsonl"
CAMERA_PREFIX = "observation.images."
#: Codebase versions whose layout this module reads.
VERSIONS = ("v2.0", "v2.1", "v3.0")
_REWARD = "next.reward"
#: ``--proprio`` of a dataset without a state feature.
NO_PROPRIO = "none"
#: The per-frame indices and flags every LeRobot dataset has (not data to import).
_BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index", "next.done")
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Episode:
    index: int
    length: int
    tasks: tuple[str, ...]
    data_file: Path
    #: feature key -> (video file, the episode's start in it in seconds)
    videos: dict[str, tuple[Path, float]]


class LeRobotSource:
    """A LeRobot dataset folder opened for import: its plan and its episodes.

    Args:
        root: the dataset folder (with ``meta/info.json``).
        cameras: mmil camera name -> feature key; None: every video/image feature.
        image_size: ``(H, W)`` to resize to; None: the first camera's size.
        action: the action feature.
        proprio: the state feature stored as ``("observation", "proprio")``; ``none`` for a
            dataset without one (a constant 0 of one value: mmil's policies read a state).

    Raises:
        MissingDependencyError: pyarrow (or av, for videos) is not installed.
        DatasetError: not a LeRobot dataset, an unknown codebase version, or a named feature is
            missing (the message lists the valid ones).

    Examples:
        >>> source = LeRobotSource("~/.cache/huggingface/lerobot/lerobot/pusht")  # doctest: +SKIP
        >>> write_imported("data/pusht", source.plan, source.episodes())  # doctest: +SKIP
    """

    def __init__(
        self,
        root: str | Path,
        *,
        cameras: dict[str, str] | None = None,
        image_size: tuple[int, int] | None = None,
        action: str = "action",
        proprio: str = "observation.state",
    ) -> None:
        self._parquet = require("pyarrow.parquet", "lerobot")
        self.root = Path(root).expanduser()
        info_path = self.root / INFO_PATH
        if not info_path.is_file():
            raise DatasetError(f"'{self.root}' is not a LeRobot dataset: {INFO_PATH} is missing")
        try:
            self.info = json.loads(info_path.read_text())
            self.version = str(self.info["codebase_version"])
            features: dict[str, dict[str, Any]] = self.info["features"]
        except (ValueError, KeyError, TypeError) as err:
            raise DatasetError(f"corrupt {info_path}: {err!r}") from err
        if self.version not in VERSIONS:
            raise DatasetError(
                f"{info_path}: codebase_version {self.version!r} is not one this mmil reads. "
                f"Valid choices: {format_choices(VERSIONS)}"
            )
        visual = [k for k, ft in features.items() if ft.get("dtype") in ("video", "image")]
        self.cameras = cameras or {_camera_name(k): k for k in visual}
        for what, key, valid in [
            *((f"camera '{name}'", key, visual) for name, key in self.cameras.items()),
            ("--action", action, _numeric(features)),
            *((("--proprio", proprio, _numeric(features)),) if proprio != NO_PROPRIO else ()),
        ]:
            if key not in valid:
                hint = (
                    f" (or --proprio {NO_PROPRIO}: a dataset without a state, the policy then "
                    "sees a constant 0)"
                    if what == "--proprio"
                    else ""
                )
                raise DatasetError(
                    f"{what}: feature '{key}' is not in {info_path}. Valid choices: "
                    f"{format_choices(valid) or 'none'}{hint}"
                )
        if action == proprio:
            raise DatasetError(
                f"--action and --proprio both name feature '{action}': the policy would read "
                f"its own actions as its state. Valid --proprio choices: "
                f"{format_choices(k for k in _numeric(features) if k != action) or 'none'}"
            )
        for name in self.cameras:
            try:
                check_camera_name("--camera", name)
            except ConfigError as err:
                raise DatasetError(str(err)) from None
        self.features, self.action, self.proprio = features, action, proprio
        self._episodes = self._read_episodes()
        used = {*self.cameras.values(), action, proprio, _REWARD, *_BOOKKEEPING}
        skipped = sorted(k for k in features if k not in used)
        if skipped:
            _log.info("LeRobot %s: features not imported: %s", self.root, ", ".join(skipped))
        tasks = list(dict.fromkeys(t for e in self._episodes for t in e.tasks))
        task = tasks[0] if len(tasks) == 1 else self.root.name
        first = next(iter(self.cameras.values()), None)
        names = {k: features[k].get("names") for k in (action, proprio) if k in features}
        if proprio == NO_PROPRIO:
            _log.info("LeRobot %s: no state feature (--proprio %s): proprio is a constant 0",
                      self.root, NO_PROPRIO)  # fmt: skip
        self.plan = ImportPlan(
            task=task,
            control_hz=float(self.info["fps"]),
            image_size=image_size or (feature_height_width(features[first]) if first else (1, 1)),
            total_steps=sum(e.length for e in self._episodes),
            source={"format": "lerobot", "codebase_version": self.version,
                    "path": str(self.root.resolve()), "cameras": self.cameras, "action": action,
                    "proprio": proprio, "names": names, "tasks": tasks,
                    "episode_tasks": {str(e.index): list(e.tasks) for e in self._episodes},
                    # What an export back to LeRobot matches (lerobot merges equal features).
                    "features": features,
                    "robot_type": self.info.get("robot_type"),
                    "seed": "the source's episode_index"},
        )  # fmt: skip
        _log.info("LeRobot %s %s: cameras %s, action '%s', proprio '%s', %d episodes",
                  self.version, self.root, self.cameras, action, proprio, len(self._episodes))  # fmt: skip

    def _read_episodes(self) -> list[_Episode]:
        chunks_size = int(self.info.get("chunks_size", 1000))
        data_path, video_path = self.info["data_path"], self.info.get("video_path")
        videos = [k for k in self.cameras.values() if self.features[k]["dtype"] == "video"]
        out = []
        for row in self._episode_rows():
            try:
                out.append(self._episode(row, chunks_size, data_path, video_path, videos))
            except (KeyError, TypeError, ValueError) as err:
                raise DatasetError(
                    f"the LeRobot dataset '{self.root}' is incomplete: an episode row of its "
                    f"metadata lacks {err} (rewrite or re-download the dataset)"
                ) from None
        if not out:
            raise DatasetError(f"the LeRobot dataset '{self.root}' lists no episodes")
        return sorted(out, key=lambda e: e.index)

    def _episode(
        self,
        row: dict[str, Any],
        chunks_size: int,
        data_path: str,
        video_path: str | None,
        videos: list[str],
    ) -> _Episode:
        """One episode's metadata row as the files and frames to read."""
        index = int(row["episode_index"])
        if self.version == "v3.0":
            data = data_path.format(chunk_index=row["data/chunk_index"],
                                    file_index=row["data/file_index"])  # fmt: skip
            files = {
                key: (video_path.format(video_key=key,
                                        chunk_index=row[f"videos/{key}/chunk_index"],
                                        file_index=row[f"videos/{key}/file_index"]),
                      float(row[f"videos/{key}/from_timestamp"]))
                for key in videos
            }  # fmt: skip
        else:
            chunk = index // chunks_size
            data = data_path.format(episode_chunk=chunk, episode_index=index)
            files = {
                key: (video_path.format(episode_chunk=chunk, video_key=key,
                                        episode_index=index), 0.0)
                for key in videos
            }  # fmt: skip
        return _Episode(index, int(row["length"]), tuple(row.get("tasks") or ()),
                        self.root / data,
                        {k: (self.root / p, t) for k, (p, t) in files.items()})  # fmt: skip

    def _episode_rows(self) -> list[dict[str, Any]]:
        if self.version != "v3.0":
            path = self.root / LEGACY_EPISODES_PATH
            if not path.is_file():
                raise DatasetError(f"'{self.root}' ({self.version}) has no {LEGACY_EPISODES_PATH}")
            return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        paths = sorted((self.root / EPISODES_DIR).glob("chunk-*/file-*.parquet"))
        if not paths:
            raise DatasetError(f"'{self.root}' (v3.0) has no {EPISODES_DIR}/chunk-*/file-*.parquet")
        rows = []
        for path in paths:
            table = self._parquet.read_table(path)
            columns = [c for c in table.column_names if not c.startswith("stats/")]
            rows += table.select(columns).to_pylist()
        return rows

    def episodes(self) -> Iterator[SourceEpisode]:
        """The episodes in ``episode_index`` order (one is decoded into memory at a time)."""
        images = [k for k in self.cameras.values() if self.features[k]["dtype"] == "image"]
        state = [self.proprio] if self.proprio != NO_PROPRIO else []
        columns = [self.action, *state, "episode_index", "frame_index", "timestamp",
                   *images, *([_REWARD] if _REWARD in self.features else [])]  # fmt: skip
        cached: tuple[Path, Any] | None = None
        for episode in self._episodes:
            if cached is None or cached[0] != episode.data_file:
                cached = (episode.data_file, self._read_table(episode.data_file, columns))
            frames = _episode_frames(cached[1], episode)
            timestamps = np.asarray(frames.column("timestamp").to_numpy(), dtype=np.float64)
            pictures = {}
            for name, key in self.cameras.items():
                if key in episode.videos:
                    video, start = episode.videos[key]
                    pictures[name] = read_frames(video, start + timestamps)
                else:
                    pictures[name] = _decode_images(frames.column(key).to_pylist(), key)
            yield SourceEpisode(
                index=episode.index,
                images=pictures,
                proprio=(
                    _vectors(frames.column(self.proprio), self.proprio, episode.index)
                    if state
                    else np.zeros((frames.num_rows, 1), np.float32)
                ),
                action=_vectors(frames.column(self.action), self.action, episode.index),
                reward=frames.column(_REWARD).to_numpy() if _REWARD in columns else None,
            )

    def _read_table(self, path: Path, columns: list[str]) -> Any:
        if not path.is_file():
            raise DatasetError(f"data file '{path}' of the LeRobot dataset is missing")
        try:
            return self._parquet.read_table(path, columns=columns)
        except Exception as err:  # pyarrow raises several types for missing columns or damage
            raise DatasetError(f"cannot read '{path}' (columns {columns}): {err}") from err


def _episode_frames(table: Any, episode: _Episode) -> Any:
    """The rows of ``episode`` in ``frame_index`` order, checked against its length."""
    compute = require("pyarrow.compute", "lerobot")
    rows = table.filter(compute.equal(table.column("episode_index"), episode.index))
    rows = rows.take(compute.sort_indices(rows.column("frame_index")))
    if rows.num_rows != episode.length:
        raise DatasetError(
            f"episode {episode.index} has {rows.num_rows} frames in '{episode.data_file}' but its "
            f"metadata says length {episode.length}"
        )
    return rows


def _vectors(column: Any, key: str, index: int) -> np.ndarray:
    """A (fixed-size) list column as ``[T, D]`` float32; a scalar column as ``[T, 1]``.

    Raises:
        DatasetError: the column holds strings or lists of different lengths.
    """
    values = column.combine_chunks()
    try:
        if hasattr(values, "flatten"):
            flat = np.asarray(values.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
            return flat.reshape(len(values), -1)
        return np.asarray(values.to_numpy(zero_copy_only=False), dtype=np.float32).reshape(-1, 1)
    except (TypeError, ValueError) as err:
        raise DatasetError(
            f"episode {index}: feature '{key}' is not numeric vectors of one size ({err}); "
            "choose another with --action / --proprio"
        ) from None


def _decode_images(cells: list[Any], key: str) -> np.ndarray:
    """``datasets.Image`` cells (``{"bytes": PNG/JPEG, "path": ...}``) as uint8 ``[T, H, W, 3]``."""
    import cv2

    frames = []
    for cell in cells:
        data = cell.get("bytes") if isinstance(cell, dict) else None
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        if image is None:
            raise DatasetError(f"feature '{key}' holds a frame without decodable image bytes")
        frames.append(image[..., ::-1])
    return np.stack(frames)


def _camera_name(key: str) -> str:
    """mmil's camera name of a visual feature: ``observation.images.front`` -> ``front``, a
    single-camera ``observation.image`` (pusht) -> ``image``; other characters than letters,
    digits, ``_`` and ``-`` become ``_``.

    Examples:
        >>> _camera_name("observation.images.front"), _camera_name("observation.image")
        ('front', 'image')
    """
    name = key.removeprefix(CAMERA_PREFIX).removeprefix("observation.")
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)


def _numeric(features: dict[str, dict[str, Any]]) -> list[str]:
    return [k for k, ft in features.items() if ft.get("dtype") not in ("video", "image", "string")]


def feature_height_width(feature: dict[str, Any]) -> tuple[int, int]:
    """(H, W) of a visual feature: ``names`` tell the axis order, else channels come last."""
    shape, names = list(feature["shape"]), feature.get("names") or []
    if len(names) == 3 and names[0] in ("channel", "channels"):
        return int(shape[1]), int(shape[2])
    return int(shape[0]), int(shape[1])
