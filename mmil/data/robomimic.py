"""robomimic HDF5 demonstrations in: ``python -m mmil.data import robomimic FILE.hdf5 --out DIR``.

The layout robomimic's own readers use (``robomimic/utils/dataset.py``, ``scripts/get_dataset_info.py``)::

    data.attrs["total"]              steps of all demos
    data.attrs["env_args"]           JSON: {"env_name": ..., "env_kwargs": {"control_freq": ...}}
    data/demo_<i>.attrs["num_samples"]
    data/demo_<i>/actions            [T, A]
    data/demo_<i>/obs/<key>          [T, ...]; image keys end in "_image" ([T, H, W, 3] uint8)
    data/demo_<i>/rewards, dones     [T]

Cameras default to every ``*_image`` key (name: the key without ``_image``, e.g.
``agentview``); proprio to the concatenation of the low-dimensional obs keys (one value or one
vector per step) in sorted order. Depth maps and other image-shaped keys are skipped (logged).
The task is ``env_name``; the rate robosuite's ``control_freq`` (20 Hz when absent). Every demo
is imported: the train/valid filter keys of ``mask/`` are not applied.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmil.data.imported import ImportPlan, SourceEpisode, require
from mmil.errors import DatasetError, format_choices

_IMAGE_SUFFIX = "_image"
#: robosuite's default ``control_freq`` (Hz), for files whose env_args do not give it.
DEFAULT_CONTROL_HZ = 20.0
_log = logging.getLogger(__name__)


class RobomimicSource:
    """A robomimic HDF5 file opened for import: its plan and its episodes.

    Args:
        path: the ``.hdf5`` file.
        cameras: mmil camera name -> obs key; None: every ``*_image`` key.
        proprio: obs keys concatenated into proprio, in this order; None: every low-dim key,
            sorted.
        image_size: ``(H, W)`` to resize to; None: the first camera's size.

    Raises:
        MissingDependencyError: h5py is not installed.
        DatasetError: not a robomimic file, or a named key is missing (the message lists them).

    Examples:
        >>> source = RobomimicSource("low_dim_v141.hdf5")  # doctest: +SKIP
        >>> write_imported("data/lift", source.plan, source.episodes())  # doctest: +SKIP
    """

    def __init__(
        self,
        path: str | Path,
        *,
        cameras: dict[str, str] | None = None,
        proprio: Sequence[str] | None = None,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        h5py = require("h5py", "robomimic")
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"robomimic file '{self.path}' does not exist")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as err:
            raise DatasetError(f"'{self.path}' is not an HDF5 file: {err}") from err
        try:
            self._open(cameras, proprio, image_size)
        except BaseException:
            self._file.close()
            raise

    def _open(
        self,
        cameras: dict[str, str] | None,
        proprio: Sequence[str] | None,
        image_size: tuple[int, int] | None,
    ) -> None:
        if "data" not in self._file:
            raise DatasetError(f"'{self.path}' has no 'data' group: not a robomimic dataset")
        data = self._file["data"]
        self.demos = sorted((k for k in data if re.fullmatch(r"demo_\d+", k)),
                            key=lambda k: int(k.split("_")[1]))  # fmt: skip
        if not self.demos:
            raise DatasetError(f"'{self.path}' holds no data/demo_<i> groups")
        for name in self.demos:
            for part in ("actions", "obs"):
                if part not in data[name]:
                    raise DatasetError(
                        f"'{self.path}': data/{name} has no '{part}' (a robomimic demo holds "
                        f"actions and obs; it has: {format_choices(sorted(data[name]))})"
                    )
        obs = data[self.demos[0]]["obs"]
        shapes = {key: obs[key].shape[1:] for key in obs}
        self.cameras = cameras or {
            key[: -len(_IMAGE_SUFFIX)]: key for key in sorted(shapes) if key.endswith(_IMAGE_SUFFIX)
        }
        for name, key in self.cameras.items():
            if key not in shapes:
                raise DatasetError(
                    f"camera '{name}': obs key '{key}' is not in {self.path}. Valid keys: "
                    f"{format_choices(sorted(shapes))}"
                )
        low_dim = sorted(k for k, s in shapes.items() if len(s) <= 1)
        self.proprio = list(proprio) if proprio else low_dim
        for key in self.proprio:
            if key not in low_dim:
                raise DatasetError(
                    f"--proprio key '{key}' is not a low-dimensional obs key of {self.path}. "
                    f"Valid keys: {format_choices(low_dim)}"
                )
        if not self.cameras:
            raise DatasetError(
                f"'{self.path}' has no image obs key (<name>{_IMAGE_SUFFIX}) and no --camera names "
                f"one: an mmil policy needs at least one camera. Its obs keys: "
                f"{format_choices(sorted(shapes))}"
            )
        used = [*self.cameras.values(), *self.proprio]
        for name in self.demos[1:]:
            lacking = [k for k in used if k not in data[name]["obs"]]
            if lacking:
                raise DatasetError(
                    f"'{self.path}': data/{name}/obs lacks {format_choices(lacking)}, which "
                    f"data/{self.demos[0]} has: every demo must hold the same obs keys"
                )
        skipped = sorted(set(shapes) - set(self.cameras.values()) - set(self.proprio))
        env_args = _env_args(data)
        control_hz = _control_hz(env_args)
        _log.info("robomimic %s: cameras %s, proprio = concatenation of %s; not imported: %s; "
                  "%s Hz (%s)", self.path, self.cameras, self.proprio, skipped or "nothing",
                  control_hz or DEFAULT_CONTROL_HZ,
                  "env_kwargs.control_freq" if control_hz else "robosuite's default")  # fmt: skip
        size = image_size
        if size is None and self.cameras:
            size = tuple(int(n) for n in shapes[next(iter(self.cameras.values()))][:2])
        self.plan = ImportPlan(
            task=str(env_args.get("env_name") or self.path.stem),
            control_hz=float(control_hz or DEFAULT_CONTROL_HZ),
            image_size=size or (1, 1),
            total_steps=sum(int(data[d]["actions"].shape[0]) for d in self.demos),
            source={"format": "robomimic", "path": str(self.path.resolve()),
                    "cameras": self.cameras, "proprio": self.proprio, "action": "actions",
                    "seed": "the demo's index i of data/demo_<i>"},
        )  # fmt: skip

    def episodes(self) -> Iterator[SourceEpisode]:
        """The demos in index order (one is read into memory at a time)."""
        data = self._file["data"]
        for name in self.demos:
            demo = data[name]
            obs = demo["obs"]
            length = int(demo["actions"].shape[0])
            if length == 0:
                raise DatasetError(f"'{self.path}': data/{name} has no steps (empty actions)")
            for key in [*self.cameras.values(), *self.proprio]:
                if obs[key].shape[0] != length:
                    raise DatasetError(
                        f"'{self.path}': data/{name}/obs/{key} has {obs[key].shape[0]} steps and "
                        f"data/{name}/actions {length}: every obs key needs one entry per action"
                    )
            proprio = [np.asarray(obs[k], dtype=np.float32).reshape(length, -1) for k in self.proprio]
            yield SourceEpisode(
                index=int(name.split("_")[1]),
                images={cam: np.asarray(obs[key]) for cam, key in self.cameras.items()},
                proprio=np.concatenate(proprio, axis=1) if proprio else np.zeros((length, 0)),
                action=np.asarray(demo["actions"], dtype=np.float32),
                reward=np.asarray(demo["rewards"]) if "rewards" in demo else None,
            )

    def close(self) -> None:
        """Close the HDF5 file."""
        self._file.close()

    def __enter__(self) -> RobomimicSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _env_args(data: Any) -> dict[str, Any]:
    raw = data.attrs.get("env_args")
    if raw is None:
        return {}
    try:
        return dict(json.loads(raw))
    except (TypeError, ValueError) as err:
        raise DatasetError(f"data.attrs['env_args'] is not a JSON object: {err}") from err


def _control_hz(env_args: dict[str, Any]) -> float | None:
    """robosuite's ``env_kwargs.control_freq`` (Hz), None when absent; a value that is no
    positive finite number is refused."""
    kwargs = env_args.get("env_kwargs", {})
    if not isinstance(kwargs, dict):
        raise DatasetError(
            f"data.attrs['env_args'].env_kwargs must be a JSON object, got "
            f"{type(kwargs).__name__} {kwargs!r}"
        )
    value = kwargs.get("control_freq")
    if value is None:
        return None
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise DatasetError(
            f"data.attrs['env_args'].env_kwargs.control_freq must be a positive number of Hz, "
            f"got {value!r}"
        )
    return float(value)
