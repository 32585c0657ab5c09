"""The policy server's wire format, protocol version 1: JSON headers and raw array bytes, never pickle.

Every message is one binary WebSocket message laid out as

    MAGIC      4 bytes, b"DFPS"
    length     4 bytes, unsigned little-endian: the header's size H (at most MAX_HEADER_BYTES)
    header     H bytes, a UTF-8 JSON object (numbers finite: NaN and Infinity are refused)
    payload    the arrays' bytes, back to back, in the order the header lists them

The header has ``"type"`` (one of MESSAGE_TYPES) and ``"arrays"``, a list of ``{"name", "dtype",
"shape"}``: each array is C-contiguous, ``prod(shape) * itemsize`` bytes, of a dtype in DTYPES (numpy's
little-endian codes; nothing else, object arrays least of all), and the payload is exactly their sum.
Decoding builds numpy arrays over those bytes (`np.frombuffer`) and evaluates nothing: a message that
breaks a rule is a `WireError` naming what. The rest of each header is plain values per type:

- ``hello`` (robot -> server, first): ``protocol`` (PROTOCOL_VERSION), ``token`` (the server's shared
  secret, remote/token.py), ``client`` (host, pid).
- ``welcome`` (server -> robot): ``protocol``, ``contract`` (remote/policy_fit.py: what the policy reads and
  answers), ``policy`` (the checkpoint, its sha256, the sampler, device and precision), ``server`` (host, pid).
- ``refused`` (server -> robot, then the server closes): ``protocol``, ``reason`` (another version, no or a
  wrong token, busy).
- ``infer`` (robot -> server): ``id`` (0, 1, ...), ``obs_time`` (the robot's clock, for the server's log
  only), ``rng`` (null, or ``{"seed", "draw"}``: draw k of the generator seeded with seed, see server.py);
  arrays: one per observation key of the contract, (1, n_obs_steps, ...), rgb uint8 (1, To, 3, H, W) or
  float32, low_dim float32.
- ``chunk`` (server -> robot): ``id``, ``received`` and ``sent`` (the server's wall clock, unix seconds, when
  the observation was in and the chunk went out), ``compute_s``; arrays: ``action`` float32
  (1, n_action_steps, 7), the pose and PWM of data/contract.py.
- ``error`` (server -> robot): ``id``, ``reason``: the inference was refused (the robot stops).

Time: the robot stamps each chunk's actions from its own observation time (rollout.action_timestamps),
so the two clocks never need to agree; ``received``/``sent`` only measure the round trip and estimate the
clocks' offset, as NTP does (client.py). A new version of this layout or of a message's meaning bumps
PROTOCOL_VERSION; each side refuses a peer of another version in the handshake.
"""
from __future__ import annotations

import json
import math
import struct
from typing import Any, Mapping

import numpy as np

PROTOCOL_VERSION = 1
MAGIC = b"DFPS"
MAX_HEADER_BYTES = 1 << 20
MAX_ARRAYS = 64
MAX_NDIM = 8
DTYPES = ("|u1", "<f4", "<f8", "<i8")  # uint8 images, float32/float64 values, int64 counters
MESSAGE_TYPES = ("hello", "welcome", "refused", "infer", "chunk", "error")
_LENGTH = struct.Struct("<I")


class WireError(ValueError):
    """A message that is not protocol-1 wire format (or does not carry what its type needs)."""


def _refuse_constant(name: str) -> float:
    raise WireError(f"header: {name} is not a number the wire format carries (finite numbers only)")


def encode(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None = None) -> bytes:
    """One message: `header` (its "type" one of MESSAGE_TYPES) and `arrays` (name -> numpy array)."""
    if header.get("type") not in MESSAGE_TYPES:
        raise WireError(f"header type={header.get('type')!r}: expected one of {MESSAGE_TYPES}")
    if "arrays" in header:
        raise WireError("header: 'arrays' is written by encode from the arrays passed")
    specs, blobs = [], []
    for name, value in (arrays or {}).items():
        a = np.ascontiguousarray(value)
        dtype = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        if dtype.str not in DTYPES:
            raise WireError(f"array {name!r}: dtype {a.dtype} is not one the wire carries ({', '.join(DTYPES)})")
        a = a.astype(dtype, copy=False)
        specs.append({"name": str(name), "dtype": dtype.str, "shape": [int(s) for s in a.shape]})
        blobs.append(a.tobytes())
    try:
        text = json.dumps({**header, "arrays": specs}, allow_nan=False).encode()
    except ValueError as err:
        raise WireError(f"header {header.get('type')!r}: {err} (finite numbers only)") from err
    if len(text) > MAX_HEADER_BYTES:
        raise WireError(f"header of {len(text)} bytes: at most {MAX_HEADER_BYTES}")
    return b"".join([MAGIC, _LENGTH.pack(len(text)), text, *blobs])


def _array_specs(header: dict) -> list[tuple[str, np.dtype, tuple[int, ...]]]:
    specs = header.get("arrays")
    if not isinstance(specs, list) or len(specs) > MAX_ARRAYS:
        raise WireError(f"header 'arrays': expected a list of at most {MAX_ARRAYS}, got {type(specs).__name__}")
    out, names = [], set()
    for i, spec in enumerate(specs):
        if not isinstance(spec, dict) or set(spec) != {"name", "dtype", "shape"}:
            raise WireError(f"header arrays[{i}]: expected {{name, dtype, shape}}, got {spec!r:.200}")
        name, dtype, shape = spec["name"], spec["dtype"], spec["shape"]
        if not isinstance(name, str) or not name or len(name) > 64 or name in names:
            raise WireError(f"header arrays[{i}].name={name!r:.80}: expected a new name of 1..64 characters")
        if dtype not in DTYPES:
            raise WireError(f"array {name!r}: dtype {dtype!r:.40} is not one the wire carries ({', '.join(DTYPES)})")
        if (not isinstance(shape, list) or len(shape) > MAX_NDIM
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
            raise WireError(f"array {name!r}: shape {shape!r:.80} is not a list of at most {MAX_NDIM} sizes >= 0")
        names.add(name)
        out.append((name, np.dtype(dtype), tuple(shape)))
    return out


def decode(message: bytes | bytearray | memoryview) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of one message; the arrays are writable numpy arrays over a copy of its bytes."""
    if isinstance(message, str):
        raise WireError("a text message: the wire format is binary (remote/wire.py)")
    buf = bytearray(message)
    if len(buf) < 8 or bytes(buf[:4]) != MAGIC:
        raise WireError(f"not a policy-server message: it starts {bytes(buf[:8])!r}, expected {MAGIC!r} "
                        "(is the other end a policy server of diffusion_framework?)")
    (size,) = _LENGTH.unpack_from(buf, 4)
    if size > MAX_HEADER_BYTES or 8 + size > len(buf):
        raise WireError(f"header length {size}: the message has {len(buf) - 8} bytes after the length "
                        f"(at most {MAX_HEADER_BYTES} of header)")
    try:
        header = json.loads(bytes(buf[8:8 + size]).decode(), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise WireError(f"header: not UTF-8 JSON ({err})") from err
    if not isinstance(header, dict) or header.get("type") not in MESSAGE_TYPES:
        kind = header.get("type") if isinstance(header, dict) else type(header).__name__
        raise WireError(f"header type={kind!r:.40}: expected one of {MESSAGE_TYPES}")
    arrays, offset = {}, 8 + size
    for name, dtype, shape in _array_specs(header):
        count = math.prod(shape)
        end = offset + count * dtype.itemsize
        if end > len(buf):
            raise WireError(f"array {name!r} {dtype.str} {list(shape)}: needs bytes {offset}..{end}, the message "
                            f"has {len(buf)}")
        arrays[name] = np.frombuffer(buf, dtype, count, offset).reshape(shape)
        offset = end
    if offset != len(buf):
        raise WireError(f"{len(buf) - offset} bytes after the last array (the header lists {len(arrays)})")
    del header["arrays"]
    return header, arrays


def expect(header: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """header[key], refused (naming it) unless it is of `kind` (a bool is no number here)."""
    value = header.get(key)
    number = kind in (int, float) or (isinstance(kind, tuple) and set(kind) <= {int, float})
    if not isinstance(value, kind) or (number and isinstance(value, bool)):
        raise WireError(f"{where}: {key}={value!r:.80} (expected {getattr(kind, '__name__', kind)})")
    return value
