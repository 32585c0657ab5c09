"""Record one evaluation trial: an mp4 per camera, the actions sent, and the env's counts."""
from __future__ import annotations

import json
import os
from fractions import Fraction
from typing import Any, Mapping, Sequence

import numpy as np

from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.env.action_queue import COUNT_KEYS


def _pyav_h264_available() -> bool:
    try:
        import av
    except ImportError:
        return False
    return "libx264" in av.codecs_available


def write_mp4(path: str, frames: Sequence[np.ndarray], fps: float) -> str:
    """Encode RGB uint8 frames (H, W, 3) as H.264 with PyAV, else MPEG-4 part 2 with OpenCV.

    Returns the codec used.
    """
    if not frames:
        raise ValueError(f"write_mp4({path}): no frames to write")
    h, w = frames[0].shape[:2]
    tmp = path + ".part.mp4"
    if _pyav_h264_available():
        import av

        # yuv420p needs even sides: pad the last row/column if needed.
        pad_h, pad_w = h % 2, w % 2
        with av.open(tmp, "w") as container:
            stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
            stream.width, stream.height, stream.pix_fmt = w + pad_w, h + pad_h, "yuv420p"
            stream.options = {"crf": "20", "preset": "veryfast"}
            for rgb in frames:
                rgb = np.pad(rgb, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge") if pad_h or pad_w else rgb
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
                container.mux(stream.encode(frame))
            container.mux(stream.encode(None))
        codec = "h264"
    else:
        import cv2

        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise OSError(f"write_mp4({path}): OpenCV could not open an mp4v writer")
        for rgb in frames:
            writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        writer.release()
        codec = "mp4v"
    os.replace(tmp, path)
    return codec


class TrialRecorder:
    """Collects a trial's predicted action chunks and counts; writes them with the episode's videos.

    The frames come from the env's own episode recording (every control tick, saved as one
    episode of the eval dir's rollout replay buffer), so the videos run at the control rate.
    """

    def __init__(self, record_dir: str) -> None:
        self.record_dir = record_dir
        self.steps: list[dict[str, Any]] = []

    def add_step(self, obs_time: float, timestamps: np.ndarray, actions: np.ndarray, submitted) -> None:
        """One chunk handed to the env and what it did with it (an env ``Submitted``)."""
        queued = np.zeros(len(actions), bool)
        queued[submitted.kept] = True
        self.steps.append({"obs_time": obs_time, "timestamps": np.asarray(timestamps, np.float64),
                           "actions": np.asarray(actions, np.float32), "queued": queued,
                           "counts": [int(v) for v in submitted.counts.as_dict().values()]})

    def write(self, summary: Mapping[str, Any], episode: Mapping[str, np.ndarray] | None = None,
              fps: float = 10.0) -> dict[str, Any]:
        """Write ``camera_k.mp4`` (from ``episode``), ``actions.npz`` and ``trial.json``; returns the summary."""
        os.makedirs(self.record_dir, exist_ok=True)
        videos = {}
        for name in sorted(k for k in (episode or {}) if k.startswith("camera_")):
            if len(episode[name]):
                write_mp4(os.path.join(self.record_dir, f"{name}.mp4"), list(episode[name]), fps)
                videos[name] = f"{name}.mp4"
        n = len(self.steps)
        horizon = max((len(s["actions"]) for s in self.steps), default=0)
        actions = np.full((n, horizon, ACTION_DIM), np.nan, np.float32)
        times = np.full((n, horizon), np.nan, np.float64)
        queued = np.zeros((n, horizon), bool)
        for i, s in enumerate(self.steps):
            actions[i, :len(s["actions"])] = s["actions"]
            times[i, :len(s["timestamps"])] = s["timestamps"]
            queued[i, :len(s["queued"])] = s["queued"]
        np.savez(os.path.join(self.record_dir, "actions.npz"),
                 obs_time=np.array([s["obs_time"] for s in self.steps], np.float64),
                 action_time=times, action=actions, queued=queued,
                 counts=np.array([s["counts"] for s in self.steps], np.int64).reshape(n, len(COUNT_KEYS)),
                 count_keys=np.array(COUNT_KEYS))
        full = {**dict(summary), "videos": videos, "video_fps": float(fps)}
        with open(os.path.join(self.record_dir, "trial.json"), "w") as f:
            json.dump(full, f, indent=2)
        return full
