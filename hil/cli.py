"""``hil``: the flexarm-hil command line.

Exit codes: 0 success (or PASS), 1 failure (or FAIL), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from hil.commands import discover


def version() -> str:
    """The installed distribution's version (its metadata, not a constant kept beside it)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("flexarm-hil")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


class _Version(argparse.Action):
    """``--version``: the version read when asked (reading the metadata costs every other command 20 ms)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser.exit(message=f"flexarm-hil {version()}\n")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The command's text as written; each option's default shown from its
    value (as cantools' ``ArgumentDefaultsHelpFormatter``), never typed into
    its help: an option whose default is derived from others has the default
    None and its help says how it is derived."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "%(default)" in text or not action.option_strings or d is None or d is False or d is argparse.SUPPRESS \
                or (isinstance(d, (list, tuple)) and not d) or isinstance(action, argparse._VersionAction):
            return text
        shown = f"{d:g}" if isinstance(d, float) else str(d)
        return f"{text} (default: {shown.replace('%', '%%')})"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``hil`` parser with every command's options; with ``only`` (a
    command's name), that command's alone, the others listed by name and
    help (what one ``hil COMMAND`` and ``hil --help`` need: the rest is not
    built)."""
    ap = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop emulation for the firmware of a 2-DOF flexible-joint arm.",
        epilog="Run 'hil COMMAND --help' for the options of a command. Exit codes: 0 ok, 1 failed, 2 bad input, "
               "3 a rig run that completed but is not a clean pass, 128 + N stopped by signal N.",
    )
    ap.add_argument("--version", action=_Version, help="show the installed version and exit")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in discover():
        p = sub.add_parser(name, help=mod.HELP, description=mod.__doc__, formatter_class=HelpFormatter)
        if only is None or name == only:
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    _every_parser_formats(ap)
    return ap


def _every_parser_formats(parser: argparse.ArgumentParser) -> None:
    """A command's own sub-commands (``hil firmware run``, ``hil gains flash``) show their defaults too."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub.formatter_class = HelpFormatter
                _every_parser_formats(sub)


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
        from bus.files import signal_of

        print(f"hil: interrupted ({signal_of(e)})", file=sys.stderr)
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
    words = sys.argv[1:] if argv is None else argv
    ap = build_parser(only=next((w for w in words if not w.startswith("-")), ""))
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
    module = sys.modules[args._run.__module__]

    def declared(name: str, default):  # a module attribute, or a function of the options that gives it
        value = getattr(module, name, default)
        return value(args) if callable(value) else value

    # a command that writes and reads no MF4 (MDF = False) starts without asammdf, which python-can would import
    # with itself (bus.transports.without_mdf)
    if not declared("MDF", True):
        from bus.transports import without_mdf

        without_mdf()
    with held_signals():
        for name in declared("IMPORTS", ("numpy",)):
            importlib.import_module(name)

    try:
        return int(args._run(args) or 0)
    except BrokenPipeError:  # the reader went away (`hil ... --json | head`): end quietly, as Unix tools do
        _quiet_stdout()
        return 0
    except KeyboardInterrupt as e:
        from bus.files import signal_of

        print(f"hil {args.command}: interrupted ({signal_of(e)})", file=sys.stderr)
        return interrupted_exit_code(e)
    except Exception as e:
        kind = _known_error(e)
        if kind is None:
            raise
        code, label = kind
        print(f"hil {args.command}: {label}: {e}", file=sys.stderr)
        return code


def _known_error(e: Exception) -> tuple[int, str] | None:
    """(exit code, label) of an error the CLI reports in a line, or None: an
    error of the project's tree (:mod:`bus.errors`) by its class; any other
    ValueError or OSError is bad input."""
    from bus.errors import FlexarmError

    if isinstance(e, FlexarmError):
        return e.exit_code, e.label
    if isinstance(e, (ValueError, OSError)):
        return 2, "error"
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


#: the width the generated reference is laid out at (argparse otherwise follows the terminal)
REFERENCE_COLUMNS = 100


def command_words() -> list[list[str]]:
    """Every command line the reference has a section for: ``["hil"]``, ``["hil", "run"]``, ..."""
    out: list[list[str]] = []

    def walk(parser, words):
        out.append(words)
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, [*words, name])

    walk(build_parser(), ["hil"])
    return out


def reference() -> str:
    """docs/reference/cli.md: ``hil --help`` and every ``hil COMMAND [SUBCOMMAND] --help``,
    as the parser prints them at :data:`REFERENCE_COLUMNS` columns (``make cli-reference``
    writes it; a test fails when the file is stale)."""
    import os

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(REFERENCE_COLUMNS)
    try:
        ap = build_parser()
        parts = ["# Command-line reference", "",
                 "Generated from the parser (`make cli-reference`): each command's `--help`, with every option's "
                 "true default. Exit codes, the same for every command ([exit codes](exit-codes.md)): 0 ok, 1 "
                 "failed, 2 bad input (named: file, line, field or option), 3 a `hil run` that completed but is not "
                 "a clean pass, 128 + N stopped by signal N (130 Ctrl-C, 143 SIGTERM).", ""]

        def walk(parser, words):
            parts.extend([f"## {' '.join(words)}", "", "```text", parser.format_help().rstrip(), "```", ""])
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    for name, sub in action.choices.items():
                        walk(sub, [*words, name])

        walk(ap, ["hil"])
        return "\n".join(parts)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


if __name__ == "__main__":
    sys.exit(main())
