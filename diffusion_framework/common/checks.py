"""The range checks of the settings schemas: `check(settings, RULE, "key", ...)` in a `__post_init__`.

A broken rule is a ValueError of one line naming the key, its value and what it expects,
`grad_clip_norm=nan: expected null or a finite number > 0`; `diffusion_framework.configs.validate`
prefixes it with where the schema sits in the composed config (`training.`).
"""
from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple


class Rule(NamedTuple):
    ok: Callable[[Any], bool]
    expected: str


def _finite_positive(value) -> bool:
    return math.isfinite(value) and value > 0


COUNT = Rule(lambda v: v >= 1, "a whole number >= 1")
COUNT_OR_NULL = Rule(lambda v: v is None or v >= 1, "null or a whole number >= 1")
INDEX = Rule(lambda v: v >= 0, "a whole number >= 0")
POSITIVE = Rule(_finite_positive, "a finite number > 0")
POSITIVE_OR_NULL = Rule(lambda v: v is None or _finite_positive(v), "null or a finite number > 0")
FRACTION = Rule(lambda v: 0 <= v < 1, "a fraction in [0, 1)")


def fail(key: str, value: Any, expected: str) -> None:
    """Raise the one-line ValueError `<key>=<value>: expected <expected>`."""
    raise ValueError(f"{key}={'null' if value is None else value!r}: expected {expected}")


def check(settings: Any, rule: Rule, *keys: str) -> None:
    """Refuse the first of `settings`' `keys` whose value breaks `rule`."""
    for key in keys:
        value = getattr(settings, key)
        if not rule.ok(value):
            fail(key, value, rule.expected)
