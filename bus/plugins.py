"""Other packages' entry points, read once a process.

A team plugs its own controller back-end (``flexarm_hil.backends``,
:mod:`firmware_model.backends`) or transport (``flexarm_hil.transports``,
:mod:`bus.transports`) into the suite as python-can takes its interfaces
(``can.interface``): by an entry point in its package's metadata.

importlib.metadata reads them; importing it is the slow part (about 20 ms,
a fifth of ``hil run --help``), so a look at the installed distributions'
``entry_points.txt`` files comes first: only where one of them names a
group of ours (or a path entry is not a folder, such as a zipped egg, which
the look cannot see into) is importlib.metadata asked, once a process.
"""

from __future__ import annotations

import functools
import os
import sys

#: the prefix of every entry-point group of this project
GROUP_PREFIX = "flexarm_hil."


def _may_have_ours() -> bool:
    """False only where no installed distribution can declare an entry point of ours."""
    for entry in sys.path:
        folder = entry or "."
        if not os.path.isdir(folder):
            if os.path.exists(folder):  # a zip on the path: only importlib.metadata can tell
                return True
            continue
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            if name.endswith((".dist-info", ".egg-info")):
                try:
                    with open(os.path.join(folder, name, "entry_points.txt"), encoding="utf-8") as f:
                        if "[" + GROUP_PREFIX in f.read():
                            return True
                except OSError:
                    pass
    return False


@functools.lru_cache(maxsize=1)
def _installed():
    if not _may_have_ours():
        return None
    from importlib.metadata import entry_points

    return entry_points()


def entry_points(group: str) -> tuple:
    """The installed entry points of ``group`` (importlib.metadata's)."""
    found = _installed()
    return () if found is None else tuple(found.select(group=group))
