"""Training throughput (samples/s) of the four Table I architectures on the CPU.

    python bench/train_step.py [--steps 3] [--batch 32] [--threads 2]
    python bench/train_step.py --demo [--steps 8]

Batch 32, two 96x96 cameras with an 84x84 crop, horizon 16, n_obs_steps 2, the default
(paper-size) encoder and denoiser configs. A step is the workspace's real training step:
loss, backward, gradient clipping, AdamW, EMA. One JSON object per line; the last lines put
the architectures side by side as ratios to the first.
--demo: the README demo's step instead (experiment=cpu_demo, 32x32 cameras), with the fused
AdamW against the per-tensor one (optimizer.fused), as a ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from bench.policy_common import IMAGE_SIZE, N_OBS_STEPS, TABLE1, arch_name, compose_arch, fit_synthetic_normalizer, synthetic_batch  # noqa: E402
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace  # noqa: E402

DEMO_IMAGE_SIZE = 32  # .ci/demo's cameras


def measure(encoder: str, denoiser: str, batch_size: int, steps: int, extra: list[str] = (),
            image_size: int = IMAGE_SIZE, n_obs_steps: int = N_OBS_STEPS) -> dict:
    with tempfile.TemporaryDirectory() as out:
        cfg = compose_arch(encoder, denoiser, list(extra), image_size, n_obs_steps)
        ws = TrainDiffusionWorkspace(cfg, output_dir=out)
        fit_synthetic_normalizer(ws.model)
        ws.ema.copy_from(ws.model)
        batch = synthetic_batch(batch_size, image_size=image_size, n_obs_steps=cfg.n_obs_steps)
        ws.model.train()
        ws.train_step(batch)  # warm-up
        times = []
        for _ in range(steps):
            start = time.perf_counter()
            ws.train_step(batch)
            times.append(time.perf_counter() - start)
        n_params = sum(p.numel() for p in ws.model.parameters())
    step_s = sorted(times)[len(times) // 2]
    return {"bench": "train_step", "arch": arch_name(encoder, denoiser), "overrides": list(extra), "batch": batch_size,
            "median_step_s": round(step_s, 3), "samples_per_s": round(batch_size / step_s, 2),
            "params_m": round(n_params / 1e6, 2), "threads": torch.get_num_threads(), "steps": steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--demo", action="store_true", help="the cpu_demo step, fused vs per-tensor AdamW")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.demo:
        loop, fused = (measure("resnet18", "unet", args.batch, args.steps, ["experiment=cpu_demo", f"optimizer.fused={f}"],
                               image_size=DEMO_IMAGE_SIZE, n_obs_steps=1) for f in ("false", "true"))
        for r in (loop, fused):
            print(json.dumps(r), flush=True)
        print(json.dumps({"bench": "train_step_demo_ratio", "fused_over_per_tensor_samples_per_s":
                          round(fused["samples_per_s"] / loop["samples_per_s"], 3)}))
        return
    results = []
    for encoder, denoiser in TABLE1:
        results.append(measure(encoder, denoiser, args.batch, args.steps))
        print(json.dumps(results[-1]), flush=True)
    base = results[0]
    print(json.dumps({"bench": "train_step_ratios", "baseline": base["arch"],
                      "samples_per_s_ratio": {r["arch"]: round(r["samples_per_s"] / base["samples_per_s"], 3)
                                              for r in results}}))


if __name__ == "__main__":
    main()
