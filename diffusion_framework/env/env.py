"""RobotEnv: one wrapper for collection and evaluation over a Robot, its cameras and a Clock."""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.clock import Clock
from diffusion_framework.data.contract import POSE, POSITION, PWM, ROTATION
from diffusion_framework.env.action_queue import ActionCounts, ActionSchedule, schedule_actions
from diffusion_framework.env.cameras.base import Camera
from diffusion_framework.env.config import EnvSettings
from diffusion_framework.env.episode_recording import EpisodeStats, Recording
from diffusion_framework.env.homing import homing_path
from diffusion_framework.env.observation_history import ObservationHistory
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


@dataclass(frozen=True)
class Submitted:
    """What `submit_actions` did with a chunk."""

    kept: np.ndarray  # positions in the chunk of the actions queued, in the order they will be sent
    counts: ActionCounts  # this chunk's drops; superseded: the older chunk's unsent actions it replaced


class RobotEnv:
    """`reset(case) -> obs`, `get_obs()`, `submit_actions`, `run_until`, `home()`, recording, safety.

    `scene` puts the table in a case and judges success: the simulation's `SimScene`, or on hardware
    an `OperatorScene` (a person arranges the case, people judge success). Every control tick the
    env polls the robot state and each camera into its `ObservationHistory`; `get_obs` aligns the
    robot state to each frame's capture time. Actions are handed over one way: `submit_actions`, a
    chunk with the times they are due (teleoperation's one target per tick is a one-action chunk:
    `send_target`). They wait in an `ActionSchedule` and are sent at their times by whoever runs the
    loop: the caller's `run_until` (simulation: time stands still in between) or, with
    `control_thread` (hardware), a thread of the env's own, so the arm keeps moving while the policy
    thinks. Each command sent while recording is a tick of the episode's `Recording`.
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
        self._history = ObservationHistory(list(self.cameras), history_len)
        self._recording: Recording | None = None
        self._last_target: np.ndarray | None = None  # the last target recorded ...
        self._last_sent: np.ndarray | None = None  # ... and sent (they differ only under noise injection)
        self._last_pwm: float | None = None
        self._episodes_reset = 0
        self.case: int | None = None
        self.stats = EpisodeStats()
        self.home_config = self.settings.home
        self._schedule = ActionSchedule()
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
        self._history.add_state(state)
        now = self.clock.now()
        for name, cam in self.cameras.items():
            frame = cam.read()
            newest = self._history.newest_frame(name)
            if newest is not None and frame.timestamp <= newest.timestamp:
                self.stats.repeated_frames += 1
            elif now - frame.timestamp > self.control_period:
                self.stats.late_frames += 1
            self._history.add_frame(name, frame)

    def get_obs(self, n_steps: int = 1) -> dict[str, np.ndarray]:
        """The last `n_steps` frames per camera (a policy's n_obs_steps), the robot state at each frame's
        capture time, and those times."""
        if n_steps < 1:
            raise ValueError(f"RobotEnv.get_obs: n_steps must be >= 1, got {n_steps}")
        with self._lock:
            self._raise_control_error()
            if self._history.empty:
                raise RuntimeError("RobotEnv.get_obs before reset()")
            return self._history.window(n_steps)

    def robot_state(self) -> RobotState:
        with self._lock:
            return self._history.latest_state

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
            self._schedule.clear()
            self._history.clear()
            now = self.clock.now()
            self.stats = EpisodeStats()
            self._poll()
            self._next_tick = now + self.control_period
            state = self._history.latest_state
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
        start, goal = self.robot_state().eef_pose, np.r_[np.asarray(cfg.pose, float), self.robot.pwm.open_us]
        for pose in homing_path(start, goal[:6], cfg.speed_m_s * self.control_period,
                                cfg.speed_rad_s * self.control_period):
            send_target(self, np.r_[pose, goal[6]])
        deadline = self.clock.now() + cfg.timeout_s
        while not cfg.reached(self.robot_state().eef_pose):
            if self.clock.now() >= deadline:
                self.robot.stop()
                raise RuntimeError(f"RobotEnv.home: the arm is at {np.round(self.robot_state().eef_pose, 4).tolist()}, "
                                   f"not within {cfg.tolerance_m} m / {cfg.tolerance_rad} rad of env.home.pose "
                                   f"{list(cfg.pose)} after {cfg.timeout_s} s")
            send_target(self, goal)  # the goal stays the target: a tick dropped as stale is sent again

    def start_episode(self, meta: dict | None = None, sinks: Sequence[TickSink] = ()) -> None:
        """Start recording: every tick goes to the replay buffer's episode writer (if the env has a buffer)
        and to `sinks`. `meta` adds to/overrides operator, case, camera_setup, task, fps, start_time."""
        base = {"task": self.task.name if self.task else "", "case": int(self.case if self.case is not None else -1),
                "camera_setup": self.camera_setup, "fps": 1.0 / self.control_period, "start_time": time.time(),
                "operator": "unknown"}
        meta = {**base, **(meta or {})}
        writer = [EpisodeWriter(self._replay_buffer)] if self._replay_buffer is not None else []
        with self._lock:  # the control thread records each action it sends
            self._recording = Recording(meta, [*writer, *sinks], started=self.clock.now())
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
    def earliest_due(self) -> float:
        """The earliest time an action handed over now can be due and kept: one control period plus the
        robot's command latency from now (a full period to get there)."""
        return self.clock.now() + self.control_period + self.robot_action_latency_s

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
                        raise ValueError(f"submit_actions: perturbations must be finite with shape ({len(actions)}, 3), "
                                         f"got {perturbations.shape}")
                plan = schedule_actions(actions, timestamps, now, self.action_horizon_s, self.robot_action_latency_s)
                plan.counts.superseded = len(self._schedule)
                self.stats.counts.add(plan.counts)
                if self.stats.counts.rejected_nonfinite > self.safety.max_nonfinite_per_episode:
                    limit = self.safety.max_nonfinite_per_episode
                    raise UnsafeActionError(f"{self.stats.counts.rejected_nonfinite} non-finite actions this episode "
                                            f"(limit safety.max_nonfinite_per_episode={limit})")
                self._schedule.replace(plan, now, self.robot_action_latency_s + self.control_period, perturbations)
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

    def cancel_actions(self) -> int:
        """Drop the queued actions not sent yet (counted as superseded); returns how many."""
        with self._lock:
            n = self._schedule.clear()
            self.stats.counts.superseded += n
        return n

    def _next_event(self) -> float:
        return min(self._next_tick, self._schedule.next_send_time())

    def _run_due(self, now: float) -> None:
        """Poll if a control tick is due, then send every queued action whose time has come."""
        if self._next_tick <= now + 1e-9:
            self._poll()
            self._next_tick += self.control_period
            if self._next_tick <= now + 1e-9:  # fell behind (wall clock): skip the missed ticks
                missed = int((now - self._next_tick) // self.control_period) + 1
                self.stats.missed_ticks += missed
                self._next_tick += missed * self.control_period
        for item in self._schedule.pop_due(now):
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
        state, frames = self._history.aligned(self._history.reference_times(1)[-1])
        self._recording.add(Tick(float(self.clock.now()), state, frames, np.asarray(action, np.float32)))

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


def send_target(env: RobotEnv, action: np.ndarray, perturbation: np.ndarray | None = None) -> Submitted:
    """Teleoperation's and homing's tick: one (7,) target for the arm to head for at once, handed over as a
    one-action chunk due as early as it can be kept (`env.earliest_due()`), then one control period passes
    (the call returns at the next control tick, not at the later due time). A target that cannot be
    queued (non-finite) leaves the arm stopped for that period. `perturbation` (3,): as in `submit_actions`."""
    now = env.clock.now()
    submitted = env.submit_actions(np.asarray(action, np.float64)[None], np.array([env.earliest_due()]),
                                   None if perturbation is None else np.asarray(perturbation, np.float64)[None])
    if not len(submitted.kept):
        env.robot.stop()
    env.run_until(now + env.control_period)
    return submitted
