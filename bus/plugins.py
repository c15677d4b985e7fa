"""Other packages' entry points, read once a process.

A team plugs its own controller back-end (``flexarm_hil.backends``,
:mod:`firmware_model.backends`) or transport (``flexarm_hil.transports``,
:mod:`bus.transports`) into the suite as python-can takes its interfaces
(``can.interface``): by an entry point in its package's metadata. Reading the
metadata of every installed distribution is the slow part (tens of ms), so
it is read at most once a process, and only where a registry is asked for a
name it may not hold.
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def _installed():
    from importlib.metadata import entry_points

    return entry_points()


def entry_points(group: str) -> tuple:
    """The installed entry points of ``group`` (importlib.metadata's)."""
    return tuple(_installed().select(group=group))
