"""Controller back-ends, chosen by name: the same interface (``set_reference``,
``reset``, ``tick(counts, rates) -> codes``) whatever computes the codes.

* ``python``: the emulator (:mod:`firmware_model.firmware`), with statistics
  (peaks, saturations) the validation reads;
* ``c``: the C reference through ctypes (:mod:`firmware_model.cref`), what the
  MCU runs, about ten times faster.

An MCU on a real bus is a third kind of back-end (``bus/``).
"""

from __future__ import annotations

import importlib

BACKENDS = {"python": ("firmware_model.firmware", "Firmware"), "c": ("firmware_model.cref", "CFirmware")}


def create(name: str, config, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0):
    """A controller back-end by name (``python`` or ``c``)."""
    try:
        module, cls = BACKENDS[name]
    except KeyError:
        raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {name!r}") from None
    return getattr(importlib.import_module(module), cls)(config, gains, theta1_rad, theta2_rad)
