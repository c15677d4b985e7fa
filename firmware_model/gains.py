"""Gain tables as the firmware stores them: the LQR-KI gains
``K = [K_LQR | K_I]`` (2 x 10) in one numeric format, with the sample
period, in three encodings that round-trip (``docs/reference/gain-table.md``):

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
from firmware_model.errors import FirmwareError

MAGIC = b"FXGT"
LAYOUT_VERSION = 1
FORMATS = {name: number_formats.REGISTRY[name].table_code for name in number_formats.TABLE_NAMES}
FORMAT_NAMES = {v: k for k, v in FORMATS.items()}
FRACTION_BITS = {n: f.fraction_bits for n, f in number_formats.REGISTRY.items() if f.fixed_point}
ROWS, COLS = 2, 10
HEADER = struct.Struct("<4sHBBHHhHI")  # magic, version, format, reserved, rows, cols, shift, reserved, period_us
C_TYPE = {"float32": "float32_t", "q31": "q31_t", "q15": "q15_t"}
VALUE_CODE = {"float32": "f", "q31": "i", "q15": "h"}


class GainTableError(FirmwareError, ValueError):
    """A gain table that cannot be read or is inconsistent (names the file and field)."""

    exit_code = 2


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
    if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and 1e-6 <= period_s < 1.0):
        raise GainTableError(f"period: must be in [1e-6, 1) s, got {period_s!r}")
    period_us = int(round(period_s * 1e6))
    if fmt == "float32":
        return GainTable(fmt, 0, period_us, k.astype(np.float32))
    f = FRACTION_BITS[fmt]
    peak = float(np.abs(k).max())
    shift = 0 if peak == 0 else max(0, math.ceil(math.log2(peak)))
    if peak >= 2.0**shift:
        shift += 1
    if shift > SHIFT_RANGE[fmt][1]:
        raise GainTableError(f"gains: the largest, {peak:g}, needs a shift of {shift}; {fmt} tables allow at most "
                             f"{SHIFT_RANGE[fmt][1]}")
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


def from_json(d: dict, name: str) -> GainTable:
    """The table of :func:`to_json`'s output (``name`` for messages), its CRC checked."""
    return _from_json(json.dumps(d).encode(), name)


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
MAX_FILE_BYTES = 1 << 20  # a table is a few hundred bytes; anything this big is not one
SHIFT_RANGE = {"q31": (0, 31), "q15": (0, 15), "float32": (0, 0)}
VALUE_RANGE = {"q31": (-(2 ** 31), 2 ** 31 - 1), "q15": (-(2 ** 15), 2 ** 15 - 1)}
PERIOD_US_RANGE = (1, 999_999)  # the firmware's period is in (0, 1) s


def read(path: pathlib.Path) -> GainTable:
    """Decode any of the three encodings, checking dimensions, ranges, CRC and
    finiteness. Only a regular file of at most 1 MiB is read (a FIFO, a
    device or a directory is refused before it is opened)."""
    from bus.files import UnreadableFile, read_input_bytes

    path = pathlib.Path(path)
    try:
        data = read_input_bytes(path, "a gain table (.h, .json or .bin)", MAX_FILE_BYTES)
    except UnreadableFile as e:
        raise GainTableError(str(e)) from None
    if not data:
        raise GainTableError(f"{path}: empty file")
    suffix = path.suffix.lower()
    if suffix not in (".bin", ".json", ".h"):
        raise GainTableError(f"{path}: unknown suffix {suffix!r}; use .h, .json or .bin")
    if suffix == ".bin":
        return _from_binary(data, path)
    if suffix == ".json":
        return _from_json(data, path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise GainTableError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    return _from_header(text, path)


def _check(t: GainTable, path, crc: int | None) -> GainTable:
    """Every field in its range (each error names it), then the CRC."""
    lo, hi = SHIFT_RANGE[t.fmt]
    if not lo <= t.shift <= hi:
        raise GainTableError(f"{path}: field 'shift': {t.shift} is outside [{lo}, {hi}] for {t.fmt}")
    a, b = PERIOD_US_RANGE
    if not a <= t.period_us <= b:
        raise GainTableError(f"{path}: field 'period_us': {t.period_us} is outside [{a}, {b}] us")
    if t.fmt in VALUE_RANGE:
        vlo, vhi = VALUE_RANGE[t.fmt]
        bad = [(i, j) for i in range(ROWS) for j in range(COLS) if not vlo <= int(t.raw[i, j]) <= vhi]
        if bad:
            i, j = bad[0]
            raise GainTableError(f"{path}: field 'values[{i}][{j}]': {int(t.raw[i, j])} is outside the {t.fmt} "
                                 f"range [{vlo}, {vhi}]")
    elif not np.all(np.isfinite(t.raw)):
        i, j = (int(v) for v in np.argwhere(~np.isfinite(t.raw))[0])
        raise GainTableError(f"{path}: field 'values[{i}][{j}]': {t.raw[i, j]} is not finite")
    if crc is not None and crc != t.crc32:
        raise GainTableError(f"{path}: field 'crc32': stored 0x{crc:08X}, computed 0x{t.crc32:08X}")
    return t


def read_binary(data: bytes, name: str) -> GainTable:
    """A table from the bytes of a ``.bin`` (a calibration page, ``name`` in the errors)."""
    return _from_binary(bytes(data), name)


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


def _json_int(d: dict, key: str, path) -> int:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise GainTableError(f"{path}: field '{key}': expected a whole number, got {v!r}")
    return v


def _from_json(data: bytes, path) -> GainTable:
    try:
        d = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise GainTableError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise GainTableError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(d, dict):
        raise GainTableError(f"{path}: the top level must be an object, got {type(d).__name__}")
    for key in ("numeric_format", "shift", "period_us", "values", "crc32"):
        if key not in d:
            raise GainTableError(f"{path}: field '{key}' missing")
    fmt = d["numeric_format"]
    if not isinstance(fmt, str) or fmt not in FORMATS:
        raise GainTableError(f"{path}: field 'numeric_format': expected one of {', '.join(FORMATS)}, got {fmt!r}")
    shift, period_us = _json_int(d, "shift", path), _json_int(d, "period_us", path)
    rows = d["values"]
    if not isinstance(rows, list) or len(rows) != ROWS or any(not isinstance(r, list) or len(r) != COLS
                                                               for r in rows):
        raise GainTableError(f"{path}: field 'values': expected {ROWS} lists of {COLS} numbers")
    for i, r in enumerate(rows):
        for j, v in enumerate(r):
            ok = (isinstance(v, (int, float)) and not isinstance(v, bool)) if fmt == "float32" else \
                (isinstance(v, int) and not isinstance(v, bool))
            if not ok:
                raise GainTableError(f"{path}: field 'values[{i}][{j}]': expected "
                                     f"{'a number' if fmt == 'float32' else 'a whole number'} for {fmt}, got {v!r}")
            if fmt == "float32" and not (math.isfinite(v) and abs(v) <= 3.4e38):
                raise GainTableError(f"{path}: field 'values[{i}][{j}]': {v!r} is not a finite float32")
            if fmt in VALUE_RANGE and not VALUE_RANGE[fmt][0] <= v <= VALUE_RANGE[fmt][1]:
                raise GainTableError(f"{path}: field 'values[{i}][{j}]': {v} is outside the {fmt} range "
                                     f"[{VALUE_RANGE[fmt][0]}, {VALUE_RANGE[fmt][1]}]")
    vals = np.asarray(rows, dtype=np.float32 if fmt == "float32" else np.int64)
    c = d["crc32"]
    try:
        crc = int(str(c), 16) if isinstance(c, str) else None
    except ValueError:
        crc = None
    if crc is None or not 0 <= crc < 2 ** 32:
        raise GainTableError(f"{path}: field 'crc32': expected a hex string like \"0x1A2B3C4D\", got {c!r}")
    return _check(GainTable(fmt, shift, period_us, vals), path, crc)


# -- the C header: a C-aware reader of the subset `hil gains export` writes -------------------------------
_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_TOKEN = re.compile(r"\s*(?:(?P<num>(?:0[xX][0-9a-fA-F]+|(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?))"
                    r"[uUlLfF]*)|(?P<op>[-+()]))")


def _blank_comments(text: str) -> str:
    """Comments replaced by spaces (newlines kept), so positions and lines stay."""
    return _COMMENT.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), text)


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _c_value(expr: str, text: str, pos: int, path, field: str, integer: bool):
    """A C constant: literals with U/L/F suffixes, unary and binary + and -,
    parentheses (e.g. ``(-2147483647 - 1)``, ``64u``, ``0x1A2Bu``, ``-0.5f``)."""
    tokens, i = [], 0
    while i < len(expr):
        if expr[i:].strip() == "":
            break
        m = _TOKEN.match(expr, i)
        if not m:
            raise GainTableError(f"{path}:{_line(text, pos + i)}: field '{field}': cannot read {expr.strip()!r} as "
                                 f"a C constant")
        tokens.append(m.group("num") or m.group("op"))
        i = m.end()

    def literal(tok: str):
        body = tok.rstrip("uUlLfF") if not tok.lower().startswith("0x") else tok.rstrip("uUlL")
        if body.lower().startswith("0x"):
            return int(body, 16)
        if integer:
            if re.fullmatch(r"\d+", body) and not tok.lower().endswith("f"):
                return int(body)
            raise ValueError(tok)
        return float(body)

    def parse(k):  # expr := unary (('+'|'-') unary)*
        v, k = unary(k)
        while k < len(tokens) and tokens[k] in "+-":
            op = tokens[k]
            w, k = unary(k + 1)
            v = v + w if op == "+" else v - w
        return v, k

    def unary(k):
        if k >= len(tokens):
            raise ValueError("end")
        t = tokens[k]
        if t in "+-":
            v, k = unary(k + 1)
            return (-v if t == "-" else v), k
        if t == "(":
            v, k = parse(k + 1)
            if k >= len(tokens) or tokens[k] != ")":
                raise ValueError("(")
            return v, k + 1
        if t == ")":
            raise ValueError(")")
        return literal(t), k + 1

    try:
        v, k = parse(0)
        if k != len(tokens):
            raise ValueError("trailing")
    except (ValueError, IndexError):
        raise GainTableError(f"{path}:{_line(text, pos)}: field '{field}': cannot read {expr.strip()!r} as "
                             f"{'an integer' if integer else 'a number'}") from None
    return v


def _define(text: str, name: str, path, integer: bool = True):
    hits = list(re.finditer(rf"^[ \t]*#[ \t]*define[ \t]+{name}[ \t]+([^\n]*)$", text, re.M))
    if not hits:
        raise GainTableError(f"{path}: field '{name}' missing (no #define {name} outside comments)")
    if len(hits) > 1:
        raise GainTableError(f"{path}:{_line(text, hits[1].start())}: field '{name}': defined twice")
    m = hits[0]
    return _c_value(m.group(1), text, m.start(1), path, name, integer)


def _from_header(original: str, path) -> GainTable:
    """The header as C: comments ignored, U/UL/F suffixes and parentheses
    accepted; what it cannot read it names with its line."""
    text = _blank_comments(original)
    fmt = FORMAT_NAMES.get(_define(text, "FLEXARM_FORMAT", path))
    if fmt is None:
        raise GainTableError(f"{path}: field 'FLEXARM_FORMAT': unknown code (0 float32, 1 q31, 2 q15)")
    m = re.search(r"FLEXARM_K\s*\[\s*(\d+)\s*\]\s*\[\s*(\d+)\s*\]\s*=\s*\{", text)
    if not m:
        raise GainTableError(f"{path}: field 'FLEXARM_K' missing (no FLEXARM_K[2][10] = {{...}} outside comments)")
    if (int(m.group(1)), int(m.group(2))) != (ROWS, COLS):
        raise GainTableError(f"{path}:{_line(text, m.start())}: field 'FLEXARM_K': {m.group(1)}x{m.group(2)}, "
                             f"expected {ROWS}x{COLS}")
    # the initialiser: {{a, b, ...}, {...}} up to its matching brace
    depth, i, rows, row, cell_start = 1, m.end(), [], None, None
    while i < len(text) and depth:
        ch = text[i]
        if ch == "{":
            depth += 1
            if depth == 2:
                row, cell_start = [], i + 1
            elif depth > 2:
                raise GainTableError(f"{path}:{_line(text, i)}: field 'FLEXARM_K': nested too deeply")
        elif ch in ",}" and depth == 2:
            cell = text[cell_start:i]
            if cell.strip():
                row.append((cell, cell_start))
            elif ch == ",":
                raise GainTableError(f"{path}:{_line(text, i)}: field 'FLEXARM_K': an empty value")
            cell_start = i + 1
            if ch == "}":
                depth -= 1
                rows.append(row)
        elif ch == "}":
            depth -= 1
        elif depth == 1 and not ch.isspace() and ch != ",":
            raise GainTableError(f"{path}:{_line(text, i)}: field 'FLEXARM_K': expected {{ for a row, got {ch!r}")
        i += 1
    if depth:
        raise GainTableError(f"{path}: field 'FLEXARM_K': the initialiser is not closed")
    if len(rows) != ROWS or any(len(r) != COLS for r in rows):
        raise GainTableError(f"{path}:{_line(text, m.start())}: field 'FLEXARM_K': "
                             f"{[len(r) for r in rows]} values per row, expected {ROWS} rows of {COLS}")
    integer = fmt != "float32"
    vals = [[_c_value(c, text, p, path, f"FLEXARM_K[{a}][{b}]", integer) for b, (c, p) in enumerate(r)]
            for a, r in enumerate(rows)]
    if integer:
        lo, hi = VALUE_RANGE[fmt]
        for a, r in enumerate(vals):
            for b, v in enumerate(r):
                if not lo <= v <= hi:
                    raise GainTableError(f"{path}:{_line(text, rows[a][b][1])}: field 'FLEXARM_K[{a}][{b}]': {v} is "
                                         f"outside the {fmt} range [{lo}, {hi}]")
        arr = np.array(vals, dtype=np.int64)
    else:
        if not all(math.isfinite(v) and abs(v) <= 3.4e38 for r in vals for v in r):
            raise GainTableError(f"{path}: field 'FLEXARM_K': a value is not a finite float32")
        arr = np.array(vals, dtype=np.float32)
    shift, period_us, crc = (_define(text, n, path) for n in ("FLEXARM_K_SHIFT", "FLEXARM_PERIOD_US", "FLEXARM_K_CRC32"))
    if not 0 <= crc < 2 ** 32:
        raise GainTableError(f"{path}: field 'FLEXARM_K_CRC32': {crc} does not fit 32 bits")
    return _check(GainTable(fmt, shift, period_us, arr), path, crc)
