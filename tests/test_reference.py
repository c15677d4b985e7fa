"""The generated command reference (docs/reference/cli.md) is current: it
equals what the parser prints for every command, and what the program
itself prints for `hil COMMAND --help`."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

from hil.cli import REFERENCE_COLUMNS, command_words, reference

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "reference" / "cli.md"


def test_the_reference_is_current():
    assert PAGE.read_text() == reference() + "\n", "docs/reference/cli.md is stale: run `make cli-reference`"


def _section(text: str, title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n\n```text\n(.*?)\n```$", text, re.S | re.M)
    assert m, title
    return m.group(1)


@pytest.mark.parametrize("words", [w[1:] for w in command_words()], ids=lambda w: " ".join(w) or "hil")
def test_the_reference_is_what_the_program_prints(words):
    env = {**os.environ, "COLUMNS": str(REFERENCE_COLUMNS)}
    r = subprocess.run([sys.executable, "-m", "hil", *words, "--help"], capture_output=True, text=True, env=env,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert _section(PAGE.read_text(), " ".join(["hil", *words])) == r.stdout.rstrip()


def test_every_command_has_a_section():
    from hil.commands import discover

    text = PAGE.read_text()
    names = [name for name, _ in discover()]
    assert len(names) >= 15
    assert len(command_words()) >= 25  # the parametrization above holds every command line, not a few
    for name in names:
        assert f"\n## hil {name}\n" in text, name
