"""The exception hierarchy of mmil: one root, specific subclasses.

Every error a user can cause derives from :class:`MmilError`, and its message names the bad value
and, where there is a closed set, the valid choices. The subclasses also derive from the builtin
exception a Python user would expect (``ValueError``, ``KeyError``...) so that generic handlers
keep working.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from collections.abc import Callable, Iterable


class MmilError(Exception):
    """Root of every exception raised by mmil."""


class ConfigError(MmilError, ValueError):
    """A configuration value is invalid (unknown name, out of range, inconsistent fields)."""


class UnknownTaskError(ConfigError):
    """A task name is not one of ``mmil.envs.TASKS``."""


class UnknownVariantError(ConfigError):
    """A variant name is not defined for the chosen task."""


class ActionError(MmilError, ValueError):
    """An action has the wrong shape, dtype, or contains NaN/inf."""


class SimulationError(MmilError, RuntimeError):
    """The physics diverged or the simulator reached an invalid state."""


class NonFiniteObservationError(SimulationError):
    """An environment returned a NaN or infinite observation (the trial ends as a failure)."""


class IKError(MmilError, RuntimeError):
    """The inverse-kinematics controller could not produce joint targets."""


class DatasetError(MmilError, ValueError):
    """A demonstration dataset is missing, empty, corrupt or inconsistent."""


class MissingDependencyError(MmilError, ImportError):
    """An optional dependency (an extra such as ``mmil[lerobot]``) is not installed."""


class ExpertError(MmilError, RuntimeError):
    """A scripted expert failed an episode on every allowed attempt."""


class CheckpointError(MmilError, ValueError):
    """A checkpoint is missing, corrupt, or was written by an incompatible configuration."""


class TransformInputError(MmilError, ValueError):
    """A transform received tensors of the wrong shape, dtype or keys."""


class PolicyInputError(MmilError, ValueError):
    """A policy received observations or actions of the wrong keys, shape or dtype."""


class TrainingError(MmilError, RuntimeError):
    """Training cannot continue (e.g. a NaN/inf loss)."""


class TrainingInterrupted(TrainingError):
    """Training stopped on SIGTERM or SIGINT after writing a checkpoint of the current step.

    Attributes:
        signum: the signal's number; the CLI exits with ``128 + signum`` as shells do.
    """

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum


class OutputPathError(MmilError, OSError):
    """A folder or file mmil should write cannot be created or written."""


class LockedError(MmilError, RuntimeError):
    """A folder is being written by another process (its ``.lock`` is held)."""


class ProtocolError(MmilError, ValueError):
    """A policy-server message is malformed or breaks the policy's contract.

    Attributes:
        field: the message field at fault (e.g. ``"observations[0].cameras.head.rgb"``), or "".
        expected: what the contract expects there (JSON-able), or None.
    """

    def __init__(self, message: str, field: str = "", expected: object = None) -> None:
        super().__init__(message)
        self.field = field
        self.expected = expected


class ServerUnavailableError(MmilError, ConnectionError):
    """The policy server did not answer (not running, unreachable, or it died mid-request)."""


def run_cli(body: Callable[[], int], interrupted: str = "nothing was written") -> int:
    """The exit code of a CLI whose work is ``body`` (which returns its own code on success).

    A :class:`MmilError` is printed as ``error: <message>`` on stderr and gives 2; a
    :class:`TrainingInterrupted` (its checkpoint is written) gives ``128 + signal`` as shells
    do; Ctrl-C anywhere else prints ``interrupted: <interrupted>`` and gives 130. Anything
    else is a bug and keeps its traceback.
    """
    try:
        return body()
    except TrainingInterrupted as exc:
        print(f"interrupted: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except MmilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: {interrupted}", file=sys.stderr)
        return 130


def format_choices(choices: Iterable[object]) -> str:
    """Comma-separated list of valid choices for error messages."""
    return ", ".join(str(c) for c in choices)


def check_fields(cls: type, data: Iterable[str]) -> None:
    """Raise :class:`ConfigError` if ``data`` names a field the dataclass ``cls`` does not have."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown {cls.__name__} fields {unknown}. Valid fields: {', '.join(sorted(names))}"
        )


def check_field_types(
    config: object, *, owner: str | None = None, names: dict[str, str] | None = None
) -> None:
    """Raise :class:`ConfigError` naming the first field of dataclass ``config`` whose value does
    not have its annotated type (``int``, ``float``, ``str``, ``bool``, ``tuple[...]``, ``dict``,
    ``X | None``); floats must be finite, and an ``int`` given for a ``float`` field becomes one.
    The message names the field ``OWNER.NAME``: ``owner`` defaults to the class's name, ``names``
    maps fields to the names users give them (a config section's short names).

    Call it from ``__post_init__`` once sequences have become tuples: a config then refuses
    ``"steps": "ten"`` from a JSON file or ``--set`` as it is built, not in the middle of a run.

    Examples:
        >>> @dataclasses.dataclass
        ... class Cfg:
        ...     steps: int = 1
        >>> check_field_types(Cfg(steps="ten"))
        Traceback (most recent call last):
        ...
        mmil.errors.ConfigError: Cfg.steps must be an int, got 'ten' (str)
    """
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        expected = hints[f.name]
        if not _has_type(value, expected):
            label = f"{owner or type(config).__name__}.{(names or {}).get(f.name, f.name)}"
            raise ConfigError(
                f"{label} must be {_type_name(expected)}, got {value!r} ({type(value).__name__})"
            )
        if expected is float and isinstance(value, int):
            setattr(config, f.name, float(value))


def _has_type(value: object, expected: object) -> bool:
    origin, args = typing.get_origin(expected), typing.get_args(expected)
    if origin in (typing.Union, types.UnionType):
        return any(_has_type(value, a) for a in args)
    if expected is type(None):
        return value is None
    if expected is typing.Any:
        return True
    if expected is bool:
        return isinstance(value, bool)
    if expected is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if expected is float:
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        return number and math.isfinite(value)
    if expected is str:
        return isinstance(value, str)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_has_type(v, args[0]) for v in value)
        return len(value) == len(args) and all(_has_type(v, a) for v, a in zip(value, args))
    if origin is dict or expected is dict:
        return isinstance(value, dict)
    return isinstance(value, expected) if isinstance(expected, type) else True


def _type_name(expected: object, article: bool = True) -> str:
    origin, args = typing.get_origin(expected), typing.get_args(expected)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a, article) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0], False)} values"
        return f"a list of {len(args)} values ({', '.join(_type_name(a, False) for a in args)})"
    name = {type(None): "null", float: "finite float"}.get(expected)
    name = name or getattr(expected, "__name__", str(expected))
    if not article or expected is type(None):
        return name
    return f"an {name}" if name[0] in "aeiou" else f"a {name}"


def check_choice(
    what: str, value: object, choices: Iterable[object], error: type[MmilError] = ConfigError
) -> None:
    """Raise ``error`` unless ``value`` is one of ``choices``.

    Examples:
        >>> check_choice("method", "am", ["original", "am"])
        >>> check_choice("method", "foo", ["original", "am"])
        Traceback (most recent call last):
        ...
        mmil.errors.ConfigError: unknown method 'foo'. Valid choices: original, am
    """
    choices = list(choices)
    if value not in choices:
        raise error(f"unknown {what} {value!r}. Valid choices: {format_choices(choices)}")


class CheckpointConfigError(CheckpointError):
    """A checkpoint or run directory was written under a different configuration."""
