"""Exceptions of the hil tools. Bad user input (a file, field or value) is
:class:`InputError` and exits with code 2."""


class InputError(ValueError):
    """Bad input from the user: names the file, field or value."""
