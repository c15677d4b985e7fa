"""The root of the firmware model's errors (:class:`bus.errors.FlexarmError`
says how the tree is built)."""

from bus.errors import FlexarmError


class FirmwareError(FlexarmError):
    """The root of the firmware model's errors."""
