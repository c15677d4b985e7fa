"""``hil``: the flexarm-hil command line.

Exit codes: 0 success (or PASS), 1 failure (or FAIL), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from hil import __version__
from hil.commands import discover


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop emulation for the firmware of a 2-DOF flexible-joint arm.",
        epilog="Run 'hil COMMAND --help' for the options of a command. Exit codes: 0 ok, 1 failed, 2 bad input.",
    )
    ap.add_argument("--version", action="version", version=f"flexarm-hil {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in discover():
        p = sub.add_parser(name, help=mod.HELP, description=mod.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return ap


def _terminate(signum, frame):
    raise KeyboardInterrupt("SIGTERM")


def main(argv: list[str] | None = None) -> int:
    import signal

    # SIGTERM stops a command the way Ctrl-C does: files closed, temporary files removed, the run
    # folder's manifest saying so (the rig's processes put handlers of their own in its place)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        code = _main(argv)
    except KeyboardInterrupt as e:  # before a command started (while importing, say)
        print(f"hil: interrupted ({str(e) or 'SIGINT'})", file=sys.stderr)
        from hil.signals import interrupted_exit_code

        code = interrupted_exit_code(e)
    if code in (130, 143) and argv is None:  # as the program, not called from Python
        _exit_interrupted(code)
    return code


def _exit_interrupted(code: int) -> None:
    """End the program now with ``code``. An interrupt that lands while a C
    extension runs Python code (importing scipy, say) leaves CPython's
    unhandled-interrupt mark set even though it was caught, and the
    interpreter would end by killing itself with SIGINT (status -2) instead
    of this code. Everything the command opened in a context manager or a
    finally block is closed by now; what waits for the interpreter's exit
    (atexit: the FMU a sweep keeps open for its points, which os._exit would
    leave extracted in $TMPDIR) is run here, and the standard streams are
    flushed."""
    import atexit
    import os

    try:
        atexit._run_exitfuncs()  # each handler's error is printed and passed over by atexit itself
    except BaseException:  # noqa: BLE001 - a second interrupt here must not stop the exit
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _main(argv: list[str] | None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "_run", None):
        ap.print_help()
        return 2
    import importlib

    from hil.signals import held_signals, interrupted_exit_code

    # the libraries the command loads, imported with the signals held: an interrupt raised inside a C extension's
    # import can leave it half imported, and a library that tries an optional import in a bare `except:` swallows
    # it (the command then ran on to exit 0). Each command module names its own (IMPORTS: names, or a function of
    # the options that gives them), so that a short command loads only what it uses
    names = getattr(sys.modules[args._run.__module__], "IMPORTS", ("numpy",))
    with held_signals():
        for name in names(args) if callable(names) else names:
            importlib.import_module(name)

    try:
        return int(args._run(args) or 0)
    except BrokenPipeError:  # the reader went away (`hil ... --json | head`): end quietly, as Unix tools do
        _quiet_stdout()
        return 0
    except KeyboardInterrupt as e:
        print(f"hil {args.command}: interrupted ({str(e) or 'SIGINT'})", file=sys.stderr)
        return interrupted_exit_code(e)
    except Exception as e:
        kind = _known_error(e)
        if kind is None:
            raise
        code, label = kind
        print(f"hil {args.command}: {label}: {e}", file=sys.stderr)
        return code


#: (module, class, exit code, what the message starts with); a class is looked up only in a module the command
#: already imported (an error of a module never imported cannot have been raised), so that a short command does
#: not import the numerical stack to be ready for errors it cannot meet
KNOWN_ERRORS = (
    ("hil.errors", "InputError", 2, "error"),
    ("hil.scenario", "ScenarioError", 2, "error"),
    ("plant_fmu.fmu", "PlantError", 1, "plant error"),
    ("firmware_model.cref", "CReferenceError", 1, "C reference"),
    ("firmware_model.pil", "PilError", 1, "processor in the loop"),
    ("hil.native", "EngineError", 1, "native engine"),
    ("bus.transports", "TransportError", 2, "bus"),  # the bus of --interface / --channel cannot be opened here
    ("builtins", "ValueError", 2, "error"),
    ("builtins", "OSError", 2, "error"),
)


def _known_error(e: Exception) -> tuple[int, str] | None:
    """(exit code, label) of an error the CLI reports in a line, or None."""
    for module, name, code, label in KNOWN_ERRORS:
        m = sys.modules.get(module)
        if m is not None and isinstance(e, getattr(m, name)):
            return code, label
    return None


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not
    raise again on the closed pipe."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
