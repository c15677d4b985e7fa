"""One module per ``hil`` sub-command. Each defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; :func:`discover` finds them.
A command turns its options into settings and calls the packages below;
the modules whose names start with ``_`` hold the options several commands
share.

May import: every package of ``hil`` but :mod:`hil.cli`."""

from __future__ import annotations

import importlib
import pkgutil

#: what opening the plant FMU loads: fmpy; the XML parser it imports to read the model description (a C
#: extension); the cp437 codec, which zipfile imports the first time it decodes an entry's name (an interrupt
#: inside that import came out as "decoding with 'cp437' codec failed (KeyboardInterrupt)", and once a command
#: ran on to exit 0); uuid (the variables table). Named in the IMPORTS of the commands that open the FMU, so that
#: an interrupt during these imports is held too
FMU_LIBRARIES = ("fmpy", "lxml.etree", "encodings.cp437", "uuid")


def discover():
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            yield info.name.replace("_", "-"), importlib.import_module(f"{__name__}.{info.name}")
