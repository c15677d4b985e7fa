"""Calibration and measurement over XCP on CAN, against the controller
node's slave (the emulated controller of `hil controller`, the C node, the
Cortex-M4 image, or a board that links fa_xcp.c): docs/how-to/xcp.md.

  hil xcp info [--json]                          # resources, segment, pages, CRC
  hil xcp record --signals code1,code2,state8 --duration 2 --out rec.mf4
  hil xcp a2l gains.bin --out flexarm.a2l        # for INCA, CANape, ControlDesk
  hil xcp keygen --out board.key                 # a secret for seed and key (hil run --xcp-key)

Write a gain table into a running controller with `hil gains flash TABLE`.
The bus options are the rig's (--interface, --channel, ...); --xcp-ids
names the slave's CAN IDs (default 0x7F0 master to slave, 0x7F1 back).
A slave started with a key (hil run --xcp-key FILE) locks calibration and
DAQ until the master unlocks them: give the same file as --key-file FILE.
Exit codes: 0 ok, 1 the slave refused (a locked resource, a wrong key) or
did not answer, 2 bad input (a key file missing or not a key among it).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

HELP = "XCP on CAN: the slave's resources, DAQ recording, the A2L file"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ()


def add_xcp_options(p: argparse.ArgumentParser) -> None:
    from hil.commands import _bus_options

    _bus_options.add(p)
    g = p.add_argument_group("XCP")
    g.add_argument("--xcp-ids", type=_ids, default="0x7F0,0x7F1", metavar="CMD,RES",
                   help="the slave's CAN IDs: master to slave, slave to master")
    g.add_argument("--timeout", type=_timeout, default=0.5, metavar="S",
                   help="seconds to wait for each answer")
    g.add_argument("--wait", type=_wait, default=0.0, metavar="S",
                   help="keep trying to connect for up to S seconds while no slave answers (a rig that is still "
                        "starting); with hil gains flash, also wait that long for the loop's first tick to switch "
                        "at; 0: one attempt")
    g.add_argument("--key-file", metavar="FILE",
                   help="unlock the slave's locked resources (seed and key) with this key file, the one the slave "
                        "was started with (hil xcp keygen, hil run --xcp-key); default: unlock nothing")


def _ids(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x, 0) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two CAN IDs such as 0x7F0,0x7F1, got {text!r}") from None
    if not (0 <= a <= 0x7FF and 0 <= b <= 0x7FF) or a == b:
        raise argparse.ArgumentTypeError(f"two different 11-bit IDs (0..0x7FF), got {text!r}")
    return a, b


def _timeout(text: str) -> float:
    from hil.commands import _values

    return _values.number(0.01, 60.0, "s")(text)


def _wait(text: str) -> float:
    from hil.commands import _values

    return _values.number(0.0, 600.0, "s")(text)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hil.commands import _values
    from hil.settings.defaults import DEFAULTS

    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    i = sub.add_parser("info", help="connect and print the slave's resources, pages and the running page's CRC")
    add_xcp_options(i)
    i.add_argument("--json", action="store_true", help="print JSON")
    r = sub.add_parser("record", help="DAQ of firmware variables at the tick event into MF4 and CSV")
    add_xcp_options(r)
    r.add_argument("--signals", default="code1,code2,mode,state0,state2,state8,state9",
                   help="comma-separated variables of the measurement block (`hil xcp record --list`); "
                        "fw_tick is always recorded")
    r.add_argument("--duration", type=_values.number(0.01, 3600.0, "s"), default=2.0, metavar="S")
    r.add_argument("--prescaler", type=_values.number(1, 255, whole=True), default=1, metavar="N",
                   help="every Nth tick")
    r.add_argument("--period", type=_values.number(1e-6, 1.0, "s"), default=0.001, metavar="S",
                   help="the tick period in s, for the time axis of a slave that does not timestamp its DAQ "
                        "(this one does: its time is the slave's own)")
    r.add_argument("--out", metavar="FILE.mf4", help="the recording (and FILE.csv beside it)")
    r.add_argument("--list", action="store_true", help="list the variables and exit")
    k = sub.add_parser("keygen", help="write a new secret for the slave's seed and key into a key file")
    k.add_argument("--out", required=True, metavar="FILE",
                   help="the key file (JSON, readable by its owner alone); an existing file is kept unless --force")
    k.add_argument("--force", action="store_true", help="replace an existing key file")
    a = sub.add_parser("a2l", help="write the A2L of the calibration segment and the measurements")
    a.add_argument("table", help="the gain table the controller runs (.bin, .json or .h)")
    a.add_argument("--out", required=True, metavar="FILE.a2l")
    a.add_argument("--xcp-ids", type=_ids, default="0x7F0,0x7F1", metavar="CMD,RES")
    a.add_argument("--bitrate", type=_values.number(10_000, 1_000_000, "bit/s", whole=True), default=1_000_000)
    a.add_argument("--full-scale-log2", type=_values.number(0, 12, whole=True),
                   default=DEFAULTS["state_full_scale_log2"], metavar="N",
                   help="the firmware's q31 state full scale 2^N (hil controller --full-scale-log2): the scaling of "
                        "the state measurements")
    a.add_argument("--elf", metavar="IMAGE", help="the firmware image whose fa_xcp_layout gives the measurement "
                                                  "addresses (default build/arm/flexarm_fw.elf where it exists)")


def open_session(args):
    """(bus, session context) for the options; errors as InputError / XcpMasterError."""
    from bus.transports import TransportError, open_bus
    from hil.commands import _bus_options
    from hil.calibration.xcp import session

    secret = read_key(args.key_file, "--key-file")
    try:
        bus = open_bus(_bus_options.spec(args))
    except TransportError as e:
        from hil.errors import InputError

        raise InputError(f"--interface {args.interface or 'default'}: {e}") from None
    return bus, session(bus, *args.xcp_ids, timeout_s=args.timeout, wait_s=args.wait, secret=secret)


def read_key(path, option: str) -> bytes | None:
    """The secret of a key file given as ``option`` (None: none given); InputError naming both."""
    from firmware_model.xcp_key import KeyFileError, read_key_file
    from hil.errors import InputError

    if path is None:
        return None
    try:
        return read_key_file(path)
    except KeyFileError as e:
        raise InputError(f"{option}: {e}") from None


def run(args) -> int:
    from firmware_model import xcp as X
    from hil.calibration.xcp import XcpMasterError

    if args.action == "a2l":
        return _a2l(args)
    if args.action == "keygen":
        return _keygen(args)
    if args.action == "record" and args.list:
        for name, code, offset, what in X.MEAS_FIELDS:
            print(f"{name:<13} 0x{X.MEAS_ADDR + offset:08X} {code}  {what}")
        return 0
    signals = _record_plan(args) if args.action == "record" else None  # bad input before the bus
    bus, ctx = open_session(args)
    try:
        with ctx as s:
            if args.action == "info":
                info = s.info()
                if args.json:
                    print(json.dumps(info, indent=2))
                else:
                    seg = info["segment"]
                    print(f"XCP slave at 0x{args.xcp_ids[0]:03X}/0x{args.xcp_ids[1]:03X}: "
                          f"{', '.join(k for k, v in info['resources'].items() if v)}; MAX_CTO 8, MAX_DTO 8")
                    print(f"  calibration segment 0x{seg['address']:08X}, {seg['size']} bytes, {seg['pages']} pages "
                          f"(0 reference, read-only): a {seg['format']} table, shift {seg['shift']}, "
                          f"{seg['period_us']} us")
                    if info["ecu_page_crc32"] is not None:
                        print(f"  the loop runs page {info['ecu_page']} (CRC-32 0x{info['ecu_page_crc32']:08X}); "
                              f"XCP access page {info['xcp_page']}; tick {info['fw_tick']}")
                    else:
                        print(f"  the loop runs page {info['ecu_page']}; tick {info['fw_tick']}")
                    d = info["daq"]
                    if d is not None:
                        print(f"  DAQ: {d['max_daq']} lists, {d['max_odt']} ODTs, {d['max_entries']} entries, "
                              f"{d['events']} event (the control tick); measurement block 0x"
                              f"{info['measurement']['address']:08X}, {info['measurement']['size']} bytes")
                    from hil.calibration.xcp import RESOURCE_NAMES

                    for r in info["locked"]:
                        print(f"  locked: {RESOURCE_NAMES[r]}; unlock it with --key-file FILE")
                return 0
            return _record(args, s, signals)
    except XcpMasterError as e:
        print(f"hil xcp {args.action}: {e}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()


def _keygen(args) -> int:
    from firmware_model import xcp_key as KEY
    from hil.errors import InputError

    out = pathlib.Path(args.out)
    if out.exists() and not args.force:
        raise InputError(f"--out {out}: exists (a board may hold its secret; --force replaces it)")
    if out.parent and not out.parent.is_dir():
        raise InputError(f"--out {out}: no folder {out.parent}")
    try:
        KEY.write_key_file(out, KEY.new_secret())
    except KEY.KeyFileError as e:
        raise InputError(f"--out {e}") from None
    print(f"{out}: a {KEY.ALGORITHM} secret of {KEY.SECRET_BYTES} bytes; start a slave with it "
          f"(hil run --xcp-key {out}) and unlock with hil xcp ... --key-file {out}")
    return 0


def _record_plan(args) -> list[str]:
    """The --signals of `record`, checked (names, the ODTs they need, --out),
    with a word where the DAQ they need is above the XCP budget."""
    from bus import frames as F
    from hil.errors import InputError
    from hil.calibration.xcp import XCP_BUDGET, XcpMasterError, daq_plan

    signals = [x.strip() for x in args.signals.split(",") if x.strip()]
    if args.out and pathlib.Path(args.out).suffix.lower() != ".mf4":
        raise InputError(f"--out {args.out}: an .mf4 file (a .csv is written beside it)")
    try:
        _, odts = daq_plan(signals, stamped=True)  # this slave's DTOs carry its timestamp
    except XcpMasterError as e:
        raise InputError(str(e)) from None
    load = len(odts) * F.worst_case_bits(8) / args.period / args.prescaler
    if load > XCP_BUDGET * args.bitrate:
        need = -(-int(len(odts) * F.worst_case_bits(8) / args.period) // int(XCP_BUDGET * args.bitrate))
        print(f"hil xcp record: {len(odts)} ODTs a sample add {load / 1e3:.0f} kbit/s at worst, above the XCP budget "
              f"of {XCP_BUDGET:.0%} of {args.bitrate / 1e6:g} Mbit/s (docs/reference/xcp.md); --prescaler {need} keeps within it",
              file=sys.stderr)
    return signals


def _record(args, s, signals: list[str]) -> int:
    out = pathlib.Path(args.out) if args.out else None
    names, rows = s.record(signals, args.duration, args.prescaler)
    print(f"recorded {len(rows)} samples of {', '.join(names)} over {args.duration:g} s")
    if out is not None and rows:
        write_recording(out, names, rows, args.period)
        print(f"wrote {out} and {out.with_suffix('.csv')}")
    return 0 if rows else 1


def write_recording(out: pathlib.Path, names: list[str], rows: list[tuple], period_s: float) -> None:
    """MF4 (asammdf) and CSV, written atomically; time = the slave's timestamp where the rows carry it
    (``slave_time_us`` first), else fw_tick x period."""
    import numpy as np
    from asammdf import MDF, Signal

    from bus.files import atomic_write
    from hil.calibration.xcp import TIME

    data = np.array(rows, dtype=np.float64)
    t = data[:, 0] * 1e-6 if names[0] == TIME else data[:, names.index("fw_tick")] * period_s
    mdf = MDF(version="4.10")
    units = {"fw_tick": "tick", TIME: "us"}
    clock = "the slave's timestamps" if names[0] == TIME else "fw_tick x --period"
    mdf.append([Signal(np.array([r[i] for r in rows]), t, name=n, unit=units.get(n, ""))
                for i, n in enumerate(names)], comment=f"hil xcp record: DAQ at the tick event, time from {clock}")
    tmp = out.with_name(f".{out.stem}.tmp.mf4")  # asammdf keeps an .mf4 suffix
    try:
        pathlib.Path(mdf.save(tmp, overwrite=True)).replace(out)
    finally:
        mdf.close()
        tmp.unlink(missing_ok=True)
    lines = ["t_s," + ",".join(names)] + [f"{ts:.6f}," + ",".join(str(v) for v in r) for ts, r in zip(t, rows)]
    with atomic_write(out.with_suffix(".csv")) as f:
        f.write("\n".join(lines) + "\n")


def _a2l(args) -> int:
    from firmware_model import gains as G
    from hil.calibration.a2l import a2l_text
    from hil.errors import InputError

    try:
        table = G.read(pathlib.Path(args.table))
    except G.GainTableError as e:
        raise InputError(str(e)) from None
    from bus.files import atomic_write

    from hil.calibration.a2l import elf_addresses
    from firmware_model.pil import IMAGE

    elf = pathlib.Path(args.elf) if args.elf else (IMAGE if IMAGE.exists() else None)
    addresses, source = None, "firmware_model/xcp.py (no image given or built)"
    if elf is not None:
        try:
            addresses, source = elf_addresses(elf)
        except ValueError as e:
            raise InputError(f"--elf {elf}: {e}") from None
    with atomic_write(pathlib.Path(args.out)) as f:
        f.write(a2l_text(table, args.xcp_ids, args.bitrate, args.full_scale_log2, addresses=addresses,
                         source=source if elf else ""))
    print(f"wrote {args.out}: segment for a {table.fmt} table (CRC-32 0x{table.crc32:08X}), measurements "
          f"(addresses from {source}), the tick event")
    return 0
