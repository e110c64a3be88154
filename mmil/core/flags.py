"""Command-line flags generated from configuration dataclasses (argparse, no code in configs).

Each dataclass field becomes ``--field-name`` whose help text is the attribute docstring written
under the field (read from the source with :mod:`ast`, so the docstring is the single place a
field is documented). Flags default to "not given" (``argparse.SUPPRESS``) so that only what the
user typed overrides a preset. ``python -m mmil.train`` exposes every field of
:class:`~mmil.config.train_config.TrainConfig`, the policy's ``--method``, ``--views`` and ``--crop-size``
and its other fields with a ``--policy-`` prefix; ``mmil.eval``, ``mmil.experiment`` and
``mmil.attribution`` take the flags that name the same thing (the rollout's ``--action-steps``,
``--inference-steps``, ``--sampler``, the trials' ``--seed``, ``--device``, ``--steps``) from the
same fields, so one docstring documents them everywhere.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from typing import Any

#: Field metadata key: the short name a field of a config section is also known by (its flag
#: ``--NAME`` and keyword beside the dotted ``--SECTION.FIELD``), e.g. ``aug_p`` for
#: ``augment.p``. A field without one is known by its own name.
ALIAS = "alias"
#: Field metadata key of a config field holding a section (a dataclass) whose fields are also
#: known by their short names (:data:`ALIAS`) at the top of the config.
SECTION = "section"


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass, ``{field name: docstring}``; the fields of a nested
    section (:data:`SECTION`) also under ``section.field`` and their short name (:data:`ALIAS`).

    Examples:
        >>> from mmil.config.train_config import TrainConfig
        >>> docs = field_docs(TrainConfig)
        >>> docs["steps"] == docs["optim.steps"] == 'Total gradient steps.'
        True
    """
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.metadata.get(SECTION):
                section = hints[f.name]
                inner = field_docs(section)
                for g in dataclasses.fields(section):
                    if g.name in inner:
                        docs[f"{f.name}.{g.name}"] = inner[g.name]
                        docs.setdefault(g.metadata.get(ALIAS, g.name), inner[g.name])
    return docs


def _parser_for(annotation: Any) -> tuple[dict[str, Any], str] | None:
    """argparse keyword arguments for a field type, and a metavar hint; None if not a flag."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _parser_for(inner[0]) if len(inner) == 1 else None
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}, ""
    if annotation in (int, float, str):
        return {"type": annotation}, annotation.__name__.upper()
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is str:
                return {"type": _comma_list}, "A,B"
            return {"type": args[0], "nargs": "+"}, args[0].__name__.upper()
        return {"type": args[0], "nargs": len(args)}, args[0].__name__.upper()
    return None


def _comma_list(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def add_dataclass_flags(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    prefix: str = "",
    renames: dict[str, str] | None = None,
    skip: tuple[str, ...] = (),
    only: tuple[str, ...] | None = None,
    defaults: Any | None = None,
    default_text: str | None = None,
    choices: dict[str, tuple[Any, ...]] | None = None,
    values: dict[str, Any] | None = None,
    title: str | None = None,
    section: str | None = None,
    group: Any | None = None,
) -> dict[str, str]:
    """Add one flag per field of ``cls``; returns ``{argparse dest: field name}``.

    Args:
        parser: where the flags go (one argument group named after the class).
        cls: a dataclass whose fields carry attribute docstrings.
        prefix: flag prefix, e.g. ``"policy-"`` gives ``--policy-down-dims``; a prefix ending in
            ``-`` also gives the dotted spelling of the nested config, ``--policy.down-dims``.
        renames: field name -> flag name without dashes (e.g. ``preset_name`` -> ``preset``).
        skip: fields that get no flag.
        only: if given, the fields that get a flag (the others are skipped), e.g. the policy's
            rollout fields of ``python -m mmil.eval``.
        defaults: an instance whose values are shown in the help text as the defaults.
        default_text: the default shown instead, e.g. ``"the policy's"``.
        choices: field name -> its valid values (argparse refuses others).
        values: field name -> the value a flag takes when it is not given (shown as its
            default); the other flags stay "not given".
        title: the argument group's title (default: the class name).
        section: the name of the config section ``cls`` is: each field's flag is its short name
            (:data:`ALIAS`, e.g. ``--aug-p``) and also ``--SECTION.FIELD`` (``--augment.p``), its
            dest the short name.
        group: an argument group to add the flags to instead of a new one.

    Examples:
        >>> from mmil.policies.config import PolicyConfig
        >>> parser = argparse.ArgumentParser()
        >>> add_dataclass_flags(parser, PolicyConfig, only=("num_inference_steps",),
        ...                     renames={"num_inference_steps": "inference_steps"})
        {'inference_steps': 'num_inference_steps'}
        >>> vars(parser.parse_args(["--inference-steps", "4"]))
        {'inference_steps': 4}
        >>> parser = argparse.ArgumentParser()
        >>> _ = add_dataclass_flags(parser, PolicyConfig, prefix="policy-", only=("horizon",))
        >>> vars(parser.parse_args(["--policy.horizon", "8"])) == vars(
        ...     parser.parse_args(["--policy-horizon", "8"]))
        True
    """
    renames = renames or {}
    choices = choices or {}
    values = values or {}
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    group = group or parser.add_argument_group(title or cls.__name__)
    dests: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        spec = _parser_for(hints[f.name])
        if f.name in skip or spec is None or (only is not None and f.name not in only):
            continue
        kwargs, metavar = spec
        short = renames.get(f.name, f.metadata.get(ALIAS, f.name) if section else f.name)
        flags = ["--" + prefix + short.replace("_", "-")]
        if prefix.endswith("-"):
            flags.append("--" + prefix[:-1] + "." + short.replace("_", "-"))
        if section:
            flags.append(f"--{section}.{f.name.replace('_', '-')}")
        dest = (prefix + short).replace("-", "_")
        help_text = docs.get(f.name, "")
        if defaults is not None or f.name in values:
            shown = values[f.name] if f.name in values else getattr(defaults, f.name)
            if isinstance(shown, tuple):
                shown = ",".join(map(str, shown)) if metavar == "A,B" else " ".join(map(str, shown))
            help_text += f" (default: {shown})"
        elif default_text is not None:
            help_text += f" (default: {default_text})"
        if f.name in choices:
            kwargs = {**kwargs, "choices": choices[f.name]}
        if metavar and f.name not in choices:  # argparse shows the choices themselves
            kwargs = {**kwargs, "metavar": metavar}
        default = values.get(f.name, argparse.SUPPRESS)
        group.add_argument(*flags, dest=dest, default=default, help=help_text, **kwargs)
        dests[dest] = short if section else f.name
    return dests


def collect_overrides(namespace: argparse.Namespace, dests: dict[str, str]) -> dict[str, Any]:
    """The fields the user set on the command line, ``{field name: value}``."""
    given = vars(namespace)
    out: dict[str, Any] = {}
    for dest, name in dests.items():
        if dest in given:
            value = given[dest]
            out[name] = tuple(value) if isinstance(value, list) else value
    return out
