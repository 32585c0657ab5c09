"""Evaluate a training run: sweep its checkpoints through a RobotEnv, vote, write the report.

``evaluate(cfg)`` is what ``eval_real.py`` calls with the composed ``conf/eval_real.yaml``: it settles
the settings into an `EvalPlan` (eval/plan.py) before anything runs, opens the env and the vote store
with the plan's versioned protocol, sweeps, and reports. Optionally the chosen checkpoint is
evaluated again on held-out trials (``heldout_trials``), and the sim's layouts are drawn from
another seed than training's (``case_seed``). The result is shared as a wandb run (``logging.*``,
offline by default: eval/wandb_report.py).
"""
from __future__ import annotations

import functools
import logging
import os
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, List, Mapping, Optional

from omegaconf import MISSING, DictConfig, OmegaConf

from diffusion_framework.common.plain import plain
from diffusion_framework.common.checks import COUNT, INDEX, check
from diffusion_framework.common.manifest import RunManifest, policy_file_path, read_manifest, run_dir_of
from diffusion_framework.env.config import SimEnvConfig
from diffusion_framework.env.env import TaskInfo
from diffusion_framework.eval.ballot import PanelBallot, TerminalBallot, ballot_protocol, ballot_session, make_ballot
from diffusion_framework.eval.plan import EvalPlan, protocol_version
from diffusion_framework.eval.report import EvalInfo, choose_best, heldout_markdown, markdown_table, write_report
from diffusion_framework.eval.rollout import RolloutConfig, StopKey, run_rollout
from diffusion_framework.eval.sweep import (CheckpointInfo, ParallelTrialRunner, RolloutResult, TrialRunner, TrialSpec,
                                             find_checkpoints, planned_seeds, run_heldout, run_sweep)
from diffusion_framework.eval.votes import FILENAME, TrialKey, VoteStore, stored_protocol
from diffusion_framework.eval.vpr import VPRTable
from diffusion_framework.eval.wandb_report import share_evaluation

log = logging.getLogger(__name__)



def run_description(manifest: RunManifest) -> dict[str, Any]:
    """Task(s), architecture, demo count, teleoperators and scene arrangers of a training run, from its manifest."""
    return {"task": "+".join(manifest.tasks), "encoder": manifest.encoder, "denoiser": manifest.denoiser,
            "architecture": manifest.architecture, "n_demos": manifest.n_demos,
            "operators": sorted(str(o) for o in manifest.operators),
            "arrangers": None if manifest.arrangers is None else sorted(str(a) for a in manifest.arrangers)}


def eval_task(task_cfg: DictConfig, case_seed: int | None) -> tuple[DictConfig, dict[str, Any] | None]:
    """The task config to evaluate on: with ``case_seed`` set, its cases (layouts) drawn from that seed.

    Also returns, when set, ``{"case_seed", "training_case_seed"}`` for the protocol and the report.
    """
    if case_seed is None:
        return task_cfg, None
    if isinstance(case_seed, bool) or not isinstance(case_seed, int):
        raise ValueError(f"case_seed must be null (the training layouts) or an integer seed, got {case_seed!r}")
    if task_cfg.get("sim") is None:
        raise ValueError(f"case_seed={case_seed}: task {task_cfg.get('name')!r} has no sim config, so there are "
                         "no layouts to draw (on hardware the cases are arranged by hand); set case_seed=null")
    layouts = {"case_seed": case_seed, "training_case_seed": task_cfg.sim.get("case_seed")}
    return OmegaConf.merge(task_cfg, {"sim": {"case_seed": case_seed}}), layouts


def evaluated_task(policy_task: DictConfig, chosen: DictConfig | None) -> DictConfig:
    """The policy's own task, or `task=<name>`'s where set: the same policy on another task's scenes. Its
    observations, action and image size must be the policy's, else ValueError naming both."""
    if chosen is None:
        return policy_task
    for key in ("shape_meta", "image_size"):
        theirs, ours = OmegaConf.to_container(chosen[key], resolve=True), OmegaConf.to_container(policy_task[key], resolve=True)
        if theirs != ours:
            raise ValueError(f"task={chosen.name}: its task.{key} {theirs} is not the policy's {ours} (trained on task "
                             f"{policy_task.name}); a policy runs only where its cameras and actions are the same"
                             + (f" (set task.image_size={ours})" if key == "image_size" else ""))
    return chosen


def workers_of(cfg: DictConfig, ballot) -> int:
    """``workers`` checked: 1 (trials one at a time, in this process) or more worker processes, which only
    the simulation with a ballot that needs nobody at the machine allows (ballot=sim)."""
    value = cfg.workers
    if value > 1 and cfg.env.get("_target_") != SimEnvConfig._target_:
        raise ValueError(f"workers={value}: only the simulation (env=sim) runs trials in parallel; "
                         f"env._target_ is {cfg.env.get('_target_')!r} (one robot runs one trial at a time): "
                         "set workers=1")
    if value > 1 and isinstance(ballot, (PanelBallot, TerminalBallot)):
        raise ValueError(f"workers={value}: ballot={ballot.name} has people vote on one trial at a time; "
                         "parallel trials need ballot=sim: set workers=1")
    return value


NOT_PEOPLE = ("sim", "unknown")  # operator/arranger names that are nobody: the simulation, metadata never given


def data_roles(manifest: RunManifest) -> dict[str, list[str]]:
    """Who collected the run's training data, by what they did (the paper's two operators per session:
    one teleoperates, one arranges the scenes). A run older than the arrangers' record has none."""
    return {"teleoperated the training demonstrations": manifest.operators,
            "arranged the training scenes": manifest.arrangers or []}


def collectors_among(people: list[str], manifest: RunManifest) -> dict[str, list[str]]:
    """{role: those of `people` who did it} for the roles some of them had in collecting the training data."""
    found = {role: sorted(set(people) & (set(map(str, names)) - set(NOT_PEOPLE)))
             for role, names in data_roles(manifest).items()}
    return {role: names for role, names in found.items() if names}


def refuse_collectors(who: str, found: dict[str, list[str]], manifest: RunManifest, run_dir: str, remedy: str):
    roles = "; ".join(f"{names} {role}" for role, names in found.items())
    raise ValueError(f"{who} {roles} of {run_dir} (its manifest lists operators {manifest.operators}, arrangers "
                     f"{manifest.arrangers}); the paper's protocol has people who did not collect a task's data "
                     f"judge it and set its trials' initial conditions: {remedy}, or set "
                     "allow_operator_evaluators=true to record it")


def operator_evaluators(evaluators: list[str], manifest: RunManifest, allowed: bool, run_dir: str) -> list[str]:
    """The evaluators who collected the run's training data (teleoperated it or arranged its scenes): refused
    unless `allowed` (then recorded in the protocol and the report)."""
    found = collectors_among(evaluators, manifest)
    if found and not allowed:
        refuse_collectors("evaluators", found, manifest, run_dir, "choose other evaluators")
    return sorted({name for names in found.values() for name in names})


def trial_arranger(arranger: str | None, simulated: bool) -> str:
    """Who sets the evaluation trials' initial conditions, recorded with each trial: `arranger=`, else the
    simulation ("sim"); on hardware unset is recorded as "unknown", with a warning."""
    if arranger:
        return str(arranger)
    if simulated:
        return "sim"
    log.warning("arranger is not set: each trial records 'unknown' as who arranged its scene; the paper's protocol "
                "has a person who did not collect the training data set the initial conditions (arranger=<name>)")
    return "unknown"


def operator_arranger(arranger: str, manifest: RunManifest, allowed: bool, run_dir: str) -> str | None:
    """The trials' arranger if they collected the run's training data: refused unless `allowed` (then recorded)."""
    found = collectors_among([arranger], manifest)
    if found and not allowed:
        refuse_collectors("arranger", found, manifest, run_dir, "have someone else arrange the trials")
    return arranger if found else None


def evaluate_heldout(table: VPRTable, checkpoints: list[CheckpointInfo], cases: list[int], n_trials: int,
                     heldout_trials: int, *, seed: int, **sweep: Any) -> VPRTable | None:
    """The held-out trials of the checkpoint the sweep chose by VPR; None when off or nothing was chosen."""
    best = choose_best(table, checkpoints) if heldout_trials else None
    if best is None:
        return None
    chosen = next(c for c in checkpoints if c.name == best["checkpoint"])
    used = planned_seeds(checkpoints, cases, n_trials, seed).values()
    return run_heldout(chosen, cases, heldout_trials, sweep_seeds=used, seed=seed, **sweep)


class PolicyTrialRunner:
    """Runs trials with the policy of the trial's checkpoint (loaded once, EMA weights, chosen sampler)."""

    def __init__(self, env, load: Callable[[str], tuple[Any, Any]], rollout: RolloutConfig,
                 shape_meta: Mapping[str, Any], stop_key: str | None = None,
                 ready: Callable[[TrialSpec], None] | None = None, arranger: str = "sim") -> None:
        self.env, self.load, self.rollout, self.arranger = env, load, rollout, arranger
        self.shape_meta = shape_meta
        self.stop_key = stop_key
        self.ready = ready
        self._path: str | None = None
        self._policy = None

    def policy(self, ckpt: CheckpointInfo):
        if ckpt.path != self._path:
            self._policy, cfg = self.load(ckpt.path)
            expected = OmegaConf.create(dict(self.shape_meta))
            if OmegaConf.to_container(cfg.task.shape_meta, resolve=True) != OmegaConf.to_container(expected):
                raise ValueError(f"{ckpt.path}: its task.shape_meta differs from the first checkpoint's; "
                                 "checkpoints of one sweep must share observations and actions")
            self._path = ckpt.path
        return self._policy

    def __call__(self, spec: TrialSpec) -> RolloutResult:
        policy = self.policy(spec.checkpoint)
        if self.ready is not None:
            self.ready(spec)
        meta = {"operator": f"policy:{spec.key.checkpoint}", "arranger": self.arranger, "trial": spec.key.trial,
                "attempt": spec.attempt, "seed": spec.seed, "checkpoint_path": spec.checkpoint.path}
        with StopKey(self.stop_key or "") as stop:
            return run_rollout(self.env, policy, self.shape_meta, spec.key.case, self.rollout, seed=spec.seed,
                               record_dir=spec.record_dir, episode_meta=meta,
                               should_stop=stop if self.stop_key else None)


def home_and_arrange(env, case: int, label: str, keys: str = "press the stop key to end the trial early") -> None:
    """Before a trial (or a deploy.py episode) on `case`: the arm goes home (where a home pose is configured),
    then, where the scene asks for it (hardware), the person arranging the case confirms; `label` names
    the trial, `keys` says what can be pressed while it runs."""
    env.home()
    prompt = env.scene.prompt(case)
    if prompt:
        input(f"\n{label}: {prompt}, then press Enter to start the robot ({keys}) ")


def arrange_each_case(env) -> Callable[[TrialSpec], None]:
    """Before each trial: the arm goes home, the case is arranged (`home_and_arrange`)."""

    def ready(spec: TrialSpec) -> None:
        home_and_arrange(env, spec.key.case, str(spec.key))
    return ready


def policy_runner(env, *, load: Callable[[str], tuple[Any, Any]], rollout: RolloutConfig,
                  shape_meta: Mapping[str, Any], stop_key: str | None, arranger: str) -> PolicyTrialRunner:
    """The trial runner of an evaluation on `env` (in this process, or once in each worker process)."""
    return PolicyTrialRunner(env, load, rollout, shape_meta, stop_key=stop_key, ready=arrange_each_case(env),
                             arranger=arranger)


@contextmanager
def trial_runner(workers: int, env, make_runner: Callable[[Any], PolicyTrialRunner], make_worker_env: Callable,
                 episodes_path: str | None) -> Iterator[TrialRunner | ParallelTrialRunner]:
    """The sweep's runner: on `env` in this process (workers=1), or a pool of `workers` processes, each with
    its own env (`make_worker_env`) and runner, while this process appends the trial episodes (if any) to
    `episodes_path` (eval/parallel.py)."""
    if workers == 1:
        yield make_runner(env)
        return
    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.eval.parallel import WorkerPool

    with ReplayBuffer.create_or_open(episodes_path) if episodes_path else nullcontext() as episodes, \
            WorkerPool(workers, make_worker_env, make_runner, episodes) as pool:
        yield pool


def rollout_config(cfg_rollout, task_time_limit_s: float, episodes_path: str, simulated: bool,
                   remote: bool = False) -> RolloutConfig:
    """`rollout.*` of eval_real.yaml for this task's trials; `inference_s` and `network_s` only where time is
    simulated, `network_s=measured` only for a `remote` policy (deploy.py policy_server=)."""
    rollout = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RolloutConfig), cfg_rollout))
    if not simulated and rollout.inference_s != 0:
        raise ValueError(f"rollout.inference_s={rollout.inference_s!r} charges inference time to the simulated clock; "
                         "on hardware the policy's thinking takes real time anyway: leave it at 0")
    if not simulated and rollout.network_s != 0:
        raise ValueError(f"rollout.network_s={rollout.network_s!r} charges a policy server's round trip to the "
                         "simulated clock; on hardware the network takes real time anyway: leave it at 0")
    if rollout.network_s == "measured" and not remote:
        raise ValueError("rollout.network_s='measured' charges the round trip measured to a policy server, and the "
                         "policy runs here: give seconds (e.g. 0.05) to rehearse one, or deploy with policy_server=")
    return rollout.for_trials(task_time_limit_s, episodes_path)


@dataclass
class EvalRealConfig:
    """eval_real.yaml's settings (`python eval_real.py run_dir=<run> n_trials=5`), beside its `env` and
    `ballot` groups and its `policy`, `rollout` and `logging` blocks (each checked where it is built)."""

    env: Any = MISSING
    ballot: Any = MISSING
    policy: Any = MISSING
    rollout: Any = MISSING
    logging: Any = MISSING
    run_dir: Optional[str] = MISSING  # a train.py run dir (its checkpoints/*.ckpt are swept); null: checkpoints= only
    checkpoints: Any = None         # instead: a glob or a list of paths/globs (relative to run_dir or cwd)
    eval_dir: Optional[str] = "${run_dir}/eval"  # votes.sqlite, trials/, report.md, best.ckpt
    task: Any = None                # task=<name>: another task's scenes (conf/task/<name>.yaml) for this policy, e.g. a
                                    # multi-task policy on each of its tasks; null: the policy's own task
    cases: Optional[List[int]] = None  # default: every case of the task, e.g. [0, 3]
    n_trials: int = 5               # per case (the paper: 5)
    evaluators: List[str] = field(  # the paper: four
        default_factory=lambda: ["evaluator_1", "evaluator_2", "evaluator_3", "evaluator_4"])
    # who sets the trials' initial conditions (recorded with each trial); null: "sim" in the simulation,
    # "unknown" on hardware (warned)
    arranger: Optional[str] = None
    # evaluators or an arranger who collected the training data (teleoperated it, arranged its scenes) are
    # refused unless true (then recorded)
    allow_operator_evaluators: bool = False
    seed: int = 0                   # trial seeds derive from (seed, checkpoint, case, trial)
    heldout_trials: int = 0         # per case: the chosen checkpoint again, on seeds no sweep trial used; 0: off
    case_seed: Optional[int] = None  # sim: draw the cases (layouts) from this seed, not training's task.sim.case_seed
    workers: int = 1                # >1: env=sim trials in that many processes (ballot=sim only), stored in the serial
                                    # order, so the results are the same (diffusion_framework/eval/parallel.py)
    stop_key: Optional[str] = "s"   # key that ends a trial early (read only when stdin is a terminal); null: none
    progress: bool = True

    def __post_init__(self) -> None:
        check(self, COUNT, "n_trials", "workers")
        check(self, INDEX, "heldout_trials")


@dataclass
class EvalPolicyConfig:
    """eval_real.yaml's `policy.*`: the EMA weights (else the raw ones), the sampler (ddim | ddpm |
    dpmsolver++ | unipc) and its steps, the precision (fp32 | bf16 | auto; bf16: weights in bfloat16, fast
    on GPUs and on CPUs with AMX or AVX512-BF16, 1.7x slower than fp32 where it is emulated (an AVX2-only
    CPU); auto: bf16 where it is native, else fp32; bench/inference.py --precision), torch.compile (the
    same actions, faster after a compile of 20-40 s per checkpoint at paper size, loaded from
    diffusion_framework.common.hardware's on-disk cache by later processes; bench/inference.py --compile)
    and the device (auto: cuda if there is a GPU, else cpu). The log states what `auto` chose."""

    use_ema: bool = True
    scheduler: str = "ddim"
    num_inference_steps: int = 10
    # fp32 until a learning comparison shows bf16 inference loses nothing where auto would pick it (issue 28)
    precision: str = "fp32"
    compile: bool = False
    device: str = "auto"

    def __post_init__(self) -> None:
        from diffusion_framework.common.checks import fail
        from diffusion_framework.common.hardware import PRECISIONS

        if self.precision not in PRECISIONS:
            fail("precision", self.precision, " or ".join(PRECISIONS))


def resolve_policy_settings(pcfg: DictConfig) -> dict[str, Any]:
    """eval_real.yaml's `policy.*` with `device` and `precision` as this machine resolves them (`auto`
    -> what it chose): what a vote store's protocol, the report and a deployed episode record, so an
    evaluation started with policy.device=cpu resumes under auto on the same CPU. Idempotent."""
    from diffusion_framework.common.hardware import resolve_device, resolve_precision

    device = resolve_device(str(pcfg.device), key="policy.device")
    precision = resolve_precision(str(pcfg.precision), device, key="policy.precision")
    return {**plain(pcfg), "device": str(device), "precision": precision}


def load_for_eval(path: str, pcfg: DictConfig) -> tuple[Any, DictConfig]:
    """The policy of checkpoint `path` with eval_real.yaml's `policy.*` (weights, sampler, precision,
    compile, device), `auto` resolved on this machine (and logged)."""
    from diffusion_framework.policy.loading import load_policy

    settings = resolve_policy_settings(pcfg)
    device, precision = settings["device"], settings["precision"]
    log.info("policy %s on %s (policy.device=%s) in %s (policy.precision=%s)%s", path, device, pcfg.device,
             precision, pcfg.precision, ", torch.compile'd" if pcfg.compile else "")
    policy, policy_cfg = load_policy(path, use_ema=bool(pcfg.use_ema), device=device)
    policy.set_noise_scheduler(str(pcfg.scheduler), int(pcfg.num_inference_steps))
    policy.set_precision(precision)
    if pcfg.compile:
        policy.compile_for_inference()
    return policy, policy_cfg


def eval_cases(cases: list[int] | None, task: TaskInfo) -> list[int]:
    """`cases=` checked against the task's (default: every case)."""
    chosen = [int(c) for c in cases] if cases is not None else list(range(task.n_cases))
    bad = [c for c in chosen if not 0 <= c < task.n_cases]
    if bad:
        raise ValueError(f"cases={chosen}: {bad} not in 0..{task.n_cases - 1} (task {task.name})")
    return chosen


def plan_evaluation(cfg: DictConfig, ballot) -> EvalPlan:
    """eval_real.yaml settled into a plan before anything runs: the checkpoints found, the task whose scenes
    the trials use (its layouts drawn), the cases checked, the evaluators and the arranger checked against who
    collected the training data, the policy settings resolved on this machine; a refusal names the setting."""
    from diffusion_framework.env.factory import task_info
    from diffusion_framework.policy.loading import read_policy_config

    checkpoints = find_checkpoints(cfg.run_dir, plain(cfg.checkpoints))
    run_dir = run_dir_of(checkpoints[0].path)
    manifest = read_manifest(run_dir)
    evaluators = [str(e) for e in cfg.evaluators]
    allowed = bool(cfg.allow_operator_evaluators)
    judges_own_data = operator_evaluators(evaluators, manifest, allowed, run_dir)
    arranger = trial_arranger(cfg.arranger, simulated=cfg.env.get("_target_") == SimEnvConfig._target_)
    arranges_own_data = operator_arranger(arranger, manifest, allowed, run_dir)
    train_cfg = read_policy_config(policy_file_path(checkpoints[0].path))
    other_task = cfg.get("task")
    task_cfg, layouts = eval_task(evaluated_task(train_cfg.task, other_task), cfg.case_seed)
    return EvalPlan(checkpoints=checkpoints, run_dir=run_dir, eval_dir=cfg.eval_dir or os.path.join(str(cfg.run_dir), "eval"),
                    manifest=manifest, shape_meta=plain(train_cfg.task.shape_meta), task_cfg=task_cfg,
                    evaluated_on=None if other_task is None else str(other_task.name), layouts=layouts,
                    cases=eval_cases(plain(cfg.cases), task_info(task_cfg)), n_trials=int(cfg.n_trials),
                    heldout_trials=int(cfg.heldout_trials), seed=int(cfg.seed), evaluators=evaluators,
                    arranger=arranger, judges_own_data=judges_own_data, arranges_own_data=arranges_own_data,
                    policy_settings=resolve_policy_settings(cfg.policy),  # the protocol records what ran, not `auto`
                    workers=workers_of(cfg, ballot))


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Plan, sweep, vote and report; returns the summary written to ``<eval_dir>/summary.json``."""
    from diffusion_framework.env.factory import make_env

    ballot = make_ballot(plain(cfg.ballot), [str(e) for e in cfg.evaluators])
    plan = plan_evaluation(cfg, ballot)
    pcfg = cfg.policy
    episodes_path = os.path.join(plan.eval_dir, "rollouts.zarr")
    in_this_process = episodes_path if cfg.rollout.record_video and plan.workers == 1 else None  # else: the pool's
    with make_env(cfg.env, plan.task_cfg, replay_buffer_path=in_this_process) as env:
        if plan.layouts and not env.scene.simulated:
            raise ValueError(f"case_seed={plan.layouts['case_seed']}: only the simulation (env=sim) draws layouts; "
                             "on hardware set case_seed=null")
        rollout = rollout_config(cfg.rollout, env.task.time_limit_s, episodes_path, simulated=env.scene.simulated)
        votes_path = os.path.join(plan.eval_dir, FILENAME)
        protocol = plan.protocol(rollout, ballot_protocol(plain(cfg.ballot)), plain(cfg.env),
                                 version=protocol_version(stored_protocol(votes_path)))
        make_runner = functools.partial(policy_runner, load=functools.partial(load_for_eval, pcfg=pcfg),
                                        rollout=rollout, shape_meta=plan.shape_meta, stop_key=cfg.stop_key,
                                        arranger=plan.arranger)
        log.info("evaluating %d checkpoints x %d cases x %d trials into %s%s", len(plan.checkpoints), len(plan.cases),
                 plan.n_trials, plan.eval_dir, f" with {plan.workers} worker processes" if plan.workers > 1 else "")
        with VoteStore(votes_path, plan.evaluators, protocol) as store, ballot_session(ballot, store), \
                trial_runner(plan.workers, env, make_runner, functools.partial(make_env, cfg.env, plan.task_cfg),
                             rollout.episodes_path) as runner:
            sweep = {"store": store, "ballot": ballot, "run_trial": runner, "eval_dir": plan.eval_dir,
                     "progress": bool(cfg.progress)}
            table = run_sweep(plan.checkpoints, plan.cases, plan.n_trials, seed=plan.seed, **sweep)
            heldout = evaluate_heldout(table, plan.checkpoints, plan.cases, plan.n_trials, plan.heldout_trials,
                                       seed=plan.seed, **sweep)
            trials = [{"checkpoint": o.checkpoint, "case": o.case, "trial": o.trial,
                       **store.rollout(TrialKey(o.checkpoint, o.case, o.trial))} for o in store.outcomes()]
    info = EvalInfo(run_dir=str(cfg.run_dir), **run_description(plan.manifest), evaluators=plan.evaluators,
                    ballot=ballot.name, n_trials=plan.n_trials, cases=plan.cases, time_limit_s=rollout.time_limit_s,
                    policy=f"{'EMA' if pcfg.use_ema else 'raw'} weights, {pcfg.scheduler} {pcfg.num_inference_steps} "
                           f"steps, {plan.policy_settings['precision']} on {plan.policy_settings['device']}",
                    heldout_trials=plan.heldout_trials, layouts=plan.layouts,
                    operator_evaluators=plan.judges_own_data, operator_arranger=plan.arranges_own_data,
                    evaluated_task=plan.evaluated_on)
    summary = write_report(plan.eval_dir, table, plan.checkpoints, info, heldout=heldout, trials=trials)
    share_evaluation(cfg.logging, plan.eval_dir, plan.run_dir, summary)
    best = summary["best"]
    log.info("VPR per checkpoint and case:\n%s\nbest: %s\nreport: %s", markdown_table(table, plan.checkpoints),
             best["note"] if best else "none (no complete trial)", os.path.join(plan.eval_dir, "report.md"))
    if heldout is not None:
        log.info("%s on the sweep trials it was chosen on (biased upwards by the choice) and on held-out trials:\n%s",
                 best["checkpoint"], heldout_markdown(table, heldout, best["checkpoint"]))
    return summary
