"""The policy server: ``deploy.py serve=host:port`` runs one policy for a robot on another machine.

`PolicyServer` answers one robot at a time with a policy loaded by its caller (eval/deploy.py's `serve`,
which loads it as deploy does: ``policy_path=`` or ``run_dir=``, eval_real.yaml's ``policy.*`` block);
`run_server` listens at ``ws://host:port`` (port 0: a free one, logged and written to ``serve_ready_file``).
Messages: remote/wire.py. A second robot is refused (busy) until the first leaves.

Each connection: ``hello`` -> ``welcome`` with the policy's contract (remote/policy_fit.py) and its
checkpoint (path, sha256, sampler, device, precision), or ``refused`` for another protocol version or a
hello without the server's token (remote/token.py), which learns nothing else. Then
per ``infer`` the observation is checked against the contract (keys, shapes, dtypes: a mismatch is an
``error`` naming the key, and the policy never sees it), images go from uint8 to float as a local
rollout converts them, and the chunk goes back with the server's receive and send times. Actions are
passed on as the policy gives them (the robot's env rejects non-finite ones, as it does a local policy's).

Randomness: ``rng: {seed, draw: 0}`` starts a generator on the policy's device seeded with ``seed``;
``draw: k`` (k >= 1) draws from that generator again, which must have answered k chunks for that seed
(else an ``error``). So the chunks are those a local policy on the same kind of device gives a rollout
seeded with ``seed`` (run_rollout's generator).

``serve_delay_s`` rehearses a slow link: half of it before the receive time is taken and half after the
send time, so the robot measures it as network time (a symmetric link: the offset estimate stays unbiased).
ws:// is not encrypted: on a network others share, serve on 127.0.0.1 behind an ssh tunnel.
"""
from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Any, Mapping

import numpy as np
import torch

from diffusion_framework.common.atomic import write_json_atomically
from diffusion_framework.common.optional import require
from diffusion_framework.data.obs import images_to_float
from diffusion_framework.remote.client import MAX_MESSAGE_BYTES
from diffusion_framework.remote.token import same_token
from diffusion_framework.remote.wire import PROTOCOL_VERSION, WireError, decode, encode

log = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 10.0


class InferenceRefused(ValueError):
    """An infer message the policy must not see (its reason goes back as an ``error``)."""


def parse_host_port(value: str, key: str = "serve") -> tuple[str, int]:
    """'0.0.0.0:8765' or '[::1]:8765' -> (host, port); port 0: a free one."""
    host, sep, port = str(value).rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{key}={value!r}: expected host:port, e.g. 0.0.0.0:8765 (the lab network) or "
                         "127.0.0.1:8765 (this machine; port 0: a free one)")
    return host, int(port)


class PolicyServer:
    """Answers one robot's observations with `policy`'s chunks (`handle` is the WebSocket handler)."""

    def __init__(self, policy, contract: Mapping[str, Any], policy_meta: Mapping[str, Any], *, token: str,
                 delay_s: float = 0.0) -> None:
        self.policy, self.contract, self.policy_meta = policy, dict(contract), dict(policy_meta)
        self.token = token
        self.delay_s = float(delay_s)
        self._busy = threading.Lock()
        self._serving: str | None = None
        self.sessions = 0

    # ---- one observation -------------------------------------------------------------------------
    def _batch(self, arrays: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """The infer message's arrays checked against the contract, as the policy's batch (1, To, ...)."""
        want = self.contract["obs"]
        missing, extra = sorted(set(want) - set(arrays)), sorted(set(arrays) - set(want))
        if missing or extra:
            raise InferenceRefused(f"observation keys {sorted(arrays)}: the policy reads {sorted(want)} "
                                   f"(missing {missing}, unexpected {extra})")
        batch = {}
        for key, spec in want.items():
            value = arrays[key]
            lead = (1, int(self.contract["n_obs_steps"]))
            shape = spec["shape"]
            if value.shape[:2] != lead or (shape is not None and list(value.shape[2:]) != list(shape)):
                raise InferenceRefused(f"obs.{key}: shape {list(value.shape)}, the policy reads "
                                       f"{[*lead, *(shape or ['...'])]}")
            if spec["type"] == "rgb" and value.dtype == np.uint8:
                value = images_to_float(value)  # as the robot side's raw_obs_to_policy_obs converts them locally
            elif value.dtype.kind != "f":
                raise InferenceRefused(f"obs.{key}: dtype {value.dtype}, expected float32"
                                       f"{' or uint8' if spec['type'] == 'rgb' else ''}")
            batch[key] = torch.from_numpy(np.ascontiguousarray(value, dtype=np.float32))
        return batch

    def _generator(self, rng: Any, stream: dict) -> torch.Generator | None:
        """The generator of `rng` ({seed, draw}) in this connection's `stream`; None for none."""
        if rng is None:
            return None
        if not isinstance(rng, dict) or not all(isinstance(rng.get(k), int) and not isinstance(rng.get(k), bool)
                                                and rng[k] >= 0 for k in ("seed", "draw")):
            raise InferenceRefused(f"rng={rng!r:.80}: expected null or {{seed, draw}}, whole numbers >= 0")
        seed, draw = rng["seed"], rng["draw"]
        if draw == 0:
            stream.update(seed=seed, draws=0,
                          generator=torch.Generator(device=self.policy.device).manual_seed(seed))
        elif stream.get("seed") != seed or stream.get("draws") != draw:
            raise InferenceRefused(f"rng: draw {draw} of seed {seed}, but this connection's generator has answered "
                                   f"{stream.get('draws')} chunks of seed {stream.get('seed')}")
        return stream["generator"]

    def infer(self, header: Mapping[str, Any], arrays: Mapping[str, np.ndarray], stream: dict) -> np.ndarray:
        """The chunk (1, n_action_steps, 7) float32 for one infer message."""
        batch = self._batch(arrays)
        generator = self._generator(header.get("rng"), stream)
        action = self.policy.predict_action(batch, generator=generator)["action"]
        if generator is not None:
            stream["draws"] += 1
        return action.detach().float().cpu().numpy()

    def warm_up(self) -> float:
        """One inference on a blank observation (lazy initialisation, torch.compile), in seconds."""
        steps = int(self.contract["n_obs_steps"])
        arrays = {k: np.zeros((1, steps, *(s["shape"] or [1])), np.uint8 if s["type"] == "rgb" else np.float32)
                  for k, s in self.contract["obs"].items()}
        start = time.perf_counter()
        self.infer({"rng": None}, arrays, {})
        return time.perf_counter() - start

    # ---- one connection ---------------------------------------------------------------------------
    def welcome(self) -> dict[str, Any]:
        return {"type": "welcome", "protocol": PROTOCOL_VERSION, "contract": self.contract, "policy": self.policy_meta,
                "server": {"host": socket.gethostname(), "pid": os.getpid(), "device": str(self.policy.device)}}

    def handle(self, ws) -> None:
        """A robot's connection: the handshake, then its observations one by one until it leaves."""
        exceptions = require("websockets.exceptions", "remote", "deploy.py serve= (remote inference)")
        peer = "%s:%s" % tuple(ws.remote_address[:2]) if ws.remote_address else "?"
        try:
            header, _ = decode(ws.recv(timeout=HELLO_TIMEOUT_S))
            version = header.get("protocol")
            if header["type"] != "hello" or version != PROTOCOL_VERSION:
                reason = (f"this server speaks protocol {PROTOCOL_VERSION}, the robot {version!r}: run the same "
                          "version of diffusion_framework on both" if header["type"] == "hello" else
                          f"expected hello first, got {header['type']!r}")
                log.warning("refused %s: %s", peer, reason)
                ws.send(encode({"type": "refused", "protocol": PROTOCOL_VERSION, "reason": reason}))
                return
            if not same_token(header.get("token"), self.token):
                log.warning("refused %s: no token or a wrong one", peer)
                ws.send(encode({"type": "refused", "protocol": PROTOCOL_VERSION,
                                "reason": "no token or a wrong one: copy the server's policy_token_file to the robot"}))
                return
            if not self._busy.acquire(blocking=False):
                reason = f"busy: serving {self._serving}; one robot at a time"
                log.warning("refused %s: %s", peer, reason)
                ws.send(encode({"type": "refused", "protocol": PROTOCOL_VERSION, "reason": reason}))
                return
            try:
                self._serving = f"{peer} since {time.strftime('%H:%M:%S')}"
                self.sessions += 1
                ws.send(encode(self.welcome()))
                log.info("robot %s connected (%s)", peer, header.get("client"))
                n, compute = self._session(ws, peer)
            finally:
                self._serving = None
                self._busy.release()
            log.info("robot %s left after %d inferences (%.1f ms each on average)", peer, n,
                     1e3 * compute / max(n, 1))
        except (TimeoutError, WireError) as err:
            log.warning("dropped %s: %s: %s", peer, type(err).__name__, err)
        except exceptions.ConnectionClosed as err:
            log.info("robot %s left (%s)", peer, err)

    def _session(self, ws, peer: str) -> tuple[int, float]:
        """Answer `ws`'s infer messages until it closes; (chunks answered, seconds computing them)."""
        exceptions = require("websockets.exceptions", "remote", "deploy.py serve= (remote inference)")
        stream: dict = {}
        n, compute = 0, 0.0
        while True:
            try:
                message = ws.recv()
            except exceptions.ConnectionClosed:
                return n, compute
            if self.delay_s:
                time.sleep(self.delay_s / 2)
            received = time.time()
            header, arrays = decode(message)
            number = header.get("id")
            try:
                if header["type"] != "infer":
                    raise InferenceRefused(f"expected infer, got {header['type']!r}")
                start = time.perf_counter()
                action = self.infer(header, arrays, stream)
                compute += time.perf_counter() - start
                reply = {"type": "chunk", "id": number, "compute_s": time.perf_counter() - start}
                arrays_out = {"action": action}
            except InferenceRefused as err:
                log.warning("refused inference %r of %s: %s", number, peer, err)
                reply, arrays_out = {"type": "error", "id": number, "reason": str(err)}, {}
            except Exception as err:  # noqa: BLE001 - the robot hears why, and stops
                log.exception("inference %r of %s failed", number, peer)
                reply, arrays_out = {"type": "error", "id": number, "reason": f"{type(err).__name__}: {err}"}, {}
            n += reply["type"] == "chunk"
            sent = time.time()
            out = encode({**reply, "received": received, "sent": sent}, arrays_out)
            if self.delay_s:
                time.sleep(self.delay_s / 2)
            ws.send(out)


def run_server(server: PolicyServer, host: str, port: int, ready_file: str | None = None) -> None:
    """Answer robots at ws://host:port (port 0: a free one) until Ctrl-C; `ready_file` (JSON: url, port, pid,
    protocol) is written once it accepts them."""
    ws_server = require("websockets.sync.server", "remote", "deploy.py serve= (remote inference)")
    with ws_server.serve(server.handle, host, port, compression=None, max_size=MAX_MESSAGE_BYTES,
                         server_header=None, close_timeout=1.0) as listening:
        port = listening.socket.getsockname()[1]
        url = f"ws://{host if ':' not in host else f'[{host}]'}:{port}"
        log.info("policy server ready at %s (protocol %d); on the robot: python deploy.py env=real "
                 "policy_server=ws://<this machine>:%d run_dir=<its copy of the run>", url, PROTOCOL_VERSION, port)
        if ready_file:
            write_json_atomically(ready_file, {"url": url, "port": port, "pid": os.getpid(),
                                               "protocol": PROTOCOL_VERSION})
        try:
            listening.serve_forever()
        except KeyboardInterrupt:
            log.info("policy server stopped (Ctrl-C) after %d sessions", server.sessions)
