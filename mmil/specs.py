"""``package.module:NAME`` specs: how a command line names an object of the user's own code.

Every CLI option that accepts the user's own class, factory or value (``--detector``,
``--tracker``, ``--env``, ``--variants-from``) resolves it here, so the accepted form and the
errors are the same everywhere.
"""

from __future__ import annotations

import importlib
import re
from typing import Any

from mmil.errors import ConfigError

#: ``package.module:NAME``: an importable module, a colon, an attribute name.
OBJECT_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def is_object_spec(spec: str) -> bool:
    """Whether ``spec`` has the form ``package.module:NAME``.

    Examples:
        >>> is_object_spec("my_robot.envs:make_env"), is_object_spec("my_robot.envs")
        (True, False)
    """
    return bool(OBJECT_SPEC.match(spec))


def import_object(spec: str, what: str, forms: str = "package.module:NAME") -> Any:
    """Import the object ``spec`` names.

    Args:
        spec: ``package.module:NAME``.
        what: what the object is for, as the error messages call it (e.g. ``"--env"``).
        forms: the valid forms, listed when ``spec`` has none of them.

    Raises:
        ConfigError: ``spec`` is malformed, its module does not import, or it has no ``NAME``.

    Examples:
        >>> import_object("math:pi", "constant") > 3
        True
    """
    if not is_object_spec(spec):
        raise ConfigError(f"{what} {spec!r} is not a valid spec. Valid forms: {forms}")
    module_name, _, name = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            f"{what} {spec!r}: module {module_name!r} cannot be imported: {exc}"
        ) from exc
    try:
        return getattr(module, name)
    except AttributeError:
        public = sorted(n for n in vars(module) if not n.startswith("_"))
        raise ConfigError(
            f"{what} {spec!r}: module {module_name!r} has no {name!r} (it has: "
            f"{', '.join(public[:20])}{', ...' if len(public) > 20 else ''})"
        ) from None
