"""Offscreen MuJoCo camera of a shared Simulation, with optional simulated latency."""
from __future__ import annotations

from collections import deque

from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.sim.simulation import Simulation


class SimCamera(Camera):
    """Renders on every `read`. With `latency_s > 0` it returns the newest frame rendered at least
    `latency_s` ago (stamped with its capture time), as a real camera's pipeline delay would."""

    def __init__(self, sim: Simulation, name: str, latency_s: float = 0.0):
        if not sim.can_render:
            raise ValueError(f"SimCamera {name!r}: the simulation was built in state-only mode (render=False)")
        if latency_s < 0:
            raise ValueError(f"SimCamera {name!r}: latency_s must be >= 0, got {latency_s}")
        self.sim = sim
        self.name = name
        self.latency_s = float(latency_s)
        self.resolution = sim.spec.image_size
        self._pending: deque[Frame] = deque()

    def start(self) -> None:
        self._pending.clear()

    def read(self) -> Frame:
        now = self.sim.time
        if self._pending and self._pending[-1].timestamp > now:  # the simulation was reset
            self._pending.clear()
        self._pending.append(Frame(now, self.sim.render(self.name)))
        while len(self._pending) > 1 and self._pending[1].timestamp <= now - self.latency_s + 1e-9:
            self._pending.popleft()
        return self._pending[0]

    def stop(self) -> None:
        self._pending.clear()
