"""Validate a firmware gain table before flashing it.

FILE is a gain table in any of its three encodings (.h, .json, .bin; see
`hil gains`). The table runs in the firmware emulator exactly as the MCU
would run it, and five checks report PASS or FAIL with the reason:

  1 table         parses; dimensions, CRC-32, finite values, period
  2 quantization  each gain within one LSB of the float design
  3 headroom      fixed-point accumulator and states over the operating
                  envelope and in the runs of check 5: no silent overflow
  4 stability     spectral radius of the sampled loop (ZOH at the period,
                  latency as delay states, integrator, velocity estimator),
                  and the latency at which it would go unstable
  5 scenarios     fixed-point and vibration scenarios in lock-step against
                  the float design: RMSE of the difference <= --rmse-tol of
                  the reference's own tracking RMSE

The float design is the paper's appendix K_LQR, K_I unless --design names a
design file (`hil design --out`). Defaults: the table's format and period
(1 ms as exported), 1 tick of latency, 14-bit encoders, velocities estimated
from the encoders (200 Hz low-pass), 12-bit DAC over +/-1500 A (the paper's
runs are unsaturated there; MODEL.md).

exit status: 0 PASS, 1 FAIL, 2 unreadable table or bad option

examples:
  hil gains export --format q15 --out gains.bin
  hil validate-gains gains.bin
  hil validate-gains gains.bin --latency 2.5 --dac-bits 16 --i-max 400
  hil validate-gains gains.h --format q15 --json > report.json
  hil validate-gains gains.bin --out report.json --plot report.png
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from hil.commands import FMU_LIBRARIES, _firmware_options

HELP = "check a gain table before flashing: CRC, quantization, headroom, stability, scenarios"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy", "scipy.linalg", *FMU_LIBRARIES)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="gain table: .h, .json or .bin")
    _firmware_options.add(p)
    _firmware_options.add_engine(p)
    v = p.add_argument_group("validation")
    v.add_argument("--backend", choices=("c", "python"), default="c",
                   help="check 5's firmware: c, the C reference with the emulator's statistics; "
                        "python, the emulator itself (the same codes and statistics, about 20 times slower)")
    v.add_argument("--design", metavar="FILE", help="float design JSON (default: the paper's appendix gains)")
    v.add_argument("--scenarios", default="fixed-point,vibration", metavar="LIST",
                   help="scenarios for check 5, comma-separated")
    v.add_argument("--rmse-tol", type=float, default=0.05, metavar="FRAC",
                   help="check 5 limit as a fraction of the reference's tracking RMSE")
    v.add_argument("--envelope-angle", type=float, default=1.5707963267948966, metavar="RAD",
                   help="check 3: largest angle error, rad (pi/2)")
    v.add_argument("--envelope-velocity", type=float, default=6.0, metavar="RAD_S",
                   help="check 3: largest velocity, rad/s")
    v.add_argument("--fmi", type=int, choices=(2, 3), default=3, help="plant FMU version")
    o = p.add_argument_group("output")
    o.add_argument("--json", action="store_true", help="print the full report as JSON on stdout")
    o.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    o.add_argument("--plot", metavar="PNG", help="write eigenvalues, latency margin and trajectories to PNG")
    o.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    from hil.design import lqr as design_mod
    from hil import outputs
    from hil.engine import scenario as S
    from hil.analysis import validate as V
    from hil.errors import InputError, check_output_file

    table = None
    if args.latency == "auto":  # measured on the table's own format and gains
        from firmware_model import gains as G

        try:
            table = G.read(pathlib.Path(args.file))
        except G.GainTableError as e:
            raise InputError(f"--latency auto needs a readable table: {e}") from None
    config = _firmware_options.config(args, table)
    if not 0 < args.rmse_tol < 10:
        raise InputError(f"--rmse-tol must be in (0, 10), got {args.rmse_tol}")
    import math

    for opt, v in (("--envelope-angle", args.envelope_angle), ("--envelope-velocity", args.envelope_velocity)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{opt} must be a finite number > 0, got {v}")
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if not scenarios:
        raise InputError(f"--scenarios: no scenario in {args.scenarios!r}; check 5 needs at least one")
    for opt, path in (("--out", args.out), ("--plot", args.plot)):
        if path:
            check_output_file(path, opt)
    for s in scenarios:
        S.load(s)  # names the scenario if it does not exist
    design_k, source = None, None
    if args.design:
        design_k, source = design_mod.load_gains(args.design), f"{args.design}"
    show = not args.quiet and sys.stderr.isatty()

    def progress(what, frac):
        if show:
            print(f"\r[validate] {what:<30} {frac * 100:5.1f} %", end="", file=sys.stderr, flush=True)

    from firmware_model.firmware import FirmwareConfigError

    try:
        rep, runs = V.validate(args.file, config, period_s=args.period, fmt=args.format, design_k=design_k,
                               design_source=source, scenarios=scenarios, rmse_tolerance=args.rmse_tol,
                               envelope={"angle_error_rad": args.envelope_angle,
                                         "velocity_rad_s": args.envelope_velocity},
                               fmi_version=args.fmi, progress=progress, keep_runs=True, engine=args.engine,
                               solver=_firmware_options.solver_mode(args), backend=args.backend)
    except FirmwareConfigError as e:  # the table's period made the options impossible
        raise InputError(f"{args.file}: {_firmware_options.explain(e, 'at the period of this table')}") from None
    if show:
        print("\r" + " " * 60 + "\r", end="", file=sys.stderr)
    data = outputs.json_safe(rep.to_json())
    if args.out:
        outputs.write_json(pathlib.Path(args.out), data)
    if args.plot and not rep.unreadable:
        V.write_plot(rep, runs, config, pathlib.Path(args.plot))
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(rep.text())
    if rep.unreadable:
        return 2
    return 0 if rep.passed else 1
