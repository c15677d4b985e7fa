"""The capture node's loop (``hil capture``): every frame on the bus into a
:class:`bus.capture.Capture` (and to any other listener, such as the live
decoder), flushed every 100 ms, until its stop; then what is still queued
for it, within :data:`DRAIN_MAX_S`."""

from __future__ import annotations

import time

#: at the stop, how long the capture may take to write what is still queued for it (a socket's queue: seconds of
#: frames on a slow host)
DRAIN_MAX_S = 30.0
FLUSH_EVERY_S = 0.1


def run_node(bus, listeners, stop, duration_s: float | None = None, on_ready=None, flush=None) -> None:
    """Receive from ``bus`` until ``stop`` (or ``duration_s``), giving each
    frame to every listener (a ``can.Listener``: called with the message);
    ``flush`` every :data:`FLUSH_EVERY_S`. Stopped, it takes what is still
    queued in the socket (the last frames of the run: a capture on a slow
    host runs seconds behind the bus) before it returns; frames that reached
    the bus after the stop are not the run's."""
    if on_ready:
        on_ready()
    end = time.time() + duration_s if duration_s else None
    next_flush = time.time() + FLUSH_EVERY_S
    from bus.transports import poll

    while not stop.requested and (end is None or time.time() < end):
        msg = poll(bus)  # not woken by each frame: the nodes' CPU never waits for this one's to wake
        if msg is not None:
            for listener in listeners:
                listener(msg)
        if flush is not None and time.time() >= next_flush:
            flush()
            next_flush = time.time() + FLUSH_EVERY_S
    stopped_at = time.time()
    drain_end = stopped_at + DRAIN_MAX_S
    while time.time() < drain_end and (msg := bus.recv(0.0)) is not None:
        if msg.timestamp > stopped_at:
            break
        for listener in listeners:
            listener(msg)


def describe(contract, msg) -> str:
    """A frame as one line: time, ID, length, bytes, and its name and signals through the DBC."""
    from bus import frames as F

    head = f"{msg.timestamp:.6f} {msg.arbitration_id:03X} [{msg.dlc}] {bytes(msg.data).hex(' ')}"
    try:
        name, values = contract.decode(msg.arbitration_id, bytes(msg.data))
    except F.FrameError as e:
        return f"{head}  ! {e}"
    sig = " ".join(f"{k}={v}" for k, v in values.items() if k != "crc")
    return f"{head}  {name} {sig}"
