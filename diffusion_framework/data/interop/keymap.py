"""Which source keys become which of our keys: `--map TARGET=SOURCE[+SOURCE...]`.

A SOURCE is a key of the source dataset, optionally sliced on its last axis: `observation.state[0:6]`.
Several sources are concatenated on the last axis (1-D sources count as one column), e.g.
`robot_eef_pose=robot0_eef_pos+robot0_eef_rot_axis_angle`. Each format has default candidates per
target; the first candidate whose sources all exist is used, and a `--map` replaces the defaults of
its target (`--map TARGET=` drops the target).
"""
from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from diffusion_framework.data.interop.errors import InteropError

_SOURCE = re.compile(r"^(?P<key>[^\[\]+=]+?)(?:\[(?P<start>-?\d*):(?P<stop>-?\d*)\])?$")


@dataclass(frozen=True)
class Source:
    """One source key, optionally a slice of its last axis."""

    key: str
    columns: slice | None = None

    def __str__(self) -> str:
        if self.columns is None:
            return self.key
        start = "" if self.columns.start is None else self.columns.start
        stop = "" if self.columns.stop is None else self.columns.stop
        return f"{self.key}[{start}:{stop}]"


Expression = tuple[Source, ...]


def parse_expression(text: str) -> Expression:
    """`a+b[0:3]` -> (Source('a'), Source('b', slice(0, 3)))."""
    sources = []
    for part in text.split("+"):
        match = _SOURCE.match(part.strip())
        if match is None:
            raise InteropError(f"cannot parse source {part!r} in {text!r}; expected KEY or KEY[start:stop]")
        start, stop = match["start"], match["stop"]
        columns = None if start is None else slice(int(start) if start else None, int(stop) if stop else None)
        sources.append(Source(match["key"], columns))
    return tuple(sources)


def parse_map_args(entries: Iterable[str]) -> dict[str, Expression | None]:
    """`["robot_eef_pose=a+b", "camera_1="]` -> {target: expression, or None to drop the target}."""
    overrides: dict[str, Expression | None] = {}
    for entry in entries:
        target, sep, expression = entry.partition("=")
        if not sep or not target.strip():
            raise InteropError(f"--map {entry!r}: expected TARGET=SOURCE[+SOURCE...], "
                               "e.g. robot_eef_pose=robot0_eef_pos+robot0_eef_rot_axis_angle")
        overrides[target.strip()] = parse_expression(expression) if expression.strip() else None
    return overrides


def resolve(defaults: Mapping[str, Iterable[str]], overrides: Mapping[str, Expression | None],
            available: Iterable[str], where: str) -> dict[str, Expression]:
    """target -> the expression to use: an override (its sources must exist) or the first default
    candidate whose sources all exist; targets with neither are left out."""
    available = set(available)
    chosen: dict[str, Expression] = {}
    for target in [*defaults, *(t for t in overrides if t not in defaults)]:
        if target in overrides:
            expression = overrides[target]
            if expression is None:
                continue
            missing = [s.key for s in expression if s.key not in available]
            if missing:
                raise InteropError(f"--map {target}={'+'.join(map(str, expression))}: {where} has no key(s) "
                                   f"{missing}; its keys are {sorted(available)}")
            chosen[target] = expression
            continue
        for candidate in map(parse_expression, defaults[target]):
            if all(s.key in available for s in candidate):
                chosen[target] = candidate
                break
    return chosen


def describe(mapping: Mapping[str, Expression]) -> str:
    """'camera_0 <- camera0_rgb, robot_eef_pose <- a+b' for the command's report."""
    return ", ".join(f"{target} <- {'+'.join(map(str, expr))}" for target, expr in mapping.items())


def gather(expression: Expression, read: Callable[[str], np.ndarray]) -> np.ndarray:
    """The array an expression denotes, reading each source key with `read`."""
    parts = []
    for source in expression:
        value = np.asarray(read(source.key))
        if source.columns is not None or len(expression) > 1:
            value = value.reshape(len(value), -1) if value.ndim == 1 else value
        if source.columns is not None:
            value = value[..., source.columns]
        parts.append(value)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)


def columns_expression(key: str, columns: Iterable[int]) -> str:
    """The source expression of some columns of `key`, in the given order, each run of consecutive
    columns one slice: (0, 1, 2) -> 'key[0:3]', (3, 0, 1) -> 'key[3:4]+key[0:2]'."""
    runs: list[list[int]] = []
    for column in columns:
        if runs and column == runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([column, column + 1])
    if not runs:
        raise ValueError(f"columns_expression({key!r}): no columns")
    return "+".join(str(Source(key, slice(start, stop))) for start, stop in runs)
