"""Env throughput: control steps/s with two 96x96 cameras rendering vs state-only, demos per minute.

    python bench/env.py [--steps 300] [--episodes 5]

One JSON object per line. Target: >= 200 rendered env steps/s on the 2-core CPU machine.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "osmesa")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from diffusion_framework.configs import compose_config  # noqa: E402
from diffusion_framework.env import make_env, make_teleop  # noqa: E402
from diffusion_framework.env.env import send_target  # noqa: E402
from diffusion_framework.env.collection import collect  # noqa: E402

def config(overrides):
    return compose_config("collect", ["operator=bench", *overrides])


def steps_per_second(cfg, n_steps: int) -> float:
    """Wall-clock control steps/s: one timestamped action per step, a small circle in x/y."""
    with make_env(cfg.env, cfg.task) as env:
        env.reset(case=0, seed=0)
        home = env.robot_state().eef_pose.copy()
        start = time.perf_counter()
        for k in range(n_steps):
            target = home + [0.05 * np.cos(k / 10), 0.05 * np.sin(k / 10), 0, 0, 0, 0]
            send_target(env, np.r_[target, 1000.0])
            env.get_obs(2)  # the paper's two observation frames
        return n_steps / (time.perf_counter() - start)


def demos_per_minute(cfg, n_episodes: int) -> tuple[float, dict]:
    with tempfile.TemporaryDirectory() as tmp, make_env(cfg.env, cfg.task, f"{tmp}/bench.zarr") as env:
        start = time.perf_counter()
        summary = collect(env, make_teleop(cfg.teleop, env), n_episodes, "bench", progress=False)
        return summary.saved / (time.perf_counter() - start) * 60.0, summary.as_dict()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    rendered = steps_per_second(config([]), args.steps)
    state_only = steps_per_second(config(["env.render=false"]), args.steps)
    print(json.dumps({"bench": "env_steps_per_s", "cameras": "2x96x96", "value": round(rendered, 1),
                      "target": 200, "meets_target": rendered >= 200}))
    print(json.dumps({"bench": "env_steps_per_s", "cameras": "none (state-only)", "value": round(state_only, 1),
                      "rendered_over_state_only": round(rendered / state_only, 3)}))
    for task in ("pick_place", "block_pick"):
        dpm, summary = demos_per_minute(config([f"task={task}"]), args.episodes)
        print(json.dumps({"bench": "demos_per_minute", "task": task, "cameras": "2x96x96", "value": round(dpm, 1),
                          "saved": summary["saved"], "mean_length_steps": summary["mean_length_steps"],
                          "wall_ticks_per_s": round(summary["wall_ticks_per_s"], 1)}))


if __name__ == "__main__":
    main()
