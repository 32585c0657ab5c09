"""Camera interface: `start / read -> Frame(timestamp, rgb) / stop`."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Frame:
    timestamp: float  # capture time on the env's clock (device latency already subtracted)
    rgb: np.ndarray  # (H, W, 3) uint8


def crop_to_aspect_and_resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Centre-crop `img` to the aspect ratio of `size` (H, W), then resize with INTER_AREA (never squash)."""
    h, w = img.shape[:2]
    th, tw = int(size[0]), int(size[1])
    if w * th > tw * h:  # too wide: crop columns
        cw = round(h * tw / th)
        x0 = (w - cw) // 2
        img = img[:, x0:x0 + cw]
    elif w * th < tw * h:  # too tall: crop rows
        ch = round(w * th / tw)
        y0 = (h - ch) // 2
        img = img[y0:y0 + ch]
    if img.shape[:2] != (th, tw):
        img = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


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
