"""Deploy one chosen policy on the arm, episode after episode, without a vote sweep (`python deploy.py`).

``deploy(cfg)`` is what ``deploy.py`` calls with the composed ``conf/deploy.yaml``. The policy is a
checkpoint or its policy file (``policy_path=``), or a run's ``eval/best.ckpt`` (else its
``checkpoints/latest.ckpt``: ``run_dir=``). Each episode runs as an evaluation trial does: the arm goes
home and the case is arranged (``evaluate.home_and_arrange``; the simulation needs nobody), then
``rollout.run_rollout`` drives the policy until success, the time limit or a key, with eval_real.yaml's
``policy.*`` and ``rollout.*`` blocks (their schemas). The supervisor's keys at the terminal
(``DEPLOY_KEYS``, read between chunks as eval's stop key is) stop, pause and mark episodes; on hardware
an episode nobody marked is asked about once it ends (Enter: unknown). In the simulation nobody is asked
and, unless a key marked it, the outcome is the task's success predicate, as it is with nobody at a
terminal (stdin no tty); the metadata says which (``outcome_source``).

With ``record=true`` every finished episode is appended to the replay buffer at ``dataset_path`` as
collection appends demonstrations (the env's ticks, ``env/tick_sinks.py``), plus per tick the policy's
chunk that sent it (``policy_chunk`` (T, n_action_steps, 7), ``policy_step`` (T,)), and tagged as a policy
rollout in its metadata (``source: policy``, the checkpoint and its sha256, ``outcome``,
``outcome_source``, ``marked_by``). ``train.py`` and ``python -m diffusion_framework.data`` read it like
any buffer (``dataset.filters={source: policy, success: true}`` picks episodes by their tags). An
episode is appended once it has ended and been marked, in one crash-safe append: a crash or Ctrl-C
loses at most the episode in flight, and the arm is stopped on every way out. Each episode is also a
line of ``<out_dir>/deploy.jsonl``; the end writes ``summary.json`` and prints a small table.

Remote inference (docs/remote_inference.md): ``serve=host:port`` runs no arm, it serves the policy to a
robot elsewhere (remote/server.py); ``policy_server=ws://host:port`` deploys here with the policy served
there (remote/client.py's `RemotePolicy`, which run_rollout drives as a local policy). The robot side still
names the policy it expects (``policy_path=`` or ``run_dir=``, a copy of the run or its policy file): only
its config is read, for the task and the contract the server's policy must match (remote/policy_fit.py),
and the episodes record the checkpoint the server ran. A server that fails, goes silent for
``policy_server_timeout_s`` or goes away ends the session as any error does: the arm is stopped and the
episode in flight is lost.
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import select
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any, Callable, List, Mapping, Optional

import numpy as np
from omegaconf import MISSING, DictConfig

from diffusion_framework.common.plain import plain
from diffusion_framework.common.atomic import write_json_atomically
from diffusion_framework.common.checks import COUNT_OR_NULL, INDEX, POSITIVE, check, fail
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.env.collection import _InterruptBetweenTicks
from diffusion_framework.env.tick_sinks import EpisodeWriter, Tick
from diffusion_framework.eval.evaluate import (eval_task, home_and_arrange, load_for_eval, resolve_policy_settings,
                                               rollout_config, trial_arranger)
from diffusion_framework.eval.rollout import StopKey, run_rollout
from diffusion_framework.eval.sweep import trial_seed
from diffusion_framework.remote.client import RemotePolicy
from diffusion_framework.remote.policy_fit import check_env_fits, policy_contract
from diffusion_framework.remote.server import PolicyServer, parse_host_port, run_server
from diffusion_framework.remote.token import DEFAULT_TOKEN_FILE, robot_token, server_token

log = logging.getLogger(__name__)

BEST, LATEST = os.path.join("eval", "best.ckpt"), os.path.join("checkpoints", "latest.ckpt")
SOURCE = "policy"  # episode metadata `source` of a policy rollout (demonstrations have none)
CHUNK_KEY, STEP_KEY = "policy_chunk", "policy_step"  # the extra per-tick keys of a recorded rollout
GOOD, BAD, STOP, PAUSE, QUIT = "g", "b", "s", "p", "q"
DEPLOY_KEYS = (f"{GOOD} good, {BAD} bad (each ends the episode, marked), {STOP} stop (hardware: then mark it), "
               f"{PAUSE} pause/resume (the arm holds), {QUIT} end it and stop deploying, Ctrl-C stop deploying "
               "(the episode in flight is lost)")
MARK_ANSWERS = {"g": True, "good": True, "y": True, "yes": True, "b": False, "bad": False, "n": False, "no": False}


@dataclass
class DeployConfig:
    """deploy.yaml's settings (`python deploy.py env=sim run_dir=<run> n_episodes=10`), beside its `env`
    group and its `policy` and `rollout` blocks (eval_real.yaml's schemas, each checked where it is built)."""

    env: Any = MISSING
    policy: Any = MISSING
    rollout: Any = MISSING
    policy_path: Optional[str] = None  # a checkpoint (.ckpt) or its policy file (.safetensors)
    run_dir: Optional[str] = None      # or a train.py run: its eval/best.ckpt if any, else checkpoints/latest.ckpt
    n_episodes: Optional[int] = None   # null: until stopped (the q key, Ctrl-C)
    cases: Optional[List[int]] = None  # cycled through, e.g. [0, 3]; null: every case of the task
    seed: int = 0                      # episode seeds derive from (seed, episode number)
    case_seed: Optional[int] = None    # sim: draw the cases (layouts) from this seed, not training's
    # who arranges each case (recorded with each episode); null: "sim" in the simulation, "unknown" on hardware
    arranger: Optional[str] = None
    supervisor: Optional[str] = None   # who watches the arm and marks episodes (as marked_by); null: "unknown"
    record: bool = False               # append every finished episode to the replay buffer at dataset_path
    dataset_path: Optional[str] = "${out_dir}/rollouts.zarr"  # appending to a buffer goes on numbering (and seeding)
    out_dir: str = "outputs/deploy/${now:%Y-%m-%d_%H-%M-%S}"  # deploy.jsonl, summary.json, the Hydra log
    # remote inference (docs/remote_inference.md): the policy runs on the server at ws://host:port (another
    # machine's `deploy.py serve=...`); the policy_path/run_dir here is read for its config only; null: here
    policy_server: Optional[str] = None
    policy_server_timeout_s: float = 2.0  # a chunk later than this stops the arm and the session
    # serve the policy to a robot elsewhere instead of deploying it: host:port (0.0.0.0:8765: the lab network;
    # 127.0.0.1:0: this machine, a free port); the other deploy.* keys but policy_path/run_dir/policy.* are unused
    serve: Optional[str] = None
    serve_delay_s: float = 0.0            # serve: seconds added to each answer (a slow link, rehearsed)
    serve_ready_file: Optional[str] = None  # serve: written (JSON: url, port, pid) once it accepts robots
    # both ends: the server's shared secret (remote/token.py); serve writes a fresh one where there is none,
    # the robot's machine needs a copy at its own policy_token_file
    policy_token_file: str = DEFAULT_TOKEN_FILE

    def __post_init__(self) -> None:
        check(self, COUNT_OR_NULL, "n_episodes")
        check(self, INDEX, "seed")
        if self.policy_path and self.run_dir:
            raise ValueError(f"policy_path={self.policy_path!r} and run_dir={self.run_dir!r}: expected one of them "
                             "(run_dir deploys its eval/best.ckpt, else checkpoints/latest.ckpt)")
        if not self.policy_path and not self.run_dir:
            raise ValueError("policy_path=null and run_dir=null: expected one of them, e.g. "
                             "run_dir=outputs/train/<run> or policy_path=<run>/eval/best.ckpt")
        if self.cases is not None and (not self.cases or any(c < 0 for c in self.cases)):
            fail("cases", self.cases, "null (every case) or a non-empty list of case indices >= 0")
        if self.record and not self.dataset_path:  # (checks.fail would write None as 'null', quoted)
            raise ValueError(f"dataset_path={'null' if self.dataset_path is None else repr(self.dataset_path)}: "
                             "expected a replay buffer path when record=true")
        if not self.out_dir:
            fail("out_dir", self.out_dir, "a folder")
        if self.policy_server is not None and not str(self.policy_server).startswith(("ws://", "wss://")):
            fail("policy_server", self.policy_server, "null (the policy runs here) or ws://host:port")
        check(self, POSITIVE, "policy_server_timeout_s")
        if self.serve is not None:
            parse_host_port(self.serve)
            if self.policy_server is not None:
                raise ValueError(f"serve={self.serve!r} and policy_server={self.policy_server!r}: expected one of "
                                 "them (serve: this machine runs the policy; policy_server: another one does)")
        if not (math.isfinite(self.serve_delay_s) and self.serve_delay_s >= 0):
            fail("serve_delay_s", self.serve_delay_s, "a finite number of seconds >= 0")



# ---- which policy --------------------------------------------------------------------------------
def resolve_policy(policy_path: str | None, run_dir: str | None) -> tuple[str, str]:
    """(the file to deploy, where it came from): `policy_path` as given, or `run_dir`'s eval/best.ckpt
    (the checkpoint eval_real.py chose), else its checkpoints/latest.ckpt."""
    if policy_path:
        if not os.path.isfile(policy_path):
            raise FileNotFoundError(f"policy_path={policy_path!r} is not a file (a .ckpt, or a .safetensors policy "
                                    "file)")
        return policy_path, "policy_path"
    if not os.path.isdir(run_dir):
        raise FileNotFoundError(f"run_dir={run_dir!r} is not a folder; pass a train.py run dir or policy_path=")
    best, latest = os.path.join(run_dir, BEST), os.path.join(run_dir, LATEST)
    if os.path.exists(best):
        return best, f"run_dir's {BEST}: the checkpoint eval_real.py chose"
    if os.path.exists(latest):
        return latest, f"run_dir's {LATEST}: the run has no {BEST} (eval_real.py chooses one)"
    raise FileNotFoundError(f"run_dir={run_dir!r} has neither {BEST} nor {LATEST}; pass policy_path=<file>")


def check_weights_choice(path: str, pcfg) -> None:
    """Refuse policy.use_ema=false for a policy file (it holds the EMA weights only)."""
    if path.endswith(".safetensors") and not pcfg.use_ema:
        raise ValueError(f"policy.use_ema=false: {path} is a policy file, which holds the eval (EMA) weights only; "
                         "the raw weights are in the .ckpt beside it (policy_path=<...>.ckpt)")


def file_sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checkpoint_meta(path: str, pcfg) -> dict[str, Any]:
    """What each episode records about the policy: the checkpoint (links resolved), its sha256, and the
    file the weights were read from (the policy file beside a .ckpt for the EMA weights)."""
    real = os.path.realpath(path)
    resolved = resolve_policy_settings(pcfg)
    weights = real if not pcfg.use_ema else os.path.realpath(policy_file_path(path))
    meta = {"checkpoint_path": real, "checkpoint_sha256": file_sha256(real)}
    if weights != real:
        meta.update(weights_path=weights, weights_sha256=file_sha256(weights))
    meta["policy_settings"] = {"use_ema": bool(pcfg.use_ema), "scheduler": str(pcfg.scheduler),
                               "num_inference_steps": int(pcfg.num_inference_steps),
                               **{k: resolved[k] for k in ("precision", "device")}}
    return meta


# ---- recording -----------------------------------------------------------------------------------
class PolicyEpisodeWriter(EpisodeWriter):
    """Collection's episode writer plus, per tick, the chunk that sent its action (`on_chunk` is
    run_rollout's hook) and which inference it was. A kept episode is held at `close` until its outcome
    is known, then appended by `commit` (one crash-safe append); a discarded one is dropped. Non-finite
    chunk values (rejected by the env, counted in the metadata's action_counts) are stored as 0. On
    hardware a tick sent in the instant between a hand-over and the hook carries the previous chunk."""

    def __init__(self, replay_buffer, n_action_steps: int):
        super().__init__(replay_buffer)
        self.n_action_steps = int(n_action_steps)
        self._none = (-1, np.zeros((self.n_action_steps, ACTION_DIM), np.float32))
        self._current = self._none  # (inference number, chunk): replaced whole (hardware: the control thread reads it)
        self._tags: list[tuple[int, np.ndarray]] = []
        self.pending: tuple[dict[str, np.ndarray], dict] | None = None

    def on_chunk(self, obs_time: float, stamps: np.ndarray, actions: np.ndarray, submitted) -> None:
        chunk = np.nan_to_num(np.asarray(actions, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        self._current = (self._current[0] + 1, chunk)

    def add(self, tick: Tick, replaces_last: bool) -> None:
        super().add(tick, replaces_last)
        tag = self._current
        if replaces_last:
            self._tags[-1] = tag
        else:
            self._tags.append(tag)

    def close(self, meta: dict | None) -> None:
        try:
            if meta is not None:
                data = self.to_arrays()
                data[STEP_KEY] = np.array([s for s, _ in self._tags], np.int64)
                data[CHUNK_KEY] = np.stack([c for _, c in self._tags]).astype(np.float32)
                self.pending = (data, dict(meta))
        finally:
            self._rows, self._tags, self._current = [], [], self._none

    def commit(self, extra_meta: Mapping[str, Any]) -> int | None:
        """Append the held episode with `extra_meta` added to its metadata; its index (None: none held)."""
        if self.pending is None:
            return None
        (data, meta), self.pending = self.pending, None
        return self.replay_buffer.add_episode(data, {**meta, **extra_meta})


def recorded_keys(cameras) -> set[str]:
    return {"timestamp", "robot_eef_pose", "robot_gripper_pwm", "action", *cameras, CHUNK_KEY, STEP_KEY}


def check_buffer_fits(rb, cameras, n_action_steps: int, path: str) -> None:
    """Refuse, before the arm moves, a buffer whose episodes deploy's could not join (other keys or shapes)."""
    if rb.n_episodes == 0:
        return
    have, want = set(rb.keys()), recorded_keys(cameras)
    if have != want:
        raise ValueError(f"dataset_path={path!r}: its episodes have keys {sorted(have)}, a policy rollout has "
                         f"{sorted(want)} (demonstrations have no {CHUNK_KEY}); record into a buffer of its own")
    shape = rb.schema()[CHUNK_KEY][0]
    if shape != (n_action_steps, ACTION_DIM):
        raise ValueError(f"dataset_path={path!r}: its {CHUNK_KEY} rows are {shape}, this policy's chunks "
                         f"({n_action_steps}, {ACTION_DIM}); record into a buffer of its own")


# ---- the supervisor's keys -----------------------------------------------------------------------
class DeployKeys(StopKey):
    """The terminal during an episode: StopKey's cbreak stdin, read without blocking, every key kept."""

    def __init__(self, stream=None) -> None:
        super().__init__(GOOD + BAD + STOP + PAUSE + QUIT, stream)

    @property
    def interactive(self) -> bool:
        return self._saved is not None

    def pressed(self, timeout: float = 0.0) -> str:
        """The keys typed since the last call (waiting up to `timeout` s for one); '' without a terminal."""
        if self._saved is None:
            return ""
        chars = []
        while select.select([self.stream], [], [], timeout)[0]:
            char = os.read(self.stream.fileno(), 1).decode(errors="ignore")
            if not char:
                break
            chars.append(char)
            timeout = 0.0
        return "".join(chars).lower()


class EpisodeControl:
    """One episode's keys, as run_rollout's hooks: `pause()` (before each observation) reads them and,
    while paused, holds the arm until `p` again; `should_stop()` says whether one ended the episode.
    Ctrl-C (SIGINT/SIGTERM) raises KeyboardInterrupt there, between chunks (`interrupt`)."""

    def __init__(self, env, keys: DeployKeys, interrupt: _InterruptBetweenTicks,
                 show: Callable[[str], Any]) -> None:
        self.env, self.keys, self.interrupt, self.show = env, keys, interrupt, show
        self.mark: bool | None = None
        self.stop = self.quit = self.paused = False

    def _take(self, chars: str) -> None:
        for char in chars:
            if char in (GOOD, BAD):
                self.mark, self.stop = char == GOOD, True
            elif char == STOP:
                self.stop = True
            elif char == QUIT:
                self.stop = self.quit = True
            elif char == PAUSE:
                self.paused = not self.paused

    def pause(self) -> None:
        self.interrupt.check()
        self._take(self.keys.pressed())
        if not self.paused or self.stop:
            return
        self.env.cancel_actions()  # the arm holds where it was last sent
        self.show(f"paused: the arm holds; {PAUSE} resumes ({DEPLOY_KEYS})")
        while self.paused and not self.stop:
            self.interrupt.check()
            self._take(self.keys.pressed(timeout=0.1))
        self.paused = False
        if not self.stop:
            self.show("resumed")

    def should_stop(self) -> bool:
        return self.stop


# ---- the outcome ---------------------------------------------------------------------------------
def outcome_of(predicate: bool | None, mark: bool | None, supervisor: str | None) -> dict[str, Any]:
    """An episode's verdict: the person's mark where they gave one, else the success predicate (sim),
    else unknown (hardware, unmarked; stored as success=false, success_known=false)."""
    if mark is not None:
        success, source, who = bool(mark), "person", str(supervisor or "unknown")
    elif predicate is not None:
        success, source, who = bool(predicate), "predicate", "predicate"
    else:
        success, source, who = None, "none", None
    return {"outcome": "unknown" if success is None else ("success" if success else "failure"),
            "success": bool(success), "success_known": success is not None, "outcome_source": source,
            "marked_by": who, "predicate_success": predicate}


@dataclass
class DeploySummary:
    """The session's per-episode rows (deploy.jsonl's) and how it ended."""

    rows: list[dict[str, Any]]
    interrupted: bool = False
    quit: bool = False
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        done = [r for r in self.rows if r["end"] not in ("error", "interrupted")]
        outcomes = Counter(r["outcome"] for r in done)
        known = outcomes["success"] + outcomes["failure"]
        return {"episodes": len(done), "recorded": sum(r.get("buffer_episode") is not None for r in done),
                "success": outcomes["success"], "failure": outcomes["failure"], "unknown": outcomes["unknown"],
                "success_rate": outcomes["success"] / known if known else None,
                "marked_by_person": sum(r["outcome_source"] == "person" for r in done),
                "judged_by_predicate": sum(r["outcome_source"] == "predicate" for r in done),
                "mean_duration_s": float(np.mean([r["duration_s"] for r in done])) if done else None,
                "ends": dict(sorted(Counter(r["end"] for r in done).items())),
                "interrupted": self.interrupted, "quit": self.quit, "error": self.error}

    def render(self) -> str:
        from rich.console import Console  # noqa: PLC0415
        from rich.table import Table  # noqa: PLC0415

        s = self.as_dict()
        table = Table(title="deploy summary")
        table.add_column("metric")
        table.add_column("value", justify="right")
        rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.0f}% of {s['success'] + s['failure']}"
        rows = [("episodes", s["episodes"]), ("recorded", s["recorded"]), ("success", s["success"]),
                ("failure", s["failure"]), ("unknown (unmarked)", s["unknown"]), ("success rate", rate),
                ("marked by a person", s["marked_by_person"]), ("judged by the predicate", s["judged_by_predicate"]),
                ("mean duration", "-" if s["mean_duration_s"] is None else f"{s['mean_duration_s']:.1f} s"),
                ("ended by", ", ".join(f"{k} ({v})" for k, v in s["ends"].items()) or "-")]
        if s["interrupted"]:
            rows.append(("interrupted", "the episode in flight was discarded"))
        if s["error"]:
            rows.append(("stopped by", s["error"]))
        for name, value in rows:
            table.add_row(name, str(value))
        out = io.StringIO()
        Console(file=out, width=100, color_system=None).print(table)
        return out.getvalue()


# ---- the session ---------------------------------------------------------------------------------
class DeploySession:
    """Episode after episode of one policy on one env: home and arrange, run, mark, record, log."""

    def __init__(self, cfg: DictConfig, env, policy, shape_meta, rollout, *, checkpoint: dict[str, Any],
                 name: str, arranger: str, cases: list[int], writer: PolicyEpisodeWriter | None,
                 first_episode: int, stream=None, show: Callable[[str], Any] | None = None) -> None:
        self.cfg, self.env, self.policy, self.shape_meta, self.rollout = cfg, env, policy, shape_meta, rollout
        self.checkpoint, self.name, self.arranger, self.cases = checkpoint, name, arranger, cases
        self.writer, self.first_episode = writer, first_episode
        self.stream = stream if stream is not None else sys.stdin
        self.show = show or (lambda text: sys.stderr.write(text + "\n"))
        self.log_path = os.path.join(str(cfg.out_dir), "deploy.jsonl")

    def _write_row(self, row: dict[str, Any]) -> None:
        with open(self.log_path, "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()

    def _ask_mark(self, label: str, end: str) -> bool | None:
        """On hardware, after an episode nobody marked with a key: g / b, or Enter (unknown)."""
        self.show(f"{label} ended ({end}). Mark it: {GOOD} good, {BAD} bad, then Enter (Enter alone: unknown)")
        while True:
            answer = self.stream.readline().strip().lower()
            if not answer:
                return None
            if answer in MARK_ANSWERS:
                return MARK_ANSWERS[answer]
            self.show(f"{answer!r}: type {GOOD} or {BAD}, or Enter")

    def episode(self, number: int) -> dict[str, Any]:
        """Run, mark and (with record) append episode `number`; returns its deploy.jsonl row."""
        case = self.cases[number % len(self.cases)]
        seed = trial_seed(int(self.cfg.seed), "deploy", case, number)
        label = f"episode {number} (case {case})"
        home_and_arrange(self.env, case, label, keys=DEPLOY_KEYS)
        meta = {"operator": f"policy:{self.name}", "arranger": self.arranger, "source": SOURCE,
                "deploy_episode": number, "seed": seed, "session": os.path.abspath(str(self.cfg.out_dir)),
                **self.checkpoint}
        wall = time.time()
        with DeployKeys(self.stream) as keys, _InterruptBetweenTicks() as interrupt:
            control = EpisodeControl(self.env, keys, interrupt, self.show)
            interactive = keys.interactive
            if interactive:
                self.show(f"{label}: running; keys: {DEPLOY_KEYS}")
            result = run_rollout(self.env, self.policy, self.shape_meta, case, self.rollout, seed=seed,
                                 episode_meta=meta, should_stop=control.should_stop, pause=control.pause,
                                 sinks=[self.writer] if self.writer else [],
                                 on_chunk=self.writer.on_chunk if self.writer else None)
            if interrupt.requested is not None:  # Ctrl-C as the episode ended: keep it, then stop
                control.quit, interactive = True, False
        mark = control.mark
        if mark is None and interactive and not self.env.scene.simulated and not control.quit:
            mark = self._ask_mark(label, result.summary["end"])  # hardware: nobody else knows
        outcome = outcome_of(result.success, mark, self.cfg.supervisor)
        index = self.writer.commit(outcome) if self.writer else None
        summary = {k: v for k, v in result.summary.items() if k != "episode"}
        row = {"episode": number, **summary, **outcome, "buffer_episode": index,
               "checkpoint": self.checkpoint["checkpoint_path"], "started": wall, "quit": control.quit}
        self._write_row(row)
        if row.get("rejected_nonfinite"):
            log.warning("%s: the policy gave %d non-finite actions (rejected; the arm held)", label,
                        row["rejected_nonfinite"])
        saved = f"; saved as episode {index} of {self.cfg.dataset_path}" if index is not None else ""
        network = (f"; policy server round trip {row['network_ms_mean']:.1f} ms (max {row['network_ms_max']:.1f}), "
                   f"its clock {row['clock_offset_ms']:+.1f} ms from ours" if "network_ms_mean" in row else "")
        log.info("%s: %s (%s), %.1f s, ended by %s%s%s", label, outcome["outcome"], outcome["outcome_source"],
                 row["duration_s"], row["end"], saved, network)
        return row

    def run(self) -> DeploySummary:
        summary = DeploySummary(rows=[])
        n = self.cfg.n_episodes
        number = self.first_episode
        try:
            while n is None or len(summary.rows) < n:
                row = self.episode(number)
                summary.rows.append(row)
                number += 1
                if row["quit"]:
                    summary.quit = True
                    break
        except KeyboardInterrupt:
            summary.interrupted = True
            self._lost(summary, number, "interrupted", "Ctrl-C")
        except BaseException as err:
            summary.error = f"{type(err).__name__}: {err}"
            self._lost(summary, number, "error", summary.error)
            log.error("episode %d stopped the arm: %s", number, summary.error)
            raise
        finally:
            self.env.cancel_actions()  # the control thread (hardware) sends nothing more of the last chunk
            self.env.robot.stop()
            if self.writer is not None:
                self.writer.pending = None
            if self.env.recording:
                self.env.end_episode(save=False)  # the episode in flight is lost, the earlier ones are on disk
            self._finish(summary)
        return summary

    def _lost(self, summary: DeploySummary, number: int, end: str, why: str) -> None:
        row = {"episode": number, "end": end, "error": why, **self.env.stats.counts.as_dict(),
               "checkpoint": self.checkpoint["checkpoint_path"], "started": time.time()}
        summary.rows.append(row)
        self._write_row(row)

    def _finish(self, summary: DeploySummary) -> None:
        write_json_atomically(os.path.join(str(self.cfg.out_dir), "summary.json"),
                              {"policy": self.checkpoint, **summary.as_dict()}, indent=2)
        print(summary.render())  # noqa: T201 - the CLI's result
        log.info("deploy log: %s", self.log_path)


def served_checkpoint_meta(policy, expected_path: str) -> dict[str, Any]:
    """What each episode records about a policy a server ran: its checkpoint, sha256s and settings as the
    server names them (plain strings and numbers only), the server, and the robot side's policy file,
    with a warning where the served weights are not that file."""
    served = policy.policy_meta
    meta = {k: served[k] for k in ("checkpoint_path", "checkpoint_sha256", "weights_path", "weights_sha256")
            if isinstance(served.get(k), str)}
    if "checkpoint_path" not in meta:
        raise ValueError(f"policy server {policy.url}: its welcome names no checkpoint_path (got {sorted(served)})")
    settings = served.get("policy_settings")
    meta["policy_settings"] = {k: v for k, v in settings.items() if isinstance(v, (str, int, float, bool))} \
        if isinstance(settings, dict) else {}
    expected = os.path.realpath(policy_file_path(expected_path))
    meta.update(policy_server=str(policy.url), policy_server_host=str(policy.server.get("host")),
                expected_policy_file=expected)
    if file_sha256(expected) not in (meta.get("checkpoint_sha256"), meta.get("weights_sha256")):
        log.warning("policy server %s serves %s, whose weights are not %s's (the same contract): deploying the "
                    "server's", policy.url, meta["checkpoint_path"], expected)
    return meta


def open_policy(cfg: DictConfig, path: str, train_cfg: DictConfig) -> tuple[Any, dict[str, Any]]:
    """(the policy, what episodes record of it): `path` loaded here, or with `policy_server` set, the server's
    policy, refused unless its contract is `path`'s config's (before the arm connects either way)."""
    if not cfg.policy_server:
        policy, _ = load_for_eval(path, cfg.policy)
        return policy, checkpoint_meta(path, cfg.policy)
    policy = RemotePolicy.connect(str(cfg.policy_server), policy_contract(train_cfg),
                                  token=robot_token(str(cfg.policy_token_file)),
                                  timeout_s=float(cfg.policy_server_timeout_s))
    try:
        meta = served_checkpoint_meta(policy, path)
    except BaseException:
        policy.close()
        raise
    log.info("the policy runs on %s (%s); policy.* are the server's: %s", cfg.policy_server,
             meta["checkpoint_path"], meta["policy_settings"])
    return policy, meta


def serve(cfg: DictConfig) -> None:
    """What `deploy.py serve=host:port` does: load the policy as deploy does, warm it up, answer robots with its
    chunks (remote/server.py) until Ctrl-C."""
    host, port = parse_host_port(cfg.serve)
    path, where = resolve_policy(cfg.policy_path, cfg.run_dir)
    check_weights_choice(path, cfg.policy)
    log.info("serving %s, from %s", path, where)
    policy, train_cfg = load_for_eval(path, cfg.policy)
    token_file = os.path.expanduser(str(cfg.policy_token_file))
    server = PolicyServer(policy, policy_contract(train_cfg), checkpoint_meta(path, cfg.policy),
                          token=server_token(token_file), delay_s=float(cfg.serve_delay_s))
    log.info("robots need the token in %s (a copy at their policy_token_file)", token_file)
    log.info("warm-up inference: %.0f ms", 1e3 * server.warm_up())
    run_server(server, host, port, cfg.serve_ready_file)


def deploy(cfg: DictConfig, *, stream=None) -> DeploySummary | None:
    """What `deploy.py` does: resolve and load the policy (or connect to its server), build the env, run the
    episodes, summarise; with `serve` set, serve the policy instead (returns None when stopped).
    `stream`: the terminal the keys are read from (default stdin)."""
    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.env.factory import make_env
    from diffusion_framework.policy.loading import read_policy_config

    if cfg.serve:
        serve(cfg)
        return None
    path, where = resolve_policy(cfg.policy_path, cfg.run_dir)
    pcfg = cfg.policy
    if not cfg.policy_server:
        check_weights_choice(path, pcfg)
    shown = f"{path} (-> {os.path.realpath(path)})" if os.path.islink(path) else path
    log.info("deploying %s, from %s%s", shown, where,
             f", served by {cfg.policy_server}" if cfg.policy_server else "")
    train_cfg = read_policy_config(policy_file_path(path))
    task_cfg, layouts = eval_task(train_cfg.task, cfg.case_seed)
    shape_meta = plain(train_cfg.task.shape_meta)
    policy, checkpoint = open_policy(cfg, path, train_cfg)  # before the arm connects: a bad file moves nothing
    name = os.path.splitext(os.path.basename(checkpoint["checkpoint_path"]))[0]
    out_dir = str(cfg.out_dir)
    buffer = None
    try:
        os.makedirs(out_dir, exist_ok=True)
        dataset_path = str(cfg.dataset_path) if cfg.record else None
        buffer = ReplayBuffer.create_or_open(dataset_path) if dataset_path else None  # locked before the arm moves
        with make_env(cfg.env, task_cfg) as env:
            simulated = env.scene.simulated
            if layouts and not simulated:
                raise ValueError(f"case_seed={layouts['case_seed']}: only the simulation (env=sim) draws layouts; "
                                 "on hardware set case_seed=null")
            check_env_fits(policy_contract(train_cfg), env, f"policy {cfg.policy_server or path}")
            task = env.task
            cases = [int(c) for c in plain(cfg.cases)] if cfg.cases is not None else list(range(task.n_cases))
            bad = [c for c in cases if not 0 <= c < task.n_cases]
            if bad:
                raise ValueError(f"cases={cases}: {bad} not in 0..{task.n_cases - 1} (task {task.name})")
            rollout = replace(rollout_config(cfg.rollout, task.time_limit_s, None, simulated=simulated,
                                             remote=bool(cfg.policy_server)), episodes_path=dataset_path)
            writer = None
            first = 0
            if buffer is not None:
                check_buffer_fits(buffer, env.cameras, policy.n_action_steps, dataset_path)
                writer = PolicyEpisodeWriter(buffer, policy.n_action_steps)
                first = sum(m.get("source") == SOURCE for m in buffer.episode_metas())
            session = DeploySession(cfg, env, policy, shape_meta, rollout, checkpoint=checkpoint, name=name,
                                    arranger=trial_arranger(cfg.arranger, simulated=simulated), cases=cases,
                                    writer=writer, first_episode=first, stream=stream)
            log.info("%s on %s, cases %s, %s episodes, time limit %.1f s%s", name, task.name, cases,
                     cfg.n_episodes if cfg.n_episodes is not None else "unlimited", rollout.time_limit_s,
                     f", recording into {dataset_path}" if dataset_path else "")
            return session.run()
    finally:
        if buffer is not None:
            buffer.close()
        if cfg.policy_server:
            policy.close()
