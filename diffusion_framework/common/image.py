"""Images brought to a size without squashing them: what cameras deliver and imported videos decode to."""
from __future__ import annotations

import cv2
import numpy as np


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
