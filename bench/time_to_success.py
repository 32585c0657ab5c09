"""Time to a working policy, side by side: training minutes and steps until true success first reaches a target.

    python bench/time_to_success.py --buffer data/demo_pick_place_4cases_noise0.02.zarr \
        --shared "task=pick_place task.image_size=[32,32] task.n_cases=4" \
        --recipe "ours=experiment=cpu_demo training.max_steps=2000" \
        --recipe "dp=experiment=dp_reference denoiser.down_dims=[64,128,256]" \
        --every 250 --max-steps 6000 --max-minutes 80 --trials 5 --target 0.8 --threads 2

Each `--recipe name=<train.py overrides>` trains on the same buffer, for each of `--seeds`, with the
`--shared` overrides (the buffer's task, as collected), one after the other, in this process. Every
`--every` gradient steps the run's EMA policy is written and rolled out at once, `--trials` times on
every case of the task, on trial seeds of this bench's own (`--trial-seed` + 1000 x case + trial, never
the sweep's hashed ones), and judged by the task's predicate (true success). The training clock stops
while any checkpoint is written and while a snapshot is rolled out, so a recipe's minutes are its
training alone (data, steps, EMA, validation). A run stops at the first snapshot whose success
reaches `--target`, at its budget (`training.max_steps` in its overrides, else `--max-steps`; the LR
schedule spans it), past `--max-minutes`, or, for every recipe after the first, once its training
minutes exceed `--give-up-ratio` times the first recipe's minutes to the target on that seed: by then
its ratio to the first is known to be at least that.

JSON lines: one per snapshot (`time_to_success`), one per recipe (`time_to_success_recipe`: reached or not,
its steps and minutes, seconds per step), one per later recipe against the first (`time_to_success_ratio`,
a lower bound where that recipe never reached the target), each with the machine and threads. A markdown
table of the same on stderr.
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

import torch  # noqa: E402

from bench.learning import success_per_case  # noqa: E402
from bench.policy_common import machine  # noqa: E402
from diffusion_framework.configs import compose_with_choices  # noqa: E402
from diffusion_framework.eval.vpr import wilson_interval  # noqa: E402
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace  # noqa: E402


class Stop(Exception):
    """Ends a timed run from inside its training loop (target reached or minutes spent)."""


class TimedRun(TrainDiffusionWorkspace):
    """A training run whose step snapshots are rolled out as they are written, on a clock that stops meanwhile.

    `judge(checkpoint) -> (successes, trials)`; the run raises `Stop` at the first snapshot reaching
    `target` or once `give_up_s` training seconds have passed (None: never)."""

    def __init__(self, cfg, *, output_dir: str, choices: dict, judge, target: float, give_up_s: float | None,
                 on_snapshot):
        super().__init__(cfg, output_dir=output_dir, choices=choices)
        self.judge, self.target, self.give_up_s, self.on_snapshot = judge, target, give_up_s, on_snapshot
        self.snapshots: list[dict] = []
        self.stopped_by = "max_steps"
        self._clock_start = self._paused_s = 0.0

    def training_seconds(self) -> float:
        return time.perf_counter() - self._clock_start - self._paused_s

    def run(self) -> None:
        self._clock_start, self._paused_s = time.perf_counter(), 0.0
        try:
            super().run()
        except Stop:
            pass

    def checkpoint(self, paths: str | list[str]) -> None:
        train_s, paused = self.training_seconds(), time.perf_counter()
        super().checkpoint(paths)
        snapshot = self.checkpoint_path(f"step{self.global_step}")
        done = None
        if snapshot in ([paths] if isinstance(paths, str) else paths):
            start = time.perf_counter()
            k, n = self.judge(snapshot)
            row = {"steps": self.global_step, "train_s": round(train_s, 1), "successes": k, "trials": n,
                   "success_rate": round(k / n, 3), "wilson95": [round(v, 3) for v in wilson_interval(k, n)],
                   "eval_s": round(time.perf_counter() - start, 1)}
            self.snapshots.append(row)
            self.on_snapshot(row)
            if k / n >= self.target:
                done = "target"
            elif self.give_up_s is not None and train_s > self.give_up_s:
                done = "minutes"
        self._paused_s += time.perf_counter() - paused
        if done:
            self.stopped_by = done
            raise Stop


def recipe_max_steps(overrides: list[str], default: int) -> int:
    """A recipe's own budget where its overrides set one (experiment=cpu_demo's 2,000 is in its preset: give
    it as training.max_steps=2000 to keep it), else --max-steps."""
    own = [o.split("=", 1)[1] for o in overrides if o.startswith("training.max_steps=")]
    return int(own[-1]) if own else default


def parse_recipe(value: str) -> tuple[str, list[str]]:
    name, sep, overrides = value.partition("=")
    if not sep or not name or not overrides.strip():
        raise SystemExit(f"--recipe {value!r}: expected name=<train.py overrides>, e.g. ours=experiment=cpu_demo")
    return name, overrides.split()


def ratio_bound(reached: bool, first_reached: bool) -> str:
    if not first_reached:
        return "unknown: the first recipe never reached the target"
    return "exact" if reached else "at least"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--buffer", required=True, help="the replay buffer every recipe trains on")
    parser.add_argument("--recipe", action="append", type=parse_recipe, required=True,
                        help="name=<train.py overrides>; the first is the one the others are compared with")
    parser.add_argument("--shared", default="", help="train.py overrides of every recipe: the buffer's task")
    parser.add_argument("--every", type=int, default=250, help="gradient steps between rolled-out snapshots")
    parser.add_argument("--max-steps", type=int, default=4000,
                        help="a recipe's budget (its LR schedule's span) unless it sets training.max_steps")
    parser.add_argument("--max-minutes", type=float, default=None, help="stop any recipe past these training minutes")
    parser.add_argument("--target", type=float, default=0.8, help="true success to reach")
    parser.add_argument("--give-up-ratio", type=float, default=3.0,
                        help="stop a later recipe past this many times the first's minutes to the target")
    parser.add_argument("--trials", type=int, default=5, help="per case and snapshot")
    parser.add_argument("--trial-seed", type=int, default=20_000)
    parser.add_argument("--seeds", default="0", help="training seeds, comma-separated: every recipe trains on each")
    parser.add_argument("--time-limit-s", type=float, default=15.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None, help="keep the runs here (default: a temporary dir)")
    args = parser.parse_args()
    if args.every < 1 or any(recipe_max_steps(o, args.max_steps) < args.every for _, o in args.recipe):
        raise SystemExit(f"--every {args.every}: expected at least 1 and at most each recipe's budget in steps")
    torch.set_num_threads(args.threads)
    host = {**machine(args.threads), "cores": os.cpu_count()}
    table = []

    def judge(ckpt: str) -> tuple[int, int]:
        wins = success_per_case(ckpt, None, args.trials, args.trial_seed, None, args.time_limit_s, [])
        return sum(wins.values()), len(wins) * args.trials

    def time_recipe(name: str, overrides: list[str], seed: int, give_up_s: float | None, out_dir: str) -> TimedRun:
        def report(row: dict) -> None:
            low, high = row["wilson95"]
            table.append(f"| {name} | {seed} | {row['steps']} | {row['train_s'] / 60:.1f} | "
                         f"{row['successes']}/{row['trials']} = {row['success_rate']:.2f} [{low:.2f}, {high:.2f}] |")
            print(json.dumps({"bench": "time_to_success", "recipe": name, "seed": seed, **row,
                              "overrides": overrides, **host}), flush=True)

        max_steps = recipe_max_steps(overrides, args.max_steps)
        steps = range(args.every, max_steps + 1, args.every)
        cfg, choices = compose_with_choices("train", [
            *args.shared.split(), *overrides, f"training.dataset_paths=[{args.buffer}]", f"seed={seed}",
            "logging.mode=disabled", f"training.max_steps={max_steps}",
            f"training.checkpoint_steps=[{','.join(map(str, steps))}]"])
        limits = [s for s in (give_up_s, args.max_minutes and args.max_minutes * 60) if s]
        run = TimedRun(cfg, output_dir=out_dir, choices=choices, judge=judge, target=args.target,
                       give_up_s=min(limits) if limits else None, on_snapshot=report)
        run.run()
        return run

    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            first = None
            for name, overrides in args.recipe:
                give_up_s = first["train_s"] * args.give_up_ratio if first and first["reached"] else None
                out_dir = os.path.join(args.out or tmp, f"{name}_seed{seed}")
                run = time_recipe(name, overrides, seed, give_up_s, out_dir)
                last = run.snapshots[-1] if run.snapshots else {"steps": run.global_step,
                                                                "train_s": round(run.training_seconds(), 1)}
                result = {"reached": run.stopped_by == "target", "steps": last["steps"], "train_s": last["train_s"]}
                print(json.dumps({"bench": "time_to_success_recipe", "recipe": name, "seed": seed,
                                  "target": args.target, **result, "stopped_by": run.stopped_by,
                                  "train_min": round(last["train_s"] / 60, 2),
                                  "s_per_step": round(last["train_s"] / max(last["steps"], 1), 3),
                                  "trials_per_snapshot": last.get("trials"), "overrides": overrides, **host}),
                      flush=True)
                if first is None:
                    first = result
                    continue
                print(json.dumps({"bench": "time_to_success_ratio", "recipe": name, "against": args.recipe[0][0],
                                  "seed": seed, "minutes_ratio": round(result["train_s"] / first["train_s"], 2),
                                  "bound": ratio_bound(result["reached"], first["reached"]), **host}), flush=True)
    print("\n".join([f"target: true success >= {args.target} ({host['cpu']}, {args.threads} threads)",
                     "| recipe | seed | steps | training minutes | true success (Wilson 95%) |",
                     "|---|---|---|---|---|", *table]), file=sys.stderr)


if __name__ == "__main__":
    main()
