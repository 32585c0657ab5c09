"""Remote inference: `deploy.py serve=` in another process, `deploy.py policy_server=` here, on loopback. The
served chunks are the local ones for the same seeds; a slow link drops exactly the actions whose time passed;
a server killed or hung mid-episode stops the arm and loses only that episode; the handshake refuses another
protocol version and a policy that does not fit, naming the key; the wire carries data, never code."""
import contextlib
import json
import os
import pickle
import re
import signal
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers_eval import shared_tiny_run
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from safetensors import safe_open
from safetensors.torch import save_file

from diffusion_framework.configs import compose_config
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.env import TaskInfo
from diffusion_framework.eval import deploy as deploy_mod
from diffusion_framework.eval.deploy import deploy
from diffusion_framework.eval.evaluate import load_for_eval, rollout_config
from diffusion_framework.eval.rollout import RolloutConfig, run_rollout
from diffusion_framework.policy.loading import read_policy_config
from diffusion_framework.remote import client as client_mod
from diffusion_framework.remote.client import PolicyServerError, RemotePolicy
from diffusion_framework.remote.policy_fit import ContractError, check_env_fits, contract_differences, policy_contract
from diffusion_framework.remote.wire import PROTOCOL_VERSION, WireError, decode, encode

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS_PER_EPISODE = 3  # 1.2 s at 10 Hz, 4 actions (0.4 s) per chunk
POLICY = {"policy.device": "cpu", "policy.num_inference_steps": 2}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory)


def _latest(run):
    return os.path.join(run, "checkpoints", "latest.ckpt")


class Server:
    """`deploy.py serve=127.0.0.1:0` in a process of its own, serving `policy_path` (a free port)."""

    def __init__(self, policy_path, out_dir, **extra):
        self.out_dir, ready = str(out_dir), os.path.join(str(out_dir), "ready.json")
        os.makedirs(self.out_dir, exist_ok=True)
        self.token_file = os.path.join(self.out_dir, "token")  # written by the server at its start
        values = {"serve": "127.0.0.1:0", "policy_path": policy_path, **POLICY, "serve_ready_file": ready,
                  "out_dir": self.out_dir, "policy_token_file": self.token_file, **extra}
        self.log = open(os.path.join(self.out_dir, "server.out"), "w")
        self.proc = subprocess.Popen([sys.executable, os.path.join(REPO_ROOT, "deploy.py"),
                                      *[f"{k}={v}" for k, v in values.items()]],
                                     stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + 300
        while not os.path.exists(ready):
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise RuntimeError(f"the policy server did not start: {self.output()[-3000:]}")
            time.sleep(0.2)
        self.url = json.load(open(ready))["url"]
        self.token = open(self.token_file).read().strip()

    def connect(self, expected=None, **kwargs):
        """A RemotePolicy of this server, with its token."""
        return RemotePolicy.connect(self.url, expected, token=self.token, **kwargs)

    def deploying(self):
        """deploy.yaml values that deploy with this server's policy."""
        return {"policy_server": self.url, "policy_token_file": self.token_file}

    def output(self):
        self.log.flush()
        return open(os.path.join(self.out_dir, "server.out")).read()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
        self.proc.wait(timeout=30)
        self.log.close()


@pytest.fixture(scope="module")
def server(tiny_run, tmp_path_factory):
    served = Server(_latest(tiny_run), tmp_path_factory.mktemp("server"))
    yield served
    served.stop()


def _cfg(out_dir, **values):
    """deploy.yaml on the sim: short episodes, 2 DDIM steps, the cpu, into `out_dir`."""
    values = {"out_dir": str(out_dir), "rollout.time_limit_s": 1.2, **POLICY, **values}
    return compose_config("deploy", [f"{k}={v}" for k, v in values.items()])


def _rows(out_dir):
    with open(os.path.join(out_dir, "deploy.jsonl")) as f:
        return [json.loads(line) for line in f]


def _batch(seed=0, steps=2, size=16):
    rng = np.random.default_rng(seed)
    images = {cam: torch.from_numpy(rng.integers(0, 256, (1, steps, 3, size, size)).astype(np.float32) / 255)
              for cam in ("camera_0", "camera_1")}
    state = np.concatenate([rng.uniform(0.2, 0.6, (1, steps, 3)), np.full((1, steps, 3), [2.2, 0.0, 0.0]),
                            rng.uniform(200, 1000, (1, steps, 1))], axis=-1).astype(np.float32)
    return {**images, "state": torch.from_numpy(state)}


# ---- the wire --------------------------------------------------------------------------------------
def test_the_wire_carries_arrays_as_raw_bytes_with_dtype_and_shape_and_refuses_anything_else():
    arrays = {"img": np.arange(24, dtype=np.uint8).reshape(1, 2, 3, 2, 2), "x": np.linspace(0, 1, 6, dtype=np.float32),
              "big": np.array([[1.5, -2.0]], ">f8"), "n": np.array([3, 4], np.int64), "empty": np.zeros((0, 7), np.float32)}
    message = encode({"type": "chunk", "id": 3, "received": 1.5, "sent": 2.5}, arrays)
    header, back = decode(message)
    assert header == {"type": "chunk", "id": 3, "received": 1.5, "sent": 2.5}
    for name, a in arrays.items():
        assert back[name].shape == a.shape and np.array_equal(back[name], a) and back[name].flags.writeable
    assert back["big"].dtype == np.dtype("<f8")  # big-endian is sent little-endian
    length = int.from_bytes(message[4:8], "little")
    assert message[:4] == b"DFPS" and json.loads(message[8:8 + length])["arrays"][0] == {
        "name": "img", "dtype": "|u1", "shape": [1, 2, 3, 2, 2]}
    assert len(message) == 8 + length + sum(a.nbytes for a in arrays.values())  # raw bytes, nothing else

    with pytest.raises(WireError, match="dtype object is not one the wire carries"):
        encode({"type": "infer"}, {"o": np.array([{"a": 1}], dtype=object)})
    with pytest.raises(WireError, match="finite numbers only"):
        encode({"type": "chunk", "sent": float("nan")})
    with pytest.raises(WireError, match="not a policy-server message"):
        decode(pickle.dumps({"type": "infer"}))  # a pickle is refused before anything reads it
    with pytest.raises(WireError, match="text message"):
        decode('{"type": "hello"}')
    with pytest.raises(WireError, match="needs bytes"):
        decode(message[:-8])
    with pytest.raises(WireError, match="4 bytes after the last array"):
        decode(message + b"\0\0\0\0")
    nan = b'{"type": "chunk", "sent": NaN, "arrays": []}'
    with pytest.raises(WireError, match="NaN is not a number the wire format carries"):
        decode(b"DFPS" + len(nan).to_bytes(4, "little") + nan)
    evil = json.dumps({"type": "infer", "arrays": [{"name": "x", "dtype": "|O", "shape": [1]}]}).encode()
    with pytest.raises(WireError, match="dtype '\\|O' is not one the wire carries"):
        decode(b"DFPS" + len(evil).to_bytes(4, "little") + evil + b"\0" * 8)
    with pytest.raises(WireError, match="type='exec'"):
        encode({"type": "exec"})


# ---- the contract ----------------------------------------------------------------------------------
def _policy_file_copy(src, dst, change):
    """A copy of policy file `src` whose stored config `change(config)` edits (the weights unchanged)."""
    with safe_open(src, framework="pt") as f:
        metadata, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    config = json.loads(metadata["config"])
    change(config)
    save_file(state, str(dst), metadata={**metadata, "config": json.dumps(config)})
    return str(dst)


def _image_size_24(config):
    config["task"]["image_size"] = config["policy"]["image_size"] = [24, 24]


def _wrist_is_camera_2(config):
    for meta in (config["task"]["shape_meta"], config["policy"]["shape_meta"]):
        meta["obs"]["camera_2"] = meta["obs"].pop("camera_1")


def test_the_contract_names_each_key_where_the_served_policy_differs(tiny_run):
    cfg = read_policy_config(os.path.join(tiny_run, "checkpoints", "latest.safetensors"))
    contract = policy_contract(cfg)
    assert contract == {"task": "pick_place", "image_size": [16, 16], "n_obs_steps": 2, "n_action_steps": 4,
                        "action_shape": [7], "obs": {
                            "camera_0": {"type": "rgb", "keys": ["camera_0"], "shape": [3, 16, 16]},
                            "camera_1": {"type": "rgb", "keys": ["camera_1"], "shape": [3, 16, 16]},
                            "state": {"type": "low_dim", "keys": ["robot_eef_pose", "robot_gripper_pwm"],
                                      "shape": [7]}}}
    assert contract_differences(contract, contract) == []
    other = json.loads(json.dumps(contract))
    other.update(n_action_steps=8, n_obs_steps=1)
    other["obs"]["camera_2"] = other["obs"].pop("camera_1")
    other["obs"]["state"]["shape"] = [6]
    assert contract_differences(contract, other) == [
        "obs.camera_1: the robot side expects it, the server's policy does not read it",
        "obs.camera_2: the server's policy reads it, the robot side has no such observation "
        "(it has ['camera_0', 'camera_1', 'state'])",
        "obs.state.shape: the robot side expects [7], the server's policy has [6]",
        "n_obs_steps: the robot side expects 2, the server's policy has 1",
        "n_action_steps: the robot side expects 4, the server's policy has 8"]

    env = SimpleNamespace(cameras={"camera_0": None, "camera_1": None},
                          task=TaskInfo("pick_place", 10, 25.0, (96, 96)))
    with pytest.raises(ContractError, match=r"image_size: the policy reads \[16, 16\], the env's cameras give "
                                            r"\[96, 96\]"):
        check_env_fits(contract, env, "policy x")
    env.task = TaskInfo("pick_place", 10, 25.0, (16, 16))
    check_env_fits(contract, env, "policy x")
    with pytest.raises(ContractError, match=r"obs.camera_2: the policy reads this camera, the env has "
                                            r"\['camera_0', 'camera_1'\]"):
        check_env_fits(other, env, "policy x")


# ---- the same actions ------------------------------------------------------------------------------
def test_the_served_chunks_are_the_local_ones_for_the_same_seeds(tiny_run, server):
    pcfg = compose_config("deploy", ["run_dir=x", *[f"{k}={v}" for k, v in POLICY.items()]]).policy
    local, cfg = load_for_eval(_latest(tiny_run), pcfg)
    with server.connect(policy_contract(cfg)) as remote:
        assert (remote.n_obs_steps, remote.n_action_steps, remote.device.type) == (2, 4, "cpu")
        assert remote.policy_meta["policy_settings"]["num_inference_steps"] == 2
        for seed in (0, 7):
            g_local, g_remote = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
            for call in range(3):  # draws 0, 1, 2 of each generator, as one rollout's chunks draw them
                want = local.predict_action(_batch(call), generator=g_local)["action"]
                got = remote.predict_action(_batch(call), generator=g_remote)["action"]
                assert got.shape == want.shape == (1, 4, 7) and torch.equal(got, want), (seed, call)
        assert not torch.equal(got, remote.predict_action(_batch(2), generator=torch.Generator().manual_seed(1))["action"])
        trip = remote.last_round_trip
        assert len(remote.round_trips) == 7 and 0 < trip.network_s < trip.wall_s and trip.server_s > 0
        assert abs(trip.offset_s) < 0.5  # one machine: one clock, up to the link's asymmetry

        drawn = torch.Generator().manual_seed(3)
        torch.rand(1, generator=drawn)
        with pytest.raises(ValueError, match="drawn from already"):
            remote.predict_action(_batch(), generator=drawn)
        bad = {**_batch(steps=1)}
        with pytest.raises(PolicyServerError, match=r"refused inference \d+: obs.camera_0: shape \[1, 1, 3, 16, 16\], "
                                                    r"the policy reads \[1, 2, 3, 16, 16\]"):
            remote.predict_action(bad)
        with pytest.raises(PolicyServerError, match="connect again"):  # an error ends the connection
            remote.predict_action(_batch())


def test_a_remote_deploy_records_what_a_local_one_does_and_the_round_trips(tiny_run, server, tmp_path):
    for where, extra in (("local", {}), ("remote", server.deploying())):
        summary = deploy(_cfg(tmp_path / where, run_dir=tiny_run, n_episodes=2, record="true", seed=5, **extra))
        assert summary.as_dict()["episodes"] == summary.as_dict()["recorded"] == 2
    local, remote = _rows(tmp_path / "local"), _rows(tmp_path / "remote")
    counts = ("executed", "dropped_stale", "superseded", "policy_steps", "end", "outcome")
    assert [{k: r[k] for k in counts} for r in remote] == [{k: r[k] for k in counts} for r in local]
    assert all(r["network_ms_mean"] > 0 and "clock_offset_ms" in r for r in remote)
    assert not any("network_ms_mean" in r for r in local)
    with ReplayBuffer.open(tmp_path / "local" / "rollouts.zarr") as a, \
            ReplayBuffer.open(tmp_path / "remote" / "rollouts.zarr") as b:
        for i in range(2):
            ea, eb = a.get_episode(i), b.get_episode(i)
            for key in ("policy_chunk", "action", "robot_eef_pose", "camera_0"):
                assert np.array_equal(ea[key], eb[key]), (i, key)
            meta = b.episode_meta(i)
            assert meta["policy_server"] == server.url and meta["source"] == "policy"
            assert meta["checkpoint_sha256"] == a.episode_meta(i)["checkpoint_sha256"]
            assert meta["expected_policy_file"].endswith("latest.safetensors")


# ---- a slow link -----------------------------------------------------------------------------------
def _sim_rollout(tiny_run, policy, rollout, **env_values):
    """One sim trial of `policy` by run_rollout (as deploy runs it); (summary, each chunk's hand-over)."""
    from diffusion_framework.env.factory import make_env

    cfg = _cfg("unused", run_dir=tiny_run, **{f"env.{k}": v for k, v in env_values.items()})
    train_cfg = read_policy_config(os.path.join(tiny_run, "checkpoints", "latest.safetensors"))
    shape_meta = OmegaConf.to_container(train_cfg.task.shape_meta)
    chunks = []
    with make_env(cfg.env, train_cfg.task) as env:
        def on_chunk(obs_time, stamps, actions, submitted):
            chunks.append((obs_time, stamps, submitted, env.clock.now(), env.robot_action_latency_s))
        result = run_rollout(env, policy, shape_meta, 0, RolloutConfig(time_limit_s=2.0, **rollout), seed=1,
                             on_chunk=on_chunk)
    return result.summary, chunks


def _predicted_stale(chunks):
    """Stale by the timestamps: an action whose command time (due - the arm's latency) is not after the hand-over."""
    return [int(np.sum(stamps - latency <= now + 1e-9)) for _, stamps, _, now, latency in chunks]


@pytest.mark.parametrize("how", ["rollout.network_s=0.25", "serve_delay_s=0.15, network_s=measured"])
def test_a_slow_link_drops_exactly_the_actions_whose_time_passed(tiny_run, server, tmp_path, how):
    """A 4-action chunk is due 0.1..0.4 s after its observation. 0.25 s of network charged to the sim: it
    arrives after the first two were due, which are dropped, and the other two run. A server answering
    0.15 s late, measured: the first action of each chunk is dropped (of the next, only if the measured trip
    passes 0.2 s), as each chunk's timestamps and hand-over time predict."""
    if how.startswith("rollout"):
        slow = None
        policy = server.connect()
        rollout = {"network_s": 0.25}
    else:
        slow = Server(_latest(tiny_run), tmp_path / "slow", serve_delay_s=0.15)
        policy = slow.connect(timeout_s=5.0)
        rollout = {"network_s": "measured"}
    try:
        with policy:
            summary, chunks = _sim_rollout(tiny_run, policy, rollout)
            trips = [t.network_s for t in policy.round_trips]
    finally:
        if slow is not None:
            slow.stop()
    stale = _predicted_stale(chunks)
    assert summary["dropped_stale"] == sum(stale) == sum(int(c[2].counts.dropped_stale) for c in chunks)
    assert summary["executed"] == sum(len(c[2].kept) for c in chunks) - summary["superseded"]
    for (obs_time, stamps, submitted, now, _), trip, n_stale in zip(chunks, trips, stale):
        assert list(submitted.kept) == list(range(n_stale, 4))  # the late ones only, the rest all kept
        charged = 0.25 if slow is None else trip
        assert now - obs_time == pytest.approx(charged, abs=0.011)  # the link's time, charged to the sim clock
    if slow is None:
        assert stale == [2] * len(chunks) and summary["policy_steps"] == len(chunks) >= 4
    else:
        for n, trip in zip(stale, trips):  # (k+1) * 0.1 s <= the trip: action k was due before the chunk came
            assert trip >= 0.15 and n >= 1
            if min(abs(trip - b) for b in (0.2, 0.3, 0.4)) > 0.011:
                assert n == min(4, int(trip / 0.1)), (n, trip)
        assert summary["network_ms_mean"] >= 150 and summary["dropped_stale"] >= summary["policy_steps"]


def test_network_s_is_checked_and_charged_only_where_time_is_simulated(tiny_run, tmp_path):
    with pytest.raises(ConfigCompositionException, match="network_s must be 'measured' or a number of seconds >= 0"):
        _cfg(tmp_path, run_dir=tiny_run, **{"rollout.network_s": -1})
    cfg = _cfg(tmp_path, run_dir=tiny_run)
    with pytest.raises(ValueError, match="rollout.network_s=0.05 charges a policy server's round trip"):
        rollout_config({**cfg.rollout, "network_s": 0.05}, 10.0, None, simulated=False)
    with pytest.raises(ValueError, match="rollout.network_s='measured' charges the round trip measured to a policy "
                                         "server, and the policy runs here"):
        deploy(_cfg(tmp_path / "local", run_dir=tiny_run, n_episodes=1, **{"rollout.network_s": "measured"}))
    # a figure rehearses a remote deployment with the local policy: 0.25 s drops the first two of each chunk
    local, _ = load_for_eval(_latest(tiny_run), cfg.policy)
    summary, chunks = _sim_rollout(tiny_run, local, {"network_s": 0.25})
    assert _predicted_stale(chunks) == [2] * len(chunks) and summary["dropped_stale"] == 2 * len(chunks)
    assert "network_ms_mean" not in summary


# ---- a server that goes away -----------------------------------------------------------------------

@pytest.mark.parametrize("how", ["killed", "hung"])
def test_a_server_lost_mid_episode_stops_the_arm_and_loses_only_that_episode(tiny_run, tmp_path, monkeypatch,
                                                                            stops, caplog, how):
    lost = Server(_latest(tiny_run), tmp_path / "server")
    real_open = deploy_mod.open_policy
    calls = []

    def open_policy(cfg, path, train_cfg):
        policy, meta = real_open(cfg, path, train_cfg)
        predict = policy.predict_action

        def predict_action(obs, generator=None):
            if len(calls) == STEPS_PER_EPISODE + 1:  # episode 1, its second chunk
                lost.proc.send_signal(signal.SIGKILL if how == "killed" else signal.SIGSTOP)
                if how == "killed":
                    lost.proc.wait(timeout=30)
            calls.append(1)
            return predict(obs, generator=generator)
        policy.predict_action = predict_action
        return policy, meta
    monkeypatch.setattr(deploy_mod, "open_policy", open_policy)
    out = tmp_path / "deploy"
    try:
        with caplog.at_level("ERROR"), pytest.raises(PolicyServerError) as err:
            deploy(_cfg(out, run_dir=tiny_run, n_episodes=3, record="true", **lost.deploying(),
                        policy_server_timeout_s=0.5))
    finally:
        lost.stop()
    assert re.search("the connection (closed|failed) during inference 4" if how == "killed" else
                     r"no chunk for inference 4 within 0.5 s \(policy_server_timeout_s\)", str(err.value))
    assert stops and "episode 1 stopped the arm: PolicyServerError: policy server ws://127.0.0.1:" in caplog.text
    rows = _rows(out)
    assert [(r["episode"], r["end"]) for r in rows] == [(0, "time_limit"), (1, "error")]
    assert rows[0]["buffer_episode"] == 0 and "PolicyServerError" in rows[1]["error"]
    summary = json.load(open(out / "summary.json"))
    assert summary["episodes"] == summary["recorded"] == 1 and "PolicyServerError" in summary["error"]
    with ReplayBuffer.open(out / "rollouts.zarr", mode="a") as rb:  # nothing of episode 1, the lock released
        rb.validate()
        assert rb.n_episodes == 1 and rb.episode_meta(0)["deploy_episode"] == 0


# ---- the handshake ---------------------------------------------------------------------------------
def test_the_handshake_refuses_another_protocol_version_both_ways(server, monkeypatch):
    monkeypatch.setattr(client_mod, "PROTOCOL_VERSION", PROTOCOL_VERSION + 1)
    with pytest.raises(PolicyServerError, match=f"refused this robot: this server speaks protocol {PROTOCOL_VERSION}, "
                                                f"the robot {PROTOCOL_VERSION + 1}: run the same version"):
        server.connect()
    monkeypatch.undo()

    from websockets.sync.server import serve

    def newer(ws):  # a server of a later version, answering hello
        decode(ws.recv())
        ws.send(encode({"type": "welcome", "protocol": 99, "contract": {}}))
        with contextlib.suppress(Exception):
            ws.recv()
    with serve(newer, "127.0.0.1", 0) as fake:
        threading.Thread(target=fake.serve_forever, daemon=True).start()
        url = f"ws://127.0.0.1:{fake.socket.getsockname()[1]}"
        with pytest.raises(PolicyServerError, match=f"speaks protocol 99, this robot {PROTOCOL_VERSION}"):
            RemotePolicy.connect(url, token="t" * 16)
        fake.shutdown()


def test_the_handshake_refuses_a_second_robot_while_one_is_served(server):
    with server.connect():
        with pytest.raises(PolicyServerError, match="refused this robot: busy: serving 127.0.0.1:"):
            server.connect()
    deadline = time.time() + 10  # free again once the server has seen the first one leave
    while True:
        try:
            with server.connect():
                break
        except PolicyServerError as err:
            assert "busy" in str(err) and time.time() < deadline, err
            time.sleep(0.1)


def test_a_robot_without_the_token_learns_nothing_and_the_server_makes_a_private_one(tiny_run, server, tmp_path):
    for token in ("", server.token[:-1] + ("A" if server.token[-1] != "A" else "B"), None):
        with pytest.raises(PolicyServerError, match="refused this robot: no token or a wrong one"):
            RemotePolicy.connect(server.url, token=token)
    assert os.stat(server.token_file).st_mode & 0o077 == 0 and len(server.token) >= 32  # the owner's only
    with pytest.raises(FileNotFoundError, match=f"policy_token_file={tmp_path}/none: no such file; copy the policy "
                                                "server's token file"):
        deploy(_cfg(tmp_path / "deploy", run_dir=tiny_run, policy_server=server.url,
                    policy_token_file=tmp_path / "none"))


@pytest.mark.parametrize("change, message", [
    (_image_size_24, r"image_size: the robot side expects \[24, 24\], the server's policy has \[16, 16\]"),
    (_wrist_is_camera_2, r"obs.camera_1: the server's policy reads it, the robot side has no such observation"),
])
def test_the_handshake_refuses_a_served_policy_that_does_not_fit_naming_the_key(tiny_run, server, tmp_path,
                                                                               stops, change, message):
    expected = _policy_file_copy(os.path.join(tiny_run, "checkpoints", "latest.safetensors"),
                                 tmp_path / "expected.safetensors", change)
    with pytest.raises(ContractError, match=f"policy server {server.url}: its policy does not fit .*{message}"):
        deploy(_cfg(tmp_path / "deploy", policy_path=expected, **server.deploying(), n_episodes=1))
    assert not stops and not (tmp_path / "deploy" / "deploy.jsonl").exists()  # refused before the arm connected


def test_policy_server_and_serve_settings_are_checked_naming_the_key():
    for override, message in (("policy_server=http://x:1", "policy_server='http://x:1': expected null"),
                              ("serve=8765", "serve='8765': expected host:port"),
                              ("policy_server_timeout_s=0", "policy_server_timeout_s=0.0: expected a finite number > 0"),
                              ("serve=127.0.0.1:1 policy_server=ws://x:1", "expected one of them"),
                              ("serve_delay_s=-1", "serve_delay_s=-1.0: expected a finite number of seconds >= 0")):
        with pytest.raises(ConfigCompositionException, match=message):
            compose_config("deploy", ["run_dir=run", *override.split()])
