"""Run the CAN rig: plant, controller and capture as separate OS processes
on one bus, supervised; stop them cleanly at the end, on Ctrl-C or SIGTERM.

Default: the vibration scenario (4.2) for 10 s at 1 kHz, the paper's gains
in q31 on the C reference, over udp_multicast kept on this host (socketcan
where vcan0 exists). The modelled latency (--latency, ticks) adds to the
bus's own; the plant applies the newest command that arrived before each
tick, so even --latency 0 gives one tick from sample to actuation.

The run folder (--out) gets:
  summary.json   rmse, tick_lateness_us, latency_us (p50/p99/p99.9/max),
                 overruns, frames per ID, bus_load_percent, the lock-step
                 agreement, and more (docs/reference/bus.md)
  summary.txt    the same as a table (also printed)
  capture.log    candump format    capture.asc  Vector ASCII
  capture.blf    Vector binary     capture.csv  decoded through the DBC
  capture.mf4    ASAM MDF4 (CAN bus logging), written from the blf at the end
  ticks.csv      the plant's per-tick log     plant.json, controller.json
  rig.png        link errors, tick lateness and command age against time
                 (not with --no-plot)

examples:
  hil run
  hil run --duration 60 --backend python --format q15 --out runs/q15
  hil run --gains gains.bin --latency 0.5 --velocity sensor
  hil run --interface socketcan --channel vcan0
  hil run --interface remote      # a python-can-remote server on 127.0.0.1:54701, started and stopped here
  hil run --backend external --interface socketcan --channel can0   # a real board is the controller
  hil run --cpu-layout none       # the OS places every process (the default shares one CPU)

The summary's first line is the verdict: PASS; NOT A CLEAN PASS where the
run completed but the lock-step agreement failed, the controller entered its
safe state or the plant's command timeout fired with no fault injected, or
the transport was too slow for the rate (each finding named, and the host's
stolen time or page faults where they are the likely cause); FAILED where it
did not complete. Timing figures taken while the host took the CPU away are
marked with *.

exit status: 0 pass, 1 failed (a node failed or the run did not complete), 2 bad input, 3 completed but not a
clean pass, 128+N stopped by signal N (130 Ctrl-C, 143 SIGTERM)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

from firmware_model import backends
from hil.commands import _bus_options, _firmware_options, _values
from hil.rig import runfile

HELP = "run the CAN rig: plant, controller and capture as separate processes (the main job)"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy",)  # the nodes import their own; the summary's lock-step run and plot come after the run
MDF = False  # no MF4 in this process (hil.cli, bus.transports.without_mdf)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="vibration", help="scenario name or TOML path")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="seconds to run")
    p.add_argument("--out", default="runs/rig", metavar="DIR", help="run folder")
    p.add_argument("--gains", metavar="FILE", help="gain table (.h, .json, .bin); default the paper's gains")
    p.add_argument("--backend", choices=backends.names(), default="c",
                   help="the controller back-end: " + backends.describe())
    p.add_argument("--trigger", choices=("sync", "timer"), default="sync",
                   help="controller trigger: sync, on FA_SYNC; timer, on its own timer at the period")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=3, help="plant FMU version")
    p.add_argument("--cpu-layout", choices=("shared", "pinned", "none"), default="shared",
                   help="shared (2 CPUs or more): the plant and the controller on one CPU, the one whose devices "
                        "raise the fewest interrupts, the controller one SCHED_FIFO priority above the plant (at "
                        "--rt-priority 99, the plant 98) so that the plant's frame wakes it at once; every other process of the run (the capture, the "
                        "view, this one) on the other CPUs, so that nothing of the run's own competes with the "
                        "nodes and no CPU is kept busy; pinned: the plant alone on the last CPU, the controller "
                        "and the capture (niced) on the one before; none: the OS places the processes "
                        "(docs/PERFORMANCE.md)")
    p.add_argument("--idle", choices=("halt", "poll"), default="halt",
                   help="halt: the CPUs idle as usual; poll (not with --cpu-layout shared): for the run, a process "
                        "per CPU at SCHED_IDLE spins where nothing else runs, as the kernel's idle=poll would, for "
                        "a host whose halted CPUs wake slowly. On a kernel with the fair server (Linux 6.12 and "
                        "later) that process is a normal task the kernel runs for up to 50 ms a second ahead of "
                        "the nodes on a CPU they keep busy (docs/PERFORMANCE.md)")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lock-step comparison in the summary")
    p.add_argument("--no-plot", action="store_true",
                   help="no rig.png (matplotlib's import and the drawing: the larger part of the summary's time)")
    p.add_argument("--ready-timeout", type=_values.seconds(3600.0), metavar="S",
                   help="how long each node may take to set up before the run is called failed (default: 30 s, "
                        "or 60 times what this command's own start took, if longer: a slow host, a guest under "
                        "emulation)")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    v = p.add_argument_group("live view (docs/how-to/watch-a-run.md)")
    v.add_argument("--view", action="store_true",
                   help="serve the live view of the run on 127.0.0.1 (a process of its own; the address is printed)")
    v.add_argument("--view-port", type=_values.number(0, 65535, whole=True), default=0, metavar="N",
                   help="its TCP port (0: a free one)")
    v.add_argument("--view-layout", metavar="FILE", help="its layout file (default bus/flexarm.view.toml)")
    _bus_options.add(p)
    _bus_options.add_scheduling(p, cpu=False)
    _firmware_options.add(p, from_table=False, latency_ticks=0.0)
    _firmware_options.add_xcp_key(p)


def run(args) -> int:
    from hil.design.paper import firmware_gains
    from hil.engine import scenario as S
    from hil.engine.spec import fd_refusal
    from hil.errors import InputError

    sc = S.load(args.scenario)
    given = _firmware_options.read_table(args.gains)  # read and checked once; the nodes get it from rig.json
    config = _firmware_options.config(args, given, sc)
    bus = _bus_options.spec(args)
    table = firmware_gains(given, config.fmt, config.period_s)
    if not 0 < args.duration <= 3600:
        raise InputError(f"--duration must be in (0, 3600] s, got {args.duration}")
    if args.xcp_key is not None:
        from hil.commands.xcp import read_key

        read_key(args.xcp_key, "--xcp-key")  # a bad key file before any node starts
    xcp_key = str(pathlib.Path(args.xcp_key).resolve()) if args.xcp_key else None
    out = pathlib.Path(args.out)
    from hil.errors import check_output_folder

    check_output_folder(out)
    show = not args.quiet and sys.stderr.isatty()

    def progress(frac):
        if show:
            print(f"\r[rig] {frac * 100:5.1f} % of {args.duration:g} s", end="", file=sys.stderr, flush=True)

    if bus.interface == "socketcan" and bus.resolved_channel.startswith("vcan"):
        from bus.transports import TransportError, vcan_up

        try:  # start the bus if it is a virtual one and missing (root, a kernel with vcan)
            vcan_up(bus.resolved_channel, bus.fd)
        except TransportError as e:
            raise InputError(str(e)) from None
    plan = _firmware_options.fault_plan(args, sc)
    if bus.fd and fd_refusal(args.backend, plan):
        raise InputError(f"--fd: {fd_refusal(args.backend, plan)}")
    launch = _launch(args, bus, plan, config.period_s, out / runfile.FILE)
    from bus.files import run_folder
    from hil.rig.supervisor import run_rig

    with run_folder(out, "hil run", {"scenario": sc.name, "duration_s": args.duration, "backend": args.backend,
                                     "faults": plan.describe()}) as state:
        for stale in ("summary.json", "summary.txt", "plant.json", "controller.json", "ticks.csv"):
            (out / stale).unlink(missing_ok=True)  # a folder holds one run, never parts of two
        scenario_ref = str(pathlib.Path(args.scenario).resolve()) if args.scenario.endswith(".toml") else args.scenario
        runfile.write(out / runfile.FILE, runfile.RigRun(scenario_ref, config, table, bus, plan, args.backend,
                                                         args.trigger, args.fmi, args.duration, xcp_key))
        outcome = run_rig(out, launch.plant_args, launch.controller_args, launch.capture_args, args.duration,
                          progress, launch.server, launch.node_faults, launch.idle_cpus, args.ready_timeout,
                          view_args=launch.view_args, on_view=lambda url: print(f"hil run: live view at {url}",
                                                                               file=sys.stderr, flush=True),
                          others_cpus=launch.others)
        outcome["cpu_layout"] = launch.cpu_layout
        outcome["idle"] = {"mode": launch.idle_mode, "keepers": outcome.get("idle", [])}
        if show:
            print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
        mf4 = _mf4_beside(out)  # from the blf, while the summary is made (also where the capture was killed)
        s = _summarise(args, out, sc, config, table, bus, outcome)
        mf4.join()
        state.completed, state.reason = s["completed"], s["reason"]
    if outcome.get("signal"):  # Ctrl-C or SIGTERM: the summary is written, the exit code says it was stopped
        return 128 + int(outcome["signal"])
    return s["verdict"]["exit_code"]


@dataclasses.dataclass
class Launch:
    """What the supervisor starts: each node's command line, the remote
    server's address (or None), the faults it does to the processes."""

    plant_args: list[str]
    controller_args: list[str] | None  # None: a board on the bus is the controller
    capture_args: list[str]
    cpu_layout: dict
    server: tuple[str, int] | None
    node_faults: tuple
    idle_cpus: list[int]
    idle_mode: str
    view_args: list[str] | None = None  # hil view's, with --view
    others: list[int] | None = None  # --cpu-layout shared: the CPUs of every process but the nodes


def _launch(args, bus, plan, period_s: float, spec: pathlib.Path) -> Launch:
    """The nodes' command lines (each reads the run from ``spec``, :mod:`hil.rig.runfile`,
    and gets its own scheduling), and the node faults, checked."""
    from hil.errors import InputError

    bus_args = bus.to_args()
    common = ["--scenario", args.scenario, *bus_args]
    layout = cpu_layout(args.cpu_layout, args.rt_priority)
    if layout.others is not None and args.idle == "poll":
        raise InputError("--idle poll with --cpu-layout shared: a keeper on the nodes' CPU would be run ahead of "
                         "them (the kernel's fair server); choose --cpu-layout none or pinned for --idle poll")
    plant_cpu, ctrl_cpu, cap_cpu = layout.plant, layout.controller, layout.capture
    run = ["--spec", str(spec.resolve())]
    plant_args = [*run, *plant_cpu]
    ctrl_args = [*run, *ctrl_cpu]
    server = None
    if bus.interface == "remote":
        from bus.remote import address

        try:
            server = address(bus.channel)
        except ValueError as e:
            raise InputError(f"--channel: {e}") from None
    node_faults = plan.of(("kill", "pause", "restart-transport"))
    for f in node_faults:
        if f.kind == "restart-transport" and bus.interface != "remote":
            raise InputError(f"--fault {f.describe()}: only the remote interface has a transport server to restart")
        if f.at_s >= args.duration:
            raise InputError(f"--fault {f.describe()}: at_s={f.at_s:g} is not inside the run's {args.duration:g} s")
        if f.kind in ("kill", "pause") and f.node == "controller" and args.backend == "external":
            raise InputError(f"--fault {f.describe()}: the controller is a board on the bus, not a process of ours")
    idle_cpus, idle_mode = idle_layout(args.idle)
    view_args = None
    if args.view:
        view_args = [*common, "--http-port", str(args.view_port), "--period", repr(period_s)]
        if args.view_layout:
            view_args += ["--layout", str(pathlib.Path(args.view_layout).resolve())]
    return Launch(plant_args, None if args.backend == "external" else ctrl_args, [*run, *cap_cpu],
                  layout.to_json(), server, node_faults, idle_cpus, idle_mode, view_args, layout.others)


def _mf4_beside(out: pathlib.Path):
    """A process writing out/capture.mf4 from out/capture.blf (bus.capture.write_mf4) on the other core while
    this one makes the summary (a thread of this process held it up: 5.9 s after the run on these 2 cores, the
    longest part of `make run`); ``join()`` waits for it and says why where it failed. It and its part file go
    with this process on any exit."""
    import atexit
    import os
    import shutil
    import subprocess
    import tempfile

    part = out / ".capture.mf4.part"
    atexit.register(lambda: part.unlink(missing_ok=True))
    blf = out / "capture.blf"
    # its temporary files (asammdf's) in a folder of its own, removed here: a writer stopped by Ctrl-C or killed
    # cannot remove them itself
    scratch = tempfile.mkdtemp(prefix="flexarm-mf4-")
    atexit.register(lambda: shutil.rmtree(scratch, ignore_errors=True))

    class Writer:
        proc = None if not blf.exists() else subprocess.Popen(
            # sympy, where installed, is what asammdf would import for algebraic conversions, which a writer never
            # evaluates: 1.2 s of this process's start here (marked absent, asammdf goes on without it)
            [sys.executable, "-c", "import sys; sys.modules.setdefault('sympy', None); "
             "from bus.capture import write_mf4; write_mf4(sys.argv[1], sys.argv[2])",
             str(blf), str(out / "capture.mf4")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "TMPDIR": scratch})

        def join(self):
            if self.proc is None:
                shutil.rmtree(scratch, ignore_errors=True)
                return
            try:
                _, err = self.proc.communicate()
            except BaseException:
                self.proc.kill()
                self.proc.wait()
                part.unlink(missing_ok=True)
                raise
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
            if self.proc.returncode:
                why = (err.strip().splitlines() or [f"exit {self.proc.returncode}"])[-1]
                print(f"hil run: capture.mf4 not written: {why}", file=sys.stderr)

    w = Writer()
    atexit.register(lambda: w.proc is not None and w.proc.poll() is None and w.proc.kill())
    return w


def _summarise(args, out: pathlib.Path, sc, config, table, bus, outcome: dict) -> dict:
    """summary.json, summary.txt and rig.png from the nodes' files; prints the summary; returns it."""
    from bus.files import atomic_write
    from hil.rig import summary as R
    from hil.outputs import write_json

    plant = R.load_json(out / "plant.json") or {}
    lockstep = None
    if not args.no_lockstep and plant.get("ticks") and args.backend != "external":
        lockstep = R.lockstep_agreement(sc, config, table, args.backend,
                                        (plant.get("command_age_ticks") or {}).get("median"), plant["ticks"],
                                        plant.get("rmse"), args.fmi)
    s = R.build(out, outcome, bus.to_json(), config, sc, lockstep)
    made = {"summary.json", "summary.txt"}
    if not args.no_plot:
        R.plot(out, s)
        made.add("rig.png")
    s["files"] = sorted(set(s["files"]) | made)
    write_json(out / "summary.json", s)
    txt = R.text(s)
    with atomic_write(out / "summary.txt") as f:
        f.write(txt + "\n")
    print(json.dumps(s, indent=2, default=float) if args.json else txt)
    return s


@dataclasses.dataclass
class Layout:
    """Where ``--cpu-layout`` puts the rig's processes: each node's
    scheduling options, and (shared) the CPUs of every other process."""

    mode: str
    plant: list[str]
    controller: list[str]
    capture: list[str]
    others: list[int] | None = None

    def to_json(self) -> dict:
        return {"mode": self.mode, "plant": self.plant, "controller": self.controller, "capture": self.capture,
                "others": self.others}


def cpu_layout(mode: str, priority: int, cpus=None, interrupts=None) -> Layout:
    """The scheduling options of the plant, the controller and the capture
    for ``--cpu-layout mode`` at SCHED_FIFO ``priority``, on ``cpus`` (default:
    those this process may use). shared: both nodes on the CPU whose devices
    raise the fewest interrupts (:func:`hil.rig.process.quiet_cpu`), the
    controller one priority above the plant, which spins before each
    deadline: a frame must wake the controller at once, not after the
    plant's spin; everything else on the other CPUs. pinned: the plant (the
    real-time master) on a CPU of its own, the controller beside the niced
    capture on the one before. Fewer than 2 CPUs, or none: no pinning."""
    import os

    from hil.rig.process import quiet_cpu

    if cpus is None:
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else ()
    cpus = sorted(cpus)
    rt = ["--rt-priority", str(priority)]
    if mode == "none" or len(cpus) < 2:
        return Layout("none", rt, rt, [])
    if mode == "pinned":
        return Layout(mode, [*rt, "--cpu", str(cpus[-1])], [*rt, "--cpu", str(cpus[-2])],
                      ["--cpu", str(cpus[-2]), "--nice", "10"])
    rig = quiet_cpu(cpus, interrupts)
    plant = min(priority, 98)  # at 99 the controller could not be above it
    rt, above = ["--rt-priority", str(plant)], ["--rt-priority", str(plant + 1 if plant > 0 else 0)]
    return Layout(mode, [*rt, "--cpu", str(rig)], [*above, "--cpu", str(rig)], [], [c for c in cpus if c != rig])


def idle_layout(mode: str) -> tuple[list[int], str]:
    """The CPUs to keep awake for ``--idle mode`` (every CPU this process may
    use), and what the summary says of it."""
    import os

    if mode != "poll":
        return [], "halt"
    if not hasattr(os, "SCHED_IDLE") or not hasattr(os, "sched_getaffinity"):
        return [], "halt (poll needs SCHED_IDLE, which this OS lacks)"
    return sorted(os.sched_getaffinity(0)), "poll"
