"""Remote inference on loopback against local inference, side by side, at 10 Hz.

    python bench/remote_inference.py [--calls 100] [--episodes 2] [--threads 1] [--overrides experiment=cpu_demo]

The demo's policy (random weights: timing only) is written to a policy file and served by
`deploy.py serve=127.0.0.1:0` in a process of its own; this process is the robot. Two measurements,
one JSON line per condition and one for the ratios:

- `round_trip`: `--calls` inferences paced at 10 Hz on one observation window: the whole call's wall time
  (p50/p99/max ms), for remote also its network share (round trip less the server's own time), the
  server's time and the estimated clock offset.
- `episode`: `--episodes` simulated pick_place trials driven by run_rollout as deploy drives them, with the
  measured inference (and, remote, the measured round trip) charged to the simulated clock
  (`rollout.inference_s=measured`, `network_s=measured`): the observation-to-hand-over latency of each chunk
  (when the env got its actions, less the observation's time: p50/p99 ms) and the actions dropped as stale.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from bench import policy_common  # noqa: E402
from bench.policy_common import fit_synthetic_normalizer  # noqa: E402
from diffusion_framework.configs import compose_config  # noqa: E402
from diffusion_framework.eval.evaluate import load_for_eval  # noqa: E402
from diffusion_framework.eval.rollout import RolloutConfig, run_rollout  # noqa: E402
from diffusion_framework.policy.loading import write_policy_file  # noqa: E402
from diffusion_framework.policy.parts import make_policy  # noqa: E402
from diffusion_framework.remote.client import RemotePolicy  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PERIOD_S = 0.1  # 10 Hz


def ms(values) -> dict[str, float]:
    a = 1e3 * np.asarray(values, np.float64)
    return {"p50_ms": round(float(np.percentile(a, 50)), 2), "p99_ms": round(float(np.percentile(a, 99)), 2),
            "max_ms": round(float(a.max()), 2)}


def write_policy(folder: str, overrides: list[str]) -> tuple[str, dict]:
    """A policy file of `overrides`' train config (random weights, a synthetic normaliser)."""
    cfg = compose_config("train", ["training.device=cpu", "logging.mode=disabled", *overrides])
    policy = make_policy(cfg.policy).eval()
    fit_synthetic_normalizer(policy)
    path = os.path.join(folder, "checkpoints", "bench.safetensors")
    os.makedirs(os.path.dirname(path))
    config = OmegaConf.to_container(cfg, resolve=True)
    write_policy_file(path, policy, config, weights="ema_model")
    return path, config


class Server:
    """`deploy.py serve=127.0.0.1:0 policy_path=...` in its own process, with its own threads."""

    def __init__(self, policy_path: str, folder: str, pcfg: list[str], threads: int):
        ready, self.token_file = os.path.join(folder, "ready.json"), os.path.join(folder, "token")
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        self.log = open(os.path.join(folder, "server.log"), "w")
        self.proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "deploy.py"), "serve=127.0.0.1:0",
                                      f"policy_path={policy_path}", f"serve_ready_file={ready}", f"out_dir={folder}",
                                      f"policy_token_file={self.token_file}", *pcfg],
                                     stdout=self.log, stderr=subprocess.STDOUT, env=env)
        deadline = time.time() + 300
        while not os.path.exists(ready):
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise SystemExit(f"the policy server did not start: {open(self.log.name).read()[-2000:]}")
            time.sleep(0.2)
        self.url = json.load(open(ready))["url"]

    def connect(self) -> RemotePolicy:
        with open(self.token_file) as f:
            return RemotePolicy.connect(self.url, token=f.read().strip(), timeout_s=30.0)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()


def window(config: dict, seed: int = 0) -> dict[str, torch.Tensor]:
    """One observation window (1, n_obs_steps, ...) as run_rollout hands it to the policy."""
    g = torch.Generator().manual_seed(seed)
    steps, (h, w) = int(config["n_obs_steps"]), config["task"]["image_size"]
    state = torch.tensor([0.4, 0.0, 0.3, 2.2, 0.0, 0.0, 600.0]).expand(1, steps, 7).clone()
    return {"camera_0": torch.rand(1, steps, 3, h, w, generator=g), "camera_1": torch.rand(1, steps, 3, h, w, generator=g),
            "state": state}


def round_trip(policy, obs, calls: int) -> dict:
    """`calls` inferences, each at the next 10 Hz tick (or at once when the last one overran)."""
    walls, trips = [], []
    generator = torch.Generator().manual_seed(0)
    next_tick = time.perf_counter()
    for _ in range(calls):
        time.sleep(max(0.0, next_tick - time.perf_counter()))
        start = time.perf_counter()
        policy.predict_action(obs, generator=generator)
        walls.append(time.perf_counter() - start)
        if getattr(policy, "last_round_trip", None) is not None:
            trips.append(policy.last_round_trip)
        next_tick = max(next_tick + PERIOD_S, time.perf_counter())
    out = {"call": ms(walls), "overran_period": int(sum(w > PERIOD_S for w in walls))}
    if trips:
        out.update(network=ms([t.network_s for t in trips]), server=ms([t.server_s for t in trips]),
                   clock_offset_ms=round(1e3 * float(np.median([t.offset_s for t in trips])), 3))
    return out


def episodes(policy, config: dict, n: int, remote: bool) -> dict:
    """`n` sim trials with the measured times charged to the simulated clock; chunk hand-over latencies."""
    from diffusion_framework.env.factory import make_env

    cfg = compose_config("deploy", ["run_dir=unused"])
    task = OmegaConf.create(config["task"])
    shape_meta = config["task"]["shape_meta"]
    rollout = RolloutConfig(time_limit_s=6.0, inference_s="measured", network_s="measured" if remote else 0.0)
    latencies, counts = [], {"executed": 0, "dropped_stale": 0, "chunks": 0}
    with make_env(cfg.env, task) as env:
        def on_chunk(obs_time, stamps, actions, submitted):
            latencies.append(env.clock.now() - obs_time)

        for seed in range(n):
            summary = run_rollout(env, policy, shape_meta, seed % env.task.n_cases, rollout, seed=seed,
                                  on_chunk=on_chunk).summary
            counts["executed"] += int(summary["executed"])
            counts["dropped_stale"] += int(summary["dropped_stale"])
            counts["chunks"] += int(summary["policy_steps"])
    return {"obs_to_handover": ms(latencies), **counts}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of each side (server and robot)")
    parser.add_argument("--overrides", nargs="*", default=["experiment=cpu_demo"], help="train.py overrides")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    pcfg = ["policy.device=cpu"]
    machine = policy_common.machine(args.threads)
    with tempfile.TemporaryDirectory() as folder:
        path, config = write_policy(folder, args.overrides)
        local, _ = load_for_eval(path, compose_config("deploy", ["run_dir=unused", *pcfg]).policy)
        server = Server(path, folder, pcfg, args.threads)
        try:
            with server.connect() as remote:
                obs = window(config)
                rows = {}
                for name, policy in (("local", local), ("remote", remote)):
                    policy.predict_action(obs)  # warm-up
                    rows[name] = {"bench": "remote_inference", "policy": name, "overrides": args.overrides,
                                  "round_trip": round_trip(policy, obs, args.calls),
                                  "episode": episodes(policy, config, args.episodes, name == "remote"), **machine}
        finally:
            server.stop()
    for row in rows.values():
        print(json.dumps(row))
    local_rt, remote_rt = rows["local"]["round_trip"]["call"], rows["remote"]["round_trip"]["call"]
    print(json.dumps({"bench": "remote_inference", "ratio": "remote/local",
                      "call_p50": round(remote_rt["p50_ms"] / local_rt["p50_ms"], 3),
                      "call_p99": round(remote_rt["p99_ms"] / local_rt["p99_ms"], 3),
                      "added_p50_ms": round(remote_rt["p50_ms"] - local_rt["p50_ms"], 2),
                      "obs_to_handover_p50": round(rows["remote"]["episode"]["obs_to_handover"]["p50_ms"]
                                                   / rows["local"]["episode"]["obs_to_handover"]["p50_ms"], 3),
                      "calls": args.calls, "episodes": args.episodes, **machine}))


if __name__ == "__main__":
    main()
