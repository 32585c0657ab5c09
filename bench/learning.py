"""Learning curves: train on a fixed buffer, roll out at step budgets, print true success as JSON lines.

    python bench/learning.py --buffer data/demo_pick_place_4cases_noise0.02.zarr \
        --budgets 500,1000,2000 --seeds 0,1 --trials 5 [--layouts train,1] -- experiment=cpu_demo ...

    python bench/learning.py --checkpoint <run>/checkpoints/epoch=0012.ckpt [--blind camera_0,camera_1]

For every training seed, one run of max(budgets) gradient steps (the LR schedule spans that run)
is snapshotted at each budget; each snapshot's EMA policy is rolled out on every case for
`--trials` trials with seeds of their own (`--trial-seed` + 1000 x case + trial, not the sweep's
hashed ones), and success is the task's predicate, not a ballot. `--layouts` names the layouts
each snapshot is scored on: `train` (the training data's) and/or case seeds (`1`: layouts drawn
from another seed than the training data's, never seen), one line each; `--blind` blacks out cameras (does the policy use them?); `--checkpoint` evaluates
given checkpoints instead of training. The overrides after `--` are train.py's. One line per
(seed, budget, layouts) or (checkpoint, layouts), each with its Wilson 95% interval, and a summary
per (budget, layouts) pooling all trials of all seeds (or of all the checkpoints given), with its
interval; the same figures as a markdown table on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("TQDM_DISABLE", "1")  # read when tqdm is imported: JSON lines only

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf, open_dict  # noqa: E402

from diffusion_framework.configs import compose_config, compose_with_choices  # noqa: E402
from diffusion_framework.env.factory import make_env  # noqa: E402
from diffusion_framework.eval.evaluate import eval_task  # noqa: E402
from diffusion_framework.eval.rollout import RolloutConfig, run_rollout  # noqa: E402
from diffusion_framework.eval.vpr import wilson_interval  # noqa: E402
from diffusion_framework.policy.loading import load_policy  # noqa: E402
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace  # noqa: E402



def train(overrides: list[str], buffer: str, seed: int, budgets: list[int], out_dir: str) -> dict[int, str]:
    """One run of max(budgets) steps; -> {budget: checkpoint path}."""
    cfg, choices = compose_with_choices("train", [
        *overrides, f"training.dataset_paths=[{buffer}]", f"seed={seed}", "logging.mode=disabled",
        f"training.max_steps={max(budgets)}", f"training.checkpoint_steps=[{','.join(map(str, budgets))}]"])
    ws = TrainDiffusionWorkspace(cfg, output_dir=out_dir, choices=choices)
    ws.run()
    return {b: ws.checkpoint_path(f"step{b}") for b in budgets}


class Blindfolded:
    """A policy whose cameras in `keys` see black frames: shows whether (and which) vision it uses."""

    def __init__(self, policy, keys: list[str]):
        self.policy, self.keys, self.device, self.n_obs_steps = policy, keys, policy.device, policy.n_obs_steps

    def predict_action(self, obs, generator=None):
        return self.policy.predict_action({k: v * 0 if k in self.keys else v for k, v in obs.items()},
                                          generator=generator)


def parse_case_seed(value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise SystemExit(f"--layouts: {value!r} is neither 'train' nor a case seed (an integer)") from None


def layout_name(case_seed: int | None) -> str:
    """'train' for the training data's layouts, else 'case_seed=<n>' (layouts never seen)."""
    return "train" if case_seed is None else f"case_seed={case_seed}"


def table_row(who, steps, layouts: str, k: int, n: int) -> str:
    low, high = wilson_interval(k, n)
    return f"| {who} | {steps} | {layouts} | {k}/{n} = {k / n:.2f} [{low:.2f}, {high:.2f}] |"


def success_per_case(ckpt: str, cases: list[int] | None, trials: int, trial_seed: int, case_seed: int | None,
                     time_limit_s: float | None, env_overrides: list[str], blind: list[str] = ()) -> dict[int, int]:
    """Successes per case (default: every case of the task) of `trials` rollouts each."""
    policy, train_cfg = load_policy(ckpt)
    if blind:
        policy = Blindfolded(policy, list(blind))
    task_cfg = OmegaConf.to_container(eval_task(train_cfg.task, case_seed)[0], resolve=True)
    env_cfg = compose_config("eval_real", ["run_dir=none", *env_overrides]).env
    wins = {}
    with make_env(env_cfg, task_cfg) as env:
        rollout = RolloutConfig(time_limit_s=float(time_limit_s or env.task.time_limit_s))
        for case in range(env.task.n_cases) if cases is None else cases:
            wins[case] = sum(bool(run_rollout(env, policy, task_cfg["shape_meta"], case, rollout,
                                              seed=trial_seed + 1000 * case + k).success) for k in range(trials))
    return wins


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--buffer", help="the replay buffer to train on (not needed with --checkpoint)")
    parser.add_argument("--budgets", default="500,1000,2000", help="gradient steps, comma-separated")
    parser.add_argument("--seeds", default="0,1", help="training seeds")
    parser.add_argument("--cases", default=None, help="default: every case of the task")
    parser.add_argument("--trials", type=int, default=5, help="per case and snapshot")
    parser.add_argument("--trial-seed", type=int, default=10_000)
    parser.add_argument("--layouts", default="train",
                        help="comma-separated: 'train' (the training layouts) and/or case seeds, e.g. train,1")
    parser.add_argument("--time-limit-s", type=float, default=15.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None, help="keep the runs here (default: a temporary dir)")
    parser.add_argument("--env", action="append", default=[], help="eval env override, e.g. env.control_hz=10")
    parser.add_argument("--blind", default="", help="cameras zeroed at evaluation, e.g. camera_0,camera_1")
    parser.add_argument("--checkpoint", action="append", default=[],
                        help="evaluate this checkpoint instead of training (repeatable; --budgets/--seeds unused)")
    parser.add_argument("overrides", nargs="*", help="train.py overrides (after --)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    budgets = sorted(int(b) for b in args.budgets.split(","))
    seeds = [int(s) for s in args.seeds.split(",")]
    blind = [k for k in args.blind.split(",") if k]
    layouts = [None if v == "train" else parse_case_seed(v) for v in args.layouts.split(",")]
    totals: dict[tuple, list[int]] = {}
    table: list[str] = []

    cases = [int(c) for c in args.cases.split(",")] if args.cases else None

    def evaluate(ckpt: str, row: dict) -> None:
        for case_seed in layouts:
            start = time.perf_counter()
            wins = success_per_case(ckpt, cases, args.trials, args.trial_seed, case_seed,
                                    args.time_limit_s, args.env, blind)
            n, k = len(wins) * args.trials, sum(wins.values())
            total = totals.setdefault((row.get("steps", "checkpoints"), layout_name(case_seed)), [0, 0])
            total[0] += k
            total[1] += n
            table.append(table_row(row.get("seed", row.get("checkpoint")), row.get("steps", "-"), layout_name(case_seed), k, n))
            print(json.dumps({"bench": "learning", **row, "layouts": layout_name(case_seed), "successes": k,
                              "trials": n, "success_rate": round(k / n, 3),
                              "wilson95": [round(v, 3) for v in wilson_interval(k, n)], "per_case": wins,
                              "blind": blind, "eval_s": round(time.perf_counter() - start, 1),
                              "overrides": args.overrides}), flush=True)

    if args.checkpoint:
        for ckpt in args.checkpoint:
            evaluate(ckpt, {"checkpoint": ckpt})
    else:
        with tempfile.TemporaryDirectory() as tmp:
            for seed in seeds:
                start = time.perf_counter()
                ckpts = train(args.overrides, args.buffer, seed, budgets, os.path.join(args.out or tmp, f"seed{seed}"))
                train_s = round(time.perf_counter() - start, 1)
                for budget, ckpt in ckpts.items():
                    evaluate(ckpt, {"seed": seed, "steps": budget, "train_s": train_s})
    for (budget, layout), (k, n) in totals.items():  # pooled over the seeds (or the checkpoints given)
        low, high = wilson_interval(k, n)
        table.append(table_row("**pooled**", budget, layout, k, n))
        print(json.dumps({"bench": "learning_curve", "steps": budget, "layouts": layout, "successes": k, "trials": n,
                          "success_rate": round(k / n, 3), "wilson95": [round(low, 3), round(high, 3)],
                          **({"checkpoints": args.checkpoint} if args.checkpoint else {"seeds": seeds}),
                          "blind": blind}), flush=True)
    print("\n".join(["| training seed / checkpoint | steps | layouts | true success (Wilson 95%) |",
                      "|---|---|---|---|", *table]), file=sys.stderr)

if __name__ == "__main__":
    main()
