"""Observation-to-action-chunk latency (batch 1) per architecture and sampler on the CPU, and where it goes.

    python bench/inference.py [--calls 15] [--threads 2] [--arch res18_transformer]
    python bench/inference.py --baseline 1fa1308 [--rounds 2]   # beside another revision's code, as ratios
    python bench/inference.py --profile                          # milliseconds per part of one call
    python bench/inference.py --precision fp32,bf16              # weights in bfloat16 (CPUs with AMX) beside fp32
    python bench/inference.py --compile off,on                   # torch.compile'd (policy.compile=true) beside eager
    python bench/inference.py --compile-cache --sampler ddim-10  # the compiled first call cold (an empty compile
                                                                 # cache) and warm (a second process, same cache)
    python bench/inference.py --demo                             # the README demo's policy (experiment=cpu_demo)

DDPM-100, DDIM-16, DDIM-10, DPM-Solver++-5 and UniPC-5 for each Table I architecture (two 96x96
cameras, 84x84 centre crop, horizon 16, paper-size configs). The encoder and the denoiser's
observation part ("condition") run once per call; only the denoiser step and the sampler step loop.
Target: res18_transformer with DDIM-10 at most 100 ms p50, for 10 Hz control on a PC without a
GPU. --demo: the README demo's policy instead (experiment=cpu_demo: Res18/UNet, 32x32 cameras, one
frame). --compile-cache: per architecture and sampler, two fresh processes share a new, empty
TORCHINDUCTOR_CACHE_DIR (under --cache-dir, else a temporary one) and each times its policy's first
compiled call, the compile included (wall and CPU seconds, --threads compile workers): what the first
and every later process on a machine pay. One
JSON object per line, then the samplers (or the revisions) side by side as ratios.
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

from bench import baseline, compile_cache  # noqa: E402
from bench.policy_common import (IMAGE_SIZE, N_OBS_STEPS, TABLE1, arch_name, compose_arch,  # noqa: E402
                                 fit_synthetic_normalizer, profile_parts, synthetic_batch)
from diffusion_framework.policy.parts import make_policy  # noqa: E402

SAMPLERS = [("ddpm", 100), ("ddim", 16), ("ddim", 10), ("dpmsolver++", 5), ("unipc", 5)]
TARGET = {"arch": "res18_transformer", "sampler": "ddim-10", "p50_ms": 100.0}
PARTS = ["encoder", "condition", "denoiser step", "sampler step"]
DEMO = {"extra": ["experiment=cpu_demo"], "image_size": 32, "n_obs_steps": 1}  # the README demo's policy
DEMO_ARCH = ("resnet18", "unet")


def latencies(fn, calls: int) -> np.ndarray:
    fn()  # warm-up
    out = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1e3)
    return np.asarray(out)


def policy_and_obs(encoder: str, denoiser: str, kind: str, steps: int, precision: str = "fp32", compile: bool = False,
                   demo: bool = False):
    size = DEMO if demo else {"extra": [], "image_size": IMAGE_SIZE, "n_obs_steps": N_OBS_STEPS}
    policy = make_policy(compose_arch(encoder, denoiser, **size).policy).eval()
    fit_synthetic_normalizer(policy)
    policy.set_noise_scheduler(kind, steps)
    if precision != "fp32":
        policy.set_precision(precision)
    if compile:
        policy.compile_for_inference()
    return policy, synthetic_batch(1, image_size=size["image_size"], n_obs_steps=size["n_obs_steps"])["obs"]


def first_call(encoder: str, denoiser: str, kind: str, steps: int, precision: str = "fp32", demo: bool = False) -> dict:
    """Seconds of a compiled policy's first predict_action (the compile, from TORCHINDUCTOR_CACHE_DIR's
    caches where they hold it); run in a fresh process (--compile-cache)."""
    policy, obs = policy_and_obs(encoder, denoiser, kind, steps, precision, compile=True, demo=demo)
    return compile_cache.timed_first_call(lambda: policy.predict_action(obs))


def cold_and_warm(encoder: str, denoiser: str, kind: str, steps: int, threads: int, precision: str = "fp32",
                  demo: bool = False, root: str | None = None) -> dict:
    """The first compiled call in a process with an empty compile cache (cold) and in the next one (warm)."""
    kwargs = dict(encoder=encoder, denoiser=denoiser, kind=kind, steps=steps, precision=precision, demo=demo)
    return {"bench": "inference_compile_cache", "arch": arch_name(encoder, denoiser), "sampler": f"{kind}-{steps}",
            "size": "cpu_demo" if demo else "paper", "precision": precision,
            **compile_cache.cold_and_warm("bench.inference", "first_call", kwargs, threads, root)}


def measure(encoder: str, denoiser: str, kind: str, steps: int, calls: int, precision: str = "fp32",
            compile: bool = False, demo: bool = False) -> dict:
    """p50/p95 milliseconds of predict_action at batch 1, and of its encoder part; with `compile`,
    also the seconds the first call took (the compile)."""
    policy, obs = policy_and_obs(encoder, denoiser, kind, steps, precision, compile, demo)
    start = time.perf_counter()
    policy.predict_action(obs)  # the first call: compiles a compiled policy
    first_s = time.perf_counter() - start
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=policy.precision == "bf16"):
        enc = latencies(lambda: policy.encode_obs(obs), calls)
    ms = latencies(lambda: policy.predict_action(obs), calls)
    row = {"bench": "inference", "arch": arch_name(encoder, denoiser), "sampler": f"{kind}-{steps}",
           "precision": precision, **({"precision_used": policy.precision} if precision == "auto" else {}),
           **({"size": "cpu_demo"} if demo else {}),
           **({"compile": True, "first_call_s": round(first_s, 1)} if compile else {}),
           "batch": 1,
           "p50_ms": round(float(np.percentile(ms, 50)), 1), "p95_ms": round(float(np.percentile(ms, 95)), 1),
           "encoder_p50_ms": round(float(np.median(enc)), 1), "calls": len(ms), "threads": torch.get_num_threads()}
    if (row["arch"], row["sampler"]) == (TARGET["arch"], TARGET["sampler"]):
        row["target_p50_ms"] = TARGET["p50_ms"]
        row["meets_target"] = row["p50_ms"] <= TARGET["p50_ms"]
    return row


def profile(encoder: str, denoiser: str, kind: str, steps: int, calls: int, precision: str = "fp32",
            compile: bool = False, demo: bool = False) -> dict:
    """Milliseconds per part of one predict_action call (all sampling steps summed)."""
    policy, obs = policy_and_obs(encoder, denoiser, kind, steps, precision, compile, demo)
    return {"bench": "inference_profile", "arch": arch_name(encoder, denoiser), "sampler": f"{kind}-{steps}",
            "precision": precision, "compile": compile, "calls": calls, "threads": torch.get_num_threads(),
            **profile_parts(lambda: policy.predict_action(obs), PARTS, calls)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=15)
    parser.add_argument("--ddpm-calls", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--arch", default=None, help="one of " + ", ".join(arch_name(*a) for a in TABLE1))
    parser.add_argument("--sampler", default=None, help="one of " + ", ".join(f"{k}-{s}" for k, s in SAMPLERS))
    parser.add_argument("--baseline", metavar="REV", help="also measure git revision REV's code, alternately")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds of --baseline")
    parser.add_argument("--profile", action="store_true", help="milliseconds per part of a call")
    parser.add_argument("--precision", default="fp32",
                        help="the policy's inference arithmetic, fp32, bf16 and/or auto (comma-separated: side by "
                             "side)")
    parser.add_argument("--compile", default="off",
                        help="torch.compile the policy (policy.compile_for_inference): off and/or on, side by side")
    parser.add_argument("--demo", action="store_true", help="the README demo's policy instead of the paper-size ones")
    parser.add_argument("--compile-cache", action="store_true",
                        help="the compiled first call cold (empty compile cache) and warm (a second process)")
    parser.add_argument("--cache-dir", default=None,
                        help="--compile-cache: make its (temporary, emptied) cache directories here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    archs = [a for a in TABLE1 if args.arch in (None, arch_name(*a))]
    samplers = [s for s in SAMPLERS if args.sampler in (None, f"{s[0]}-{s[1]}")]
    precisions, compiles = args.precision.split(","), args.compile.split(",")
    if (not archs or not samplers or not set(precisions) <= {"fp32", "bf16", "auto"}
            or not set(compiles) <= {"off", "on"}):
        parser.error(f"--arch/--sampler/--precision/--compile: expected one of {[arch_name(*a) for a in TABLE1]} / "
                     f"{[f'{k}-{s}' for k, s in SAMPLERS]} / fp32,bf16,auto / off,on")
    if args.demo:
        archs = [DEMO_ARCH]
    if args.compile_cache:
        for encoder, denoiser in archs:
            for kind, steps in samplers:
                for precision in precisions:
                    print(json.dumps(cold_and_warm(encoder, denoiser, kind, steps, args.threads, precision, args.demo,
                                                   args.cache_dir)), flush=True)
        return
    variants = {f"{p}{'+compile' if c == 'on' else ''}": {"precision": p, "compile": c == "on"}
                for p in precisions for c in compiles}
    baseline_root = baseline.tree(args.baseline) if args.baseline else None  # exported once
    rows = []
    for encoder, denoiser in archs:
        for kind, steps in samplers:
            kwargs = dict(encoder=encoder, denoiser=denoiser, kind=kind, steps=steps,
                          calls=args.ddpm_calls if steps > 20 else args.calls, **({"demo": True} if args.demo else {}))
            if args.profile:
                for variant in variants.values():
                    print(json.dumps(profile(**kwargs, **variant)), flush=True)
            elif args.baseline:
                sides = {args.baseline: (baseline_root, kwargs),
                         **{f"current {name}": (baseline.REPO, {**kwargs, **v}) for name, v in variants.items()}}
                p50 = {name: [] for name in sides}
                for _ in range(args.rounds):
                    for name, (root, kw) in sides.items():
                        row = baseline.call(root, "bench.inference", "measure", kw, args.threads)
                        p50[name].append(row["p50_ms"])
                        print(json.dumps({**row, "side": name}), flush=True)
                med = {name: float(np.median(v)) for name, v in p50.items()}
                print(json.dumps({"bench": "inference_vs_baseline", "arch": arch_name(encoder, denoiser),
                                  "sampler": f"{kind}-{steps}", "p50_ms": med,
                                  "speedup": {name: round(med[args.baseline] / v, 3) for name, v in med.items()}}),
                      flush=True)
            else:
                for name, variant in variants.items():
                    rows.append({**measure(**kwargs, **variant), "variant": name})
                    print(json.dumps(rows[-1]), flush=True)
    for arch, variant in dict.fromkeys((r["arch"], r["variant"]) for r in rows):
        mine = {r["sampler"]: r["p50_ms"] for r in rows if (r["arch"], r["variant"]) == (arch, variant)}
        if "ddim-10" in mine and len(mine) > 1:
            print(json.dumps({"bench": "inference_ratios", "arch": arch, "variant": variant, "baseline": "ddim-10",
                              "p50_ratio": {s: round(v / mine["ddim-10"], 2) for s, v in mine.items()}}))
    for arch, sampler in dict.fromkeys((r["arch"], r["sampler"]) for r in rows):
        mine = {r["variant"]: r["p50_ms"] for r in rows if (r["arch"], r["sampler"]) == (arch, sampler)}
        if len(mine) > 1:
            first = next(iter(mine))
            print(json.dumps({"bench": "inference_variants", "arch": arch, "sampler": sampler, "baseline": first,
                              "speedup": {v: round(mine[first] / ms, 2) for v, ms in mine.items()}}))


if __name__ == "__main__":
    main()
