"""Training throughput (samples/s) of the Table I architectures on the CPU, and where a step's time goes.

    python bench/train_step.py [--steps 3] [--batch 32] [--threads 2] [--arch res18_unet]
    python bench/train_step.py --demo                          # the README demo's step (experiment=cpu_demo)
    python bench/train_step.py --baseline 1fa1308 [--rounds 2] # beside another revision's code, as a ratio
    python bench/train_step.py --compare training.amp=true     # beside a config change (bf16 autocast), as a ratio
    python bench/train_step.py --compare "training.amp=true training.compile=true"  # several overrides in one side
    python bench/train_step.py --profile                       # milliseconds per part of one step
    python bench/train_step.py --distributed [--demo]          # 1 and 2 training processes (gloo), as a ratio
    python bench/train_step.py --device cuda --compare training.amp=true  # every side on a GPU (the GPU fast path)
    python bench/train_step.py --compile-cache [--demo]        # training.compile's first step cold and warm

Batch 32, two 96x96 cameras with an 84x84 crop, horizon 16, n_obs_steps 2, the default (paper-size)
encoder and denoiser configs; --demo: 32x32 cameras, one frame, experiment=cpu_demo. A step is the
workspace's real training step: loss, backward, gradient clipping, AdamW, EMA. --profile splits it
into the parts train_step labels (encoder, denoiser, loss, backward, clip, optimizer, ema) plus the
DataLoader's time per batch ("data", uint8 images from an in-memory replay buffer). --distributed:
the same global batch over 1 and 2 processes (gloo, as under torchrun: each its share of the batch
and --threads // N threads, DistributedDataParallel averaging the gradients). One JSON object per
line; the last lines put the alternatives side by side as ratios. --device puts every side's
training on that device (each step ends in the loss's `.item()`, so a GPU step is timed to its end).
--compile-cache: the first step with training.compile=true (the compile) in a fresh process with an empty
compile cache, then in a second one with the cache the first left (bench/compile_cache.py).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench import baseline, compile_cache  # noqa: E402
from bench.policy_common import (IMAGE_SIZE, N_OBS_STEPS, TABLE1, arch_name, compose_arch,  # noqa: E402
                                 fit_synthetic_normalizer, profile_parts, synthetic_batch, synthetic_loader)
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace  # noqa: E402

DEMO = {"extra": ["experiment=cpu_demo"], "image_size": 32, "n_obs_steps": 1}  # .ci/demo's step
PARTS = ["encoder", "denoiser", "loss", "backward", "clip", "optimizer", "ema"]


def workspace(encoder: str, denoiser: str, out: str, extra: list[str], image_size: int, n_obs_steps: int):
    """The training workspace, one of several processes if RANK/WORLD_SIZE/MASTER_* say so."""
    cfg = compose_arch(encoder, denoiser, list(extra), image_size, n_obs_steps)
    ws = TrainDiffusionWorkspace(cfg, output_dir=out)
    fit_synthetic_normalizer(ws.model)
    ws.ema.copy_from(ws.model)
    if hasattr(ws, "dist"):  # revisions before distributed training (--baseline) train in one process, eagerly
        ws.prepare_loss()
    ws.model.train()
    return ws


def measure(encoder: str, denoiser: str, batch_size: int, steps: int, extra: list[str] = (),
            image_size: int = IMAGE_SIZE, n_obs_steps: int = N_OBS_STEPS) -> dict:
    """Median seconds per training step on a synthetic batch (after one warm-up step); of several
    processes, this one's share of the global `batch_size`."""
    with tempfile.TemporaryDirectory() as out:
        ws = workspace(encoder, denoiser, out, list(extra), image_size, n_obs_steps)
        dist = getattr(ws, "dist", None)  # None: a revision before distributed training (--baseline)
        rank, world_size = (dist.rank, dist.world_size) if dist is not None else (0, 1)
        batch = synthetic_batch(batch_size // world_size, seed=rank, image_size=image_size,
                                n_obs_steps=ws.cfg.n_obs_steps)
        ws.train_step(batch)  # warm-up
        times = []
        for _ in range(steps):
            start = time.perf_counter()
            ws.train_step(batch)
            times.append(time.perf_counter() - start)
        n_params = sum(p.numel() for p in ws.model.parameters())
        if dist is not None:
            dist.close()
    step_s = sorted(times)[len(times) // 2]
    return {"bench": "train_step", "arch": arch_name(encoder, denoiser), "overrides": list(extra), "batch": batch_size,
            "median_step_s": round(step_s, 3), "samples_per_s": round(batch_size / step_s, 2),
            "params_m": round(n_params / 1e6, 2), "threads": torch.get_num_threads(), "steps": steps}


def first_step(encoder: str, denoiser: str, batch_size: int, extra: list[str] = (), image_size: int = IMAGE_SIZE,
               n_obs_steps: int = N_OBS_STEPS) -> dict:
    """Seconds of the first training step with training.compile=true (the compile, from
    TORCHINDUCTOR_CACHE_DIR's caches where they hold it); run in a fresh process (--compile-cache)."""
    with tempfile.TemporaryDirectory() as out:
        ws = workspace(encoder, denoiser, out, [*extra, "training.compile=true"], image_size, n_obs_steps)
        batch = synthetic_batch(batch_size, image_size=image_size, n_obs_steps=ws.cfg.n_obs_steps)
        return compile_cache.timed_first_call(lambda: ws.train_step(batch))


def profile(encoder: str, denoiser: str, batch_size: int, steps: int, extra: list[str] = (),
            image_size: int = IMAGE_SIZE, n_obs_steps: int = N_OBS_STEPS) -> dict:
    """Milliseconds per part of a training step, and the DataLoader's milliseconds per batch."""
    with tempfile.TemporaryDirectory() as out:
        ws = workspace(encoder, denoiser, out, list(extra), image_size, n_obs_steps)
        batch = synthetic_batch(batch_size, image_size=image_size, n_obs_steps=ws.cfg.n_obs_steps)
        parts = profile_parts(lambda: ws.train_step(batch), PARTS, steps, nested={"loss": ["denoiser"]})
        loader = synthetic_loader(ws.cfg, batch_size)
        batches = iter(loader)
        next(batches)
        start = time.perf_counter()
        n = sum(1 for _ in zip(range(steps), batches))
        data_ms = (time.perf_counter() - start) * 1e3 / n
    parts["ms"]["data"] = round(data_ms, 1)
    parts["share_of_step_plus_data"] = {k: round(v / (parts["wall_ms"] + data_ms), 3) for k, v in parts["ms"].items()}
    return {"bench": "train_step_profile", "arch": arch_name(encoder, denoiser), "overrides": list(extra),
            "batch": batch_size, "steps": steps, "threads": torch.get_num_threads(), **parts}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure_rank(rank: int, processes: int, port: int, threads: int, kwargs: dict, out: str) -> None:
    """One of `processes` spawned processes: the environment torchrun gives a rank, then `measure`;
    rank 0 writes the result to `out`."""
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(processes), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(threads)
    result = measure(**kwargs)
    if rank == 0:
        with open(out, "w") as f:
            json.dump(result, f)


def measure_processes(processes: int, total_threads: int, kwargs: dict) -> dict:
    """`measure` over `processes` training processes sharing `total_threads` (the global batch unchanged)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "rank0.json")
        torch.multiprocessing.spawn(measure_rank, nprocs=processes,
                                    args=(processes, free_port(), total_threads // processes, kwargs, out))
        with open(out) as f:
            result = json.load(f)
    return {**result, "bench": "train_step_distributed", "processes": processes,
            "batch_per_process": kwargs["batch_size"] // processes}  # "threads": each process's


def side_by_side(label: str, runs: dict[str, list[dict]]) -> dict:
    """Median samples/s of each alternative, and each one's ratio to the first (the baseline, if any)."""
    medians = {name: float(np.median([r["samples_per_s"] for r in rs])) for name, rs in runs.items()}
    first = next(iter(medians.values()))
    return {"bench": "train_step_ratio", "config": label, "samples_per_s": medians,
            "ratio_to_first": {name: round(v / first, 3) for name, v in medians.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--arch", default=None, help="one of " + ", ".join(arch_name(*a) for a in TABLE1))
    parser.add_argument("--demo", action="store_true", help="the cpu_demo step instead of the paper-size one")
    parser.add_argument("--baseline", metavar="REV", help="also measure git revision REV's code, alternately")
    parser.add_argument("--compare", metavar="OVERRIDE", action="append", default=[],
                        help="also measure with this config override (or several, space-separated; repeatable), "
                             "alternately")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds of --baseline/--compare")
    parser.add_argument("--profile", action="store_true", help="milliseconds per part of a step")
    parser.add_argument("--device", default="cpu", help="training.device of every side: cpu, cuda, cuda:1, ...")
    parser.add_argument("--distributed", action="store_true",
                        help="1 and 2 training processes (gloo) on the same global batch, alternately")
    parser.add_argument("--compile-cache", action="store_true",
                        help="training.compile's first step cold (empty compile cache) and warm (a second process)")
    parser.add_argument("--cache-dir", default=None,
                        help="--compile-cache: make its (temporary, emptied) cache directories here")
    args = parser.parse_args()
    if args.distributed and (args.threads < 2 or args.batch % 2):
        parser.error(f"--distributed: --threads={args.threads} and --batch={args.batch} are shared by 2 processes; "
                     "expected --threads >= 2 and an even --batch")
    if args.distributed and args.device != "cpu":
        parser.error(f"--distributed runs gloo processes on the CPU; got --device {args.device}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    archs = [a for a in TABLE1 if args.arch in (None, arch_name(*a))]
    if not archs:
        parser.error(f"--arch {args.arch!r}: expected one of {[arch_name(*a) for a in TABLE1]}")
    if args.demo:
        archs = [("resnet18", "unet")]
    setting = DEMO if args.demo else {"extra": [], "image_size": IMAGE_SIZE, "n_obs_steps": N_OBS_STEPS}
    setting = {**setting, "extra": [*setting["extra"], f"training.device={args.device}"]}
    baseline_root = baseline.tree(args.baseline) if args.baseline else None  # exported once
    for encoder, denoiser in archs:
        kwargs = dict(encoder=encoder, denoiser=denoiser, batch_size=args.batch, steps=args.steps, **setting)
        label = arch_name(encoder, denoiser) + (" cpu_demo" if args.demo else "")
        if args.compile_cache:
            first = {k: v for k, v in kwargs.items() if k != "steps"}
            print(json.dumps({"bench": "train_step_compile_cache", "arch": label, "batch": args.batch,
                              **compile_cache.cold_and_warm("bench.train_step", "first_step", first, args.threads,
                                                            args.cache_dir)}), flush=True)
            continue
        if args.profile:
            print(json.dumps(profile(**kwargs)), flush=True)
            continue
        if args.distributed:
            runs = {f"{n} process{'es' if n > 1 else ''}": [] for n in (1, 2)}
            for _ in range(args.rounds):
                for n, name in enumerate(runs, start=1):
                    runs[name].append(measure_processes(n, args.threads, kwargs))
                    print(json.dumps(runs[name][-1]), flush=True)
            print(json.dumps(side_by_side(label, runs)), flush=True)
            continue
        if not (args.baseline or args.compare):
            print(json.dumps(measure(**kwargs)), flush=True)
            continue
        sides = {args.baseline: (baseline_root, kwargs)} if args.baseline else {}
        sides["current"] = (baseline.REPO, kwargs)
        for override in args.compare:
            sides[override] = (baseline.REPO, {**kwargs, "extra": [*setting["extra"], *override.split()]})
        runs = {name: [] for name in sides}
        for _ in range(args.rounds):
            for name, (root, kw) in sides.items():
                runs[name].append(baseline.call(root, "bench.train_step", "measure", kw, args.threads))
                print(json.dumps({**runs[name][-1], "side": name}), flush=True)
        print(json.dumps(side_by_side(label, runs)), flush=True)


if __name__ == "__main__":
    main()
