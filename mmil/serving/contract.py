"""What a served policy expects and returns (its contract), and the check of one observation.

The server sends the contract on request (op ``contract``); the client and the server both check
observations against it, so that a wrong camera, shape, dtype, NaN or missing key is answered
with the field at fault and what was expected rather than a traceback deep in the policy.

One observation on the wire (the layout of mmil's ``("observation", cam, ...)`` keys)::

    {"cameras": {cam: {"rgb": uint8 [3, H, W],             # every camera of the contract
                       "robot_mask": bool [1, H, W],       # optional: the robot's own pixels
                       "gt_mask": bool [1, H, W]}},        # optional: only for input masks "gt"
     "proprio": float32 [P]}

Full frames of ``image_size``; the server applies the policy's own centre crop (and the
test-time masks of a run trained with ``--aug mask``). Torch-free (numpy only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from mmil.errors import ProtocolError

#: Optional per-camera keys an observation may carry besides ``rgb``.
OPTIONAL_CAMERA_KEYS: tuple[str, ...] = ("robot_mask", "gt_mask")


@dataclass(frozen=True)
class PolicyContract:
    """The served policy's inputs and outputs.

    Attributes:
        task: the task it was trained on.
        method: its row label (e.g. ``am+mask``).
        env: the env factory it was trained in ("" = mmil's built-in simulator).
        cameras: the cameras every observation must have, in the policy's order.
        image_size: (H, W) of the frames to send (the training frames' size).
        policy_input: (h, w) of the centre crop the server feeds the policy.
        proprio_dim: P, size of ``proprio``.
        proprio_names: meaning of each proprio entry (empty if the env does not say).
        action_dim: A, size of one action.
        action_names: meaning of each action entry (empty if the env does not say).
        n_obs_steps: To, observations the policy conditions on.
        n_action_steps: Ta, actions to execute per chunk before asking for the next.
        horizon: Tp, actions the policy predicts per chunk.
        actions_per_reply: actions a reply carries, from the time of the newest observation
            (``horizon - n_obs_steps + 1``); the first ``n_action_steps`` are the chunk.
        control_hz: control rate the policy was trained at (0 if unknown).
        input_masks: test-time masking the server applies (``none``, ``tracked``, ``gt``).
        every_frame: the server must see every observation (its mask tracker follows the
            objects frame to frame), not only the last To before each chunk.
        protocol: the wire protocol version.
    """

    task: str
    method: str
    env: str
    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    policy_input: tuple[int, int]
    proprio_dim: int
    proprio_names: tuple[str, ...]
    action_dim: int
    action_names: tuple[str, ...]
    n_obs_steps: int
    n_action_steps: int
    horizon: int
    actions_per_reply: int
    control_hz: float
    input_masks: str
    every_frame: bool
    protocol: int

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyContract:
        """Rebuild from :meth:`to_dict` (unknown keys from a newer server are ignored)."""
        names = {f.name for f in fields(cls)}
        missing = sorted(names - set(data))
        if missing:
            raise ProtocolError(f"contract lacks fields {missing}", field="contract")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in names}
        return cls(**values)

    def expected_observation(self) -> dict[str, Any]:
        """The observation layout, as error replies state it."""
        h, w = self.image_size
        return {
            "cameras": {c: {"rgb": f"uint8 [3, {h}, {w}]"} for c in self.cameras},
            "proprio": f"float32 [{self.proprio_dim}]",
            "optional per camera": {
                "robot_mask": f"bool [1, {h}, {w}]",
                "gt_mask": f"bool [1, {h}, {w}]",
            },
        }


def _check_array(
    value: Any, field: str, dtype: str, shape: tuple[int, ...], contract: PolicyContract
) -> np.ndarray:
    expected = f"{dtype} {list(shape)}"
    if not isinstance(value, np.ndarray):
        raise ProtocolError(
            f"{field} must be an array ({expected}), got {type(value).__name__}",
            field=field,
            expected=expected,
        )
    if value.dtype.name != dtype or tuple(value.shape) != shape:
        raise ProtocolError(
            f"{field} is {value.dtype.name} {list(value.shape)}, the policy takes {expected}",
            field=field,
            expected=expected,
        )
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        bad = np.flatnonzero(~np.isfinite(value))
        raise ProtocolError(
            f"{field} has {bad.size} NaN or infinite entries (first at flat index {bad[0]})",
            field=field,
            expected=expected,
        )
    return value


def check_observation(obs: Any, contract: PolicyContract, field: str = "observation") -> None:
    """Raise :class:`ProtocolError` naming the first field of ``obs`` that breaks the contract.

    Examples:
        >>> c = PolicyContract("t", "am", "", ("head",), (2, 2), (2, 2), 1, (), 7, (), 2, 8, 16,
        ...     15, 10.0, "none", False, 1)
        >>> obs = {"cameras": {"head": {"rgb": np.zeros((3, 2, 2), np.uint8)}},
        ...        "proprio": np.zeros(1, np.float64)}
        >>> check_observation(obs, c)
        Traceback (most recent call last):
        ...
        mmil.errors.ProtocolError: observation.proprio is float64 [1], the policy takes float32 [1]
    """
    if not isinstance(obs, Mapping):
        raise ProtocolError(
            f"{field} must be a map, got {type(obs).__name__}",
            field=field,
            expected=contract.expected_observation(),
        )
    for key in ("cameras", "proprio"):
        if key not in obs:
            raise ProtocolError(
                f"{field} lacks {key!r}",
                field=f"{field}.{key}",
                expected=contract.expected_observation(),
            )
    cams = obs["cameras"]
    if not isinstance(cams, Mapping):
        raise ProtocolError(f"{field}.cameras must be a map", field=f"{field}.cameras")
    missing = [c for c in contract.cameras if c not in cams]
    unknown = [c for c in cams if c not in contract.cameras]
    if missing or unknown:
        raise ProtocolError(
            f"{field}.cameras has {sorted(map(str, cams))}: "
            + (f"missing {missing}" if missing else f"unknown {unknown}")
            + f". Valid cameras: {', '.join(contract.cameras)}",
            field=f"{field}.cameras",
            expected=list(contract.cameras),
        )
    h, w = contract.image_size
    for cam in contract.cameras:
        entry = cams[cam]
        where = f"{field}.cameras.{cam}"
        if not isinstance(entry, Mapping) or "rgb" not in entry:
            raise ProtocolError(
                f"{where} must be a map with 'rgb'", field=where, expected=f"uint8 [3, {h}, {w}]"
            )
        extra = [k for k in entry if k != "rgb" and k not in OPTIONAL_CAMERA_KEYS]
        if extra:
            raise ProtocolError(
                f"{where} has unknown keys {extra}. Valid keys: rgb, "
                + ", ".join(OPTIONAL_CAMERA_KEYS),
                field=where,
            )
        _check_array(entry["rgb"], f"{where}.rgb", "uint8", (3, h, w), contract)
        for key in OPTIONAL_CAMERA_KEYS:
            if key in entry:
                _check_array(entry[key], f"{where}.{key}", "bool", (1, h, w), contract)
        if contract.input_masks == "gt" and "gt_mask" not in entry:
            raise ProtocolError(
                f"{where} lacks 'gt_mask', which this server's input masks 'gt' need",
                field=f"{where}.gt_mask",
                expected=f"bool [1, {h}, {w}]",
            )
    _check_array(obs["proprio"], f"{field}.proprio", "float32", (contract.proprio_dim,), contract)
