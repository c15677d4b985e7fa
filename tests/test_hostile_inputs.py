"""bench/hostile_inputs.py's table in the suite: every bad file and option
it holds (gain tables, scenarios, captures no reader can parse, suite files,
options) refused with exit 2, a message that names the file, field or
option, and no traceback. Here each runs through ``hil.cli.main`` in this
process (the benchmark starts a process for each and times it): an
exception that escapes ``main`` is the traceback a user would have seen."""

import contextlib
import importlib.util
import io
import pathlib

from hil.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _cases(folder: pathlib.Path) -> list[tuple[str, str, list[str], str]]:
    spec = importlib.util.spec_from_file_location("hostile_inputs", ROOT / "bench" / "hostile_inputs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.cases(folder)


def _wrong(argv: list[str], words: str) -> str | None:
    """None where ``hil argv`` is refused as the table wants (exit 2, ``words`` said, no traceback), else what
    it did."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as e:  # argparse's own refusals
            code = e.code
    said = err.getvalue() + out.getvalue()  # validate-gains reports an unreadable table in its report
    if code == 2 and "Traceback" not in said and words.lower() in said.lower():
        return None
    return f"exit {code}: {said.strip()[-300:]!r} (wants {words!r})"


def test_every_hostile_input_is_refused_by_name(tmp_path, monkeypatch):
    cases = _cases(tmp_path)
    monkeypatch.chdir(tmp_path)
    bad = [f"{cls} / {name}: {why}" for cls, name, argv, words in cases if (why := _wrong(argv, words))]
    assert bad == [], "\n".join(bad)
    # every class of the table tried, all of it (the count docs/RELIABILITY.md gives)
    assert {c[0] for c in cases} == {"gain table", "scenario file", "capture file", "test suite", "test option",
                                      "option"}
    assert len(cases) >= 149, len(cases)


def test_the_check_fails_what_is_not_refused_by_name(tmp_path, monkeypatch):
    """The negative control: a command with nothing wrong, and a refusal
    that does not say the word asked for, are both counted as wrong."""
    cases = _cases(tmp_path)
    monkeypatch.chdir(tmp_path)
    argv = next(argv for cls, name, argv, words in cases if name == "latency")  # firmware run TABLE --latency -1
    assert _wrong(argv, "--latency") is None
    assert _wrong(argv, "--no-such-option") is not None
    assert _wrong(argv[:3] + ["--quiet"], "--latency").startswith("exit 0")
