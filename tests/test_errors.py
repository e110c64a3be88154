from __future__ import annotations

import pytest

from mmil import errors


def test_every_error_derives_from_the_single_root():
    classes = [
        obj
        for obj in vars(errors).values()
        if isinstance(obj, type) and issubclass(obj, Exception) and obj is not errors.MmilError
    ]
    assert classes
    assert all(issubclass(cls, errors.MmilError) for cls in classes)


def test_check_choice_names_value_and_lists_choices():
    with pytest.raises(errors.ConfigError) as info:
        errors.check_choice("method", "foo", ["original", "am"])
    assert "'foo'" in str(info.value)
    assert "original, am" in str(info.value)


def test_check_choice_accepts_a_valid_value():
    errors.check_choice("method", "am", ("original", "am"))


def test_check_choice_raises_the_requested_subclass():
    with pytest.raises(errors.UnknownTaskError):
        errors.check_choice("task", "fly", ["pick"], errors.UnknownTaskError)


def test_config_errors_are_value_errors_for_generic_handlers():
    assert issubclass(errors.ConfigError, ValueError)
    assert issubclass(errors.DatasetError, ValueError)
