"""Registry of simulated tasks: `@register_task` on a Task subclass, `make_task(name, **params)`."""
from __future__ import annotations

import importlib
import pkgutil

from diffusion_framework.sim.tasks.base import PlaceStep, Task

_REGISTRY: dict[str, type[Task]] = {}


def register_task(cls: type[Task]) -> type[Task]:
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"task name {cls.name!r} registered twice ({_REGISTRY[cls.name]} and {cls})")
    _REGISTRY[cls.name] = cls
    return cls


def _load_all() -> None:
    for mod in pkgutil.iter_modules(__path__):
        if mod.name != "base":
            importlib.import_module(f"{__name__}.{mod.name}")


def task_names() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def make_task(name: str, **params) -> Task:
    """Build the registered task `name` (the module diffusion_framework/sim/tasks/<name>.py)."""
    _load_all()
    if name not in _REGISTRY:
        raise KeyError(f"unknown sim task {name!r}; registered: {sorted(_REGISTRY)}")
    return _REGISTRY[name](**params)


__all__ = ["PlaceStep", "Task", "make_task", "register_task", "task_names"]
