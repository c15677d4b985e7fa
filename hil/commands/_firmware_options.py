"""The firmware and board options shared by the commands that run the
emulator (``validate-gains``, ``firmware``), and the config they build."""

from __future__ import annotations

import argparse
import pathlib


def add(p: argparse.ArgumentParser) -> None:
    f = p.add_argument_group("firmware (defaults: the table's format and period)")
    f.add_argument("--format", choices=("q31", "q15", "float32", "float64"),
                   help="firmware number format; a table in another format is converted first")
    f.add_argument("--period", type=float, metavar="S", help="sample period in s (default: the table's)")
    f.add_argument("--latency", type=latency_value, default=1.0, metavar="TICKS",
                   help="sample-to-actuation latency in ticks, fractions allowed (default 1); auto: the worst "
                        "tick's execution time of the Cortex-M4 build on the emulated core at --clock-mhz "
                        "(docs/PIL.md)")
    f.add_argument("--clock-mhz", type=float, default=168.0, metavar="MHZ",
                   help="--latency auto: the MCU's core clock (default 168, an STM32F407)")
    f.add_argument("--wait-states", type=int, metavar="N",
                   help="--latency auto: flash wait states (default: an STM32F4's at the clock, 5 at 168 MHz)")
    f.add_argument("--velocity", choices=("estimate", "sensor"), default="estimate",
                   help="velocities estimated from the encoders or read from rate sensors (default estimate)")
    f.add_argument("--cutoff", type=float, default=200.0, metavar="HZ",
                   help="velocity estimator low-pass cut-off (default 200 Hz)")
    f.add_argument("--integrator-limit", type=float, default=1.5, metavar="RAD_S",
                   help="anti-windup clamp of each integrator state (default 1.5 rad s)")
    f.add_argument("--full-scale-log2", type=int, default=3, metavar="N",
                   help="q31/q15 state full scale 2^N rad, rad/s, rad s (default 3: 8)")
    r = p.add_argument_group("fault rules (docs/REAL_MCU.md) and injected faults (docs/RELIABILITY.md)")
    r.add_argument("--hold-ticks", type=int, default=5, metavar="M",
                   help="controller: a missing sensor frame's last words are used for at most M ticks, then the "
                        "safe state (default 5)")
    r.add_argument("--rearm-ticks", type=int, default=10, metavar="R",
                   help="controller: the safe state ends after R consecutive ticks of fresh words (default 10)")
    r.add_argument("--max-speed", type=float, default=50.0, metavar="RAD_S",
                   help="controller: an encoder count moving faster is refused as implausible (default 50)")
    r.add_argument("--joint-check", type=float, default=0.015, metavar="RAD",
                   help="controller: a joint whose deflection (motor - link encoder) departs further from the "
                        "model of the commanded currents puts the node in the safe state; catches an encoder "
                        "that jumps or sticks and a driver that does not follow (default 0.015 rad; 0: off)")
    r.add_argument("--command-timeout", type=int, default=20, metavar="N",
                   help="plant: ticks without a valid command before the currents go to zero (default 20)")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, KIND:key=value,... (repeatable), e.g. drop:id=FA_ENC_LINK,p=0.05, "
                        "busoff:at_s=1,for_ms=50, encoder-stuck:channel=1,at_s=2; kinds and keys in "
                        "docs/RELIABILITY.md")
    r.add_argument("--fault-seed", type=int, metavar="N", help="seed of the faults' random stream "
                                                                "(default: the scenario's [faults] seed, else 0)")
    h = p.add_argument_group("board")
    h.add_argument("--encoder-bits", type=int, default=14, metavar="N", help="encoder resolution (default 14)")
    h.add_argument("--counts-per-rev", metavar="C1,C2,C3,C4",
                   help="counts per revolution of each encoder (link 1, link 2, motor 1, motor 2); "
                        "overrides --encoder-bits")
    h.add_argument("--dac-bits", type=int, default=12, metavar="N", help="DAC resolution (default 12)")
    h.add_argument("--i-max", type=float, default=1500.0, metavar="A", help="current limit = DAC full scale")
    h.add_argument("--rate-lsb", type=float, default=0.001, metavar="RAD_S",
                   help="rate sensor LSB (with --velocity sensor; default 0.001)")
    h.add_argument("--current-sense", action="store_true",
                   help="the drivers read their output back: the plant sends FA_DRIVE each tick and the controller "
                        "enters its safe state (mode fault) when the read-back follows none of its recent commands "
                        "for --drive-ticks ticks (docs/REAL_MCU.md; 11.5 %% more bus load at 1 kHz, 1 Mbit/s)")
    h.add_argument("--drive-ticks", type=int, default=4, metavar="N",
                   help="with --current-sense: ticks in a row before a driver that does not follow is a fault "
                        "(default 4)")


def latency_value(text: str):
    """--latency: a number of ticks, or auto."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of ticks or auto, got {text!r}") from None


def add_engine(p: argparse.ArgumentParser) -> None:
    """--engine, --solver and the solver's parameters: how a lock-step point is computed."""
    e = p.add_argument_group("lock-step engine and plant solver (docs/PLANT.md, docs/PERFORMANCE.md)")
    e.add_argument("--engine", choices=("native", "python"), default="native",
                   help="native (default): the compiled loop, hil/c/fa_engine.c, the same numbers bit for bit; "
                        "python: the reference loop. Runs with faults always take the Python loop")
    e.add_argument("--solver", choices=("fast", "accurate"), default="fast",
                   help="plant solver: fast (default) 2 Rodas4 steps a tick from 10 us, within 5e-8 rad of Radau "
                        "over 10 s with the float law (the FMU's contract is 1e-6); accurate: adaptive Rodas4, "
                        "3e-12 rad, 10 to 20 times slower. Every result names the mode and its error")
    e.add_argument("--solver-substeps", type=int, metavar="N",
                   help="instead of --solver: N Rodas4 steps a tick without error control (0: adaptive)")
    e.add_argument("--solver-first-step-us", type=float, default=10.0, metavar="US",
                   help="with --solver-substeps N: the first step in us, the rest growing geometrically over the "
                        "tick (default 10: resolves the motor-link layer after each command); 0: equal steps")


#: the firmware setting behind each option, for messages that name the option
OPTION_OF = {"format": "--format", "period_s": "--period", "latency_ticks": "--latency",
             "velocity_source": "--velocity", "velocity_cutoff_hz": "--cutoff",
             "integrator_limit_rad_s": "--integrator-limit", "state_full_scale_log2": "--full-scale-log2",
             "counts_per_rev": "--counts-per-rev", "encoder bits": "--encoder-bits", "dac_bits": "--dac-bits",
             "i_max_a": "--i-max", "rate_lsb_rad_s": "--rate-lsb", "hold_ticks": "--hold-ticks",
             "rearm_ticks": "--rearm-ticks", "command_timeout_ticks": "--command-timeout",
             "max_speed_rad_s": "--max-speed", "joint_check_rad": "--joint-check",
             "drive_check_ticks": "--drive-ticks"}


def solver_mode(args):
    """The plant's SolverMode of --solver, or of --solver-substeps and
    --solver-first-step-us where given."""
    from hil.errors import InputError
    from plant_fmu import solver as P

    if args.solver_substeps is None:
        return P.by_name(args.solver)
    try:
        return P.SolverMode.parse(args.solver_substeps, args.solver_first_step_us)
    except P.SolverError as e:
        raise InputError(f"--{e.field.replace('_', '-')}: {e.message}") from None


def explain(error: Exception, context: str = "") -> str:
    """A firmware or board error as the option that sets the field."""
    text = str(error)
    field = text.split(":", 1)[0]
    opt = OPTION_OF.get(field)
    head = f"option {opt} ({field})" if opt else "option " + field
    return head + (f" {context}" if context else "") + text[len(field):]


def config(args, table=None):
    """A FirmwareConfig from the options; format and period default to the table's."""
    from firmware_model.firmware import FirmwareConfig, FirmwareConfigError
    from hil.errors import InputError
    from bus.board import IoSpec, IoSpecError

    from hil.spec import settle

    fmt, period = settle(table, args.format, args.period)
    try:
        board = dict(dac_bits=args.dac_bits, i_max_a=args.i_max, rate_lsb_rad_s=args.rate_lsb,
                     current_sense=args.current_sense)
        if args.counts_per_rev:
            try:
                cpr = tuple(int(v) for v in args.counts_per_rev.split(","))
            except ValueError:
                raise InputError(f"--counts-per-rev: expected 4 integers like 16384,16384,4096,4096, "
                                 f"got {args.counts_per_rev!r}") from None
            io = IoSpec(counts_per_rev=cpr, **board)
        else:
            io = IoSpec.with_encoder_bits(args.encoder_bits, **board)
        auto = args.latency == "auto"
        cfg = FirmwareConfig(fmt=fmt, period_s=period, latency_ticks=1.0 if auto else args.latency,
                             velocity_source=args.velocity,
                             velocity_cutoff_hz=args.cutoff, integrator_limit_rad_s=args.integrator_limit,
                             state_full_scale_log2=args.full_scale_log2, hold_ticks=args.hold_ticks,
                             rearm_ticks=args.rearm_ticks, command_timeout_ticks=args.command_timeout,
                             max_speed_rad_s=args.max_speed, joint_check_rad=args.joint_check,
                             drive_check_ticks=args.drive_ticks, io=io)
    except (FirmwareConfigError, IoSpecError) as e:
        raise InputError(explain(e)) from None
    cfg = auto_latency(args, cfg, table) if auto else cfg
    if cfg.joint_check.unchecked:
        import sys

        print("joint check off for " + "; ".join(cfg.joint_check.unchecked), file=sys.stderr)
    return cfg


def auto_latency(args, cfg, table):
    """``cfg`` with the latency of --latency auto (hil.budget), said on stderr."""
    import dataclasses
    import sys

    from firmware_model import cortex_m4 as M
    from hil import budget
    from hil import scenario as S
    from hil.errors import InputError

    try:
        M.CycleModel(clock_hz=args.clock_mhz * 1e6, wait_states=args.wait_states)
    except ValueError as e:
        raise InputError(f"option --clock-mhz / --wait-states: {e}") from None
    sc = S.load(getattr(args, "scenario", None) or "vibration")
    ticks = budget.auto_latency_ticks(table, cfg, sc, args.clock_mhz * 1e6, args.wait_states)
    print(f"latency auto: {ticks:.4f} ticks ({ticks * cfg.period_s * 1e6:.2f} us, the worst tick of the "
          f"Cortex-M4 build at {args.clock_mhz:g} MHz)", file=sys.stderr)
    return dataclasses.replace(cfg, latency_ticks=ticks)




def to_args(args) -> list[str]:
    """The options above as a command line, for a child process."""
    out = []
    for opt, value in (("--format", args.format), ("--period", args.period), ("--latency", args.latency),
                       ("--velocity", args.velocity), ("--cutoff", args.cutoff),
                       ("--integrator-limit", args.integrator_limit), ("--full-scale-log2", args.full_scale_log2),
                       ("--encoder-bits", args.encoder_bits), ("--counts-per-rev", args.counts_per_rev),
                       ("--dac-bits", args.dac_bits), ("--i-max", args.i_max), ("--rate-lsb", args.rate_lsb),
                       ("--hold-ticks", args.hold_ticks), ("--rearm-ticks", args.rearm_ticks),
                       ("--command-timeout", args.command_timeout), ("--max-speed", args.max_speed),
                       ("--joint-check", args.joint_check), ("--drive-ticks", args.drive_ticks),
                       ("--clock-mhz", args.clock_mhz), ("--wait-states", args.wait_states),
                       ("--fault-seed", args.fault_seed)):
        if value is not None:
            out += [opt, repr(value) if isinstance(value, float) else str(value)]
    if args.current_sense:
        out.append("--current-sense")
    for spec in args.fault:
        out += ["--fault", spec]
    return out


def fault_plan(args, scenario):
    """The scenario's [faults] plus the --fault options (seed: --fault-seed,
    else the scenario's)."""
    import dataclasses

    from hil import faults as X
    from hil.errors import InputError

    try:
        extra = [X.parse(s) for s in args.fault]
    except X.FaultError as e:
        raise InputError(f"--fault: {e}") from None
    plan = scenario.faults.plus(*extra)
    if args.fault_seed is not None:
        if not 0 <= args.fault_seed < 2 ** 63:
            raise InputError(f"--fault-seed: expected a whole number >= 0, got {args.fault_seed}")
        plan = dataclasses.replace(plan, seed=args.fault_seed)
    return plan


def gain_table(path: str | None, fmt: str, period_s: float):
    """The table in ``path`` (.h, .json, .bin), or the paper's appendix gains
    quantized to ``fmt`` at ``period_s``; converted to the firmware's format."""
    import numpy as np

    from firmware_model import gains as G
    from hil import paper
    from hil.errors import InputError

    if path is None:
        k = np.hstack([paper.K_LQR, paper.K_I])
        return k if fmt == "float64" else G.quantize(k, fmt, period_s)
    try:
        return G.convert(G.read(pathlib.Path(path)), fmt)
    except G.GainTableError as e:
        raise InputError(str(e)) from None
