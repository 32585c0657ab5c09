"""Record one evaluation trial: an mp4 per camera (a tick sink), the action chunks sent and the env's counts."""
from __future__ import annotations

import os
from typing import Any, Mapping

import numpy as np

from diffusion_framework.common.atomic import write_json_atomically
from diffusion_framework.common.mp4 import Mp4Writer
from diffusion_framework.data.action_log import ActionLog, LoggedChunk
from diffusion_framework.env.action_queue import COUNT_KEYS
from diffusion_framework.env.tick_sinks import Tick, TickSink


class CameraVideos(TickSink):
    """An episode's sink for evaluation: `<camera>.mp4` per camera in `record_dir`, at the control rate,
    encoded tick by tick (a tick that replaces the last shows the same frames, so it adds none)."""

    def __init__(self, record_dir: str, fps: float):
        self.record_dir, self.fps = record_dir, float(fps)
        self._writers: dict[str, Mp4Writer] = {}
        self.written: dict[str, str] = {}  # {camera: file name} once the kept episode is closed

    def add(self, tick: Tick, replaces_last: bool) -> None:
        if replaces_last:
            return
        for name, frame in tick.frames.items():
            if name not in self._writers:
                os.makedirs(self.record_dir, exist_ok=True)
                self._writers[name] = Mp4Writer(os.path.join(self.record_dir, f"{name}.mp4"), self.fps)
            self._writers[name].append(frame.rgb)

    def close(self, meta: dict | None) -> dict[str, str]:
        """{camera: file name} of the videos written (none when the episode is discarded)."""
        writers, self._writers = self._writers, {}
        if meta is None:
            for writer in writers.values():
                writer.abort()
            return {}
        for writer in writers.values():
            writer.close()
        self.written = {name: os.path.basename(w.path) for name, w in sorted(writers.items())}
        return self.written


class TrialRecorder:
    """A trial's action log (data/action_log.py): each predicted chunk, its due times and what the env did with it."""

    def __init__(self, record_dir: str) -> None:
        self.record_dir = record_dir
        self.steps: list[LoggedChunk] = []

    def add_step(self, obs_time: float, timestamps: np.ndarray, actions: np.ndarray, submitted) -> None:
        """One chunk handed to the env and what it did with it (an env ``Submitted``)."""
        queued = np.zeros(len(actions), bool)
        queued[submitted.kept] = True
        self.steps.append(LoggedChunk(float(obs_time), np.asarray(timestamps, np.float64),
                                      np.asarray(actions, np.float32), queued,
                                      tuple(int(v) for v in submitted.counts.as_dict().values())))

    def write(self, summary: Mapping[str, Any], videos: Mapping[str, str], fps: float) -> dict[str, Any]:
        """Write the action log (``actions.npz``) and ``trial.json`` (naming the trial's ``videos``), each
        atomically; returns the summary."""
        ActionLog.of(self.steps, COUNT_KEYS).write(self.record_dir)
        full = {**dict(summary), "videos": dict(videos), "video_fps": float(fps)}
        write_json_atomically(os.path.join(self.record_dir, "trial.json"), full, indent=2)
        return full
