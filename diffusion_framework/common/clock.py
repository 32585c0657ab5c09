"""Clocks: wall time for hardware, simulated time for the simulation (deterministic runs)."""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import Callable


class Clock(ABC):
    @abstractmethod
    def now(self) -> float:
        """Seconds on this clock."""

    @abstractmethod
    def sleep_until(self, t: float) -> None:
        """Return once `now() >= t` (immediately if that time has passed)."""


class WallClock(Clock):
    """Unix time; `sleep_until` sleeps, finishing with a short spin for precision."""

    def __init__(self, spin_s: float = 0.001):
        self.spin_s = spin_s

    def now(self) -> float:
        return time.time()

    def sleep_until(self, t: float) -> None:
        remaining = t - time.time()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.time() < t:
            pass


class SimClock(Clock):
    """Simulated time: `now` reads the simulation, `sleep_until` advances it (stepping physics)."""

    def __init__(self, time_fn: Callable[[], float], advance_fn: Callable[[float], None]):
        self._time_fn = time_fn
        self._advance_fn = advance_fn

    def now(self) -> float:
        return float(self._time_fn())

    def sleep_until(self, t: float) -> None:
        if t > self.now():
            self._advance_fn(t)
