"""Evaluation trials in worker processes (`eval_real.py env=sim workers=N`), their results in the serial order.

Each worker (a "spawn" process) builds its own simulated env and trial runner once, then runs the trials
it is handed, one at a time. The main process stays the only owner of the vote store, the ballot and the
trial episodes buffer (``rollouts.zarr``): `WorkerPool.run_in_order` draws the trials from the sweep as
workers come free (so the sweep starts them in its plan order), buffers results that finish out of order
and hands them back in that order. A worker's kept episode goes to the main process (`EpisodesViaMain`),
which appends it once every earlier trial is handed back, and returns its index; so the buffer, like the
store, gets exactly what a serial run writes. Videos, action logs and trial.json are written by the worker
that ran the trial, into that trial's own dir, as the serial path writes them. A trial's outcome depends
only on its seed (each trial resets the sim to t = 0 with its seed, and seeds the policy's sampler), so
which worker runs it does not matter.
"""
from __future__ import annotations

import multiprocessing
import traceback
from collections import deque
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Iterable, Iterator, Mapping

from diffusion_framework.eval.sweep import RolloutResult, TrialRunner, TrialSpec


class EpisodesViaMain:
    """A worker env's replay buffer: a kept episode is sent to the main process, which appends it to the
    evaluation's buffer in the serial order; its index there comes back (for trial.json and the store)."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def add_episode(self, data: Mapping[str, Any], meta: Mapping[str, Any]) -> int:
        self.conn.send(("episode", dict(data), dict(meta)))
        return self.conn.recv()


def _serve(conn: Connection, make_env: Callable[..., Any], make_runner: Callable[[Any], TrialRunner],
           episodes: bool) -> None:
    """A worker: one env and one trial runner, then each trial it is sent until None; a failure is sent back."""
    import torch

    torch.set_num_threads(1)  # N workers share the cores; torch's own threads would compete with each other
    try:
        with make_env(replay_buffer_path=EpisodesViaMain(conn) if episodes else None) as env:
            run_trial = make_runner(env)
            while (spec := conn.recv()) is not None:
                conn.send(("result", run_trial(spec)))
    except Exception:  # noqa: BLE001 - handed to the main process, which stops the evaluation
        conn.send(("error", traceback.format_exc()))


class WorkerPool:
    """`workers` processes running trials; use as a context manager, then `run_in_order` (a sweep's runner).

    ``make_env(replay_buffer_path=...)`` builds a worker's env (it must be picklable: a functools.partial
    of `make_env` with the env and task configs), ``make_runner(env)`` its trial runner. ``episodes``: the
    evaluation's replay buffer (a ReplayBuffer the main process owns) or None when trials keep no episode.
    """

    def __init__(self, workers: int, make_env: Callable[..., Any], make_runner: Callable[[Any], TrialRunner],
                 episodes=None) -> None:
        self.workers, self.make_env, self.make_runner, self.episodes = workers, make_env, make_runner, episodes
        self._procs: list[Any] = []
        self._conns: list[Connection] = []

    def __enter__(self) -> "WorkerPool":
        ctx = multiprocessing.get_context("spawn")
        for i in range(self.workers):
            ours, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, name=f"eval-worker-{i}", daemon=True,
                               args=(theirs, self.make_env, self.make_runner, self.episodes is not None))
            proc.start()
            theirs.close()
            self._procs.append(proc)
            self._conns.append(ours)
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        """Idle workers are told to stop; after an error they are ended at once (their trials never count:
        those attempts are re-run on resume, as in the serial path)."""
        for conn, proc in zip(self._conns, self._procs):
            if exc_type is None:
                try:
                    conn.send(None)
                except OSError:  # it has exited already
                    pass
                proc.join(timeout=30)
            if proc.is_alive():
                proc.terminate()
                proc.join()
            conn.close()
        self._procs, self._conns = [], []

    def run_in_order(self, specs: Iterable[TrialSpec]) -> Iterator[tuple[TrialSpec, RolloutResult]]:
        """Each spec with its rollout, in the order of `specs`. A spec is drawn only when a worker is free, so
        at most `workers` trials are under way, and their episodes go to the buffer in the specs' order."""
        if not self._conns:
            raise RuntimeError("WorkerPool.run_in_order outside its `with` block (no workers are running)")
        specs = iter(specs)
        idle = deque(range(self.workers))
        under_way: deque[tuple[TrialSpec, int]] = deque()  # (spec, worker), in the specs' order
        results: dict[int, RolloutResult] = {}    # worker -> the result of its trial, not yet handed back
        episodes: dict[int, tuple[dict, dict]] = {}   # worker -> the episode it waits to have appended
        while True:
            while idle and (spec := next(specs, None)) is not None:
                worker = idle.popleft()
                self._conns[worker].send(spec)
                under_way.append((spec, worker))
            if not under_way:
                return
            spec, worker = under_way[0]  # the next trial in order: everything before it is handed back
            if worker in results:
                under_way.popleft()
                idle.append(worker)
                yield spec, results.pop(worker)
            elif worker in episodes:
                data, meta = episodes.pop(worker)
                self._conns[worker].send(self.episodes.add_episode(data, meta))
            else:
                self._receive({w: s for s, w in under_way}, results, episodes)

    def _receive(self, busy: Mapping[int, TrialSpec], results: dict[int, RolloutResult],
                 episodes: dict[int, tuple]) -> None:
        """Wait for a message of a busy worker ({worker: its trial}): the result, or an episode to append."""
        by_conn = {self._conns[w]: w for w in busy}
        for conn in wait(list(by_conn)):
            worker = by_conn[conn]
            try:
                kind, *payload = conn.recv()
            except EOFError:
                raise RuntimeError(f"evaluation worker {worker} exited (exit code {self._procs[worker].exitcode}) "
                                   f"during {busy[worker].key}; rerun the command to resume") from None
            if kind == "error":
                raise RuntimeError(f"{busy[worker].key} failed in evaluation worker {worker}; rerun the command "
                                   f"to resume after fixing it:\n{payload[0]}")
            if kind == "episode":
                episodes[worker] = (payload[0], payload[1])
            else:
                results[worker] = payload[0]
