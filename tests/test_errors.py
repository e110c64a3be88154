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


def test_check_field_types_names_class_field_value_and_expected_type():
    import dataclasses

    @dataclasses.dataclass
    class Cfg:
        views: tuple[str, ...] = ("head",)
        size: tuple[int, int] = (1, 2)
        rate: float = 1.0
        name: str | None = None

    with pytest.raises(
        errors.ConfigError, match=r"Cfg.views must be a list of str values, got \(1,\)"
    ):
        errors.check_field_types(Cfg(views=(1,)))
    with pytest.raises(
        errors.ConfigError, match=r"Cfg.size must be a list of 2 values \(int, int\)"
    ):
        errors.check_field_types(Cfg(size=(1,)))
    with pytest.raises(errors.ConfigError, match="Cfg.rate must be a finite float, got nan"):
        errors.check_field_types(Cfg(rate=float("nan")))
    with pytest.raises(errors.ConfigError, match="Cfg.name must be a str or null, got 3"):
        errors.check_field_types(Cfg(name=3))
    errors.check_field_types(Cfg(name="x"))


def test_output_path_and_lock_errors_are_os_and_runtime_errors():
    assert issubclass(errors.OutputPathError, OSError)
    assert issubclass(errors.LockedError, RuntimeError)
    assert errors.TrainingInterrupted("stopped", 15).signum == 15


@pytest.mark.parametrize(
    ("raised", "code", "stderr"),
    [
        (errors.ConfigError("bad value 'x'"), 2, "error: bad value 'x'"),
        (
            errors.TrainingInterrupted("stopped at step 3", 15),
            143,
            "interrupted: stopped at step 3",
        ),
        (KeyboardInterrupt(), 130, "interrupted: nothing was written"),
    ],
)
def test_run_cli_maps_errors_to_exit_codes_on_stderr(capsys, raised, code, stderr):
    def body() -> int:
        raise raised

    assert errors.run_cli(body) == code
    out = capsys.readouterr()
    assert out.err.strip() == stderr and not out.out


def test_run_cli_returns_the_body_code_and_lets_bugs_through():
    assert errors.run_cli(lambda: 1) == 1
    with pytest.raises(ZeroDivisionError):
        errors.run_cli(lambda: 1 // 0)
