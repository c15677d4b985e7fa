"""Keep one CPU out of its idle state while the rig runs (``hil run --idle
poll``, with ``--cpu-layout none`` or ``pinned``).

A CPU with nothing to run halts; a halted CPU, above all a virtual one, can
take hundreds of microseconds to wake for the timer or the frame a
real-time node waits for. The kernel's ``idle=poll`` avoids that for the
whole host; this does it for one CPU and one run: a process pinned to the
CPU, at SCHED_IDLE (any other thread wants the CPU first), spinning. It
costs the CPU's power for the run, and on a kernel with the fair server
(Linux 6.12 and later) more: SCHED_IDLE is a policy of the normal class,
and where SCHED_FIFO threads keep a CPU busy the kernel runs that class
ahead of them, up to 50 ms a second, this spinner included. Hence
``hil run``'s default layout keeps no CPU awake (docs/PERFORMANCE.md).

    python -m hil.rig.idle --cpu N [--parent PID] [--ready] [--rig DIR]

It exits on SIGTERM (status 0; 3 where the OS refused to pin it or to set
SCHED_IDLE: then it only waits), and by itself when its parent (the
supervisor, ``--parent``) is gone, so that no spinning process outlives a rig; SIGINT (Ctrl-C at the
terminal) is left to the supervisor, which stops it last.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

CHECK_EVERY = 100_000  # spins between two looks at the parent (about 2 ms)


def argv(cpu: int, parent_pid: int, rig=None) -> list[str]:
    """The command line of a keeper for ``cpu`` that serves ``parent_pid``
    and prints READY once spinning (``rig``: the run folder, to name it)."""
    return [sys.executable, "-m", "hil.rig.idle", "--cpu", str(cpu), "--parent", str(parent_pid), "--ready",
            *(["--rig", str(rig)] if rig is not None else [])]


def keep_awake(cpu: int) -> str:
    """Pin this process to ``cpu`` at SCHED_IDLE; returns what was done, or
    raises OSError naming what the OS refused."""
    if not hasattr(os, "SCHED_IDLE"):
        raise OSError("SCHED_IDLE is not available on this OS")
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as e:
        raise OSError(f"cannot pin to CPU {cpu}: {e}") from None
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    return f"CPU {cpu} kept awake (SCHED_IDLE)"


def spin(parent_pid: int) -> None:
    """Spin until the parent is gone."""
    while os.getppid() == parent_pid:
        for _ in range(CHECK_EVERY):
            pass


def wait(parent_pid: int) -> None:
    """Sleep until the parent is gone (a keeper that could not keep its CPU
    awake stays until it is stopped, so the supervisor reads what it said)."""
    import time

    while os.getppid() == parent_pid:
        time.sleep(0.1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.rig.idle", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cpu", type=int, required=True, help="the CPU to keep awake")
    ap.add_argument("--parent", type=int, metavar="PID",
                    help="spin while this process is the parent (default: the parent at start; pass it, since a "
                         "parent that is gone before this starts would not be seen)")
    ap.add_argument("--ready", action="store_true", help="print READY once spinning")
    ap.add_argument("--rig", metavar="DIR", help="the run folder it serves (names the process, nothing else)")
    args = ap.parse_args(argv)
    status = [0]  # the exit status SIGTERM ends it with: 3 where the CPU was not kept awake
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(status[0]))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = args.parent if args.parent is not None else os.getppid()
    if os.getppid() != parent:
        print(f"hil.rig.idle: the parent {parent} is gone", file=sys.stderr, flush=True)
        return 0
    try:
        what = keep_awake(args.cpu)
    except OSError as e:
        print(f"hil.rig.idle: CPU {args.cpu} not kept awake: {e}", file=sys.stderr, flush=True)
        status[0] = 3
        if args.ready:
            print("READY", flush=True)  # the rig runs on without it
        wait(parent)
        return 3
    print(what, file=sys.stderr, flush=True)
    if args.ready:
        print("READY", flush=True)
    spin(parent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
