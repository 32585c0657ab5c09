"""Demonstration collection: teleop -> RobotEnv -> replay buffer, one episode per case, with a summary."""
from __future__ import annotations

import io
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
from omegaconf import MISSING
from tqdm import tqdm

from diffusion_framework.common.checks import COUNT, COUNT_OR_NULL, INDEX, check
from diffusion_framework.data.contract import POSE, PWM
from diffusion_framework.env.env import RobotEnv, send_target
from diffusion_framework.env.episode_recording import EpisodeStats
from diffusion_framework.env.teleop.base import Teleop, TeleopEvent


@dataclass
class CollectionSummary:
    saved: int = 0
    discarded_by_operator: int = 0
    discarded_failed: int = 0  # failed the success predicate (scripted demos) or timed out
    interrupted: bool = False  # Ctrl-C / SIGTERM: the episode in flight was discarded
    quit: bool = False
    lengths: list[int] = field(default_factory=list)  # steps of each saved episode
    stats: EpisodeStats = field(default_factory=EpisodeStats)  # every recorded episode's counts, summed
    clock_seconds: float = 0.0
    wall_seconds: float = 0.0

    def add_episode(self, stats: EpisodeStats, clock_seconds: float, wall_seconds: float) -> None:
        """Count a recorded episode (saved or not): its stats and how long it took."""
        self.stats.add(stats)
        self.clock_seconds += clock_seconds
        self.wall_seconds += wall_seconds

    def as_dict(self) -> dict:
        ticks = self.stats.ticks
        return {
            "saved": self.saved, "discarded_by_operator": self.discarded_by_operator,
            "discarded_failed": self.discarded_failed, "interrupted": self.interrupted,
            "mean_length_steps": float(np.mean(self.lengths)) if self.lengths else 0.0,
            **self.stats.as_dict(),
            "control_rate_hz": ticks / self.clock_seconds if self.clock_seconds else 0.0,
            "wall_ticks_per_s": ticks / self.wall_seconds if self.wall_seconds else 0.0,
        }

    def render(self) -> str:
        from rich.console import Console  # noqa: PLC0415
        from rich.table import Table  # noqa: PLC0415

        table = Table(title="collection summary")
        table.add_column("metric")
        table.add_column("value", justify="right")
        for k, v in self.as_dict().items():
            table.add_row(k, f"{v:.2f}" if isinstance(v, float) else str(v))
        out = io.StringIO()
        Console(file=out, width=80, color_system=None).print(table)
        return out.getvalue()


class _InterruptBetweenTicks:
    """Ctrl-C or SIGTERM while collecting ends the loop at the next control tick, not wherever the
    signal lands: a KeyboardInterrupt raised inside a ctypes call (MuJoCo's renderer) arrives as
    ctypes.ArgumentError, and one inside an episode write would cut it short. `check()` raises
    KeyboardInterrupt once a signal came; a second signal raises at once, for a loop that hangs."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested: int | None = None
        self._old: dict[int, object] = {}

    def __enter__(self):
        try:
            self._old = {s: signal.signal(s, self._on_signal) for s in self.SIGNALS}
        except ValueError:  # not the main thread: signals keep their handlers
            self._old = {}
        return self

    def _on_signal(self, signum, frame):
        if self.requested is not None:
            raise KeyboardInterrupt(f"signal {signum} (twice)")
        self.requested = signum

    def check(self) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt(f"signal {self.requested}")

    def __exit__(self, *exc):
        for s, old in self._old.items():
            signal.signal(s, old)


def _read_action(env: RobotEnv, teleop: Teleop) -> tuple[np.ndarray, np.ndarray | None, frozenset]:
    """Read the device once: its target, or (clutch engaged) the held pose with its gripper command;
    and the device's injected perturbation of the executed position (None: none)."""
    cmd = teleop.read(env.robot_state())
    action = env.hold_action()
    if cmd.target_pose is not None:
        action[POSE] = cmd.target_pose
    action[PWM] = cmd.gripper_pwm
    return action, cmd.perturbation, cmd.events


def _send(env: RobotEnv, action: np.ndarray, perturbation: np.ndarray | None, realtime: bool,
          wall_start: float) -> None:
    send_target(env, action, perturbation)
    if realtime:  # simulated time advances instantly; a person needs it paced at wall speed
        time.sleep(max(0.0, env.control_period - (time.monotonic() - wall_start)))


def run_episode(env: RobotEnv, teleop: Teleop, case: int, meta: dict, summary: CollectionSummary, *,
                seed: int, discard_failed: bool, time_limit_s: float, realtime: bool = False,
                check_interrupt: Callable[[], None] = lambda: None) -> None:
    """Reset to `case` (on hardware: home the arm and ask for the case to be arranged); the operator
    may move the arm before pressing start; record until save, discard, quit or the task's time
    limit; then save or discard and update `summary`. `check_interrupt` runs before every tick (it
    raises KeyboardInterrupt to stop)."""
    env.home()  # where a home pose is configured (hardware); the sim resets instead
    env.reset(case, seed=seed)
    if prompt := env.scene.prompt(case):  # hardware: a person arranges the case while the arm waits
        tqdm.write(f"{prompt}, then start recording")
    teleop.reset(seed=seed)
    marked_success, outcome = False, None
    t0 = wall0 = 0.0
    while outcome is None:
        check_interrupt()
        wall = time.monotonic()
        action, perturbation, events = _read_action(env, teleop)
        if TeleopEvent.QUIT in events:
            summary.quit = True
            if not env.recording:
                return
            outcome = "discard"
            break
        if TeleopEvent.START in events and not env.recording:
            env.start_episode(meta)
            t0, wall0 = env.clock.now(), wall
        _send(env, action, perturbation, realtime, wall)
        if not env.recording:
            continue
        marked_success |= TeleopEvent.SUCCESS in events
        if TeleopEvent.DISCARD in events:
            outcome = "discard"
        elif TeleopEvent.SAVE in events:
            outcome = "save"
        elif env.clock.now() - t0 >= time_limit_s:
            outcome = "timeout"
    summary.add_episode(env.stats, env.clock.now() - t0, time.monotonic() - wall0)
    success = marked_success or bool(env.is_success())
    length = env.episode_length
    if outcome == "discard":
        env.end_episode(save=False)
        summary.discarded_by_operator += 1
    elif (discard_failed or outcome == "timeout") and not success:
        env.end_episode(save=False)
        summary.discarded_failed += 1
    else:
        env.end_episode(save=True, success=success)
        summary.saved += 1
        summary.lengths.append(length)


def collect(env: RobotEnv, teleop: Teleop, n_episodes: int, operator: str, *, start_case: int = 0,
            seed: int = 0, progress: bool = True, max_attempts: int | None = None,
            extra_meta: dict | None = None) -> CollectionSummary:
    """Save `n_episodes` episodes, cycling through the task's cases (a discarded case is retried, so
    every case gets its share), giving up after `max_attempts` episodes (default 3 * n + 10). Episode
    seeds derive from `seed`; the teleop says whether failed episodes are dropped and time is paced.

    Ctrl-C or SIGTERM discards only the episode in flight (saved ones are already on disk); the
    robot is stopped on every way out.
    """
    if not operator or operator == "???":
        raise ValueError("collect: operator is required (e.g. operator=alice); it is stored with every episode")
    if not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes!r}: expected a whole number >= 1")
    summary = CollectionSummary()
    n_cases = env.task.n_cases if env.task else 1
    time_limit = env.task.time_limit_s if env.task else float("inf")
    max_attempts = 3 * n_episodes + 10 if max_attempts is None else max_attempts
    bar = tqdm(total=n_episodes, desc=f"collect {env.task.name if env.task else ''}", disable=not progress)
    with _InterruptBetweenTicks() as interrupt:
        try:
            teleop.start()
            attempt = 0
            while summary.saved < n_episodes and attempt < max_attempts and not summary.quit:
                case = (start_case + summary.saved) % n_cases
                meta = {"operator": operator, "case": case, **(extra_meta or {})}
                saved_before = summary.saved
                run_episode(env, teleop, case, meta, summary, seed=seed * 1_000_003 + attempt,
                            discard_failed=teleop.discard_failed, time_limit_s=time_limit, realtime=teleop.realtime,
                            check_interrupt=interrupt.check)
                attempt += 1
                bar.update(summary.saved - saved_before)
                bar.set_postfix(case=case, discarded=summary.discarded_by_operator + summary.discarded_failed)
        except KeyboardInterrupt:
            summary.interrupted = True
            if env.recording:
                env.end_episode(save=False)
        finally:
            bar.close()
            env.robot.stop()
            teleop.stop()
    return summary


@dataclass
class CollectConfig:
    """collect.yaml's settings (`python collect.py operator=alice n_episodes=100`), beside its `env`, `task`
    and `teleop` groups (each checked where it is built)."""

    env: Any = MISSING
    task: Any = MISSING
    teleop: Any = MISSING
    operator: str = MISSING          # who teleoperates; stored with every episode
    # who arranges each case (stored with every episode); null: the operator (the sim: sim)
    arranger: Optional[str] = None
    n_episodes: int = 10             # episodes to SAVE (discarded ones are retried on the same case)
    start_case: int = 0              # cases cycle start_case, start_case+1, ... modulo task.n_cases
    seed: int = 0                    # episode seeds (the scene's jitter, the expert's variation) derive from it
    max_attempts: Optional[int] = None  # give up after this many episodes (null: 3 * n_episodes + 10)
    dataset_path: Optional[str] = "${task.dataset_path}"
    progress: bool = True

    def __post_init__(self) -> None:
        check(self, COUNT, "n_episodes")
        check(self, COUNT_OR_NULL, "max_attempts")
        check(self, INDEX, "start_case", "seed")


def run_collect(cfg) -> CollectionSummary:
    """What `collect.py` does: build env + teleop from the composed config, collect, print the summary."""
    from diffusion_framework.env.factory import make_env, make_teleop  # noqa: PLC0415

    with make_env(cfg.env, cfg.task, replay_buffer_path=cfg.dataset_path) as env:
        teleop = make_teleop(cfg.teleop, env)
        if teleop.help():
            print(teleop.help())  # noqa: T201 - operator instructions
        arranger = cfg.arranger or ("sim" if env.scene.simulated else str(cfg.operator))
        summary = collect(env, teleop, cfg.n_episodes, str(cfg.operator), start_case=cfg.start_case,
                          seed=cfg.seed, progress=cfg.progress, max_attempts=cfg.max_attempts,
                          extra_meta={"arranger": str(arranger)})
    print(summary.render())  # noqa: T201 - the CLI's result
    return summary
