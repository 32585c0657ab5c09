"""One evaluation trial: a policy drives a ``RobotEnv`` until success, the time limit or a stop key.

The loop is the deployment loop of the paper: observe -> predict an action chunk -> hand it to
the env with the time at which each action is due (``submit_actions`` returns at once) -> let
the env run until the next observation -> observe again. Action k of a chunk is due at
obs_time + (k+1) * control_period + the arm's command latency + ``latency_s``, as teleoperation
stamps the targets it records; the env drops actions whose command time has already passed,
and their counts are recorded. By default the next observation comes when the chunk's
last action is due; with ``actions_per_inference`` it comes earlier, and the policy thinks while
the rest of the chunk runs (on hardware; the simulation's clock stands still while the policy
thinks unless ``inference_s`` charges that time to it, and ``network_s`` a policy server's round
trip). The policy may be a `RemotePolicy` (remote/client.py), served by another machine: the loop is
the same, and its measured round trips are reported. The time limit and the stop key are checked
before each chunk; the success predicate (sim) after each one.
"""
from __future__ import annotations

import os
import select
import sys
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np
import torch

from diffusion_framework.data.obs import raw_obs_to_policy_obs
from diffusion_framework.env.tick_sinks import TickSink
from diffusion_framework.eval.recording import CameraVideos, TrialRecorder
from diffusion_framework.eval.sweep import RolloutResult


@dataclass
class RolloutConfig:
    """How a trial runs (eval_real.yaml's `rollout.*`).

    ``time_limit_s``: env clock seconds (None: the task's). ``latency_s``: added to every action's
    due time, obs_time + (k+1) / control_hz + env.latency.robot_action_s + this.
    ``actions_per_inference``: observe again once this many of a chunk's actions are due (the
    rest keep running while the policy thinks, until the next chunk replaces them); None: the
    whole chunk. ``inference_s`` (simulation only): simulated seconds each inference takes, during
    which the world and the queued actions run on: 0 (the clock stands still), a figure, or
    "measured" (the policy's own wall time); with env.latency.* and the cameras' latency_s the sim
    shows what hardware would, dropped actions included. ``network_s`` (simulation only): simulated
    seconds a policy server's round trip adds to each inference (the network's share; a remote policy's
    own inference time is what ``inference_s`` charges): 0, a figure (rehearse a remote deployment with
    a local policy), or "measured" (the round trip measured per inference; a remote policy only).
    ``record_video``: every trial is saved as
    one episode (at the control rate) of the replay buffer at ``episodes_path``, which evaluation
    sets to <eval_dir>/rollouts.zarr, and its camera videos are encoded tick by tick beside it.
    """

    time_limit_s: Optional[float] = None
    latency_s: float = 0.0
    actions_per_inference: Optional[int] = None
    inference_s: Any = 0.0
    network_s: Any = 0.0
    record_video: bool = True
    episodes_path: Optional[str] = None

    def __post_init__(self) -> None:
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be positive, got {self.time_limit_s}")
        if not np.isfinite(self.latency_s) or self.latency_s < 0:
            raise ValueError(f"latency_s must be a finite number >= 0, got {self.latency_s}")
        if self.actions_per_inference is not None and self.actions_per_inference < 1:
            raise ValueError(f"actions_per_inference must be >= 1 or null, got {self.actions_per_inference}")
        for key in ("inference_s", "network_s"):
            value = getattr(self, key)
            if value != "measured" and not (isinstance(value, (int, float)) and not isinstance(value, bool)
                                            and np.isfinite(value) and value >= 0):
                raise ValueError(f"{key} must be 'measured' or a number of seconds >= 0, got {value!r}")

    def for_trials(self, task_time_limit_s: float, episodes_path: str | None) -> "RolloutConfig":
        """This config with the task's time limit where it has none, and where episodes go (None: nowhere)."""
        return replace(self, time_limit_s=self.time_limit_s or task_time_limit_s,
                       episodes_path=episodes_path if self.record_video else None)

    def charged_inference_s(self, measured_s: float) -> float:
        """Simulated seconds to charge for one inference that took `measured_s` of wall time."""
        return measured_s if self.inference_s == "measured" else float(self.inference_s)

    def charged_network_s(self, measured_s: float) -> float:
        """Simulated seconds to charge for one round trip to a policy server measured at `measured_s`
        (0 for a local policy)."""
        return measured_s if self.network_s == "measured" else float(self.network_s)

    def next_observation(self, stamps: np.ndarray, kept: np.ndarray, now: float, period: float) -> float:
        """When to observe again after handing over a chunk due at `stamps` (of which `kept` queued)."""
        if not len(kept):
            return now + period  # nothing to run: the arm holds for one period
        if self.actions_per_inference:
            return max(float(stamps[min(self.actions_per_inference, len(stamps)) - 1]), now)
        return max(float(stamps[kept[-1]]), now)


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


def _network_summary(round_trips: Sequence[Any]) -> dict[str, float]:
    """A remote policy's round trips in a trial's summary (nothing for a local policy)."""
    if not round_trips:
        return {}
    network = [t.network_s for t in round_trips]
    return {"network_ms_mean": 1e3 * float(np.mean(network)), "network_ms_max": 1e3 * float(np.max(network)),
            "clock_offset_ms": 1e3 * float(np.median([t.offset_s for t in round_trips]))}


def run_rollout(env, policy, shape_meta: Mapping[str, Any], case: int, cfg: RolloutConfig, *,
                seed: int, record_dir: str | None = None, episode_meta: Mapping[str, Any] | None = None,
                should_stop: Callable[[], bool] | None = None, sinks: Sequence[TickSink] = (),
                on_chunk: Callable[[float, np.ndarray, np.ndarray, Any], None] | None = None,
                pause: Callable[[], None] | None = None) -> RolloutResult:
    """Run one trial of ``policy`` on ``env`` from ``case``; record it into ``record_dir``. The summary
    carries ``episode_meta``'s ``arranger`` (who set the trial's scene) where it names one.

    A policy whose ``last_round_trip`` is set after each chunk (a `RemotePolicy`) has the network's
    share of each call charged as ``cfg.network_s`` says and the rest as ``cfg.inference_s`` says; its
    summary adds ``network_ms_mean``/``_max`` and ``clock_offset_ms`` (the server's clock minus this one's,
    the median estimate). ``inference_ms_*`` is the whole call either way.

    For deploy.py (none of them is used by evaluation): ``sinks`` get the episode's ticks beside the
    env's own (when ``cfg.episodes_path`` records it); ``on_chunk(obs_time, stamps, actions, submitted)``
    sees each chunk once it is handed to the env; ``pause()``, called before each observation, returns
    when the rollout may go on (it holds the arm meanwhile), and the time it took is not counted
    against the time limit."""
    if cfg.time_limit_s is None:
        raise ValueError("run_rollout: the RolloutConfig has no time limit (RolloutConfig.for_trials gives the task's)")
    if cfg.network_s == "measured" and not hasattr(policy, "last_round_trip"):
        raise ValueError("rollout.network_s='measured' charges the round trip measured to a policy server, and this "
                         "policy runs here: give seconds (e.g. 0.05) to rehearse one, or deploy with policy_server=")
    generator = torch.Generator(device=policy.device).manual_seed(int(seed))
    recorder = TrialRecorder(record_dir) if record_dir else None
    dt = float(env.control_period)
    videos = CameraVideos(record_dir, fps=1.0 / dt) if record_dir and cfg.episodes_path else None
    env.reset(case, seed=int(seed))
    if cfg.episodes_path:
        env.start_episode({"case": int(case), **dict(episode_meta or {})},
                          sinks=[*([videos] if videos else []), *sinks])
    t_start = env.clock.now()
    inference_s: list[float] = []
    round_trips: list = []  # a remote policy's RoundTrip per chunk (remote/client.py)
    end = "time_limit"
    while True:
        if pause is not None:
            paused_at = env.clock.now()
            pause()
            t_start += env.clock.now() - paused_at
        obs = env.get_obs(policy.n_obs_steps)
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
        wall = time.perf_counter()
        actions = policy.predict_action(batch, generator=generator)["action"][0].cpu().numpy().astype(np.float64)
        inference_s.append(time.perf_counter() - wall)
        trip = getattr(policy, "last_round_trip", None)  # a remote policy's: the network's share of the call
        network = min(trip.network_s, inference_s[-1]) if trip is not None else 0.0
        if trip is not None:
            round_trips.append(trip)
        charged = cfg.charged_inference_s(inference_s[-1] - network) + cfg.charged_network_s(network)
        if charged:
            env.run_until(env.clock.now() + charged)  # the world and the queued actions run on meanwhile
        obs_time = float(np.asarray(obs["timestamp"])[-1])
        stamps = action_timestamps(obs_time, len(actions), dt, env.robot_action_latency_s + cfg.latency_s)
        submitted = env.submit_actions(actions, stamps)
        if recorder is not None:
            recorder.add_step(obs_time, stamps, actions, submitted)
        if on_chunk is not None:
            on_chunk(obs_time, stamps, actions, submitted)
        env.run_until(cfg.next_observation(stamps, submitted.kept, env.clock.now(), dt))
    env.cancel_actions()
    arranged = {"arranger": str(episode_meta["arranger"])} if episode_meta and "arranger" in episode_meta else {}
    summary: dict[str, Any] = {"case": int(case), **arranged, "seed": int(seed), "end": end,
                               "policy_steps": len(inference_s),
                               "duration_s": float(env.clock.now() - t_start), **env.stats.counts.as_dict(),
                               "inference_ms_mean": 1e3 * float(np.mean(inference_s)) if inference_s else 0.0,
                               "inference_ms_max": 1e3 * float(np.max(inference_s)) if inference_s else 0.0,
                               **_network_summary(round_trips)}
    if cfg.episodes_path:
        summary["episode"] = env.end_episode(save=True, success=bool(success),
                                             extra_meta={"success_known": success is not None, "end": end})
    if recorder is not None:
        summary = recorder.write(summary, videos.written if videos else {}, fps=1.0 / dt)
    return RolloutResult(success=success, summary=summary)
