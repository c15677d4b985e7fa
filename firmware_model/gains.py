"""Gain tables as the firmware stores them: the LQR-KI gains
``K = [K_LQR | K_I]`` (2 x 10) in one numeric format, with the sample
period, in three encodings that round-trip (``docs/GAIN_TABLE.md``):

* C header ``.h``: ``static const q31_t FLEXARM_K[2][10]`` (or q15_t /
  float32_t), ``FLEXARM_K_SHIFT``, ``FLEXARM_PERIOD_US``, ``FLEXARM_FORMAT``,
  ``FLEXARM_K_CRC32``;
* JSON ``.json``;
* binary blob ``.bin`` as flashed: little-endian header, values, CRC-32.

Fixed point: a gain g is stored as the integer q = round(g * 2^(F - shift))
with F = 31 (q31) or 15 (q15), saturated to the format's range; it stands for
g = q * 2^(shift - F). ``shift`` is the smallest that fits max |g|.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import struct
import zlib

import numpy as np

from bus import formats as number_formats
from bus.files import atomic_write

MAGIC = b"FXGT"
LAYOUT_VERSION = 1
FORMATS = {name: number_formats.REGISTRY[name].table_code for name in number_formats.TABLE_NAMES}
FORMAT_NAMES = {v: k for k, v in FORMATS.items()}
FRACTION_BITS = {n: f.fraction_bits for n, f in number_formats.REGISTRY.items() if f.fixed_point}
ROWS, COLS = 2, 10
HEADER = struct.Struct("<4sHBBHHhHI")  # magic, version, format, reserved, rows, cols, shift, reserved, period_us
C_TYPE = {"float32": "float32_t", "q31": "q31_t", "q15": "q15_t"}
VALUE_CODE = {"float32": "f", "q31": "i", "q15": "h"}


class GainTableError(ValueError):
    """A gain table that cannot be read or is inconsistent (names the file and field)."""


@dataclasses.dataclass(frozen=True)
class GainTable:
    fmt: str
    shift: int
    period_us: int
    raw: np.ndarray  # (2, 10): int64 for q31/q15, float32 for float32

    @property
    def gains(self) -> np.ndarray:
        """The gains the firmware actually applies, as float64."""
        if self.fmt == "float32":
            return self.raw.astype(np.float64)
        return self.raw.astype(np.float64) * 2.0 ** (self.shift - FRACTION_BITS[self.fmt])

    @property
    def k_lqr(self) -> np.ndarray:
        return self.gains[:, :8]

    @property
    def k_i(self) -> np.ndarray:
        return self.gains[:, 8:]

    @property
    def period_s(self) -> float:
        return self.period_us * 1e-6

    def payload(self) -> bytes:
        """Header and values: what the CRC-32 covers."""
        head = HEADER.pack(MAGIC, LAYOUT_VERSION, FORMATS[self.fmt], 0, ROWS, COLS, self.shift, 0, self.period_us)
        code = VALUE_CODE[self.fmt]
        return head + struct.pack(f"<{ROWS * COLS}{code}", *self.raw.ravel().tolist())

    @property
    def crc32(self) -> int:
        return zlib.crc32(self.payload()) & 0xFFFFFFFF


def quantize(k_aug: np.ndarray, fmt: str, period_s: float = 0.001) -> GainTable:
    """Encode float gains (2 x 10) in ``fmt`` (float32, q31, q15)."""
    k = np.asarray(k_aug, dtype=float)
    if k.shape != (ROWS, COLS):
        raise GainTableError(f"gains must be {ROWS}x{COLS} ([K_LQR | K_I]), got {k.shape}")
    if not np.all(np.isfinite(k)):
        raise GainTableError("gains must be finite")
    if fmt not in FORMATS:
        raise GainTableError(f"format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    period_us = int(round(period_s * 1e6))
    if not 0 < period_us < 2**32:
        raise GainTableError(f"period {period_s} s does not fit in microseconds as uint32")
    if fmt == "float32":
        return GainTable(fmt, 0, period_us, k.astype(np.float32))
    f = FRACTION_BITS[fmt]
    peak = float(np.abs(k).max())
    shift = 0 if peak == 0 else max(0, math.ceil(math.log2(peak)))
    if peak >= 2.0**shift:
        shift += 1
    lo, hi = -(2 ** f), 2 ** f - 1
    q = np.clip(np.round(k * 2.0 ** (f - shift)), lo, hi).astype(np.int64)
    return GainTable(fmt, shift, period_us, q)


def convert(t: GainTable, fmt: str) -> GainTable:
    """The table as a firmware of format ``fmt`` stores it: the same table if
    the format is its own (or float64, which applies the decoded gains),
    else its applied gains quantized again."""
    if fmt in (t.fmt, "float64"):
        return t
    return quantize(t.gains, fmt, t.period_s)


# -- encodings --------------------------------------------------------------------------------------------
def to_json(t: GainTable) -> dict:
    return {"format": "flexarm-gain-table", "layout_version": LAYOUT_VERSION, "numeric_format": t.fmt,
            "rows": ROWS, "cols": COLS, "shift": t.shift, "period_us": t.period_us,
            "values": t.raw.tolist(), "gains": t.gains.tolist(), "crc32": f"0x{t.crc32:08X}"}


def to_binary(t: GainTable) -> bytes:
    p = t.payload()
    return p + struct.pack("<I", zlib.crc32(p) & 0xFFFFFFFF)


def to_c_header(t: GainTable) -> str:
    rows = []
    for r in t.raw:
        if t.fmt == "float32":
            cells = [f"{float(v)!r}f" for v in r]  # a finite float repr has a dot or an exponent
        else:
            cells = [str(int(v)) for v in r]
        rows.append("    {" + ", ".join(cells) + "}")
    body = ",\n".join(rows)
    return f"""/* flexarm gain table, layout {LAYOUT_VERSION}: K = [K_LQR | K_I], u = -K [x - x_d; z].
 * Generated by `hil gains export`. Format {t.fmt}: gain = value * 2^(FLEXARM_K_SHIFT - {FRACTION_BITS.get(t.fmt, 0)})
 * ({'float32: the value itself' if t.fmt == 'float32' else 'fixed point'}). */
#ifndef FLEXARM_GAINS_H
#define FLEXARM_GAINS_H

#include <stdint.h>
#ifndef FLEXARM_HAVE_ARM_MATH
typedef int32_t q31_t;
typedef int16_t q15_t;
typedef float float32_t;
#endif

#define FLEXARM_GAINS_LAYOUT_VERSION {LAYOUT_VERSION}
#define FLEXARM_FORMAT_FLOAT32 0
#define FLEXARM_FORMAT_Q31 1
#define FLEXARM_FORMAT_Q15 2
#define FLEXARM_FORMAT {FORMATS[t.fmt]} /* {t.fmt} */
#define FLEXARM_K_ROWS {ROWS}
#define FLEXARM_K_COLS {COLS}
#define FLEXARM_K_SHIFT {t.shift}
#define FLEXARM_PERIOD_US {t.period_us}u
#define FLEXARM_K_CRC32 0x{t.crc32:08X}u /* CRC-32 of the .bin payload */

static const {C_TYPE[t.fmt]} FLEXARM_K[{ROWS}][{COLS}] = {{
{body}
}};

#endif /* FLEXARM_GAINS_H */
"""


def write(t: GainTable, path: pathlib.Path) -> None:
    """Write in the encoding the suffix names (.h, .json, .bin), atomically."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        with atomic_write(path, "wb") as f:
            f.write(to_binary(t))
    elif suffix == ".json":
        with atomic_write(path) as f:
            json.dump(to_json(t), f, indent=2)
            f.write("\n")
    elif suffix == ".h":
        with atomic_write(path) as f:
            f.write(to_c_header(t))
    else:
        raise GainTableError(f"{path}: unknown suffix {suffix!r}; use .h, .json or .bin")


# -- decoding ---------------------------------------------------------------------------------------------
def read(path: pathlib.Path) -> GainTable:
    """Decode any of the three encodings, checking dimensions, CRC and finiteness."""
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise GainTableError(f"{path}: cannot read ({e.strerror})") from None
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return _from_binary(data, path)
    if suffix == ".json":
        return _from_json(data, path)
    if suffix == ".h":
        return _from_header(data.decode("utf-8", "replace"), path)
    raise GainTableError(f"{path}: unknown suffix {suffix!r}; use .h, .json or .bin")


def _check(t: GainTable, path, crc: int | None) -> GainTable:
    if not np.all(np.isfinite(t.gains)):
        raise GainTableError(f"{path}: field 'values': not all finite")
    if crc is not None and crc != t.crc32:
        raise GainTableError(f"{path}: field 'crc32': stored 0x{crc:08X}, computed 0x{t.crc32:08X}")
    return t


def _from_binary(data: bytes, path) -> GainTable:
    if len(data) < HEADER.size + 4:
        raise GainTableError(f"{path}: {len(data)} bytes, too short for a gain table")
    magic, version, fmt_code, _, rows, cols, shift, _, period_us = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise GainTableError(f"{path}: field 'magic': {magic!r}, expected {MAGIC!r}")
    if version != LAYOUT_VERSION:
        raise GainTableError(f"{path}: field 'layout_version': {version}, this tool reads {LAYOUT_VERSION}")
    if fmt_code not in FORMAT_NAMES:
        raise GainTableError(f"{path}: field 'format': unknown code {fmt_code}")
    if (rows, cols) != (ROWS, COLS):
        raise GainTableError(f"{path}: field 'dims': {rows}x{cols}, expected {ROWS}x{COLS}")
    fmt = FORMAT_NAMES[fmt_code]
    code = VALUE_CODE[fmt]
    n = struct.calcsize(f"<{ROWS * COLS}{code}")
    if len(data) != HEADER.size + n + 4:
        raise GainTableError(f"{path}: {len(data)} bytes, expected {HEADER.size + n + 4} for {fmt}")
    vals = struct.unpack_from(f"<{ROWS * COLS}{code}", data, HEADER.size)
    (crc,) = struct.unpack_from("<I", data, HEADER.size + n)
    dtype = np.float32 if fmt == "float32" else np.int64
    return _check(GainTable(fmt, shift, period_us, np.array(vals, dtype=dtype).reshape(ROWS, COLS)), path, crc)


def _from_json(data: bytes, path) -> GainTable:
    try:
        d = json.loads(data)
    except json.JSONDecodeError as e:
        raise GainTableError(f"{path}: not valid JSON ({e})") from None
    for key in ("numeric_format", "shift", "period_us", "values", "crc32"):
        if key not in d:
            raise GainTableError(f"{path}: field '{key}' missing")
    fmt = d["numeric_format"]
    if fmt not in FORMATS:
        raise GainTableError(f"{path}: field 'numeric_format': {fmt!r}")
    vals = np.asarray(d["values"], dtype=np.float32 if fmt == "float32" else np.int64)
    if vals.shape != (ROWS, COLS):
        raise GainTableError(f"{path}: field 'values': shape {vals.shape}, expected {ROWS}x{COLS}")
    crc = int(str(d["crc32"]), 16)
    return _check(GainTable(fmt, int(d["shift"]), int(d["period_us"]), vals), path, crc)


def _define(text: str, name: str, path) -> str:
    m = re.search(rf"#define\s+{name}\s+(\S+)", text)
    if not m:
        raise GainTableError(f"{path}: field '{name}' missing")
    return m.group(1).rstrip("u")


def _from_header(text: str, path) -> GainTable:
    fmt = FORMAT_NAMES.get(int(_define(text, "FLEXARM_FORMAT", path)))
    if fmt is None:
        raise GainTableError(f"{path}: field 'FLEXARM_FORMAT': unknown code")
    m = re.search(r"FLEXARM_K\[(\d+)\]\[(\d+)\]\s*=\s*\{(.*?)\};", text, re.S)
    if not m:
        raise GainTableError(f"{path}: field 'FLEXARM_K' missing")
    if (int(m.group(1)), int(m.group(2))) != (ROWS, COLS):
        raise GainTableError(f"{path}: field 'FLEXARM_K': {m.group(1)}x{m.group(2)}, expected {ROWS}x{COLS}")
    cells = re.findall(r"[-+0-9.eE]+(?=f?\s*[,}])", m.group(3))
    if len(cells) != ROWS * COLS:
        raise GainTableError(f"{path}: field 'FLEXARM_K': {len(cells)} values, expected {ROWS * COLS}")
    vals = np.array([float(c) for c in cells], dtype=np.float32) if fmt == "float32" else \
        np.array([int(c) for c in cells], dtype=np.int64)
    crc = int(_define(text, "FLEXARM_K_CRC32", path), 16)
    return _check(GainTable(fmt, int(_define(text, "FLEXARM_K_SHIFT", path)),
                            int(_define(text, "FLEXARM_PERIOD_US", path)), vals.reshape(ROWS, COLS)), path, crc)
