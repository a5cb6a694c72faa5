"""Every exception missiond raises on purpose derives from one root, `missiond.errors.MissiondError`."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import missiond
from missiond.config import ConfigError
from missiond.errors import MissiondError
from missiond.options import InvalidOptionError


def _package_modules() -> list[str]:
    """Every module of the package, but the `__main__` entry points (importing one runs it)."""
    found = pkgutil.walk_packages(missiond.__path__, prefix="missiond.")
    return sorted(info.name for info in found if not info.name.endswith("__main__"))


def _exception_classes() -> list[type[BaseException]]:
    """The public exception classes each module defines (warnings are not errors; a private class is a
    control-flow signal caught in its own module)."""
    classes = []
    for name in _package_modules():
        module = importlib.import_module(name)
        for cls_name, cls in inspect.getmembers(module, inspect.isclass):
            defined_here = cls.__module__ == name and not cls_name.startswith("_")
            if defined_here and issubclass(cls, BaseException) and not issubclass(cls, Warning):
                classes.append(cls)
    return classes


def test_every_exception_class_derives_from_missiond_error() -> None:
    """No module defines an exception outside the one root."""
    classes = _exception_classes()
    assert len(classes) >= 10, "the walk found the package's exceptions"
    names = {f"{cls.__module__}.{cls.__qualname__}": cls for cls in classes}
    outside = {name for name, cls in names.items() if not issubclass(cls, MissiondError)}
    assert outside == set()


@pytest.mark.parametrize("error", [ConfigError("planner.kind", "x"), InvalidOptionError("epsilon", "x")])
def test_config_errors_keep_value_error(error: Exception) -> None:
    """Code that catches a bad value as `ValueError` still catches the configuration's errors."""
    assert isinstance(error, ValueError)
    assert isinstance(error, MissiondError)


def test_config_error_is_one_class() -> None:
    """`missiond.config.ConfigError` is the bottom layer's class, so both import paths catch each other."""
    import missiond.errors

    assert ConfigError is missiond.errors.ConfigError
