"""Controller back-ends: whatever computes the DAC codes fits one slot, as a
python-can transport fits ``BusABC``.

A back-end implements :class:`Backend`: ``set_reference``, ``reset`` and
``tick(counts, rates) -> (code1, code2)``, and declares what it can do in
class attributes instead of being probed:

* ``name``: how it is chosen (``create(name, ...)``, ``--backend NAME``);
* ``has_stats``: it keeps :class:`firmware_model.firmware.TickStats`
  (peaks, saturations) in ``.stats``, which the validation reads;
* ``in_process``: it runs in this process (an MCU on a real bus does not: the
  rig's plant node talks to it through frames only);
* ``reads_drive``: it takes the plant's frames, so a board with current sense
  sends it the drivers' read-back too: ``tick(counts, rates, drive)``.

Registered back-ends:

* ``python``: the emulator (:mod:`firmware_model.firmware`), with statistics;
* ``c``: the C reference through ctypes (:mod:`firmware_model.cref`), what the
  MCU runs, about ten times faster;
* ``pil``: the Cortex-M4 build of the same C on an emulated Cortex-M4
  (:mod:`firmware_model.pil`, ``make firmware-arm``): the machine code that
  would be flashed, with a cycle budget per tick.
"""

from __future__ import annotations

import abc
import importlib
from typing import Sequence

BACKENDS = {"python": ("firmware_model.firmware", "Firmware"), "c": ("firmware_model.cref", "CFirmware"),
            "pil": ("firmware_model.pil", "PilFirmware")}


class Backend(abc.ABC):
    """One controller: raw sensor words in, raw DAC codes out."""

    name: str = "?"
    has_stats: bool = False
    in_process: bool = True
    reads_drive: bool = False

    @abc.abstractmethod
    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """The link set points (the motors' are the same angles)."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Power-on state: integrators and velocity filters at zero."""

    @abc.abstractmethod
    def tick(self, counts: Sequence[int], rates: Sequence[int] | None = None) -> tuple[int, int]:
        """One sample: four encoder counts (and four rate words) to two DAC codes."""

    def rearm(self) -> None:
        """Leaving the node's safe state (the tick did not run while the counts
        moved): the velocity estimator primed again and its filters cleared,
        the integrators kept. A controller that owns its own node (a board on
        the bus) re-arms itself: nothing to do here."""

    table = None  # the gain table it was given (None: bare float64 gains)

    def check_gains(self, table) -> str | None:
        """None if the back-end can switch to this gain table, else why not."""
        return f"the {self.name} back-end cannot take another gain table"

    def set_gains(self, table) -> None:
        """Another gain table from the next tick on, the integrators carried
        over (:func:`firmware_model.firmware.carried_integrators`)."""
        raise NotImplementedError(self.check_gains(table))

    def state_words(self) -> list[int]:
        """The last tick's state vector as 32-bit words (XCP measurement)."""
        return [0] * 10

    def events(self) -> tuple[int, int, int, int] | None:
        """Counts since reset of (commands clipped at I_max, integrator clamps,
        saturated state conversions, overflowed products), what the status
        frame's flags report; None where the back-end keeps none."""
        return None


class EmulatorConstants:
    """For a back-end whose constants the emulator computes (``self._py``, a
    :class:`firmware_model.firmware.Firmware`): its gain table and what it can
    switch to are the emulator's."""

    @property
    def table(self):
        return self._py.table

    def check_gains(self, table) -> str | None:
        return self._py.check_gains(table)


def create(name: str, config, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0) -> Backend:
    """A controller back-end by name (see ``BACKENDS``)."""
    try:
        module, cls = BACKENDS[name]
    except KeyError:
        raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {name!r}") from None
    return getattr(importlib.import_module(module), cls)(config, gains, theta1_rad, theta2_rad)
