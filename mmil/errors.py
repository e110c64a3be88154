"""The exception hierarchy of mmil: one root, specific subclasses.

Every error a user can cause derives from :class:`MmilError`, and its message names the bad value
and, where there is a closed set, the valid choices. The subclasses also derive from the builtin
exception a Python user would expect (``ValueError``, ``KeyError``...) so that generic handlers
keep working.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable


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


class IKError(MmilError, RuntimeError):
    """The inverse-kinematics controller could not produce joint targets."""


class DatasetError(MmilError, ValueError):
    """A demonstration dataset is missing, empty, corrupt or inconsistent."""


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
