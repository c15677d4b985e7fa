"""The plant node of the CAN rig: the arm's FMU at real-time pace, the
bus's master.

Each tick (default 1 kHz: sleep, then spin to the deadline) it applies the
newest valid FA_CMD that arrived before the tick, steps the FMU, and sends
the tick's encoder (and rate) frames and FA_SYNC; every 100 ms its heartbeat.
It waits for the controller's heartbeat before the first tick. It runs the
scenario's disturbance. Into --out it writes plant.json (errors, tick
lateness, overruns, command age) and ticks.csv (one row per tick).

Run alone, it is the plant for a real board on the bus:

  hil plant --interface socketcan --channel can0 --duration 10 --out runs/board

The board options (--encoder-bits, --velocity, --dac-bits, --i-max, ...) must
match the controller's; --period is the tick period.
"""

from __future__ import annotations

import argparse
import json
import sys

from hil.commands import FMU_LIBRARIES, _bus_options, _firmware_options, _values

HELP = "the rig's plant node: the FMU at real-time pace on the bus"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy", "can", "cantools", *FMU_LIBRARIES)
MDF = False  # no MF4 in this process (hil.cli, bus.transports.without_mdf)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="vibration", help="scenario name or TOML path")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="seconds to run")
    p.add_argument("--out", default="runs/plant", metavar="DIR", help="where plant.json and ticks.csv go")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=3, help="plant FMU version")
    p.add_argument("--wait", type=_values.seconds(3600), default=10.0, metavar="S",
                   help="how long to wait for the controller's heartbeat, s")
    p.add_argument("--ready", action="store_true", help="print READY on stdout once the bus is open")
    p.add_argument("--supervised", action="store_true",
                   help="started by hil run: print READY once set up, wait for GO on stdin before its first frame, "
                        "and stop when stdin ends (the supervisor is gone; hil/rig/process.py)")
    _bus_options.add_spec(p, "the firmware, scenario, bus, faults, FMI version and duration")
    _bus_options.add(p)
    _bus_options.add_scheduling(p)
    _firmware_options.add(p, from_table=False)


def run(args) -> int:
    from hil.engine import scenario as S
    from hil.errors import InputError
    from hil.rig import plant
    from hil.rig.process import Stop, on_first_tick, on_ready, set_realtime

    if args.spec:  # started by hil run: the run as it built it, once
        from hil.rig import runfile

        run = runfile.read(args.spec)
        config, sc, bus, fmi, duration_s, plan = (run.config, S.load(run.scenario), run.bus, run.fmi_version,
                                                  run.duration_s, run.plan)
    else:
        config = _firmware_options.config(args)
        sc = S.load(args.scenario)
        bus, fmi, duration_s = _bus_options.spec(args), args.fmi, args.duration
        plan = _firmware_options.fault_plan(args, sc)
    if not 0 < duration_s <= 3600:
        raise InputError(f"--duration must be in (0, 3600] s, got {duration_s}")
    n = int(duration_s / config.period_s + 1e-9)
    sched = set_realtime(args.rt_priority, args.cpu)
    stop = Stop().install()
    try:
        rep = plant.run_node(sc, config, bus, n, args.out, fmi, args.wait, stop=stop, on_ready=on_ready(args, stop),
                             scheduling=sched, faults=plan, on_start=on_first_tick(args))
    except plant.RigError as e:
        print(f"hil plant: {e}", file=sys.stderr)
        if stop.requested and isinstance(stop.signal, int):  # stopped before its first tick: 130 / 143
            return 128 + int(stop.signal)
        return 1
    if not (args.ready or args.supervised):
        print(json.dumps({k: rep[k] for k in ("ticks", "completed", "rmse", "tick_lateness_us", "overruns")},
                         indent=2))
    return 0 if rep["completed"] else 1
