"""The ``Examples:`` in the package's docstrings run, and show what they claim.

Every module of ``mmil`` (with its subpackages), ``mmil.envs``, ``mmil.transforms`` and
``mmil.trainers`` is imported
and its doctests are run; a module's examples fail here as its code drifts from them.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

PACKAGES = ("mmil", "mmil.envs", "mmil.transforms", "mmil.trainers")


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        path = importlib.import_module(package).__path__
        names.append(package)
        names += [m.name for m in pkgutil.walk_packages(path, prefix=f"{package}.")]
    return sorted(set(names))


def test_every_layer_has_examples():
    counted = {p: 0 for p in PACKAGES}
    finder = doctest.DocTestFinder()
    for name in _modules():
        tests = finder.find(importlib.import_module(name))
        package = max((p for p in PACKAGES if name == p or name.startswith(p + ".")), key=len)
        counted[package] += sum(len(t.examples) for t in tests)
    assert all(n > 0 for n in counted.values()), counted


@pytest.mark.parametrize("name", _modules())
def test_examples_run(name, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # an example that writes a file writes it here
    module = importlib.import_module(name)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    result = doctest.testmod(module, optionflags=flags, verbose=False, report=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed"
