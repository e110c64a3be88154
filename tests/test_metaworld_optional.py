"""``mmil.envs.metaworld`` without the metaworld extra: it imports, and says what to install."""

from __future__ import annotations

import sys

import pytest

from mmil.envs import metaworld as mw
from mmil.errors import MissingDependencyError, UnknownVariantError


def test_building_an_env_without_metaworld_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "metaworld", None)  # import metaworld -> ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install 'mmil\[metaworld\]'"):
        mw.make_env("pick-place-v3", image_size=(24, 32))


def test_variant_names_parse_without_metaworld():
    assert mw.FactorVariant.parse("object_texture_2") == mw.FactorVariant(
        "object_texture_2", "object_texture", 2
    )
    assert len(mw.VARIANTS) == 1 + len(mw.FACTORS) * len(mw.STRENGTHS)
    with pytest.raises(UnknownVariantError, match="Valid choices: id, floor_texture_1"):
        mw.FactorVariant.parse("fog_1")


def test_a_task_factory_refuses_another_task_naming_the_factory_of_every_task():
    from mmil.errors import ConfigError

    with pytest.raises(ConfigError, match="builds task 'pick-place-v3', not 'drawer-open-v3'"):
        mw.pick_place(task="drawer-open-v3", image_size=(24, 32))
