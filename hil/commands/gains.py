"""Export and inspect firmware gain tables (docs/GAIN_TABLE.md).

  hil gains export --format q31 --out gains.h      # C header
  hil gains export --format q15 --out gains.bin    # binary blob as flashed
  hil gains export --from design.json --out g.json # from `hil design --out`
  hil gains show gains.bin [--json]                # decode any of the three

The suffix of --out picks the encoding (.h, .json, .bin). The gains are the
paper's appendix K_LQR and K_I unless --from names a design file.
"""

from __future__ import annotations

import argparse
import json
import pathlib

HELP = "export gain tables (C header, JSON, binary) and decode them"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy",)


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    e = sub.add_parser("export", help="write a gain table")
    e.add_argument("--format", choices=("q31", "q15", "float32"), default="q31", help="numeric format (default q31)")
    e.add_argument("--out", required=True, metavar="FILE", help="gains.h | gains.json | gains.bin")
    e.add_argument("--from", dest="source", metavar="DESIGN", help="design JSON from `hil design --out`")
    e.add_argument("--period", type=float, default=0.001, metavar="S", help="sample period in s (default 0.001)")
    s = sub.add_parser("show", help="decode a gain table")
    s.add_argument("file")
    s.add_argument("--json", action="store_true", help="print JSON")


def run(args) -> int:
    import numpy as np

    from firmware_model import gains as G
    from hil import design as design_mod
    from hil import paper
    from hil.errors import InputError

    try:
        if args.action == "export":
            k = design_mod.load_gains(args.source) if args.source else np.hstack([paper.K_LQR, paper.K_I])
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
