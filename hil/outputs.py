"""What every command writes, written one way: JSON (:func:`write_json`,
numpy scalars and arrays as JSON numbers and lists, :func:`json_safe` for
inf and nan) and PNG figures (:func:`pyplot`, :func:`save_png`), each file
atomically (:func:`bus.files.atomic_write`), so an interrupted command never
leaves half a result. Imports only ``bus`` and :mod:`hil.signals`."""

from __future__ import annotations

import json
import math
import pathlib

from bus.files import atomic_write


def json_default(o):
    """``json.dump``'s ``default``: numpy scalars and arrays as JSON numbers and lists."""
    import numpy as np

    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: pathlib.Path, data) -> None:
    """``data`` as indented JSON in ``path``, written atomically."""
    with atomic_write(path) as f:
        json.dump(data, f, indent=2, default=json_default)
        f.write("\n")


def json_safe(obj):
    """Replace inf/nan (not JSON) by strings, recursively."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else "-inf" if obj < 0 else "nan"
    return obj


def pyplot():
    """matplotlib.pyplot on the Agg backend, imported the first time with
    SIGINT and SIGTERM held (:mod:`hil.signals`): an interrupt landing in one
    of matplotlib's C extensions while it initialises ended its import with
    "ImportError: initialization failed", a traceback instead of the
    command's clean stop (seen once in a SIGTERM to a sweep as it drew its
    maps). Held, the signal is raised as soon as the import is done."""
    import sys

    if "matplotlib.pyplot" not in sys.modules:
        from hil.signals import held_signals

        with held_signals():
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot  # noqa: F401
    return sys.modules["matplotlib.pyplot"]


def save_png(fig, path: pathlib.Path, dpi: int = 110) -> pathlib.Path:
    """``fig`` laid out and written to ``path`` as PNG (atomically), then closed."""
    plt = pyplot()
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)
    plt.close(fig)
    return path
