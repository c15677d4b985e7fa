"""What every process of the rig shares: how it stops (:class:`Stop`, set
by SIGTERM or SIGINT), how it asks the OS for time (:func:`set_realtime`,
:func:`lock_memory`, :func:`collector_paused`), and how a node that
``hil run`` starts (``--supervised``) tells it is set up, waits for the
word to go, and stops when its supervisor is gone.

The supervisor starts the capture, the controller and the plant at once, so
that their imports, the FMU and the bus are set up side by side instead of
one after the other. Each prints ``READY`` on stdout once it is set up; the
controller and the plant then send nothing until the supervisor writes
``GO`` on their stdin, which it does once the capture listens, so that the
capture still sees every frame. From then on a thread reads stdin to its
end: the end comes when the supervisor closes it or dies, even by SIGKILL,
and the node stops as on SIGTERM, so no node outlives a killed ``hil run``.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import os
import select
import signal
import sys
import threading


class Stop:
    """Set by SIGTERM / SIGINT: the loops end at their next turn."""

    def __init__(self):
        self.requested = False
        self.signal = None
        self.reason: str | None = None  # why, in words

    def install(self) -> "Stop":
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._set)
        return self

    def _set(self, signum, frame):
        self.requested = True
        self.signal = signum
        self.reason = f"signal {signum}"


READY = "READY"
GO = "GO"
#: what the plant prints on stdout when supervised, with its first tick's time (time.time(), s): the supervisor
#: times the node faults (kill, pause) from it, not from GO (the plant waits for the controller's heartbeat first)
FIRST_TICK = "FIRST-TICK"
#: what a node says of its stop when stdin ended: the supervisor closed it or is gone
SUPERVISOR_GONE = "the supervisor closed stdin or is gone"


def announce(stop, wait_for_go: bool = True) -> bool:
    """Print READY; with ``wait_for_go``, block until GO arrives on stdin (False,
    with ``stop`` requested, where stdin ends first or ``stop`` is requested by
    a signal). Then watch stdin for its end in a thread."""
    print(READY, flush=True)
    fd = sys.stdin.fileno()
    if wait_for_go:
        line = b""
        while not stop.requested:
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            chunk = os.read(fd, 64)
            if not chunk:
                _gone(stop)
                return False
            line += chunk
            if b"\n" in line:
                break
        if stop.requested:
            return False
        if line.split(b"\n", 1)[0].strip() != GO.encode():
            _gone(stop)
            return False
    threading.Thread(target=_watch, args=(fd, stop), name="supervisor-watch", daemon=True).start()
    atexit.register(_remove_scratch)
    return True


#: the prefix of the folder hil run gives its nodes as TMPDIR (:mod:`hil.rig.supervisor`)
SCRATCH_PREFIX = "flexarm-rig-"


def _remove_scratch() -> None:
    """At exit, the run's scratch folder (TMPDIR) if this node leaves it
    empty: the supervisor removes it at the end of a run, but a supervisor
    killed with SIGKILL cannot; the last node to stop (each has cleaned its
    own files by then) does it instead."""
    folder = os.environ.get("TMPDIR", "")
    if os.path.basename(folder.rstrip("/")).startswith(SCRATCH_PREFIX):
        try:
            os.rmdir(folder)
        except OSError:  # not empty yet (another node still runs), or already gone
            pass


def on_first_tick(args):
    """What the plant calls with its first tick's time: ``--supervised``, print :data:`FIRST_TICK` and the time
    for the supervisor; else nothing (None)."""
    if args.supervised:
        return lambda start_s: print(f"{FIRST_TICK} {start_s!r}", flush=True)
    return None


def on_ready(args, stop, wait_for_go: bool = True):
    """What a node calls once it is set up, by its options: ``--supervised``,
    :func:`announce`; ``--ready``, print READY; else nothing (None)."""
    if args.supervised:
        return lambda: announce(stop, wait_for_go)
    if args.ready:
        return lambda: print(READY, flush=True)
    return None


def _watch(fd: int, stop) -> None:
    try:
        while os.read(fd, 64):
            pass
    except OSError:
        pass
    _gone(stop)


def _gone(stop) -> None:
    if not stop.requested:
        stop.requested = True
        stop.signal = signal.SIGTERM
        stop.reason = SUPERVISOR_GONE


@contextlib.contextmanager
def collector_paused():
    """No garbage collector pauses inside a real-time loop: what was made
    before it is collected once and frozen (never scanned again), and the
    collector is off until the block ends."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


#: the CPUs this process might use before :func:`set_realtime` pinned it (None: not pinned)
_CPUS_BEFORE_PINNING: set[int] | None = None


def cpus_before_pinning() -> set[int] | None:
    """The CPUs this process might use before :func:`set_realtime` pinned
    it to one, or None where it was not pinned: where a thread of its own
    that must stay off that CPU may go."""
    return _CPUS_BEFORE_PINNING


def set_realtime(priority: int, cpu: int | None = None, nice: int = 0) -> str:
    """Scheduling for a rig process: pinned to ``cpu`` (if given), SCHED_FIFO at
    ``priority`` (1..99) where permitted, else ``nice``; with a priority, its
    memory locked (:func:`lock_memory`); returns what was done (the run folder
    records it)."""
    import os

    global _CPUS_BEFORE_PINNING
    done = []
    if cpu is not None:
        try:
            _CPUS_BEFORE_PINNING = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            done.append(f"CPU {cpu}")
        except (OSError, ValueError) as e:
            done.append(f"not pinned to CPU {cpu} ({e})")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            done.append(f"SCHED_FIFO {priority}")
        except (PermissionError, OSError, AttributeError) as e:
            done.append(f"normal scheduling (SCHED_FIFO {priority} refused: {e})")
    elif nice:
        os.nice(nice)
        done.append(f"nice {nice}")
    if priority > 0:
        done.append(lock_memory())
    return ", ".join(done) or "normal scheduling"


def lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE) where the process may lock all its
    memory (root, or no RLIMIT_MEMLOCK), so that no page fault lands in a
    tick: neither a first touch of a page nor a code page the kernel dropped
    from its cache; returns what was done. Under a finite RLIMIT_MEMLOCK it
    locks nothing, since with MCL_FUTURE an allocation past the limit would
    fail."""
    import ctypes
    import ctypes.util
    import os
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if os.geteuid() != 0 and soft != resource.RLIM_INFINITY:
        return f"memory not locked (RLIMIT_MEMLOCK {soft} bytes)"
    mcl_current, mcl_future = 1, 2  # <sys/mman.h>
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(mcl_current | mcl_future) != 0:
        return f"memory not locked ({os.strerror(ctypes.get_errno())})"
    return "memory locked"


def pin(pid: int, cpus) -> bool:
    """Every thread of process ``pid`` (0: this one) onto ``cpus``; False
    where the OS refused or the process is gone. ``sched_setaffinity`` moves
    one thread; threads a process started before (a monitor, a writer) keep
    their CPUs unless each is moved."""
    tasks = f"/proc/{pid or os.getpid()}/task"
    try:
        tids = [int(t) for t in os.listdir(tasks)]
    except OSError:
        return False
    moved = False
    for tid in tids:
        try:
            os.sched_setaffinity(tid, set(cpus))
            moved = True
        except (OSError, ValueError):
            pass  # a thread that ended meanwhile, or a CPU a cpuset forbids
    return moved


def device_interrupts(path: str = "/proc/interrupts") -> dict[int, int]:
    """Per CPU, the interrupts its devices raised since boot (the numbered
    lines of /proc/interrupts: disks, network, consoles; not the timer or
    the CPUs' own); {} where the file cannot be read."""
    try:
        lines = open(path).read().splitlines()
    except OSError:
        return {}
    if not lines:
        return {}
    cpus = [int(c[3:]) for c in lines[0].split() if c.startswith("CPU")]
    counts = dict.fromkeys(cpus, 0)
    for line in lines[1:]:
        head, _, rest = line.partition(":")
        if not head.strip().isdigit():
            continue
        fields = rest.split()
        for cpu, field in zip(cpus, fields):
            if field.isdigit():
                counts[cpu] += int(field)
    return counts


def quiet_cpu(cpus, interrupts: dict[int, int] | None = None) -> int:
    """Of ``cpus``, the one whose devices raised the fewest interrupts (a
    disk's completions run on the CPU that takes them, ahead of any thread);
    the lowest-numbered of those on a tie."""
    counts = device_interrupts() if interrupts is None else interrupts
    return min(sorted(cpus), key=lambda c: counts.get(c, 0))
