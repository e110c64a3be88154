"""The policy server's wire format: msgpack maps, arrays as raw little-endian bytes (no pickle).

Every message is one msgpack map. An array anywhere in it is the map
``{"__nd__": 1, "dtype": "<name>", "shape": [d0, d1, ...], "data": <bytes>}`` with the bytes
in C order, little-endian, of one of :data:`DTYPES`; so a client in any language with a msgpack
library reads and writes it (docs/SERVING.md has the full schema, this module is its only
implementation here). Decoding never executes anything and checks every array's byte count
against its shape before building it.

Requests carry ``"v"`` (:data:`PROTOCOL_VERSION`), ``"id"`` (echoed in the reply) and ``"op"``;
replies carry ``"v"``, ``"id"``, ``"ok"`` and either the op's fields or ``"error"``.

This module imports numpy and msgpack only (the robot-side client uses it without torch).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmil.errors import MissingDependencyError, ProtocolError

#: Version of the message schema (requests with another ``"v"`` get an error reply).
PROTOCOL_VERSION = 1

#: The dtypes an array may have on the wire.
DTYPES: tuple[str, ...] = ("uint8", "bool", "int32", "int64", "float16", "float32", "float64")

#: Dimensions an array may have on the wire.
MAX_NDIM = 8

_ND = "__nd__"


def _msgpack() -> Any:
    try:
        import msgpack
    except ImportError as exc:  # the serve/client extras bring it
        raise MissingDependencyError(
            "the policy server's wire format needs msgpack: pip install 'mmil[serve]' "
            "(on a robot without torch: pip install msgpack pyzmq numpy)"
        ) from exc
    return msgpack


def _pack_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        name = value.dtype.name
        if name not in DTYPES:
            raise ProtocolError(
                f"arrays of dtype {name} cannot go on the wire. Valid dtypes: {', '.join(DTYPES)}"
            )
        data = np.ascontiguousarray(value, dtype=value.dtype.newbyteorder("<"))
        return {_ND: 1, "dtype": name, "shape": list(value.shape), "data": data.tobytes()}
    if isinstance(value, np.generic):
        return value.item()
    raise ProtocolError(f"cannot encode a {type(value).__name__} on the wire: {value!r}")


def _array(obj: dict[str, Any]) -> np.ndarray:
    name, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if name not in DTYPES:
        raise ProtocolError(
            f"array dtype {name!r} is not allowed. Valid dtypes: {', '.join(DTYPES)}",
            field="dtype",
            expected=list(DTYPES),
        )
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_NDIM
        or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
    ):
        raise ProtocolError(
            f"array shape {shape!r} must be a list of at most {MAX_NDIM} non-negative ints",
            field="shape",
        )
    if not isinstance(data, bytes):
        raise ProtocolError(f"array data must be bytes, got {type(data).__name__}", field="data")
    dtype = np.dtype(name).newbyteorder("<")
    expected = math.prod(shape) * dtype.itemsize
    if len(data) != expected:
        raise ProtocolError(
            f"array of dtype {name} and shape {shape} needs {expected} bytes, got {len(data)}",
            field="data",
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))


def _unpack_hook(obj: dict[str, Any]) -> Any:
    return _array(obj) if obj.get(_ND) == 1 else obj


def encode(message: dict[str, Any]) -> bytes:
    """One message (a dict of JSON-like values and numpy arrays) -> bytes.

    Examples:
        >>> blob = encode({"op": "act", "proprio": np.arange(3, dtype=np.float32)})
        >>> decode(blob)["proprio"]
        array([0., 1., 2.], dtype=float32)
    """
    return _msgpack().packb(message, default=_pack_default, use_bin_type=True)


def decode(blob: bytes, max_bytes: int | None = None) -> dict[str, Any]:
    """Bytes -> one message; anything but a well-formed map is a :class:`ProtocolError`.

    Args:
        blob: the message.
        max_bytes: refuse longer messages before parsing them (None: no limit).
    """
    if max_bytes is not None and len(blob) > max_bytes:
        raise ProtocolError(
            f"message of {len(blob)} bytes exceeds the limit of {max_bytes} bytes",
            field="",
            expected={"max_message_bytes": max_bytes},
        )
    msgpack = _msgpack()
    try:
        message = msgpack.unpackb(blob, object_hook=_unpack_hook, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError) as exc:
        raise ProtocolError(f"message is not valid msgpack: {exc}") from exc
    except Exception as exc:  # msgpack raises its own types for truncated or odd input
        raise ProtocolError(f"message is not valid msgpack: {type(exc).__name__}: {exc}") from exc
    if not isinstance(message, dict):
        raise ProtocolError(f"a message must be a map, got {type(message).__name__}")
    return message


def error_reply(request_id: Any, exc: Exception) -> dict[str, Any]:
    """The reply to a request that failed with ``exc`` (type, message, field, expected)."""
    return {
        "v": PROTOCOL_VERSION,
        "id": request_id,
        "ok": False,
        "error": {
            "type": type(exc).__name__,
            "message": str(exc),
            "field": getattr(exc, "field", ""),
            "expected": getattr(exc, "expected", None),
        },
    }
