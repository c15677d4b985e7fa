"""The XCP slave's seed and key (``docs/reference/xcp.md#resource-protection``), as
``firmware_model/c/fa_xcp_key.c`` computes them on the host and the Cortex-M4.

The key algorithm is SipHash-2-4 (Aumasson and Bernstein, 2012), a keyed
pseudo-random function of 128-bit key and 64-bit output made for short
messages: on a Cortex-M4 it is 8 SipRounds of 64-bit adds, rotations and
XORs for the 13 bytes of a key, about a thousand cycles, where an HMAC over
SHA-256 costs four compressions of about 3,000 cycles each and more code.
Both the seed and the key are SipHash-2-4 under the board's 16-byte secret:

* **seed** (12 bytes, two CAN frames of GET_SEED): ``H(0xA5 || nonce || n || 0)``,
  then the first 4 bytes of ``H(0xA5 || nonce || n || 1)``; ``nonce`` 8 bytes the
  slave draws at power-on, ``n`` the 32-bit count of seeds it has given since,
  little-endian. A seed never repeats while n does not wrap, and whoever
  lacks the secret cannot tell the next one from the last.
* **key** (8 bytes, two frames of UNLOCK): ``H(resource || seed)``, the resource
  the seed was asked for (0x01 CAL/PAG, 0x04 DAQ) first.

The first byte keeps the two apart: a seed message starts with 0xA5, a key
message with a resource bit. A board with an algorithm of its own replaces
``fa_xcp_compute_key`` (a weak symbol) and gives the master the same
function (``hil xcp ... --key-file`` takes this one; pyxcp's
``seed_n_key_function`` any other).

The key file (``hil xcp keygen``) is JSON::

    {"flexarm_xcp_key": 1, "algorithm": "siphash-2-4", "secret": "<32 hex digits>"}
"""

from __future__ import annotations

import json
import os
import pathlib
import struct

from firmware_model.errors import FirmwareError

SECRET_BYTES = 16
NONCE_BYTES = 8
SEED_BYTES = 12
KEY_BYTES = 8
SEED_TAG = 0xA5
FILE_VERSION = 1
ALGORITHM = "siphash-2-4"
CAL_PAG, DAQ, STIM, PGM = 0x01, 0x04, 0x08, 0x10  # the standard's resource bits
_MASK = (1 << 64) - 1


class KeyFileError(FirmwareError, ValueError):
    """A key file that is missing, unreadable or not a key: names the file."""

    exit_code = 2
    label = "key file"


def _rotl(x: int, b: int) -> int:
    return ((x << b) | (x >> (64 - b))) & _MASK


def siphash24(key: bytes, message: bytes) -> bytes:
    """SipHash-2-4 of a message under a 16-byte key: the 8 bytes of its output, little-endian (the
    reference's byte order, vectors.h)."""
    if len(key) != SECRET_BYTES:
        raise ValueError(f"a SipHash key is {SECRET_BYTES} bytes, not {len(key)}")
    k0, k1 = struct.unpack("<QQ", key)
    v = [k0 ^ 0x736F6D6570736575, k1 ^ 0x646F72616E646F6D, k0 ^ 0x6C7967656E657261, k1 ^ 0x7465646279746573]

    def rounds(n):
        v0, v1, v2, v3 = v
        for _ in range(n):
            v0 = (v0 + v1) & _MASK
            v1 = _rotl(v1, 13) ^ v0
            v0 = _rotl(v0, 32)
            v2 = (v2 + v3) & _MASK
            v3 = _rotl(v3, 16) ^ v2
            v0 = (v0 + v3) & _MASK
            v3 = _rotl(v3, 21) ^ v0
            v2 = (v2 + v1) & _MASK
            v1 = _rotl(v1, 17) ^ v2
            v2 = _rotl(v2, 32)
        v[:] = [v0, v1, v2, v3]

    n = len(message)
    tail = message[n - n % 8:] + bytes(7 - n % 8) + bytes([n & 0xFF])
    for at in range(0, n - n % 8, 8):
        (m,) = struct.unpack_from("<Q", message, at)
        v[3] ^= m
        rounds(2)
        v[0] ^= m
    (m,) = struct.unpack("<Q", tail)
    v[3] ^= m
    rounds(2)
    v[0] ^= m
    v[2] ^= 0xFF
    rounds(4)
    return struct.pack("<Q", v[0] ^ v[1] ^ v[2] ^ v[3])


def seed(secret: bytes, nonce: bytes, n: int) -> bytes:
    """The n-th seed of a slave that drew ``nonce`` at power-on."""
    head = bytes([SEED_TAG]) + nonce + struct.pack("<I", n & 0xFFFFFFFF)
    return (siphash24(secret, head + b"\x00") + siphash24(secret, head + b"\x01"))[:SEED_BYTES]


def key(secret: bytes, resource: int, seed_bytes: bytes) -> bytes:
    """The key that unlocks ``resource`` for a seed."""
    return siphash24(secret, bytes([resource]) + bytes(seed_bytes))


def new_secret() -> bytes:
    return os.urandom(SECRET_BYTES)


def write_key_file(path: pathlib.Path, secret: bytes) -> None:
    """The secret into a key file readable by its owner alone, written whole or not at all."""
    path = pathlib.Path(path)
    text = json.dumps({"flexarm_xcp_key": FILE_VERSION, "algorithm": ALGORITHM, "secret": secret.hex()}) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise KeyFileError(f"{path}: cannot write ({e.strerror})") from None


def read_key_file(path) -> bytes:
    """The secret of a key file; :class:`KeyFileError` naming the file and what is wrong."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: no such file (make one with hil xcp keygen --out {path})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise KeyFileError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        doc = json.loads(text)
    except ValueError:
        raise KeyFileError(f"{path}: not an XCP key file (not JSON; hil xcp keygen writes one)") from None
    if not isinstance(doc, dict) or doc.get("flexarm_xcp_key") != FILE_VERSION:
        raise KeyFileError(f"{path}: not an XCP key file (no \"flexarm_xcp_key\": {FILE_VERSION})")
    if doc.get("algorithm") != ALGORITHM:
        raise KeyFileError(f"{path}: algorithm {doc.get('algorithm')!r}, this slave computes {ALGORITHM!r}")
    s = doc.get("secret")
    try:
        secret = bytes.fromhex(s) if isinstance(s, str) else b""
    except ValueError:
        secret = b""
    if len(secret) != SECRET_BYTES:
        raise KeyFileError(f"{path}: \"secret\" must be {2 * SECRET_BYTES} hex digits")
    return secret
