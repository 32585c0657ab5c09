"""The robot side of a policy server: `RemotePolicy`, which run_rollout drives as it drives a local policy.

``RemotePolicy.connect(url, expected, token=...)`` opens a WebSocket to a ``deploy.py serve=...`` process
(wire format and messages: remote/wire.py), says hello with PROTOCOL_VERSION and the server's token
(remote/token.py), and refuses a server of another
version or whose policy's contract differs from ``expected`` (remote/policy_fit.py). Then
``predict_action(batch, generator=...)`` sends the observation window and waits up to ``timeout_s`` for
the chunk; a late chunk, a closed connection or a server error raise `PolicyServerError` (deploy stops
the arm). It has what run_rollout and deploy use of a policy: ``device`` (cpu: the batch is built here),
``n_obs_steps``, ``n_action_steps``, ``predict_action`` -> ``{"action": (1, n_action_steps, 7)}``.

Randomness: the generator run_rollout passes (seeded with the trial's seed, never drawn from here) is
replayed on the server: the first chunk of a generator sends its seed (``rng: {seed, draw: 0}``), the
server seeds a generator on its device with it and draws from that one for this generator's later chunks
(draw 1, 2, ...), as a local policy draws from its own. So the server gives the actions a local policy on
the same kind of device gives for the same seeds.

Clocks: each chunk's actions are stamped by run_rollout from the robot's own observation time, so the
server's clock is never used for control. Per chunk, with t0/t3 the robot's wall clock at send/receive and
t1/t2 the server's at receive/send, the round trip (the network's share) is (t3 - t0) - (t2 - t1) and the
server's clock is ahead of the robot's by about ((t1 - t0) + (t2 - t3)) / 2 (NTP's estimate, exact for a
symmetric link): ``last_round_trip`` holds both, run_rollout reports them (``network_ms_*``,
``clock_offset_ms``) and can charge the round trip to the simulated clock (``rollout.network_s=measured``).
"""
from __future__ import annotations

import logging
import os
import socket
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch

from diffusion_framework.common.optional import require
from diffusion_framework.remote.policy_fit import check_contract
from diffusion_framework.remote.wire import PROTOCOL_VERSION, WireError, decode, encode, expect

log = logging.getLogger(__name__)

MAX_MESSAGE_BYTES = 64 << 20  # an observation window of paper-size cameras is ~0.1 MB as uint8


class PolicyServerError(RuntimeError):
    """The policy server refused, failed, went silent or went away; the message names it and why."""


@dataclass(frozen=True)
class RoundTrip:
    """One chunk's timing: the network's share of the round trip, the server's compute, the clock offset."""

    network_s: float   # (t3 - t0) - (t2 - t1): the wall time the robot waited beyond the server's own
    server_s: float    # t2 - t1: the server's receive-to-send time (decode, inference, encode)
    offset_s: float    # ((t1 - t0) + (t2 - t3)) / 2: how far the server's clock is ahead of the robot's
    wall_s: float      # t3 - t0 on the robot's monotonic clock


def _websockets_client():
    return require("websockets.sync.client", "remote", "deploy.py policy_server= (remote inference)")


def _is_fresh(generator: torch.Generator) -> bool:
    """Whether `generator` is as seeded (nothing drawn yet): only then can the server replay it from its seed."""
    fresh = torch.Generator(device=generator.device).manual_seed(generator.initial_seed())
    return torch.equal(fresh.get_state(), generator.get_state())


class RemotePolicy:
    """A policy served by another machine (`deploy.py serve=host:port`), driven as a local one."""

    device = torch.device("cpu")

    def __init__(self, url: str, connection, welcome: Mapping[str, Any], timeout_s: float) -> None:
        self.url, self._ws, self.timeout_s = url, connection, float(timeout_s)
        self.contract: dict[str, Any] = dict(welcome["contract"])
        self.policy_meta: dict[str, Any] = dict(welcome.get("policy") or {})
        self.server: dict[str, Any] = dict(welcome.get("server") or {})
        self.n_obs_steps = int(self.contract["n_obs_steps"])
        self.n_action_steps = int(self.contract["n_action_steps"])
        self._rgb = {k for k, s in self.contract["obs"].items() if s["type"] == "rgb"}
        self._next_id = 0
        self._generator: torch.Generator | None = None
        self._draws = 0
        self._broken: str | None = None
        self.last_round_trip: RoundTrip | None = None
        self.round_trips: list[RoundTrip] = []

    # ---- the handshake ---------------------------------------------------------------------------
    @classmethod
    def connect(cls, url: str, expected: Mapping[str, Any] | None = None, *, token: str, timeout_s: float = 2.0,
                open_timeout_s: float = 10.0) -> "RemotePolicy":
        """Connect to the policy server at `url` (ws://host:port) with its `token` (remote/token.py), check its
        protocol version and (when given) that its policy's contract is `expected`; waits `open_timeout_s`
        for the handshake."""
        client = _websockets_client()
        exceptions = require("websockets.exceptions", "remote", "deploy.py policy_server= (remote inference)")
        if not str(url).startswith(("ws://", "wss://")):
            raise ValueError(f"policy_server={url!r}: expected ws://host:port (a `deploy.py serve=host:port`)")
        try:
            ws = client.connect(url, open_timeout=open_timeout_s, close_timeout=1.0, compression=None,
                                max_size=MAX_MESSAGE_BYTES, proxy=None, user_agent_header=None,
                                legacy=True)
        except (OSError, TimeoutError, exceptions.WebSocketException) as err:
            raise PolicyServerError(f"policy server {url}: cannot connect ({type(err).__name__}: {err}); is "
                                    f"`deploy.py serve=...` running there and reachable?") from err
        try:
            ws.send(encode({"type": "hello", "protocol": PROTOCOL_VERSION, "token": token,
                            "client": {"host": socket.gethostname(), "pid": os.getpid()}}))
            header, _ = decode(ws.recv(timeout=open_timeout_s))
            if header["type"] == "refused":
                raise PolicyServerError(f"policy server {url} refused this robot: {header.get('reason')}")
            if header["type"] != "welcome":
                raise PolicyServerError(f"policy server {url}: answered hello with {header['type']!r}, not welcome")
            version = header.get("protocol")
            if version != PROTOCOL_VERSION:
                raise PolicyServerError(f"policy server {url} speaks protocol {version!r}, this robot "
                                        f"{PROTOCOL_VERSION}: run the same version of diffusion_framework on both")
            expect(header, "contract", dict, f"policy server {url}: welcome")
            if expected is not None:
                check_contract(expected, header["contract"], f"policy server {url}")
            policy = cls(url, ws, header, timeout_s)
        except TimeoutError as err:
            ws.close()
            raise PolicyServerError(f"policy server {url}: no answer to hello within {open_timeout_s} s") from err
        except (exceptions.ConnectionClosed, WireError) as err:
            ws.close()
            raise PolicyServerError(f"policy server {url}: the handshake failed ({type(err).__name__}: {err})") from err
        except BaseException:
            ws.close()
            raise
        log.info("policy server %s (protocol %d): %s on %s, %s", url, PROTOCOL_VERSION,
                 policy.policy_meta.get("checkpoint_path"), policy.server.get("host"),
                 policy.policy_meta.get("policy_settings"))
        return policy

    # ---- inference -------------------------------------------------------------------------------
    def _rng(self, generator: torch.Generator | None) -> dict[str, int] | None:
        if generator is None:
            return None
        if generator is not self._generator:
            if not _is_fresh(generator):
                raise ValueError("RemotePolicy.predict_action: this generator has been drawn from already; the "
                                 "server replays a generator from its seed, so pass a freshly seeded one (as "
                                 "run_rollout does)")
            self._generator, self._draws = generator, 0
        return {"seed": int(generator.initial_seed()), "draw": self._draws}

    def _arrays(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """The observation window as the wire carries it: images as uint8 where they are k/255 (4x fewer bytes)."""
        arrays = {}
        for key in self.contract["obs"]:
            if key not in obs:
                raise KeyError(f"observation lacks {key!r} (the served policy reads {sorted(self.contract['obs'])}); "
                               f"has {sorted(obs)}")
            value = obs[key]
            value = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            if key in self._rgb and value.dtype == np.float32:
                quantised = np.rint(value * 255.0).clip(0, 255).astype(np.uint8)
                if np.array_equal(quantised.astype(np.float32) / np.float32(255), value):
                    value = quantised
            elif value.dtype != np.uint8:
                value = value.astype(np.float32, copy=False)
            arrays[key] = value
        return arrays

    def predict_action(self, obs: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """RAW obs (1, n_obs_steps, ...) -> {"action": (1, n_action_steps, 7) float32}, from the server."""
        if self._broken is not None:
            raise PolicyServerError(f"policy server {self.url}: {self._broken}; connect again")
        exceptions = require("websockets.exceptions", "remote", "deploy.py policy_server= (remote inference)")
        number = self._next_id
        message = encode({"type": "infer", "id": number, "rng": self._rng(generator),
                          "obs_time": float(time.time())}, self._arrays(obs))
        t0, p0 = time.time(), time.perf_counter()
        try:
            self._ws.send(message)
            reply = self._ws.recv(timeout=self.timeout_s)
        except TimeoutError as err:
            raise self._fail(f"no chunk for inference {number} within {self.timeout_s} s "
                             "(policy_server_timeout_s)") from err
        except exceptions.ConnectionClosed as err:
            raise self._fail(f"the connection closed during inference {number} ({err}); was the server "
                             "stopped or killed?") from err
        except OSError as err:
            raise self._fail(f"the connection failed during inference {number} ({type(err).__name__}: {err})") from err
        p3, t3 = time.perf_counter(), time.time()
        try:
            header, arrays = decode(reply)
            if header["type"] == "error":
                raise self._fail(f"refused inference {number}: {header.get('reason')}")
            if header["type"] != "chunk" or header.get("id") != number:
                raise self._fail(f"answered inference {number} with {header['type']!r} {header.get('id')!r}")
            t1 = float(expect(header, "received", (int, float), "chunk"))
            t2 = float(expect(header, "sent", (int, float), "chunk"))
        except WireError as err:
            raise self._fail(f"sent an unreadable chunk for inference {number} ({err})") from err
        action = arrays.get("action")
        want = (1, self.n_action_steps, int(self.contract["action_shape"][0]))
        if action is None or action.shape != want or action.dtype.kind != "f":
            got = None if action is None else f"{action.dtype} {list(action.shape)}"
            raise self._fail(f"sent a chunk for inference {number} that is {got}, not float {list(want)}")
        self._next_id += 1
        if generator is not None:
            self._draws += 1
        wall = p3 - p0
        self.last_round_trip = RoundTrip(network_s=max(0.0, wall - (t2 - t1)), server_s=t2 - t1,
                                          offset_s=((t1 - t0) + (t2 - t3)) / 2.0, wall_s=wall)
        self.round_trips.append(self.last_round_trip)
        return {"action": torch.from_numpy(action.astype(np.float32, copy=False))}

    def _fail(self, why: str) -> PolicyServerError:
        """The error for `why`; the connection is given up (a late chunk must not answer a later request)."""
        self._broken = why
        self.close()
        return PolicyServerError(f"policy server {self.url}: {why}")

    # ---- lifetime --------------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self._ws.close()
        except Exception:  # noqa: BLE001 - closing a connection that is gone already
            pass

    def __enter__(self) -> "RemotePolicy":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
