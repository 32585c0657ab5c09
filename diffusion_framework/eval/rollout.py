"""One evaluation trial: a policy drives a ``RobotEnv`` until success, the time limit or a stop key.

The loop is the deployment loop of the paper: observe -> predict an action chunk -> send
it with the time at which each action is due (``exec_actions`` returns when the last one is
due) -> observe again. Action k of a chunk is due at obs_time + (k+1) * control_period +
latency; the env drops actions whose time has already passed, and their count is recorded.
The time limit and the stop key are checked before each chunk; the success predicate (sim)
after each one.
"""
from __future__ import annotations

import os
import select
import sys
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import torch

from diffusion_framework.data.obs import raw_obs_to_policy_obs
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.eval.recording import COUNT_KEYS, TrialRecorder
from diffusion_framework.eval.sweep import RolloutResult


@dataclass(frozen=True)
class RolloutConfig:
    """How a trial runs: its time limit (env clock seconds) and the action latency.

    ``episodes_path``: the replay buffer the env was built to save episodes into
    (``make_env(..., replay_buffer_path=...)``); each trial is saved there as one episode at
    the control rate and its camera videos are made from it. None: no episode, no video.
    """

    time_limit_s: float
    latency_s: float = 0.0
    episodes_path: str | None = None

    def __post_init__(self) -> None:
        if not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be positive, got {self.time_limit_s}")
        if not np.isfinite(self.latency_s) or self.latency_s < 0:
            raise ValueError(f"latency_s must be a finite number >= 0, got {self.latency_s}")


class StopKey:
    """Hardware stop: a key pressed at the terminal ends the trial (no-op when stdin is no tty)."""

    def __init__(self, keys: str = "s", stream=None) -> None:
        self.keys = set(keys.lower())
        self.stream = stream if stream is not None else sys.stdin
        self._saved = None

    def __enter__(self) -> "StopKey":
        if self.stream.isatty():
            import termios
            import tty

            self._saved = termios.tcgetattr(self.stream)
            tty.setcbreak(self.stream.fileno())
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream, termios.TCSADRAIN, self._saved)
            self._saved = None

    def __call__(self) -> bool:
        if self._saved is None:
            return False
        pressed = False
        while select.select([self.stream], [], [], 0)[0]:
            pressed |= os.read(self.stream.fileno(), 1).decode(errors="ignore").lower() in self.keys
        return pressed


def _success(env) -> bool | None:
    """The env's success predicate (sim), or None where there is none (hardware)."""
    verdict = env.is_success()
    return None if verdict is None else bool(verdict)


def action_timestamps(obs_time: float, n_actions: int, control_period: float, latency_s: float) -> np.ndarray:
    """When each action of a chunk is due: obs_time + (k+1) * control_period + latency."""
    return obs_time + np.arange(1, n_actions + 1, dtype=np.float64) * control_period + latency_s


def run_rollout(env, policy, shape_meta: Mapping[str, Any], case: int, cfg: RolloutConfig, *,
                seed: int, record_dir: str | None = None, episode_meta: Mapping[str, Any] | None = None,
                should_stop: Callable[[], bool] | None = None) -> RolloutResult:
    """Run one trial of ``policy`` on ``env`` from ``case``; record it into ``record_dir``."""
    generator = torch.Generator(device=policy.device).manual_seed(int(seed))
    recorder = TrialRecorder(record_dir) if record_dir else None
    env.reset(case, seed=int(seed))
    if cfg.episodes_path:
        env.start_episode({"case": int(case), **dict(episode_meta or {})})
    t_start = env.clock.now()
    dt = float(env.control_period)
    totals: Counter[str] = Counter({k: 0 for k in COUNT_KEYS})
    n_steps, end = 0, "time_limit"
    while True:
        obs = env.get_obs()
        success = _success(env)
        if success:
            end = "success"
            break
        if env.clock.now() - t_start >= cfg.time_limit_s:
            break
        if should_stop is not None and should_stop():
            end = "stop_key"
            break
        batch = {k: torch.from_numpy(np.ascontiguousarray(v)).unsqueeze(0)
                 for k, v in raw_obs_to_policy_obs(obs, shape_meta).items()}
        actions = policy.predict_action(batch, generator=generator)["action"][0].cpu().numpy().astype(np.float64)
        obs_time = float(np.asarray(obs["timestamp"])[-1])
        stamps = action_timestamps(obs_time, len(actions), dt, cfg.latency_s)
        counts = env.exec_actions(actions, stamps)  # returns once the chunk's last action is due
        totals.update({k: int(counts.get(k, 0)) for k in COUNT_KEYS})
        if recorder is not None:
            recorder.add_step(obs_time, stamps, actions, counts)
        n_steps += 1
    summary: dict[str, Any] = {"case": int(case), "seed": int(seed), "end": end, "policy_steps": n_steps,
                               "duration_s": float(env.clock.now() - t_start), **totals}
    episode = None
    if cfg.episodes_path:
        index = env.end_episode(save=True, success=bool(success),
                                extra_meta={"success_known": success is not None, "end": end})
        summary["episode"] = index
        if index is not None and recorder is not None:
            with ReplayBuffer.open(cfg.episodes_path, mode="r") as rb:
                episode = rb.get_episode(index, keys=[k for k in rb.keys() if k.startswith("camera_")])
    if recorder is not None:
        summary = recorder.write(summary, episode, fps=1.0 / dt)
    return RolloutResult(success=success, summary=summary)
