"""The repository layout installs as the design card says: envs/, transforms/, trainers/ -> mmil.*."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
TOP_LEVEL = {
    "mmil": "mmil",
    "envs": "mmil.envs",
    "transforms": "mmil.transforms",
    "trainers": "mmil.trainers",
}


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _packages_on_disk() -> set[str]:
    found = set()
    for folder, package in TOP_LEVEL.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join([package, *rel.parts]))
    return found


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    missing = _packages_on_disk() - listed
    assert not missing, (
        f"add these packages to pyproject.toml [tool.setuptools] packages: {sorted(missing)}"
    )


def test_package_dir_maps_top_level_folders_into_mmil():
    mapping = _pyproject()["tool"]["setuptools"]["package-dir"]
    for folder, package in TOP_LEVEL.items():
        assert mapping[package] == folder


@pytest.mark.parametrize("package", sorted(TOP_LEVEL.values()))
def test_mapped_packages_import_from_their_folders(package):
    module = importlib.import_module(package)
    folder = next(f for f, p in TOP_LEVEL.items() if p == package)
    assert Path(module.__file__).resolve().parent.name == Path(folder).name


def test_importing_mmil_selects_a_headless_rendering_backend():
    import os

    import mmil  # noqa: F401

    assert os.environ.get("MUJOCO_GL")
