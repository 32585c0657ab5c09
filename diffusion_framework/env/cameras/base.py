"""Camera interface: `start / read -> Frame(timestamp, rgb) / stop`."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    timestamp: float  # capture time on the env's clock (device latency already subtracted)
    rgb: np.ndarray  # (H, W, 3) uint8


class Camera(ABC):
    resolution: tuple[int, int]  # (H, W) of the frames `read` returns

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def read(self) -> Frame:
        """The newest frame."""

    @abstractmethod
    def stop(self) -> None: ...

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
