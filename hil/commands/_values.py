"""Option value types that refuse what cannot be meant: argparse names the
option and exits 2 (``argument --duration: expected ...``)."""

from __future__ import annotations

import argparse
import math
import os


def number(low: float, high: float, unit: str = "", low_open: bool = False, whole: bool = False):
    """A finite number in [low, high] (``low_open``: (low, high]), or a whole one."""
    def parse(text: str):
        try:
            v = int(text) if whole else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {'whole ' if whole else ''}number, got {text!r}") from None
        if not math.isfinite(v) or v > high or v < low or (low_open and v == low):
            lo = f"({_num(low)}" if low_open else f"[{_num(low)}"
            raise argparse.ArgumentTypeError(f"expected a number in {lo}, {_num(high)}]{' ' + unit if unit else ''}, "
                                             f"got {text}")
        return v

    parse.__name__ = "number"
    return parse


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def seconds(high: float = 86_400.0):
    """A duration in s: finite, > 0."""
    return number(0.0, high, "s", low_open=True)


def cpu(text: str) -> int:
    """A CPU this process may run on."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a CPU number, got {text!r}") from None
    allowed = sorted(os.sched_getaffinity(0))
    if n not in allowed:
        raise argparse.ArgumentTypeError(f"CPU {n} is not one this process may use ({', '.join(map(str, allowed))})")
    return n


def text(what: str):
    """A non-empty string."""
    def parse(value: str) -> str:
        if not value.strip():
            raise argparse.ArgumentTypeError(f"expected {what}, got an empty string")
        return value

    parse.__name__ = "text"
    return parse


def add_pool(p, what: str) -> None:
    """``--workers N`` and ``--dask ADDRESS``: where the independent runs of a command go
    (:func:`hil.campaigns.pool.run_all`); :func:`workers` resolves the default."""
    p.add_argument("--workers", type=number(1, 256, whole=True), metavar="N",
                   help=f"{what} in parallel on N worker processes (default: one per core)")
    p.add_argument("--dask", type=text("a scheduler address"), metavar="ADDRESS",
                   help=f"run the {what} on a dask.distributed scheduler, e.g. tcp://127.0.0.1:8786")


def workers(args) -> int:
    """--workers, or one per core this process may use."""
    if args.workers is not None:
        return args.workers
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
