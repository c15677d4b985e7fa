"""One module per ``hil`` sub-command. Each defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; :func:`discover` finds them."""

from __future__ import annotations

import importlib
import pkgutil


def discover():
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            yield info.name.replace("_", "-"), importlib.import_module(f"{__name__}.{info.name}")
