"""Export and inspect firmware gain tables (docs/reference/gain-table.md).

  hil gains export --format q31 --out gains.h      # C header
  hil gains export --format q15 --out gains.bin    # binary blob as flashed
  hil gains export --from design.json --out g.json # from `hil design --out`
  hil gains show gains.bin [--json]                # decode any of the three
  hil gains flash gains.bin --interface ... --channel ...   # into a running controller over XCP

`flash` runs `hil validate-gains` on the table first and refuses a FAIL
(exit 1; --force writes it all the same and says so); then it downloads the
table to the controller's spare calibration page, proves it (BUILD_CHECKSUM
against the table's CRC-32, then the page read back), switches the loop to
it at a tick boundary (bumpless) and prints the tick of the switch
(docs/how-to/xcp.md).

The suffix of --out picks the encoding (.h, .json, .bin). The gains are the
paper's appendix K_LQR and K_I unless --from names a design file.
"""

from __future__ import annotations

import argparse
import json
import pathlib

HELP = "export gain tables (C header, JSON, binary), decode them, flash one into a running controller over XCP"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy",)


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    e = sub.add_parser("export", help="write a gain table")
    e.add_argument("--format", choices=("q31", "q15", "float32"), default="q31", help="numeric format")
    e.add_argument("--out", required=True, metavar="FILE", help="gains.h | gains.json | gains.bin")
    e.add_argument("--from", dest="source", metavar="DESIGN", help="design JSON from `hil design --out`")
    e.add_argument("--period", type=float, default=0.001, metavar="S", help="sample period in s")
    s = sub.add_parser("show", help="decode a gain table")
    s.add_argument("file")
    s.add_argument("--json", action="store_true", help="print JSON")
    f = sub.add_parser("flash", help="validate a table, then write it into a running controller over XCP")
    f.add_argument("file", help="the gain table (.bin, .json or .h)")
    f.add_argument("--force", action="store_true", help="flash a table that failed validate-gains (said in the output)")
    f.add_argument("--no-validate", action="store_true",
                   help="skip validate-gains (a table checked before; said in the output)")
    f.add_argument("--design", metavar="FILE",
                   help="the float design the table was exported from (`hil design --out`), which validate-gains "
                        "holds it against (default: the paper's appendix gains)")
    f.add_argument("--json", action="store_true", help="print JSON")
    from hil.commands.xcp import add_xcp_options

    add_xcp_options(f)


def run(args) -> int:
    import numpy as np

    from firmware_model import gains as G
    from hil.design import lqr as design_mod
    from hil.design import paper
    from hil.errors import InputError

    if args.action == "flash":
        return _flash(args)
    try:
        if args.action == "export":
            k = design_mod.load_gains(args.source) if args.source else paper.K_AUG
            t = G.quantize(k, args.format, args.period)
            G.write(t, pathlib.Path(args.out))
            err = np.abs(t.gains - k).max()
            print(f"wrote {args.out}: {t.fmt}, shift {t.shift}, period {t.period_us} us, CRC-32 0x{t.crc32:08X}, "
                  f"max quantisation error {err:.3g}")
            return 0
        t = G.read(pathlib.Path(args.file))
    except G.GainTableError as e:
        raise InputError(str(e)) from None
    if args.json:
        print(json.dumps(G.to_json(t), indent=2))
        return 0
    print(f"{args.file}: {t.fmt}, shift {t.shift}, period {t.period_us} us, CRC-32 0x{t.crc32:08X} (ok)")
    names = ["th1", "w1", "th2", "w2", "th3", "w3", "th4", "w4", "z1", "z2"]
    print("      " + " ".join(f"{n:>11}" for n in names))
    for i, row in enumerate(t.gains):
        print(f"u{i + 1}   " + " ".join(f"{v:>11.6g}" for v in row))
    return 0


def _flash(args) -> int:
    import sys

    from firmware_model import gains as G
    from hil.commands.xcp import open_session
    from hil.errors import InputError
    from hil.calibration.xcp import SWITCH_WAIT_S, XcpMasterError

    path = pathlib.Path(args.file)
    try:
        table = G.read(path)
    except G.GainTableError as e:
        raise InputError(str(e)) from None
    report = {"file": str(path), "format": table.fmt, "crc32": f"0x{table.crc32:08X}"}
    say = (lambda *a: None) if args.json else print
    if args.no_validate:
        report["validation"] = "skipped (--no-validate)"
        say(f"{path}: validate-gains skipped (--no-validate)")
    else:
        from hil.analysis.validate import validate

        design_k = None
        if args.design:
            from hil.design import lqr as design_mod

            design_k = design_mod.load_gains(args.design)
        rep = validate(path, design_k=design_k, design_source=args.design)
        report["validation"] = rep.verdict
        if not rep.passed:
            failed = ", ".join(f"{c.number} ({c.name})" for c in rep.failed) or "unreadable"
            if not args.force:
                print(f"hil gains flash: {path} FAILS validate-gains (check {failed}): not flashed; --force writes it "
                      f"all the same", file=sys.stderr)
                if args.json:
                    print(json.dumps(report | {"flashed": False}, indent=2))
                return 1
            report["forced"] = True
            say(f"{path} FAILS validate-gains (check {failed}); flashing it because of --force")
        else:
            say(f"{path}: validate-gains PASS")
    import importlib
    import time

    importlib.import_module("pyxcp.master")  # imported here: the import is not the session's time

    bus, ctx = open_session(args)
    try:
        t0 = time.perf_counter()
        with ctx as s:  # CONNECT, the unlock where the slave is locked, the flash and its switch
            r = s.flash(table, wait_s=max(SWITCH_WAIT_S, args.wait))
            r["session_s"] = round(time.perf_counter() - t0, 4)
    except XcpMasterError as e:
        print(f"hil gains flash: {e}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    report |= {"flashed": True, **r}
    if args.json:
        print(json.dumps(report, indent=2))
    elif r["switched"]:
        print(f"flashed page {r['page']} ({r['bytes']} bytes, BUILD_CHECKSUM 0x{r['crc32']:08X} = the table's CRC, "
              f"read back equal); the loop runs it from tick {r['switch_tick']} (page {r['previous_page']} before)")
    else:
        print(f"flashed page {r['page']} and asked the loop to switch; it has not ticked since (no plant running?): "
              f"it switches at its next tick")
    return 0 if r["switched"] else 1
