"""Observation-to-action-chunk latency (batch 1) per architecture and sampler, on the CPU.

    python bench/inference.py [--calls 15] [--threads 2]

DDPM-100, DDIM-16 and DDIM-10 for each Table I architecture (two 96x96 cameras, 84x84 centre
crop, horizon 16, paper-size configs). The encoder runs once per call; only the denoiser
loops. Target: resnet18-transformer with DDIM-10 under 150 ms p50, for 10 Hz control on a PC
without a GPU. One JSON object per line, then the samplers side by side as ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import hydra  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.policy_common import TABLE1, arch_name, compose_arch, fit_synthetic_normalizer, synthetic_batch  # noqa: E402

SAMPLERS = [("ddpm", 100), ("ddim", 16), ("ddim", 10)]
TARGET = {"arch": "resnet18-transformer", "sampler": "ddim-10", "p50_ms": 150.0}


def latencies(fn, calls: int) -> np.ndarray:
    fn()  # warm-up
    out = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1e3)
    return np.asarray(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=15)
    parser.add_argument("--ddpm-calls", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    obs = synthetic_batch(1)["obs"]
    rows = []
    for encoder, denoiser in TABLE1:
        policy = hydra.utils.instantiate(compose_arch(encoder, denoiser).policy).eval()
        fit_synthetic_normalizer(policy)
        with torch.no_grad():
            enc = latencies(lambda: policy.encode_obs(obs), args.calls)
        for kind, steps in SAMPLERS:
            policy.set_noise_scheduler(kind, steps)
            ms = latencies(lambda: policy.predict_action(obs), args.ddpm_calls if steps > 20 else args.calls)
            row = {"bench": "inference", "arch": arch_name(encoder, denoiser), "sampler": f"{kind}-{steps}",
                   "batch": 1, "p50_ms": round(float(np.percentile(ms, 50)), 1),
                   "p95_ms": round(float(np.percentile(ms, 95)), 1), "encoder_p50_ms": round(float(np.median(enc)), 1),
                   "calls": len(ms), "threads": torch.get_num_threads()}
            if (row["arch"], row["sampler"]) == (TARGET["arch"], TARGET["sampler"]):
                row["target_p50_ms"] = TARGET["p50_ms"]
                row["meets_target"] = row["p50_ms"] < TARGET["p50_ms"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    for arch in dict.fromkeys(r["arch"] for r in rows):
        mine = {r["sampler"]: r["p50_ms"] for r in rows if r["arch"] == arch}
        print(json.dumps({"bench": "inference_ratios", "arch": arch, "baseline": "ddim-10",
                          "p50_ratio": {s: round(v / mine["ddim-10"], 2) for s, v in mine.items()}}))


if __name__ == "__main__":
    main()
