"""The hardware control loop on the wall clock: how late the env's control thread hands each action to
the arm, with the caller idle and with it running a real policy's inference, side by side.

    python bench/control_loop.py [--seconds 8] [--latency 0.1] [--threads 1]

A stand-in arm on unix time (it records when each command arrives) under a RobotEnv with its control
thread, at 10 Hz. Every 0.6 s the caller stamps an 8-action chunk from its newest observation, as the
rollout does, and hands it over; "busy" runs Res18/Transformer DDIM-10 at the paper's sizes between
chunks (the GIL and the cores are shared with the control thread). One JSON line per condition:
lateness of each command against its planned send time (p50/p99/max ms), stale drops, missed
ticks, then the busy/idle ratio of p99 lateness.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.policy_common import compose_arch, fit_synthetic_normalizer, synthetic_batch  # noqa: E402
from diffusion_framework.common.clock import WallClock  # noqa: E402
from diffusion_framework.env.config import EnvSettings, LatencyConfig  # noqa: E402
from diffusion_framework.env.env import RobotEnv  # noqa: E402
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState  # noqa: E402
from diffusion_framework.policy.parts import make_policy  # noqa: E402

CHUNK, CHUNK_PERIOD_S = 8, 0.6


class WallArm(Robot):
    """Holds its pose, stamps its state with unix time, records (arrival, at_time) of every command."""

    def __init__(self):
        self.pwm, self.pose, self.log = GripperPWM(), np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0]), []

    def connect(self):
        pass

    def get_state(self):
        return RobotState(time.time(), self.pose.copy(), 1000.0)

    def command(self, target_pose, gripper_pwm, at_time):
        self.log.append((time.time(), float(at_time)))

    def stop(self):
        pass

    def close(self):
        pass


def run(seconds: float, latency: float, infer) -> dict:
    arm = WallArm()
    planned: dict[float, float] = {}  # command time -> when it was due to be handed over
    settings = EnvSettings(latency=LatencyConfig(robot_action_s=latency))
    with RobotEnv(arm, {}, WallClock(), settings=settings, control_thread=True) as env:
        env.reset()
        period, end = env.control_period, time.time() + seconds
        while time.time() < end:
            obs_time = float(env.get_obs()["timestamp"][-1])
            infer()
            stamps = obs_time + period * np.arange(1, CHUNK + 1) + latency
            now = time.time()
            submitted = env.submit_actions(np.tile(np.r_[arm.pose, 1000.0], (CHUNK, 1)), stamps)
            planned.update({round(float(t) - latency, 6): max(now, float(t) - latency - period)
                            for t in stamps[submitted.kept]})
            env.run_until(obs_time + CHUNK_PERIOD_S)
        counts, missed = env.stats.counts, env.stats.missed_ticks
    late_ms = np.array([(sent - planned[round(at, 6)]) * 1e3 for sent, at in arm.log if round(at, 6) in planned])
    return {"commands": len(late_ms), "late_p50_ms": round(float(np.percentile(late_ms, 50)), 2),
            "late_p99_ms": round(float(np.percentile(late_ms, 99)), 2), "late_max_ms": round(float(late_ms.max()), 2),
            "dropped_stale": counts.dropped_stale, "superseded": counts.superseded, "missed_ticks": missed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--latency", type=float, default=0.1)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy = make_policy(compose_arch("resnet18", "transformer").policy).eval()
    fit_synthetic_normalizer(policy)
    policy.set_noise_scheduler("ddim", 10)
    obs = synthetic_batch(1)["obs"]
    policy.predict_action(obs)  # warm-up
    rows = {}
    for name, infer in (("idle", lambda: None), ("busy", lambda: policy.predict_action(obs))):
        rows[name] = {"bench": "control_loop", "caller": name, "latency_s": args.latency, "control_hz": 10,
                      "threads": torch.get_num_threads(), **run(args.seconds, args.latency, infer)}
        print(json.dumps(rows[name]), flush=True)  # noqa: T201
    print(json.dumps({"bench": "control_loop_ratio", "late_p99_busy_over_idle":  # noqa: T201
                      round(rows["busy"]["late_p99_ms"] / max(rows["idle"]["late_p99_ms"], 1e-3), 2)}))


if __name__ == "__main__":
    main()
