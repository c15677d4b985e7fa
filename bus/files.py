"""Files the tools write are written atomically: a temporary file beside the
target, flushed, synced and renamed into place, so an interrupted run never
leaves a half-written result under the final name."""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

from bus.errors import BusError


#: the largest input text file the tools read (a design, a weight matrix, a sweep file is a few KB)
MAX_INPUT_BYTES = 1 << 20


class UnreadableFile(BusError, ValueError):
    """An input file that is not a small regular text file: names it and why."""

    exit_code = 2


def read_input_bytes(path, what: str, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a small input file. A directory, a FIFO, a device
    (/dev/zero) or a file over ``max_bytes`` is refused with the file and
    ``what`` it should be named, before anything is read that could block or
    fill the memory."""
    import stat

    path = pathlib.Path(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise UnreadableFile(f"{path}: cannot read ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO, socket or device)"
        raise UnreadableFile(f"{path}: {kind}; {what} is a regular file")
    if st.st_size > max_bytes:
        raise UnreadableFile(f"{path}: {st.st_size} bytes; {what} is at most {max_bytes} bytes")
    try:
        with open(path, "rb") as f:
            return f.read(max_bytes + 1)
    except OSError as e:
        raise UnreadableFile(f"{path}: cannot read ({e.strerror})") from None


def read_input(path, what: str, max_bytes: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of a small input file (:func:`read_input_bytes`); bytes
    that are not UTF-8 are refused with the file named."""
    data = read_input_bytes(path, what, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise UnreadableFile(f"{path}: not UTF-8 text ({e.reason} at byte {e.start}); expected {what}") from None


def fresh_output(path) -> pathlib.Path:
    """Make ``path`` safe to open for writing in an output folder: a symbolic
    link (to a file outside the folder, say), a FIFO, socket or device
    already there under the name is removed, so that the writer makes a new
    regular file in the folder instead of writing through it (a FIFO would
    also block the open). A regular file is left to be truncated."""
    import stat

    path = pathlib.Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path
    if stat.S_ISLNK(st.st_mode) or not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        os.unlink(path)
    return path


@contextlib.contextmanager
def atomic_write(path: pathlib.Path, mode: str = "w"):
    """Write to a temporary file beside ``path``, then rename it into place."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:  # from the first call after mkstemp: a signal's handler runs at a call, and must find the file covered
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it 0600; a result file is read by others too
        with os.fdopen(fd, mode) as f:
            fd = None  # the file object owns it now
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if fd is not None:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


class FolderBusy(BusError, ValueError):
    """Another run is writing the folder (names it and the process)."""

    exit_code = 2


class RunState:
    """What a run says about itself in its folder's ``manifest.json``."""

    def __init__(self, path: pathlib.Path, command: str, settings: dict | None):
        import time

        self.path, self.command, self.settings = path, command, settings or {}
        self.started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.completed: bool | None = None  # None: decided by how the block ends
        self.reason: str | None = None

    def write(self, completed: bool, reason: str | None, finished: bool) -> None:
        import json
        import time

        files = sorted(p for p in self.path.iterdir() if p.is_file() and not p.name.startswith(".")
                       and p.name != MANIFEST)
        data = {"command": self.command, "completed": completed, "reason": reason, "started": self.started,
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z") if finished else None, "pid": os.getpid(),
                "settings": self.settings,
                "files": {p.name: p.stat().st_size for p in files}}
        with atomic_write(self.path / MANIFEST) as f:
            json.dump(data, f, indent=2, default=str)
            f.write("\n")


MANIFEST = "manifest.json"


def signal_of(e: KeyboardInterrupt) -> str:
    """The signal that raised ``e``: "SIGTERM" (hil.cli raises
    KeyboardInterrupt("SIGTERM") for it) or "SIGINT". One raised inside a
    codec (a zip member's name being decoded, say) comes back remade with the
    codec's words, the original as its cause: that one is read."""
    while isinstance(e.__cause__, KeyboardInterrupt):
        e = e.__cause__
    return "SIGTERM" if str(e) == "SIGTERM" else "SIGINT"


@contextlib.contextmanager
def run_folder(path, command: str, settings: dict | None = None):
    """Own the folder ``path`` for one run.

    * An exclusive lock (``.lock``, ``flock``): a second run into the same
      folder is refused with :class:`FolderBusy`, naming the first one's pid.
    * ``manifest.json`` says ``"completed": false, "reason": "running"`` from
      the start, so a folder of a run that crashed or was killed is never
      taken for a complete one; at the end it lists the files and says
      whether the run completed and, if not, why (the body may set
      ``state.completed`` and ``state.reason``; an exception or an interrupt
      sets them)."""
    import fcntl

    path = pathlib.Path(path)
    path.mkdir(parents=True, exist_ok=True)
    lock_path = path / ".lock"
    lock = open(fresh_output(lock_path), "a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read().strip() or "?"
        lock.close()
        raise FolderBusy(f"{path}: another run (pid {holder}) is writing this folder; wait for it or choose "
                         f"another --out") from None
    lock.seek(0)
    lock.truncate()
    lock.write(str(os.getpid()))
    lock.flush()
    state = RunState(path, command, settings)
    try:
        state.write(False, "running", finished=False)
        try:
            yield state
        except KeyboardInterrupt as e:
            state.write(False, f"interrupted ({signal_of(e)})", finished=True)
            raise
        except BaseException as e:
            state.write(False, f"failed: {type(e).__name__}: {e}", finished=True)
            raise
        completed = True if state.completed is None else state.completed
        state.write(completed, None if completed else (state.reason or "not completed"), finished=True)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock_path)
        lock.close()
