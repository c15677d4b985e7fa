"""The root of the plant FMU's errors (:class:`bus.errors.FlexarmError`
says how the tree is built)."""

from bus.errors import FlexarmError


class PlantFmuError(FlexarmError):
    """The root of the plant FMU's errors."""
