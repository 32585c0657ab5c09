"""RobotEnv: one wrapper for collection and evaluation over a Robot, its cameras and a Clock."""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields

import numpy as np

from diffusion_framework.common.clock import Clock
from diffusion_framework.data.contract import POSE, POSITION, PWM, ROTATION
from diffusion_framework.env.action_queue import ActionCounts, schedule_actions
from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.env.config import EnvSettings
from diffusion_framework.env.homing import homing_path
from diffusion_framework.env.tick_sinks import EpisodeWriter, Tick, TickSink
from diffusion_framework.env.robots.base import Robot, RobotState
from diffusion_framework.env.safety import UnsafeActionError, clamp_pwm, clamp_target
from diffusion_framework.env.scene import OperatorScene, Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TaskInfo:
    """The task facts hardware uses too: how many cases, how long an episode may run, the image size."""

    name: str
    n_cases: int
    time_limit_s: float
    image_size: tuple[int, int]
    dataset_path: str | None = None


@dataclass
class EpisodeStats:
    """What happened in the episode in flight, counted (every field a count: `add` sums them all); the
    saved episode's metadata stores them (`as_meta`)."""

    counts: ActionCounts = field(default_factory=ActionCounts)
    late_frames: int = 0  # a camera's newest frame was older than one control period at a tick
    repeated_frames: int = 0  # a camera delivered no new frame since the previous tick
    missed_ticks: int = 0  # control ticks the loop was too late for (wall clock)
    ticks: int = 0

    def add(self, other: EpisodeStats) -> None:
        """Add every count of `other` to these."""
        for f in fields(self):
            mine = getattr(self, f.name)
            if isinstance(mine, ActionCounts):
                mine.add(getattr(other, f.name))
            else:
                setattr(self, f.name, mine + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        """Every count by name, the action counts' flattened in."""
        out: dict[str, int] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out.update(value.as_dict() if isinstance(value, ActionCounts) else {f.name: value})
        return out

    def as_meta(self, seconds: float) -> dict:
        """The episode metadata's stats (their stored keys), after `seconds` of recording on the env's clock."""
        return {"action_counts": self.counts.as_dict(), "late_frames": self.late_frames,
                "repeated_frames": self.repeated_frames, "missed_ticks": self.missed_ticks,
                "control_rate_hz": self.ticks / max(seconds, 1e-9)}


@dataclass(frozen=True)
class Submitted:
    """What `submit_actions` did with a chunk."""

    kept: np.ndarray  # positions in the chunk of the actions queued, in the order they will be sent
    counts: ActionCounts  # this chunk's drops; superseded: the older chunk's unsent actions it replaced


@dataclass
class _Recording:
    """The episode being recorded: its metadata, its sinks, when it started (env clock), how many ticks they got."""

    meta: dict
    sinks: list[TickSink]
    started: float
    ticks: int = 0
    last_time: float = float("-inf")

    def close(self, end_meta: dict | None) -> list:
        """Close every sink: kept (with the episode's metadata and `end_meta`), or discarded (None). The
        first error is raised once all are closed."""
        meta = None if end_meta is None else {**self.meta, **end_meta}
        results, errors = [], []
        for sink in self.sinks:
            try:
                results.append(sink.close(meta))
            except Exception as exc:  # noqa: BLE001 - the other sinks still close
                results.append(None)
                errors.append(exc)
        if errors:
            raise errors[0]
        return results


@dataclass(frozen=True)
class _Queued:
    send_at: float  # when it is handed to the robot
    due: float  # when the arm should be at the target
    action: np.ndarray
    perturbation: np.ndarray | None


class RobotEnv:
    """`reset(case) -> obs`, `get_obs()`, `submit_actions` / `run_until` (or the blocking
    `exec_actions`), `home()`, recording, safety.

    `scene` puts the table in a case and judges success: the simulation's `SimScene`, or on hardware
    an `OperatorScene` (a person arranges the case, people judge success). Every control tick the
    env polls the robot state and each camera into short timestamped histories; `get_obs` aligns the robot state to each
    frame's capture time. Queued actions are sent at their times by whoever runs the loop: the
    caller's `run_until` (simulation: time stands still in between) or, with `control_thread`
    (hardware), a thread of the env's own, so the arm keeps moving while the policy thinks.
    """

    def __init__(self, robot: Robot, cameras: dict[str, Camera], clock: Clock, *, settings: EnvSettings | None = None,
                 scene: Scene | None = None, task: TaskInfo | None = None, replay_buffer=None,
                 camera_setup: str = "default", history_len: int = 64, control_thread: bool = False):
        self.robot, self.cameras, self.clock = robot, dict(cameras), clock
        self.settings = settings or EnvSettings()
        self.scene = scene or OperatorScene()
        self.control_period = 1.0 / self.settings.control_hz
        self.action_horizon_s = float(self.settings.action_horizon_s)
        self.robot_action_latency_s = float(self.settings.latency.robot_action_s)
        self.robot_obs_latency_s = float(self.settings.latency.robot_obs_s)
        self.safety = self.settings.safety
        self.task = task
        self.camera_setup = camera_setup
        self.seed = int(self.settings.seed)
        self._replay_buffer = replay_buffer  # a ReplayBuffer, a path or None
        self._owns_buffer = False
        self._states: deque[RobotState] = deque(maxlen=history_len)
        self._frames: dict[str, deque[Frame]] = {k: deque(maxlen=history_len) for k in self.cameras}
        self._recording: _Recording | None = None
        self._last_target: np.ndarray | None = None  # the last target recorded ...
        self._last_sent: np.ndarray | None = None  # ... and sent (they differ only under noise injection)
        self._last_pwm: float | None = None
        self._episodes_reset = 0
        self.case: int | None = None
        self.stats = EpisodeStats()
        self.home_config = self.settings.home
        self._queue: deque[_Queued] = deque()
        self._next_tick = float("inf")  # no control ticks before the first reset
        self._lock = threading.RLock()
        self._control_error: BaseException | None = None
        self._closing = threading.Event()
        self._wake = threading.Event()  # set by submit_actions and close: the control thread looks again
        self._control_thread: threading.Thread | None = None
        self.robot.connect()
        for cam in self.cameras.values():
            cam.start()
        if isinstance(replay_buffer, (str, bytes)) or hasattr(replay_buffer, "__fspath__"):
            # open now: a buffer locked by another writer fails before anyone records an episode
            from diffusion_framework.data.replay_buffer import ReplayBuffer  # noqa: PLC0415

            self._replay_buffer = ReplayBuffer.create_or_open(str(replay_buffer))
            self._owns_buffer = True
        if control_thread:
            self._control_thread = threading.Thread(target=self._control_loop, daemon=True, name="robot-env-control")
            self._control_thread.start()

    # ---- the control thread (hardware) ----------------------------------------------------------
    def _control_loop(self) -> None:
        """Poll at every tick and send queued actions at their times until close(); an error stops
        the arm and is raised in the caller's next env call."""
        try:
            while not self._closing.is_set():
                with self._lock:
                    self._run_due(self.clock.now())
                    wake = min(self._next_event(), self.clock.now() + self.control_period)
                self._wake.wait(max(0.0, wake - self.clock.now()))
                self._wake.clear()
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread
            self._control_error = err
            self.robot.stop()

    @contextmanager
    def device_access(self):
        """Keep the control thread off the devices while the caller talks to them directly
        (latency calibration)."""
        with self._lock:
            yield

    def _raise_control_error(self) -> None:
        if self._control_error is not None:
            raise RuntimeError(f"RobotEnv control thread failed: {self._control_error!r}") from self._control_error

    # ---- observation -------------------------------------------------------------------------
    def _poll(self) -> None:
        state = self.robot.get_state()
        if not (np.all(np.isfinite(state.eef_pose)) and np.isfinite(state.gripper_pwm)):
            raise UnsafeActionError(f"robot reported a non-finite state: pose={state.eef_pose}, pwm={state.gripper_pwm}")
        if self.robot_obs_latency_s:
            state = RobotState(state.timestamp - self.robot_obs_latency_s, state.eef_pose, state.gripper_pwm)
        self._states.append(state)
        now = self.clock.now()
        for name, cam in self.cameras.items():
            frame = cam.read()
            history = self._frames[name]
            if history and frame.timestamp <= history[-1].timestamp:
                self.stats.repeated_frames += 1
            elif now - frame.timestamp > self.control_period:
                self.stats.late_frames += 1
            if not history or frame.timestamp > history[-1].timestamp:
                history.append(frame)

    @staticmethod
    def _at_or_before(items, t: float):
        """The newest item whose timestamp is <= t (the oldest one if none is)."""
        best = items[0]
        for item in items:
            if item.timestamp <= t + 1e-9:
                best = item
            else:
                break
        return best

    def _reference_times(self, n_steps: int) -> np.ndarray:
        source = self._frames[next(iter(self.cameras))] if self.cameras else self._states
        times = [x.timestamp for x in list(source)[-n_steps:]]
        return np.array([times[0]] * (n_steps - len(times)) + times, np.float64)

    def _aligned(self, t: float) -> tuple[RobotState, dict[str, Frame]]:
        """The robot state and each camera's frame at (the newest at or before) time `t`."""
        return (self._at_or_before(self._states, t),
                {name: self._at_or_before(self._frames[name], t) for name in self.cameras})

    def get_obs(self, n_steps: int = 1) -> dict[str, np.ndarray]:
        """The last `n_steps` frames per camera (a policy's n_obs_steps), the robot state at each frame's
        capture time, and those times."""
        if n_steps < 1:
            raise ValueError(f"RobotEnv.get_obs: n_steps must be >= 1, got {n_steps}")
        with self._lock:
            self._raise_control_error()
            if not self._states:
                raise RuntimeError("RobotEnv.get_obs before reset()")
            times = self._reference_times(n_steps)
            steps = [self._aligned(t) for t in times]
        obs = {name: np.stack([frames[name].rgb for _, frames in steps]) for name in self.cameras}
        obs["robot_eef_pose"] = np.stack([state.eef_pose for state, _ in steps]).astype(np.float32)
        obs["robot_gripper_pwm"] = np.array([[state.gripper_pwm] for state, _ in steps], np.float32)
        obs["timestamp"] = times
        return obs

    def robot_state(self) -> RobotState:
        with self._lock:
            return self._states[-1]

    # ---- episodes ----------------------------------------------------------------------------
    def reset(self, case: int | None = None, seed: int | None = None) -> dict[str, np.ndarray]:
        """Put the scene in `case` (simulation) and start fresh histories; returns the first obs."""
        if self._recording is not None:
            self._recording, recording = None, self._recording
            recording.close(None)
        self.case = case
        self.scene.reset(case, seed if seed is not None else self.seed * 100_003 + self._episodes_reset)
        self._episodes_reset += 1
        self._begin()
        return self.get_obs()

    def _begin(self) -> None:
        """Fresh histories and counts, no queued actions, the arm's targets where it is now."""
        with self._lock:
            self._queue.clear()
            for history in (self._states, *self._frames.values()):
                history.clear()
            now = self.clock.now()
            self.stats = EpisodeStats()
            self._poll()
            self._next_tick = now + self.control_period
            state = self._states[-1]
            self._last_target = self._last_sent = state.eef_pose.copy()
            self._last_pwm = state.gripper_pwm

    def home(self) -> None:
        """Hardware, before each episode: move to `home_config.pose` (gripper open) no faster than its
        speeds (and the safety limits), through the same queue and clamps as every action; raises
        if the arm is not there within the tolerance by the timeout. No pose configured: a no-op."""
        cfg = self.home_config
        if cfg.pose is None:
            return
        self._begin()
        start = self.robot_state().eef_pose
        for pose in homing_path(start, np.asarray(cfg.pose, float), cfg.speed_m_s * self.control_period,
                                cfg.speed_rad_s * self.control_period):
            self.send_target(np.r_[pose, self.robot.pwm.open_us])
        deadline = self.clock.now() + cfg.timeout_s
        while not cfg.reached(self.robot_state().eef_pose):
            if self.clock.now() >= deadline:
                self.robot.stop()
                raise RuntimeError(f"RobotEnv.home: the arm is at {np.round(self.robot_state().eef_pose, 4).tolist()}, "
                                   f"not within {cfg.tolerance_m} m / {cfg.tolerance_rad} rad of env.home.pose "
                                   f"{list(cfg.pose)} after {cfg.timeout_s} s")
            self.run_until(self.clock.now() + self.control_period)

    def start_episode(self, meta: dict | None = None, sinks: Sequence[TickSink] = ()) -> None:
        """Start recording: every tick goes to the replay buffer's episode writer (if the env has a buffer)
        and to `sinks`. `meta` adds to/overrides operator, case, camera_setup, task, fps, start_time."""
        base = {"task": self.task.name if self.task else "", "case": int(self.case if self.case is not None else -1),
                "camera_setup": self.camera_setup, "fps": 1.0 / self.control_period, "start_time": time.time(),
                "operator": "unknown"}
        meta = {**base, **(meta or {})}
        writer = [EpisodeWriter(self._replay_buffer)] if self._replay_buffer is not None else []
        with self._lock:  # the control thread records each action it sends
            self._recording = _Recording(meta, [*writer, *sinks], started=self.clock.now())
            self.stats = EpisodeStats()

    @property
    def recording(self) -> bool:
        return self._recording is not None

    @property
    def episode_length(self) -> int:
        return self._recording.ticks if self._recording is not None else 0

    def end_episode(self, save: bool, success: bool | None = None, extra_meta: dict | None = None) -> int | None:
        """Stop recording and close the sinks; with `save` they keep the episode, and its index in the
        replay buffer is returned (None without a buffer, or when discarded or empty).

        `success` defaults to the scene's success predicate (simulation) or False.
        """
        if self._recording is None:
            raise RuntimeError("RobotEnv.end_episode without start_episode")
        self.cancel_actions()
        with self._lock:
            recording, self._recording = self._recording, None
        stats_meta = self.stats.as_meta(self.clock.now() - recording.started)
        log.debug("episode end (save=%s, %d steps): %s", save, recording.ticks, stats_meta)
        if not save or recording.ticks == 0:
            recording.close(None)
            return None
        if success is None:
            success = bool(self.is_success())  # None (nobody knows) is saved as False
        results = recording.close({"success": bool(success), **stats_meta, **(extra_meta or {})})
        return results[0] if self._replay_buffer is not None else None

    def is_success(self) -> bool | None:
        return self.scene.is_success()

    # ---- actions -----------------------------------------------------------------------------
    def send_target(self, action: np.ndarray, perturbation: np.ndarray | None = None) -> dict[str, int]:
        """One (7,) target for the arm to head for at once, as teleoperation and homing give it every
        tick: due one control period plus the robot's command latency from now (the earliest due time
        it can keep with a full period to get there); returns at the next control tick, not at the
        (later) due time. `perturbation` (3,): as in `submit_actions`."""
        now = self.clock.now()
        return self.exec_actions(np.asarray(action, np.float64)[None],
                                 np.array([now + self.control_period + self.robot_action_latency_s]),
                                 None if perturbation is None else np.asarray(perturbation, np.float64)[None],
                                 until=now + self.control_period)

    def submit_actions(self, actions: np.ndarray, timestamps: np.ndarray,
                       perturbations: np.ndarray | None = None) -> Submitted:
        """Queue (N, 7) actions (target pose + PWM) due at `timestamps`; returns at once.

        An action due at t is commanded for `t - robot_action_latency_s` (the arm lags its commands
        by that latency, so it is at the target at t) and handed to the robot one control period
        before that, or now if that moment has passed. It is stale, and dropped, when its command
        time has passed already; beyond the horizon and non-finite ones are dropped too. The
        chunk replaces the older chunk's actions that were not sent yet (counted as superseded).
        The actions go to the robot from `run_until` (simulation) or the control thread (hardware).

        `perturbations` (N, 3), collection only: metres added to each action's executed position
        while the recorded action stays the given one (noise injection, `InjectedNoise`).
        """
        try:
            with self._lock:
                self._raise_control_error()
                now = self.clock.now()
                if perturbations is not None:
                    perturbations = np.asarray(perturbations, np.float64)
                    if perturbations.shape != (len(actions), 3) or not np.all(np.isfinite(perturbations)):
                        raise ValueError(f"exec_actions: perturbations must be finite with shape ({len(actions)}, 3), "
                                         f"got {perturbations.shape}")
                plan = schedule_actions(actions, timestamps, now, self.action_horizon_s, self.robot_action_latency_s)
                plan.counts.superseded = len(self._queue)
                self.stats.counts.add(plan.counts)
                if self.stats.counts.rejected_nonfinite > self.safety.max_nonfinite_per_episode:
                    limit = self.safety.max_nonfinite_per_episode
                    raise UnsafeActionError(f"{self.stats.counts.rejected_nonfinite} non-finite actions this episode "
                                            f"(limit safety.max_nonfinite_per_episode={limit})")
                lead = self.robot_action_latency_s + self.control_period
                self._queue = deque(
                    _Queued(max(now, t - lead), float(t), action, None if perturbations is None else perturbations[i])
                    for t, action, i in zip(plan.timestamps, plan.actions, plan.indices))
                self._wake.set()
        except BaseException:
            self.robot.stop()
            raise
        if plan.counts.dropped_stale or plan.counts.dropped_horizon or plan.counts.rejected_nonfinite:
            log.debug("submit_actions counts: %s", plan.counts.as_dict())
        return Submitted(plan.indices, plan.counts)

    def run_until(self, t: float) -> None:
        """Return at time `t`, the env having polled the robot and cameras at every control tick and
        sent each queued action at its time on the way. With a control thread (hardware) the thread
        does that work and this only waits; in the simulation this advances simulated time."""
        try:
            if self._control_thread is not None:
                self.clock.sleep_until(t)
                self._raise_control_error()
                return
            while (event := self._next_event()) <= t + 1e-9:
                self.clock.sleep_until(event)
                self._run_due(max(self.clock.now(), event))  # the simulation stops within a physics step of it
            self.clock.sleep_until(t)
        except BaseException:
            self.robot.stop()
            raise

    def exec_actions(self, actions: np.ndarray, timestamps: np.ndarray, perturbations: np.ndarray | None = None,
                     until: float | None = None) -> dict[str, int]:
        """`submit_actions`, then `run_until(until)` (default: until the last kept action is due);
        returns this call's counts. If nothing could be queued the arm holds still for one control
        period.
        """
        before = self.stats.counts.copy()
        now = self.clock.now()
        submitted = self.submit_actions(actions, timestamps, perturbations)
        if not len(submitted.kept):
            self.robot.stop()
            until = now + self.control_period
        elif until is None:
            until = float(np.asarray(timestamps, np.float64)[submitted.kept[-1]])  # kept are in due order
        self.run_until(until)
        return self.stats.counts.minus(before).as_dict()

    def cancel_actions(self) -> int:
        """Drop the queued actions not sent yet (counted as superseded); returns how many."""
        with self._lock:
            n = len(self._queue)
            self.stats.counts.superseded += n
            self._queue.clear()
        return n

    def _next_event(self) -> float:
        return min(self._next_tick, self._queue[0].send_at) if self._queue else self._next_tick

    def _run_due(self, now: float) -> None:
        """Poll if a control tick is due, then send every queued action whose time has come."""
        if self._next_tick <= now + 1e-9:
            self._poll()
            self._next_tick += self.control_period
            if self._next_tick <= now + 1e-9:  # fell behind (wall clock): skip the missed ticks
                missed = int((now - self._next_tick) // self.control_period) + 1
                self.stats.missed_ticks += missed
                self._next_tick += missed * self.control_period
        while self._queue and self._queue[0].send_at <= now + 1e-9:
            item = self._queue.popleft()
            command_time = item.due - self.robot_action_latency_s
            if command_time <= now + 1e-9:  # late (wall clock): it could no longer be there in time
                self.stats.counts.dropped_stale += 1
                continue
            self._send(item.action, command_time, item.perturbation)
            self.stats.counts.executed += 1

    def _send(self, action: np.ndarray, at_time: float, perturbation: np.ndarray | None = None) -> None:
        target = clamp_target(action[POSE], self._last_target, self.safety)  # what is recorded
        pwm = clamp_pwm(action[PWM], self.robot.pwm.low, self.robot.pwm.high)
        executed = target if perturbation is None else np.concatenate([target[POSITION] + perturbation, target[ROTATION]])
        sent = clamp_target(executed, self._last_sent, self.safety)  # the limits hold for what the robot gets
        self.robot.command(sent, pwm, at_time)
        self._last_target, self._last_sent, self._last_pwm = target, sent, pwm
        if self._recording is not None:  # the tick: the command sent now, with what get_obs()[-1] shows now
            self._record(np.concatenate([target, [pwm]]))
        self.stats.ticks += 1

    def _record(self, action: np.ndarray) -> None:
        state, frames = self._aligned(self._reference_times(1)[-1])
        tick = Tick(float(self.clock.now()), state, frames, np.asarray(action, np.float32))
        recording = self._recording
        replaces_last = tick.timestamp <= recording.last_time
        for sink in recording.sinks:
            sink.add(tick, replaces_last)
        if not replaces_last:
            recording.ticks += 1
            recording.last_time = tick.timestamp

    def hold_action(self) -> np.ndarray:
        """The (7,) action that keeps the arm where it was last sent (used while a clutch is engaged)."""
        return np.concatenate([self._last_target, [self._last_pwm]])

    # ---- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        self._closing.set()
        self._wake.set()
        if self._control_thread is not None:
            self._control_thread.join(timeout=2.0)
        try:
            self.robot.stop()
        finally:
            for cam in self.cameras.values():
                cam.stop()
            self.robot.close()
            self.scene.close()
            if self._owns_buffer:  # release the writer lock
                self._replay_buffer.close()

    def __enter__(self) -> "RobotEnv":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.robot.stop()
        self.close()
