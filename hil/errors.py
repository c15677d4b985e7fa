"""The root of the hil package's errors, :class:`HilError` (the tree is
drawn in :mod:`bus.errors`), and the checks of output paths every command
makes before any work. Bad user input (a file, field, option or value) is
:class:`InputError` and exits with code 2."""

from bus.errors import FlexarmError


class HilError(FlexarmError):
    """The root of the hil package's errors."""


class InputError(HilError, ValueError):
    """Bad input from the user: names the file, field, option or value."""

    exit_code = 2


def check_output_file(path, option: str) -> None:
    """Refuse, before any work, an output file that cannot be written: a
    folder, a path under a file, a missing or read-only folder."""
    import os
    import pathlib

    path = pathlib.Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder, not a file")
    parent = path.parent
    for up in (parent, *parent.parents):
        if up.exists():
            if not up.is_dir():
                raise InputError(f"{option} {path}: {up} is a file, not a folder")
            break
    if parent.exists() and not os.access(parent, os.W_OK):
        raise InputError(f"{option} {path}: the folder {parent} is not writable")
    if parent.is_dir():  # the results are written beside it and renamed in place: try that (/proc refuses it)
        import tempfile

        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=parent)
        except OSError as e:
            raise InputError(f"{option} {path}: cannot write in {parent} ({e.strerror})") from None
        os.close(fd)
        os.unlink(tmp)


def check_output_folder(path, option: str = "--out") -> None:
    """Refuse, before any work, an output folder that is a file or lies under one."""
    import pathlib

    path = pathlib.Path(path)
    for up in (path, *path.parents):
        if up.exists():
            if not up.is_dir():
                raise InputError(f"{option} {path}: {up} is a file, not a folder")
            break
