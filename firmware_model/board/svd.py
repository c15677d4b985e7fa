"""ST's register map of the STM32F405/407/415/417, read from the SVD file
pyOCD ships (``pyocd/debug/svd/svd_data.zip``: ``STM32F41x.svd``) with
pyOCD's own SVD parser: nothing here types an address or a bit position.

* :func:`device`: the parsed device, once a process;
* :func:`peripheral`: one peripheral's base, registers and fields
  (:class:`Peripheral`), with the SVD's split fields (``PLLN0`` .. ``PLLN8``,
  ``SW0``/``SW1``) also joined into one (``PLLN``, ``SW``);
* :func:`header`: the C header the board layer is compiled with
  (``python -m firmware_model.board.svd OUT``: ``build/board/stm32f4_svd.h``):
  ``CAN1_MCR`` the register, ``CAN1_MCR_INRQ_Pos`` and ``CAN1_MCR_INRQ_Msk``
  its fields, ``CAN1_RX0_IRQn`` the interrupts, ``FA_SVD_N_IRQ`` their count;
  beside it ``stm32f4_svd.json``, the same map as the emulator reads it (the
  board's peripherals, every interrupt, every peripheral's address block),
  so that a process need not import pyOCD and parse 2 MB of XML (1.3 s) to
  start an emulated board: it is taken while pyOCD's SVD archive is the one
  it was read from (its size and time), and the file is parsed otherwise.

The Cortex-M4's own registers (SCB, SysTick, the FPU's CPACR) are not in ST's
file; the NVIC is. The few core registers the board touches are the ARMv7-M
architecture's, named in ``board.c`` with that reference.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import json
import pathlib
import re
import sys

from firmware_model.errors import FirmwareError

SVD_NAME = "STM32F41x.svd"
CACHE = pathlib.Path(__file__).resolve().parents[2] / "build" / "board" / "stm32f4_svd.json"
#: the peripherals the board layer uses (the header has these) and the emulator models
BOARD_PERIPHERALS = ("RCC", "FLASH", "GPIOD", "TIM2", "CAN1", "NVIC")


class SvdError(FirmwareError, RuntimeError):
    """pyOCD or its SVD file is missing, or the file lacks a peripheral the board needs."""

    exit_code = 1
    label = "SVD"


@dataclasses.dataclass(frozen=True)
class Register:
    name: str
    offset: int
    reset: int
    fields: dict  # name -> (bit position, width)

    def mask(self, field: str) -> int:
        pos, width = self.fields[field]
        return ((1 << width) - 1) << pos

    def get(self, value: int, field: str) -> int:
        pos, width = self.fields[field]
        return (value >> pos) & ((1 << width) - 1)


@dataclasses.dataclass(frozen=True)
class Peripheral:
    name: str
    base: int
    size: int
    registers: dict  # name -> Register
    interrupts: dict  # name -> number

    def address(self, register: str) -> int:
        return self.base + self.registers[register].offset

    def __getitem__(self, register: str) -> Register:
        return self.registers[register]

    def by_offset(self) -> dict:
        out = {}
        for r in self.registers.values():
            out.setdefault(r.offset, r)  # aliases (TIM's CCMR1_Output/_Input): the first
        return out


@functools.lru_cache(maxsize=None)
def device(name: str = SVD_NAME):
    try:
        from pyocd.debug.svd.loader import SVDFile
    except ImportError as e:
        raise SvdError(f"pyOCD is not installed ({e}): `make setup` installs it") from None
    svd = SVDFile.from_builtin(name)
    if svd is None:
        raise SvdError(f"{name}: not among pyOCD's SVD files (pyocd/debug/svd/svd_data.zip)")
    svd.load()
    return svd.device


def _joined(fields: dict) -> dict:
    """The split fields joined: NAME0..NAMEn at consecutive bits -> NAME (if NAME is not a field already)."""
    groups: dict = {}
    for fname, (pos, width) in fields.items():
        m = re.fullmatch(r"(.*\D)(\d+)", fname)
        if m and width == 1:
            groups.setdefault(m.group(1), []).append((int(m.group(2)), pos))
    out = dict(fields)
    for base, bits in groups.items():
        bits.sort()
        if base in out or len(bits) < 2 or [b for b, _ in bits] != list(range(len(bits))):
            continue
        positions = [p for _, p in bits]
        if positions == list(range(positions[0], positions[0] + len(bits))):
            out[base] = (positions[0], len(bits))
    return out


def _archive_stamp() -> list | None:
    """(size, modification time) of pyOCD's SVD archive, found without importing pyOCD; None: not installed."""
    spec = importlib.util.find_spec("pyocd")
    if spec is None or spec.origin is None:
        return None
    z = pathlib.Path(spec.origin).parent / "debug" / "svd" / "svd_data.zip"
    try:
        st = z.stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


@functools.lru_cache(maxsize=None)
def _cached(svd_name: str) -> dict | None:
    """The map written beside the header (:data:`CACHE`), if it was read from this SVD in this archive."""
    try:
        c = json.loads(CACHE.read_text())
    except (OSError, ValueError):
        return None
    if c.get("svd") != svd_name or c.get("archive") != _archive_stamp():
        return None
    return c


def _to_json(p: Peripheral) -> dict:
    return {"base": p.base, "size": p.size, "interrupts": p.interrupts,
            "registers": {r.name: [r.offset, r.reset, {f: list(v) for f, v in r.fields.items()}]
                          for r in p.registers.values()}}


def _from_json(name: str, d: dict) -> Peripheral:
    regs = {r: Register(r, offset, reset, {f: tuple(v) for f, v in fields.items()})
            for r, (offset, reset, fields) in d["registers"].items()}
    return Peripheral(name, d["base"], d["size"], regs, dict(d["interrupts"]))


def _block_size(p) -> int:
    """A parsed peripheral's address block (0x400 where the SVD gives none)."""
    return p.address_block.size if p.address_block is not None else 0x400


def _parsed_blocks(svd_name: str) -> list:
    """[name, base, size] of every peripheral, parsed from the SVD by pyOCD."""
    return [[p.name, p.base_address, _block_size(p)] for p in device(svd_name).peripherals]


def cache_text(names=BOARD_PERIPHERALS, svd_name: str = SVD_NAME) -> str:
    """The JSON the emulator reads for ``names``, parsed from the SVD by pyOCD."""
    return json.dumps({"svd": svd_name, "archive": _archive_stamp(),
                       "peripherals": {n: _to_json(parsed(n, svd_name)) for n in names},
                       "interrupts": _parsed_interrupts(svd_name), "blocks": _parsed_blocks(svd_name)},
                      indent=1) + "\n"


@functools.lru_cache(maxsize=None)
def peripheral(name: str, svd_name: str = SVD_NAME) -> Peripheral:
    """One peripheral's map: from :data:`CACHE` while it holds it and is fresh, else :func:`parsed`."""
    c = _cached(svd_name)
    if c is not None and name in c["peripherals"]:
        return _from_json(name, c["peripherals"][name])
    return parsed(name, svd_name)


@functools.lru_cache(maxsize=None)
def parsed(name: str, svd_name: str = SVD_NAME) -> Peripheral:
    """One peripheral's map parsed from the SVD by pyOCD."""
    dev = device(svd_name)
    found = {p.name: p for p in dev.peripherals}
    if name not in found:
        raise SvdError(f"{svd_name}: no peripheral {name}")
    p = found[name]
    regs = {}
    for r in p.registers:
        fields = {f.name: (f.bit_offset, f.bit_width) for f in r.fields}
        regs[r.name] = Register(r.name, r.address_offset, r.reset_value or 0, _joined(fields))
    irqs = {i.name: i.value for i in (p.interrupts or [])}
    return Peripheral(p.name, p.base_address, _block_size(p), regs, irqs)


def owner(address: int, svd_name: str = SVD_NAME) -> str | None:
    """The name of the device's peripheral whose address block holds ``address``, None: none. A block of
    more than 1 MiB is not taken at its word (ST's file gives OTG_HS_GLOBAL 0xFFFC0400 bytes): its first
    4 KiB are."""
    c = _cached(svd_name)
    for name, base, size in c["blocks"] if c is not None else _parsed_blocks(svd_name):
        if size > 1 << 20:
            size = 0x1000
        if base <= address < base + size:
            return name
    return None


def interrupts(svd_name: str = SVD_NAME) -> dict:
    """Every interrupt of the device: name -> number."""
    c = _cached(svd_name)
    return dict(c["interrupts"]) if c is not None else _parsed_interrupts(svd_name)


def _parsed_interrupts(svd_name: str) -> dict:
    out = {}
    for p in device(svd_name).peripherals:
        for i in p.interrupts or []:
            out[i.name] = i.value
    return out


def header(names=BOARD_PERIPHERALS, svd_name: str = SVD_NAME) -> str:
    lines = [f"/* generated by firmware_model/board/svd.py from ST's {svd_name} (as pyOCD ships it): do not edit */",
             "#ifndef FA_STM32F4_SVD_H", "#define FA_STM32F4_SVD_H", "#include <stdint.h>", ""]
    for name in names:
        p = parsed(name, svd_name)
        lines.append(f"/* {name} at 0x{p.base:08X} */")
        lines.append(f"#define {name}_BASE 0x{p.base:08X}u")
        for r in sorted(p.registers.values(), key=lambda r: (r.offset, r.name)):
            cname = f"{name}_{r.name}"
            lines.append(f"#define {cname} (*(volatile uint32_t *)0x{p.base + r.offset:08X}u)")
            for fname, (pos, width) in sorted(r.fields.items(), key=lambda kv: kv[1]):
                mask = ((1 << width) - 1) << pos
                lines.append(f"#define {cname}_{fname}_Pos {pos}u")
                lines.append(f"#define {cname}_{fname}_Msk 0x{mask:08X}u")
        lines.append("")
    irqs = _parsed_interrupts(svd_name)
    for iname, number in sorted(irqs.items(), key=lambda kv: kv[1]):
        stem = iname[:-4] if iname.endswith("_IRQ") else iname
        lines.append(f"#define {stem}_IRQn {number}")
    lines += [f"#define FA_SVD_N_IRQ {max(irqs.values()) + 1}", "", "#endif", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m firmware_model.board.svd OUT.h", file=sys.stderr)
        return 2
    try:
        text = header()
    except SvdError as e:
        print(f"firmware_model.board.svd: {e}", file=sys.stderr)
        return 1
    out = pathlib.Path(args[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    for path, body in ((out, text), (out.with_suffix(".json"), cache_text())):
        tmp = path.with_suffix(".tmp")
        tmp.write_text(body)
        tmp.replace(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
