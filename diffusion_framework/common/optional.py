"""Packages of the optional extras (pyproject.toml's [project.optional-dependencies]), imported where
they are needed: `require` for a feature that cannot work without one, `optional` for one that can."""
from __future__ import annotations

import importlib
from types import ModuleType


class MissingExtraError(ImportError):
    """An optional package is not installed; the message names the feature, the package and how to
    install its extra."""


def install_command(extra: str) -> str:
    """How to install one of pyproject.toml's extras into this checkout."""
    return f"pip install -e '.[{extra}]'"


def require(module: str, extra: str, feature: str) -> ModuleType:
    """`import module` (dotted names too), or a MissingExtraError: "<feature> needs <package>:
    pip install -e '.[<extra>]'"."""
    try:
        return importlib.import_module(module)
    except ImportError as err:  # kept as the cause: a package present but broken says why
        package = module.partition(".")[0]
        raise MissingExtraError(f"{feature} needs {package}: {install_command(extra)}", name=package) from err


def optional(module: str) -> ModuleType | None:
    """`import module`, or None when it is not installed."""
    try:
        return importlib.import_module(module)
    except ImportError:
        return None
