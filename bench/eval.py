"""Evaluation throughput: sim trials per minute with 1..N worker processes (`eval_real.py workers=N`).

    python bench/eval.py [--workers 1,2] [--n_trials 2] [--cases 0,1] [--time_limit_s 1.2] [--run_dir <run>]

The same quick sweep (every checkpoint x cases x n_trials, 2 DDIM steps, ballot=sim, videos recorded)
of a tiny trained run (trained first, as tests/helpers_eval.py does, unless --run_dir names one) into a
fresh eval dir per worker count; the wall time includes starting the workers and loading their policies.
One JSON object per line, each with its ratio to 1 worker (the first count given).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "osmesa")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

from helpers_eval import eval_overrides, make_tiny_run  # noqa: E402

from diffusion_framework.configs import compose_config  # noqa: E402
from diffusion_framework.eval.evaluate import evaluate  # noqa: E402


def trials_per_minute(run_dir: str, eval_dir: str, workers: int, cases: str, n_trials: int,
                      time_limit_s: float) -> tuple[float, int, float]:
    """(trials per minute, trials, wall seconds) of one evaluation with `workers` processes."""
    cfg = compose_config("eval_real", eval_overrides(run_dir, eval_dir, workers=workers, cases=f"[{cases}]",
                                                     n_trials=n_trials, **{"rollout.time_limit_s": time_limit_s}))
    start = time.perf_counter()
    summary = evaluate(cfg)
    wall = time.perf_counter() - start
    n = sum(c["n"] for c in summary["checkpoints"])
    return n / wall * 60.0, n, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated; the first is the reference")
    parser.add_argument("--n_trials", type=int, default=2)
    parser.add_argument("--cases", default="0,1")
    parser.add_argument("--time_limit_s", type=float, default=1.2)
    parser.add_argument("--run_dir", default=None, help="a train.py run dir; default: train a tiny one")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.run_dir or make_tiny_run(os.path.join(tmp, "tiny"))
        reference = None
        for workers in counts:
            rate, n, wall = trials_per_minute(run_dir, os.path.join(tmp, f"eval_{workers}"), workers, args.cases,
                                              args.n_trials, args.time_limit_s)
            reference = reference or rate
            print(json.dumps({"bench": "eval_trials_per_minute", "workers": workers, "value": round(rate, 1),
                              "trials": n, "wall_s": round(wall, 1), "cpus": os.cpu_count(),
                              f"over_{counts[0]}_worker{'s' * (counts[0] > 1)}": round(rate / reference, 3)}),
                  flush=True)


if __name__ == "__main__":
    main()
