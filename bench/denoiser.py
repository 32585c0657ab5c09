"""The denoisers alone, this code against another revision's, alternated in one process (steadier
than whole-step benches on a shared machine): training forward + backward at batch 32, and one
sampling step at batch 1 (ours with the observation part prepared once per chunk).

    python bench/denoiser.py [--baseline 1fa1308] [--threads 2] [--reps 7]

Both sides get the same weights (the state dicts are the same). One JSON object per configuration.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench import baseline  # noqa: E402
from diffusion_framework.model.transformer import TransformerDenoiser  # noqa: E402
from diffusion_framework.model.unet1d import ConditionalUnet1D  # noqa: E402

# name: (class name, kwargs); cond_dim / n_obs_steps as the paper-size and the demo policies build them
CONFIGS = {
    "unet paper": ("ConditionalUnet1D", dict(input_dim=10, cond_dim=1034, horizon=16, n_obs_steps=2)),
    "unet cpu_demo": ("ConditionalUnet1D", dict(input_dim=10, cond_dim=138, horizon=16, n_obs_steps=1,
                                                down_dims=(64, 128, 256))),
    "transformer paper": ("TransformerDenoiser", dict(input_dim=10, cond_dim=1034, horizon=16, n_obs_steps=2)),
}
CURRENT = {"ConditionalUnet1D": ConditionalUnet1D, "TransformerDenoiser": TransformerDenoiser}
FILES = {"ConditionalUnet1D": "unet1d.py", "TransformerDenoiser": "transformer.py"}


def baseline_class(root, name: str):
    """`name` from the revision's diffusion_framework/model file, loaded as a standalone module."""
    path = root / "diffusion_framework" / "model" / FILES[name]
    spec = importlib.util.spec_from_file_location(f"baseline_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, name)


def median_ms(fns: dict, reps: int) -> dict:
    """Median milliseconds of each function, called in turn `reps` times after one warm-up each."""
    times = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(reps):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {name: round(float(np.median(v)), 2) for name, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="1fa1308", metavar="REV")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reps", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    root = baseline.tree(args.baseline)
    for label, (name, kwargs) in CONFIGS.items():
        torch.manual_seed(0)
        ours = CURRENT[name](**kwargs)
        theirs = baseline_class(root, name)(**kwargs)
        theirs.load_state_dict(ours.state_dict())
        b, to = 32, kwargs["n_obs_steps"]
        x, t = torch.randn(b, kwargs["horizon"], kwargs["input_dim"]), torch.randint(0, 100, (b,))
        cond = torch.randn(b, to, kwargs["cond_dim"])
        train = median_ms({side: (lambda m=m: m.train()(x, t, cond).square().mean().backward())
                           for side, m in (("baseline", theirs), ("current", ours))}, args.reps)
        with torch.inference_mode():
            ours.eval(), theirs.eval()
            prepared = ours.prepare_condition(cond[:1])
            step = median_ms({"baseline": lambda: theirs(x[:1], torch.tensor(7), cond[:1]),
                              "current": lambda: ours.denoise(x[:1], torch.tensor(7), prepared)}, 3 * args.reps)
        print(json.dumps({"bench": "denoiser", "config": label, "baseline": args.baseline, "threads": args.threads,
                          "train_fwd_bwd_b32_ms": train, "train_speedup": round(train["baseline"] / train["current"], 2),
                          "sampling_step_b1_ms": step, "step_speedup": round(step["baseline"] / step["current"], 2)}),
              flush=True)


if __name__ == "__main__":
    main()
