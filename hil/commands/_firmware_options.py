"""The firmware and board options shared by the commands that run the
emulator (``validate-gains``, ``firmware``), and the config they build."""

from __future__ import annotations

import argparse
import pathlib

from hil.settings.defaults import DEFAULT_FORMAT, DEFAULT_PERIOD_S, DERIVED
from hil.settings.defaults import DEFAULTS as D

FORMATS = ("q31", "q15", "float32", "float64")


def add(p: argparse.ArgumentParser, from_table: bool = True, latency_ticks: float = D["latency_ticks"]) -> None:
    """The firmware, fault-rule and board options. ``from_table``: the
    command reads a gain table first and its format and period are the
    defaults; else q31 at 1 ms. ``latency_ticks``: this command's default."""
    derived = lambda key: f" (default: {DERIVED[key]})"
    f = p.add_argument_group("firmware" + (" (defaults: the gain table's format and period)" if from_table else ""))
    f.add_argument("--format", choices=FORMATS, default=None if from_table else DEFAULT_FORMAT,
                   help="firmware number format; a table in another format is converted first"
                        + (derived("format") if from_table else ""))
    f.add_argument("--period", type=float, metavar="S",
                   default=None if from_table else DEFAULT_PERIOD_S,
                   help="sample period in s" + (derived("period_s") if from_table else ""))
    f.add_argument("--latency", type=latency_value, default=latency_ticks, metavar="TICKS",
                   help="sample-to-actuation latency in ticks, fractions allowed; auto: the worst "
                        "tick's execution time of the Cortex-M4 build on the emulated core at --clock-mhz "
                        "(docs/explanation/pil.md)")
    f.add_argument("--clock-mhz", type=float, default=D["clock_mhz"], metavar="MHZ",
                   help="--latency auto: the MCU's core clock in MHz (168: an STM32F407's)")
    f.add_argument("--wait-states", type=int, metavar="N",
                   help="--latency auto: flash wait states" + derived("wait_states"))
    f.add_argument("--velocity", choices=("estimate", "sensor"), default=D["velocity_source"],
                   help="velocities estimated from the encoders or read from rate sensors")
    f.add_argument("--cutoff", type=float, metavar="HZ",
                   help="velocity estimator low-pass cut-off in Hz" + derived("velocity_cutoff_hz"))
    f.add_argument("--integrator-limit", type=float, default=D["integrator_limit_rad_s"], metavar="RAD_S",
                   help="anti-windup clamp of each integrator state, rad s")
    f.add_argument("--full-scale-log2", type=int, default=D["state_full_scale_log2"],
                   metavar="N", help="q31/q15 state full scale 2^N rad, rad/s, rad s (3: 8)")
    r = p.add_argument_group("fault rules (docs/reference/faults.md) and injected faults (docs/RELIABILITY.md)")
    r.add_argument("--hold-ticks", type=int, default=D["hold_ticks"], metavar="M",
                   help="controller: a missing sensor frame's last words are used for at most M ticks, then the "
                        "safe state")
    r.add_argument("--rearm-ticks", type=int, default=D["rearm_ticks"], metavar="R",
                   help="controller: the safe state ends after R consecutive ticks of fresh words")
    r.add_argument("--max-speed", type=float, default=D["max_speed_rad_s"], metavar="RAD_S",
                   help="controller: an encoder count moving faster (rad/s) is refused as implausible")
    r.add_argument("--joint-check", type=float, default=D["joint_check_rad"], metavar="RAD",
                   help="controller: a joint whose deflection (motor - link encoder) departs further from the "
                        "model of the commanded currents puts the node in the safe state; catches an encoder "
                        "that jumps or sticks and a driver that does not follow (rad; 0: off)")
    r.add_argument("--command-timeout", type=int, default=D["command_timeout_ticks"], metavar="N",
                   help="plant: ticks without a valid command before the currents go to zero")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, KIND:key=value,... (repeatable), e.g. drop:id=FA_ENC_LINK,p=0.05, "
                        "busoff:at_s=1,for_ms=50, encoder-stuck:channel=1,at_s=2; kinds and keys in "
                        "docs/RELIABILITY.md")
    r.add_argument("--fault-seed", type=int, metavar="N", help="seed of the faults' random stream "
                                                                "(default: the scenario's [faults] seed, else 0)")
    h = p.add_argument_group("board")
    h.add_argument("--encoder-bits", type=int, default=D["encoder_bits"], metavar="N", help="encoder resolution, bits")
    h.add_argument("--counts-per-rev", metavar="C1,C2,C3,C4",
                   help="counts per revolution of each encoder (link 1, link 2, motor 1, motor 2); "
                        "overrides --encoder-bits")
    h.add_argument("--dac-bits", type=int, default=D["dac_bits"], metavar="N", help="DAC resolution, bits")
    h.add_argument("--i-max", type=float, default=D["i_max_a"], metavar="A", help="current limit = DAC full scale, A")
    h.add_argument("--rate-lsb", type=float, default=D["rate_lsb_rad_s"], metavar="RAD_S",
                   help="rate sensor LSB, rad/s (with --velocity sensor)")
    h.add_argument("--current-sense", action="store_true",
                   help="the drivers read their output back: the plant sends FA_DRIVE each tick and the controller "
                        "enters its safe state (mode fault) when the read-back follows none of its recent commands "
                        "for --drive-ticks ticks (docs/reference/faults.md; 11.5 %% more bus load at 1 kHz, 1 Mbit/s)")
    h.add_argument("--drive-ticks", type=int, default=D["drive_check_ticks"], metavar="N",
                   help="with --current-sense: ticks in a row before a driver that does not follow is a fault")


def add_xcp_key(p: argparse.ArgumentParser) -> None:
    """The XCP slave's protection (docs/reference/xcp.md#resource-protection)."""
    p.add_argument("--xcp-key", metavar="FILE",
                   help="lock the controller's XCP slave (calibration and DAQ) behind seed and key with this key "
                        "file's secret (hil xcp keygen); default: open, any node on the bus may calibrate it")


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
    e = p.add_argument_group("lock-step engine and plant solver (docs/explanation/solver.md, docs/PERFORMANCE.md)")
    e.add_argument("--engine", choices=("native", "python"), default="native",
                   help="native: the compiled loop, hil/engine/c/fa_engine.c, for the firmware and the float "
                        "reference alike, the same numbers bit for bit; python: the reference loop. Runs with "
                        "faults always take the Python loop")
    e.add_argument("--solver", choices=("fast", "accurate"), default="fast",
                   help="plant solver: fast: 2 Rodas4 steps a tick from 10 us (1 where the inputs repeat), "
                        "within 5e-8 rad of Radau over 10 s with the float law (the FMU's contract is 1e-6); "
                        "accurate: adaptive Rodas4, 3e-12 rad, 10 to 20 times slower. Every result names the mode "
                        "and its error")
    e.add_argument("--solver-substeps", type=int, metavar="N",
                   help="instead of --solver: N Rodas4 steps a tick without error control (0: adaptive)")
    e.add_argument("--solver-first-step-us", type=float, default=10.0, metavar="US",
                   help="with --solver-substeps N: the first step in us, the rest growing geometrically over the "
                        "tick (10 resolves the motor-link layer after each command); 0: equal steps")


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


#: the option of each setting
OPTION_OF.update(clock_mhz="--clock-mhz", wait_states="--wait-states")


def settings(args) -> dict:
    """The firmware and board settings of the options (:mod:`hil.settings.builder`'s names)."""
    from hil.errors import InputError

    s = {"format": args.format, "period_s": args.period, "latency_ticks": args.latency,
         "velocity_source": args.velocity, "velocity_cutoff_hz": args.cutoff,
         "integrator_limit_rad_s": args.integrator_limit, "state_full_scale_log2": args.full_scale_log2,
         "hold_ticks": args.hold_ticks, "rearm_ticks": args.rearm_ticks,
         "command_timeout_ticks": args.command_timeout, "max_speed_rad_s": args.max_speed,
         "joint_check_rad": args.joint_check, "drive_check_ticks": args.drive_ticks,
         "encoder_bits": args.encoder_bits, "dac_bits": args.dac_bits, "i_max_a": args.i_max,
         "rate_lsb_rad_s": args.rate_lsb, "current_sense": args.current_sense, "clock_mhz": args.clock_mhz,
         "wait_states": args.wait_states}
    if args.counts_per_rev:
        try:
            s["counts_per_rev"] = tuple(int(v) for v in args.counts_per_rev.split(","))
        except ValueError:
            raise InputError(f"--counts-per-rev: expected 4 integers like 16384,16384,4096,4096, "
                             f"got {args.counts_per_rev!r}") from None
    return s


def config(args, table=None, scenario=None):
    """A FirmwareConfig from the options, through the one builder; format and
    period default to the table's (where given), the latency of ``--latency
    auto`` is measured on ``scenario`` (default: the command's --scenario,
    else vibration) and said on stderr."""
    import sys

    from bus.board import IoSpecError
    from firmware_model.firmware import FirmwareConfigError
    from hil.engine import scenario as S
    from hil.errors import InputError
    from hil.settings import builder

    s = settings(args)
    auto = args.latency == "auto"
    if auto and scenario is None:
        scenario = S.load(getattr(args, "scenario", None) or "vibration")
    try:
        cfg = builder.firmware_config(s, table, scenario)
    except (FirmwareConfigError, IoSpecError, ValueError) as e:
        raise InputError(explain(e)) from None
    if auto:
        print(f"latency auto: {cfg.latency_ticks:.4f} ticks ({cfg.latency_ticks * cfg.period_s * 1e6:.2f} us, the "
              f"worst tick of the Cortex-M4 build at {args.clock_mhz:g} MHz)", file=sys.stderr)
    if cfg.joint_check.unchecked:
        print("joint check off for " + "; ".join(cfg.joint_check.unchecked), file=sys.stderr)
    return cfg


def fault_plan(args, scenario):
    """The scenario's [faults] plus the --fault options (seed: --fault-seed,
    else the scenario's)."""
    import dataclasses

    from hil.engine import faults as X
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


def read_table(path: str | None):
    """The gain table in ``path`` (.h, .json, .bin), read and checked once; None without a path."""
    from firmware_model import gains as G
    from hil.errors import InputError

    if path is None:
        return None
    try:
        return G.read(pathlib.Path(path))
    except G.GainTableError as e:
        raise InputError(str(e)) from None


def gain_table(path: str | None, fmt: str, period_s: float):
    """The table in ``path``, or the paper's appendix gains quantized to
    ``fmt`` at ``period_s``; converted to the firmware's format."""
    from hil.design.paper import firmware_gains

    return firmware_gains(read_table(path), fmt, period_s)
