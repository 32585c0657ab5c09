"""Crash safety: SIGKILL a writing process at random moments; no committed episode may change.

A writer subprocess appends episodes (and now and then drops the last one) in a loop,
logging each operation before it starts ("begin") and after it returns ("done"). The test
kills it at a random moment, then checks that the committed episodes are exactly those
the log proves (plus/minus the one operation in flight), each bit for bit, and that the
buffer stays appendable. Episode content is derived from a seed stored in its metadata.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import assert_episode_equal, episode_meta, make_episode

TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
IMAGE_SIZE = (48, 64)
N_KILLS = 20

WRITER = f"""
import sys, numpy as np
sys.path.insert(0, {TESTS_DIR!r})
from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta, make_episode
path, run = sys.argv[1], int(sys.argv[2])
rng = np.random.default_rng(run)
rb = ReplayBuffer.create_or_open(path)
print("ready", flush=True)
for op in range(10_000):
    if rb.n_episodes and rng.random() < 0.15:
        print("begin drop", flush=True)
        rb.drop_last_episode()
        print("done drop", flush=True)
        continue
    seed = run * 10_000 + op
    length = int(np.random.default_rng(seed).integers(3, 40))
    episode = make_episode(np.random.default_rng(seed), length, image_size={IMAGE_SIZE!r})
    print("begin add", seed, flush=True)
    rb.add_episode(episode, episode_meta(seed=seed, case=op))
    print("done add", seed, flush=True)
"""


def expected_episode(seed: int) -> dict[str, np.ndarray]:
    length = int(np.random.default_rng(seed).integers(3, 40))
    return make_episode(np.random.default_rng(seed), length, image_size=IMAGE_SIZE)


def run_writer_until_killed(path, run: int, delay: float) -> list[str]:
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(run)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    time.sleep(delay)
    proc.kill()
    # Read through the file objects, not communicate(): readline() may have buffered lines past
    # "ready" ("begin add ..." of the first operation), and communicate() reads the raw pipes only.
    out, err = proc.stdout.read(), proc.stderr.read()
    proc.wait()
    assert proc.returncode == -9, f"writer ended by itself (rc {proc.returncode}): {err}"
    return out.splitlines()


def replay_log(committed: list[int], lines: list[str]) -> tuple[list[int], str | None]:
    """Apply the finished operations to the list of seeds; return it and the op in flight."""
    in_flight = None
    for line in lines:
        word, op, *seed = line.split()
        if word == "begin":
            in_flight = (op, int(seed[0]) if seed else None)
        else:
            committed = committed + [int(seed[0])] if op == "add" else committed[:-1]
            in_flight = None
    return committed, in_flight


@pytest.mark.slow
def test_sigkill_at_random_moments_never_loses_committed_episodes(tmp_path):
    path = tmp_path / "crash.zarr"
    ReplayBuffer.create(path).close()
    rng = np.random.default_rng(1234)
    seeds: list[int] = []
    outcomes = {"exact": 0, "in_flight_committed": 0}
    for run in range(1, N_KILLS + 1):
        lines = run_writer_until_killed(path, run, delay=float(rng.uniform(0.0, 0.5)))
        proven, in_flight = replay_log(seeds, lines)
        rb = ReplayBuffer.open(path)
        got = [rb.episode_meta(i)["seed"] for i in range(rb.n_episodes)]
        allowed = [proven]
        if in_flight and in_flight[0] == "add":
            allowed.append(proven + [in_flight[1]])
        elif in_flight and in_flight[0] == "drop":
            allowed.append(proven[:-1])
        assert got in allowed, f"run {run}: committed seeds {got}, log allows {allowed}"
        outcomes["exact" if got == proven else "in_flight_committed"] += 1
        for i, seed in enumerate(got):
            assert_episode_equal(rb.get_episode(i), expected_episode(seed))
        assert rb.episode_ends[-1] == rb.n_steps if got else rb.n_steps == 0
        seeds = got
    assert len(seeds) > 5, "the writers should have committed episodes"
    # still appendable: the next append reuses rows an interrupted one left behind
    with ReplayBuffer.open(path, mode="a") as rb:
        final = make_episode(np.random.default_rng(0), 11, image_size=IMAGE_SIZE)
        index = rb.add_episode(final, episode_meta(seed=-1))
    rb = ReplayBuffer.open(path)
    assert index == len(seeds) and rb.n_episodes == len(seeds) + 1 and rb.uncommitted_rows == 0
    assert_episode_equal(rb.get_episode(index), final)
    for i, seed in enumerate(seeds):
        assert_episode_equal(rb.get_episode(i), expected_episode(seed))
    rb.validate()
