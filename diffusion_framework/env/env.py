"""RobotEnv: one wrapper for collection and evaluation over a Robot, its cameras and a Clock."""
from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.common.clock import Clock
from diffusion_framework.env.action_queue import ActionCounts, schedule_actions
from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.env.recorder import EpisodeRecorder
from diffusion_framework.env.robots.base import Robot, RobotState
from diffusion_framework.env.safety import SafetyLimits, UnsafeActionError, clamp_pwm, clamp_target

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TaskInfo:
    name: str
    n_cases: int
    time_limit_s: float
    dataset_path: str | None = None


@dataclass
class EpisodeStats:
    """What happened in the episode in flight (also stored in the saved episode's metadata)."""

    counts: ActionCounts = field(default_factory=ActionCounts)
    late_frames: int = 0  # a camera's newest frame was older than one control period at a tick
    repeated_frames: int = 0  # a camera delivered no new frame since the previous tick
    ticks: int = 0
    clock_start: float = 0.0
    wall_start: float = 0.0

    def as_meta(self, clock_now: float) -> dict:
        elapsed = max(clock_now - self.clock_start, 1e-9)
        return {"action_counts": self.counts.as_dict(), "late_frames": self.late_frames,
                "repeated_frames": self.repeated_frames, "control_rate_hz": self.ticks / elapsed}


class RobotEnv:
    """`reset(case) -> obs`, `get_obs()`, `exec_actions(actions, timestamps)`, recording, safety.

    `world` is the simulation's task world (reset to a case, success predicate) or None on hardware,
    where a person arranges the case and judges success. Every tick the env polls the robot state
    and each camera into short timestamped histories; `get_obs` aligns the robot state to each
    frame's capture time.
    """

    def __init__(self, robot: Robot, cameras: dict[str, Camera], clock: Clock, *, control_hz: float = 10.0,
                 n_obs_steps: int = 2, action_horizon_s: float = 2.0, robot_action_latency_s: float = 0.0,
                 robot_obs_latency_s: float = 0.0, safety: SafetyLimits | None = None, world=None,
                 task: TaskInfo | None = None, replay_buffer=None, camera_setup: str = "default",
                 seed: int = 0, history_len: int = 64):
        if control_hz <= 0 or n_obs_steps < 1:
            raise ValueError(f"RobotEnv: need control_hz > 0 and n_obs_steps >= 1, got {control_hz}, {n_obs_steps}")
        self.robot, self.cameras, self.clock, self.world = robot, dict(cameras), clock, world
        self.control_period = 1.0 / control_hz
        self.n_obs_steps = int(n_obs_steps)
        self.action_horizon_s = float(action_horizon_s)
        self.robot_action_latency_s = float(robot_action_latency_s)
        self.robot_obs_latency_s = float(robot_obs_latency_s)
        self.safety = safety or SafetyLimits()
        self.task = task
        self.camera_setup = camera_setup
        self.seed = int(seed)
        self._replay_buffer = replay_buffer  # a ReplayBuffer, a path or None
        self._owns_buffer = False
        self._states: deque[RobotState] = deque(maxlen=history_len)
        self._frames: dict[str, deque[Frame]] = {k: deque(maxlen=history_len) for k in self.cameras}
        self._recorder = EpisodeRecorder()
        self._last_target: np.ndarray | None = None  # the last target recorded ...
        self._last_sent: np.ndarray | None = None  # ... and sent (they differ only under noise injection)
        self._last_pwm: float | None = None
        self._episodes_reset = 0
        self.case: int | None = None
        self.stats = EpisodeStats()
        self.robot.connect()
        for cam in self.cameras.values():
            cam.start()
        if isinstance(replay_buffer, (str, bytes)) or hasattr(replay_buffer, "__fspath__"):
            # open now: a buffer locked by another writer fails before anyone records an episode
            from diffusion_framework.data.replay_buffer import ReplayBuffer  # noqa: PLC0415

            self._replay_buffer = ReplayBuffer.create_or_open(str(replay_buffer))
            self._owns_buffer = True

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

    def _reference_times(self) -> np.ndarray:
        source = self._frames[next(iter(self.cameras))] if self.cameras else self._states
        times = [x.timestamp for x in list(source)[-self.n_obs_steps:]]
        return np.array([times[0]] * (self.n_obs_steps - len(times)) + times, np.float64)

    def _aligned(self, t: float) -> tuple[RobotState, dict[str, Frame]]:
        """The robot state and each camera's frame at (the newest at or before) time `t`."""
        return (self._at_or_before(self._states, t),
                {name: self._at_or_before(self._frames[name], t) for name in self.cameras})

    def get_obs(self) -> dict[str, np.ndarray]:
        """The last n_obs_steps frames per camera, the robot state at each frame's capture time, times."""
        if not self._states:
            raise RuntimeError("RobotEnv.get_obs before reset()")
        times = self._reference_times()
        steps = [self._aligned(t) for t in times]
        obs = {name: np.stack([frames[name].rgb for _, frames in steps]) for name in self.cameras}
        obs["robot_eef_pose"] = np.stack([state.eef_pose for state, _ in steps]).astype(np.float32)
        obs["robot_gripper_pwm"] = np.array([[state.gripper_pwm] for state, _ in steps], np.float32)
        obs["timestamp"] = times
        return obs

    def robot_state(self) -> RobotState:
        return self._states[-1]

    # ---- episodes ----------------------------------------------------------------------------
    def reset(self, case: int | None = None, seed: int | None = None) -> dict[str, np.ndarray]:
        """Put the world in `case` (simulation) and start fresh histories; returns the first obs."""
        if self._recorder.active:
            self._recorder.discard()
        self.case = case
        if self.world is not None:
            if case is None:
                raise ValueError("RobotEnv.reset: the simulation needs a case index")
            episode_seed = seed if seed is not None else self.seed * 100_003 + self._episodes_reset
            self.world.reset(case, episode_seed)
        self._episodes_reset += 1
        for history in (self._states, *self._frames.values()):
            history.clear()
        self.stats = EpisodeStats(clock_start=self.clock.now(), wall_start=time.time())
        self._poll()
        state = self._states[-1]
        self._last_target = self._last_sent = state.eef_pose.copy()
        self._last_pwm = state.gripper_pwm
        return self.get_obs()

    def start_episode(self, meta: dict | None = None) -> None:
        """Start recording. `meta` adds to/overrides operator, case, camera_setup, task, fps, start_time."""
        base = {"task": self.task.name if self.task else "", "case": int(self.case if self.case is not None else -1),
                "camera_setup": self.camera_setup, "fps": 1.0 / self.control_period, "start_time": time.time(),
                "operator": "unknown"}
        self._recorder.start({**base, **(meta or {})})
        self.stats = EpisodeStats(clock_start=self.clock.now(), wall_start=time.time())

    @property
    def recording(self) -> bool:
        return self._recorder.active

    @property
    def episode_length(self) -> int:
        return len(self._recorder)

    def end_episode(self, save: bool, success: bool | None = None, extra_meta: dict | None = None) -> int | None:
        """Stop recording; with `save`, append the episode to the replay buffer and return its index.

        `success` defaults to the world's success predicate (simulation) or False.
        """
        if not self._recorder.active:
            raise RuntimeError("RobotEnv.end_episode without start_episode")
        stats_meta = self.stats.as_meta(self.clock.now())
        log.debug("episode end (save=%s, %d steps): %s", save, len(self._recorder), stats_meta)
        if not save or len(self._recorder) == 0:
            self._recorder.discard()
            return None
        if success is None:
            success = bool(self.is_success()) if self.world is not None else False
        meta = {"success": bool(success), **stats_meta, **(extra_meta or {})}
        if self._replay_buffer is None:
            raise RuntimeError("RobotEnv: no replay buffer configured (make_env(..., replay_buffer_path=...))")
        return self._recorder.save(self._replay_buffer, meta)

    def is_success(self) -> bool | None:
        return self.world.is_success() if self.world is not None else None

    # ---- actions -----------------------------------------------------------------------------
    def exec_actions(self, actions: np.ndarray, timestamps: np.ndarray,
                     perturbations: np.ndarray | None = None) -> dict[str, int]:
        """Execute each (7,) action (target pose + PWM) at its timestamp; returns the counts.

        Stale, out-of-horizon and non-finite actions are dropped and counted. The rest are clamped
        (workspace, speed per step, PWM range) and commanded for `timestamp - robot_action_latency_s`
        (the arm lags its commands by that latency, so it is at the target at `timestamp`), one per
        control tick; the call returns once the last one is due (in the simulation this advances
        simulated time). Each sent action is recorded with the newest aligned observation. If
        nothing could be executed the arm holds still for one control period. Any error stops the
        robot before propagating.

        `perturbations` (N, 3), collection only: metres added to each action's executed position
        while the recorded action stays the given one (noise injection, `InjectedNoise`).
        """
        try:
            now = self.clock.now()
            if perturbations is not None:
                perturbations = np.asarray(perturbations, np.float64)
                if perturbations.shape != (len(actions), 3) or not np.all(np.isfinite(perturbations)):
                    raise ValueError(f"exec_actions: perturbations must be finite with shape ({len(actions)}, 3), "
                                     f"got {perturbations.shape}")
            plan = schedule_actions(actions, timestamps, now, self.action_horizon_s, self.robot_action_latency_s)
            # each kept action finds its perturbation by its timestamp (the plan drops and sorts actions)
            offsets = {} if perturbations is None else dict(zip(np.asarray(timestamps, np.float64).tolist(), perturbations))
            counts = plan.counts
            self.stats.counts.rejected_nonfinite += counts.rejected_nonfinite
            if self.stats.counts.rejected_nonfinite > self.safety.max_nonfinite_per_episode:
                raise UnsafeActionError(f"{self.stats.counts.rejected_nonfinite} non-finite actions this episode "
                                        f"(limit safety.max_nonfinite_per_episode={self.safety.max_nonfinite_per_episode})")
            for t, action in zip(plan.timestamps, plan.actions):
                send_at = t - self.robot_action_latency_s
                if send_at <= self.clock.now():  # went stale while earlier actions ran (wall clock)
                    counts.dropped_stale += 1
                    continue
                self._send(action, send_at, offsets.get(float(t)))
                counts.executed += 1
                self.clock.sleep_until(t)
                self._poll()
            if counts.executed == 0:
                self.robot.stop()
                self.clock.sleep_until(now + self.control_period)
                self._poll()
        except BaseException:
            self.robot.stop()
            raise
        self.stats.counts.executed += counts.executed
        self.stats.counts.dropped_stale += counts.dropped_stale
        self.stats.counts.dropped_horizon += counts.dropped_horizon
        if counts.dropped_stale or counts.dropped_horizon or counts.rejected_nonfinite:
            log.debug("exec_actions counts: %s", counts.as_dict())
        return counts.as_dict()

    def _send(self, action: np.ndarray, at_time: float, perturbation: np.ndarray | None = None) -> None:
        target = clamp_target(action[:6], self._last_target, self.safety)  # what is recorded
        pwm = clamp_pwm(action[6], self.robot.pwm.low, self.robot.pwm.high)
        executed = target if perturbation is None else np.concatenate([target[:3] + perturbation, target[3:]])
        sent = clamp_target(executed, self._last_sent, self.safety)  # the limits hold for what the robot gets
        self.robot.command(sent, pwm, at_time)
        self._last_target, self._last_sent, self._last_pwm = target, sent, pwm
        if self._recorder.active:  # the row is what get_obs()[-1] shows now, plus the command sent
            t_obs = self._reference_times()[-1]
            state, frames = self._aligned(t_obs)
            self._recorder.add(t_obs, state, frames, np.concatenate([target, [pwm]]))
        self.stats.ticks += 1

    def hold_action(self) -> np.ndarray:
        """The (7,) action that keeps the arm where it was last sent (used while a clutch is engaged)."""
        return np.concatenate([self._last_target, [self._last_pwm]])

    # ---- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.robot.stop()
        finally:
            for cam in self.cameras.values():
                cam.stop()
            self.robot.close()
            if self.world is not None:
                self.world.close()
            if self._owns_buffer:  # release the writer lock
                self._replay_buffer.close()

    def __enter__(self) -> "RobotEnv":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.robot.stop()
        self.close()
