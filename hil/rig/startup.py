"""How a node that ``hil run`` starts (``--supervised``) tells it is set up,
waits for the word to go, and stops when its supervisor is gone.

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
import os
import select
import signal
import sys
import threading

READY = "READY"
GO = "GO"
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


#: the prefix of the folder hil run gives its nodes as TMPDIR (hil/rig/supervisor.py)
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
