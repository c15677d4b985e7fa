"""Linearise the arm, design LQR / LQR-KI and report poles and margins.

The model is linearised at x0 = [pi/2, 0, 0, 0, pi/2, 0, 0, 0] (the paper's
worst case). The default design is LQR-KI on the 10-state augmented model
with the Q of MODEL.md (motor-position weights 10), which reproduces the
appendix gains; --printed-q uses the Q printed in the paper (weights 1e3).

Q and R: a file (JSON or TOML with a key "Q" / "R", a matrix or its diagonal)
or a comma-separated diagonal, e.g. --r 0.01,0.05.

examples:
  hil design                      # default design, text report
  hil design --paper-gains --json # the appendix gains on the linear model
  hil design --margins            # Table 1: open-loop margins at five points
  hil design --out gains.json     # write K_LQR and K_I for the firmware tools
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import tomllib

from hil.commands import _values

HELP = "linearise, design LQR/LQR-KI, print gains, poles and margins"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy", "control")  # python-control: the design and its margins


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument("--paper-gains", action="store_true", help="use the appendix K_LQR and K_I instead of designing")
    src.add_argument("--printed-q", action="store_true", help="design with Q exactly as printed (motor weights 1e3)")
    src.add_argument("--q", metavar="Q", help="Q: file or comma-separated diagonal (10 values; 8 with --lqr-only)")
    p.add_argument("--r", metavar="R", help="R: file or comma-separated diagonal (default 0.01,0.05)")
    p.add_argument("--lqr-only", action="store_true", help="design plain LQR on the 8-state model (no integral)")
    p.add_argument("--g", type=_values.number(0.0, 100.0, "m/s^2"), default=9.81, metavar="M_S2",
                   help="gravity for the linearisation, m/s^2 (0: a horizontal arm)")
    p.add_argument("--margins", action="store_true", help="also print Table 1 (open-loop margins, 5 points)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--out", metavar="FILE", help="write the gains as JSON (atomically)")


def read_weight(text: str, key: str, n: int):
    """A weighting matrix (an n x n array) from a file or a comma-separated diagonal."""
    import numpy as np

    from hil.errors import InputError

    path = pathlib.Path(text)
    if path.suffix in (".json", ".toml") or path.exists():
        from bus.files import UnreadableFile, read_input

        try:
            raw = read_input(path, f"a {key} matrix (JSON or TOML)")
        except UnreadableFile as e:
            raise InputError(str(e)) from None
        try:
            data = json.loads(raw) if path.suffix == ".json" else tomllib.loads(raw)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError, RecursionError) as e:
            raise InputError(f"{path}: not valid {path.suffix[1:].upper()} ({e})") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected an object with a field '{key}', got {type(data).__name__}")
        if key not in data:
            raise InputError(f"{path}: no field '{key}'")
        value, where = data[key], f"{path}: field '{key}'"
    else:
        try:
            value = [float(v) for v in text.split(",")]
        except ValueError:
            raise InputError(f"--{key.lower()}: expected a file or comma-separated numbers, got {text!r}") from None
        where = f"--{key.lower()}"
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected numbers (a diagonal or a matrix)") from None
    if m.ndim == 1:
        m = np.diag(m)
    if m.shape != (n, n):
        raise InputError(f"{where}: expected {n} diagonal values or a {n}x{n} matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{where}: values must be finite")
    return m


def run(args) -> int:
    from hil.design import lqr as design
    from hil.design import paper
    from hil.outputs import json_safe, write_json
    from plant_fmu.reference import Params

    params = Params(g=args.g)
    integral = not args.lqr_only
    n = 10 if integral else 8
    r = read_weight(args.r, "R", 2) if args.r else None
    if args.paper_gains:
        d = design.paper_design(params, integral=integral)
    else:
        q = read_weight(args.q, "Q", n) if args.q else None
        if args.printed_q:
            q = paper.Q_PRINTED if integral else paper.Q_PRINTED[:8, :8]
        d = design.design_lqr_ki(q, r, params, integral=integral)
        d.source += " (printed Q)" if args.printed_q else " (Q from input)" if args.q else " (Q of MODEL.md)"
    report = d.to_json()
    report["g_mps2"] = args.g
    if args.margins:
        report["table1"] = [dict(operating_point_rad=list(pt), **design.open_loop_margins(*pt, params))
                            for pt, *_ in paper.TABLE1]
        for row in report["table1"]:
            row["open_loop_poles"] = [[z.real, z.imag] for z in row["open_loop_poles"]]
    if args.out:
        write_json(pathlib.Path(args.out), json_safe({"format": "flexarm-gains", "version": 1, "source": d.source,
                                                      "g_mps2": args.g, "K_lqr": report["K_lqr"],
                                                      "K_i": report["K_i"]}))
    if args.json:
        print(json.dumps(json_safe(report), indent=2))
        return 0
    print(text_report(d, report))
    if args.out:
        print(f"\ngains written to {args.out}")
    return 0


def _matrix(m) -> str:
    return "\n".join("  [" + " ".join(f"{v:>11.5g}" for v in row) + "]" for row in m)


def text_report(d, report: dict) -> str:
    from hil.design import paper

    lines = [f"Design: {d.source}, linearised at [pi/2, 0] with g = {report['g_mps2']} m/s^2", "", "K_LQR (2x8):",
             _matrix(d.k_lqr)]
    if d.k_i is not None:
        lines += ["K_I (2x2):", _matrix(d.k_i)]
    lines += ["", f"{'#':>2} {'closed-loop pole':>28} {'damping':>8} {'wn [rad/s]':>11}"
              + ("   Table 5" if d.k_i is not None else "")]
    ref = sorted(paper.TABLE5_POLES, key=lambda z: (-z.real, z.imag))
    for i, ((re, im), zeta, wn) in enumerate(zip(report["poles"], report["damping"],
                                                 report["natural_frequency_rad_s"])):
        pole = f"{re:.6g}" + (f" {'+' if im >= 0 else '-'} {abs(im):.5g}i" if abs(im) > 1e-12 else "")
        tail = ""
        if d.k_i is not None:
            z = ref[i]
            tail = f"   {z.real:.6g}" + (f" {'+' if z.imag >= 0 else '-'} {abs(z.imag):.5g}i" if z.imag else "")
        lines.append(f"{i + 1:>2} {pole:>28} {zeta:>8.4f} {wn:>11.5g}{tail}")
    lines += ["", "Loop margins at the plant input (continuous; one channel broken, the other closed):"]
    for ch, m in report["margins"].items():
        lines.append(f"  {ch}: gain margin {m['gain_margin_db']:.2f} dB, phase margin {m['phase_margin_deg']:.2f} deg"
                     f" at {m['gain_crossover_rad_s'] or float('nan'):.4g} rad/s")
    if "table1" in report:
        lines += ["", "Table 1: open-loop margins, SISO i_j -> theta_j, unity feedback (docs/explanation/reproduction.md)",
                  f"{'point':<18} {'link 1 GM/PM here':>22} {'paper':>18} | {'link 2 GM/PM here':>22} {'paper':>18}"]
        for row, (pt, p1, p2, verdict) in zip(report["table1"], paper.TABLE1):
            def gp(m):
                return f"{m['gain_margin_db']:.2f} dB/{_deg(m['phase_margin_deg'])}"

            def gpp(p):
                return f"{p[0]:.2f} dB/{_deg(p[1])}"
            name = f"[{pt[0] / math.pi:.2g}pi; {pt[1] / math.pi:.2g}pi]"
            lines.append(f"{name:<18} {gp(row['link1']):>22} {gpp(p1):>18} | {gp(row['link2']):>22} {gpp(p2):>18}")
    return "\n".join(lines)


def _deg(v) -> str:
    return "inf" if v == math.inf or v == "inf" else f"{v:.2f} deg"
