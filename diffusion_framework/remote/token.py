"""The policy server's shared secret: a robot says it in its hello, or the server tells it nothing.

Both ends read it from a file, never from the command line (which `ps` and Hydra's saved overrides show):
``policy_token_file`` (default ``~/.config/diffusion_framework/policy_server_token``). The server writes a
fresh random one there, readable by its owner only, when the file does not exist yet; the lab copies that
file to the same path on the robot's machine once. Without the token a client gets a ``refused`` and
nothing else: not the policy's contract, not its checkpoint, not an inference. On an untrusted network,
also carry the connection through an ssh tunnel (or wss://): ws:// sends the token in the clear.
"""
from __future__ import annotations

import os
import secrets

from diffusion_framework.common.atomic import write_atomically

DEFAULT_TOKEN_FILE = "~/.config/diffusion_framework/policy_server_token"
MIN_LENGTH = 16


def _read(path: str) -> str:
    with open(path) as f:
        token = f.read().strip()
    if len(token) < MIN_LENGTH or not token.isprintable() or " " in token:
        raise ValueError(f"policy_token_file={path}: expected one token of at least {MIN_LENGTH} printable characters "
                         "without spaces (delete the file and serve again for a fresh one)")
    return token


def server_token(token_file: str) -> str:
    """The token in `token_file`, written there first (a fresh random one, owner-only) if there is none."""
    path = os.path.expanduser(token_file)
    if not os.path.exists(path):
        write_atomically(path, secrets.token_urlsafe(32) + "\n", private=True)
    return _read(path)


def robot_token(token_file: str) -> str:
    """The token a robot says to the server, from `token_file` (a copy of the server's)."""
    path = os.path.expanduser(token_file)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"policy_token_file={path}: no such file; copy the policy server's token file (the "
                                "path its `deploy.py serve=` log names) to this path on this machine")
    return _read(path)


def same_token(said: object, token: str) -> bool:
    """Whether a hello's `said` token is `token` (compared in constant time)."""
    return isinstance(said, str) and secrets.compare_digest(said.encode(), token.encode())
