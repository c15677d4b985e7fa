"""The root of every error the project raises on purpose, and the bus's own.

Every package has one root (:class:`BusError` here,
``firmware_model.errors.FirmwareError``, ``plant_fmu.errors.PlantFmuError``,
``hil.errors.HilError``), each under :class:`FlexarmError`; each leaf also
inherits the builtin it is a kind of (``ValueError`` for bad input,
``RuntimeError`` for a failure), as python-can's ``CanTimeoutError(CanError,
TimeoutError)``. The class carries what the command line does with it: its
exit code (2 bad input, 1 a failure) and the label its message starts with
(``hil COMMAND: LABEL: message``)."""

from __future__ import annotations


class FlexarmError(Exception):
    """An error of the project: ``exit_code`` and ``label`` say how ``hil`` reports it."""

    exit_code = 1
    label = "error"



class BusError(FlexarmError):
    """The root of the bus package's errors."""
