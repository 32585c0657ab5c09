"""Measure the rig's latencies and write them where `env=real` reads them.

    python -m diffusion_framework.env.calibrate env=real env.robot._target_=my_lab.arms.MyArm
    python -m diffusion_framework.env.calibrate env=sim env.latency.robot_action_s=0.08   # a check

The arm makes a few small known moves (out and back along x, within the safety limits) while the
robot state and every camera are sampled every few milliseconds. The robot's command latency is
when the reported position is halfway, less when the commanded motion itself is halfway (so it
includes the arm's own tracking lag: the simulated arm alone shows ~18 ms); a camera's latency
is when its image change is halfway to its final value, counted in receipt time, less when the
reported position was. The medians over the moves go to the lab directory's `env/latency/measured.yaml`
(`lab/`, or `$DIFFUSION_FRAMEWORK_LAB`; on hardware; `out=<file>` elsewhere), which `conf/env/real.yaml` loads
when it exists. The command is
`__main__.py`'s: it composes collect.yaml, so it sits above the schema registry; this module is the measurement.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.common.paths import lab_dir
from diffusion_framework.data.contract import POSITION
from diffusion_framework.env.safety import clamp_target

CROSSING_FRACTION = 0.5  # midpoints: less sensitive than onsets to how image change grows with motion


def measured_latency_file() -> str:
    """Where the rig's measured latencies go: the lab directory's env/latency/measured.yaml."""
    return os.path.join(lab_dir(), "env", "latency", "measured.yaml")


@dataclass
class LatencyEstimate:
    robot_action_s: float
    camera_s: dict[str, float]
    per_move: list[dict[str, float]] = field(default_factory=list)

    def as_config(self) -> str:
        cams = ", ".join(f"{k}: {v:.4f}" for k, v in self.camera_s.items())
        return ("# @package env\n# Written by python -m diffusion_framework.env.calibrate; "
                f"medians of {len(self.per_move)} moves.\n"
                f"latency:\n  robot_action_s: {self.robot_action_s:.4f}\n"
                f"cameras:\n  latency_s: {{{cams}}}\n")


def crossing_time(times: np.ndarray, progress: np.ndarray, fraction: float = CROSSING_FRACTION) -> float:
    """When `progress` (0 at rest before the move, 1 after it) first reaches `fraction`, interpolated
    linearly between samples; raises if it never does."""
    above = np.flatnonzero(progress >= fraction)
    if not len(above):
        raise RuntimeError(f"calibrate: the signal never reached {fraction:.0%} of its final change "
                           "(did the arm move? is the camera looking at it?)")
    i = int(above[0])
    if i == 0:
        return float(times[0])
    t0, t1, p0, p1 = times[i - 1], times[i], progress[i - 1], progress[i]
    return float(t0 + (fraction - p0) / max(p1 - p0, 1e-12) * (t1 - t0))


def _progress(values: np.ndarray, settle: int) -> np.ndarray:
    """Change from the first sample, as a fraction of the mean change over the last `settle` samples."""
    change = values - values[0]
    final = change[-settle:].mean()
    if abs(final) < 1e-12:
        return np.zeros_like(change)
    return change / final


def _sample_move(env, target: np.ndarray, move_s: float, sample_s: float, duration_s: float) -> dict:
    """Command one move now (reached after `move_s`), then sample state and cameras until `duration_s`."""
    clock, robot = env.clock, env.robot
    start = clock.now()
    robot.command(target, robot.get_state().gripper_pwm, start + move_s)
    times, xs = [], []
    frames = {name: ([], []) for name in env.cameras}
    for t in start + sample_s * np.arange(1, int(duration_s / sample_s) + 1):
        clock.sleep_until(t)
        state = robot.get_state()
        times.append(state.timestamp)
        xs.append(float(state.eef_pose[POSITION.start]))
        now = clock.now()
        for name, cam in env.cameras.items():
            received, images = frames[name]
            received.append(now)
            images.append(cam.read().rgb.astype(np.float32))
    return {"start": start, "times": np.array(times), "x": np.array(xs), "frames": frames}


def _move_latencies(sample: dict, move_s: float, settle: int) -> dict[str, float]:
    robot_cross = crossing_time(sample["times"], _progress(sample["x"], settle))
    result = {"robot_action_s": robot_cross - (sample["start"] + CROSSING_FRACTION * move_s)}
    for name, (received, images) in sample["frames"].items():
        stack = np.stack(images)
        change = np.abs(stack - stack[0]).mean(axis=(1, 2, 3))
        result[name] = crossing_time(np.array(received), _progress(change, settle)) - robot_cross
    return result


def measure_latency(env, distance_m: float = 0.02, move_s: float = 0.05, moves: int = 4,
                    sample_s: float = 0.004, duration_s: float = 0.8) -> LatencyEstimate:
    """Move the arm `moves` times by `distance_m` along x and back; the median latencies. The env
    must be reset (or homed) with the arm free to move that far; the arm is stopped on any error."""
    settle = max(3, int(0.1 / sample_s))
    per_move = []
    try:
        with env.device_access():
            pose = env.robot.get_state().eef_pose.copy()
            for k in range(moves):
                target = pose.copy()
                target[POSITION.start] += distance_m if k % 2 == 0 else 0.0  # out along x, then back
                target = clamp_target(target, env.robot.get_state().eef_pose, env.safety)
                sample = _sample_move(env, target, move_s, sample_s, duration_s)
                per_move.append(_move_latencies(sample, move_s, settle))
    except BaseException:
        env.robot.stop()
        raise
    median = {k: float(np.median([m[k] for m in per_move])) for k in per_move[0]}
    return LatencyEstimate(median.pop("robot_action_s"), median, per_move)
