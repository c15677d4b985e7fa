"""SIGINT and SIGTERM held for a while: the signal is noted (and an optional
callback told), not acted on, and raised again for the handler that was
there when the block ends. Two places need it:

* ``hil.cli`` while the libraries every command loads are imported: an
  interrupt raised inside a C extension's import can leave it half imported,
  and a library that tries an optional import inside ``try: ... except:``
  swallows it (the command then ran on and exited 0);
* the native engine (``hil.engine.native``) while it runs: raised inside a ctypes
  tick callback, the exception is printed and dropped by ctypes, the signal
  lost.

Blocking the signals with ``pthread_sigmask`` is not enough: the thread pool
numpy's BLAS starts at import does not block them, the kernel may deliver a
signal to one of those threads, and CPython then runs the Python handler in
the main thread all the same. So the Python handlers are what is replaced. A
signal the process ignores stays ignored; off the main thread nothing
changes.
"""

from __future__ import annotations

import signal
import threading

NAMES = ("SIGINT", "SIGTERM")


def interrupted_exit_code(e: KeyboardInterrupt) -> int:
    """The exit code of a command stopped by ``e``: 128 + the signal, 143
    for SIGTERM (hil.cli raises KeyboardInterrupt("SIGTERM") for it), 130
    for Ctrl-C."""
    from bus.files import signal_of

    return 143 if signal_of(e) == "SIGTERM" else 130


class held_signals:
    """``with held_signals(on_signal=None): ...``: the signals are noted
    (``.caught``) and ``on_signal(signum)`` called; raised again on leaving."""

    def __init__(self, on_signal=None):
        self.on_signal = on_signal
        self.caught: list[int] = []
        self._saved: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for name in NAMES:
                sig = getattr(signal, name)
                old = signal.getsignal(sig)
                if old in (signal.SIG_IGN, None):
                    continue
                self._saved[sig] = old
                signal.signal(sig, self._note)
        return self

    def _note(self, signum, frame):
        self.caught.append(signum)
        if self.on_signal is not None:
            self.on_signal(signum)

    def __exit__(self, *exc):
        for sig, old in self._saved.items():
            signal.signal(sig, old)
        if self.caught:
            signal.raise_signal(self.caught[0])  # the restored handler acts on it now
        return False
