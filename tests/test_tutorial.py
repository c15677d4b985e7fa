"""docs/tutorial/index.md, run from its own text: every `hil` line of its
``sh`` blocks, in the page's order, from the root of a scratch copy of the
checkout (the files git tracks; this checkout's .venv and build), in a
network namespace of its own (the rig's default UDP port is then private to
it). A command exits 0 unless its line ends in ``# exit N``. A ``text``
block right after a command is what it prints: each of its lines, other
than ``...``, must be a line of the command's output (``...`` inside a line
stands for any text). Only the
page's first block (the set-up, which make test has done) may hold lines
that are not `hil` commands."""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess

import pytest

from conftest import netns_argv

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "tutorial" / "index.md"
#: the commands a busy host may answer with exit 3 (completed, not a clean pass: docs/RELIABILITY.md)
MAY_BE_NOT_CLEAN = ("hil run",)

pytestmark = pytest.mark.serial  # the rig in real time


def steps(text: str) -> list[tuple[str, list[str]]]:
    """(command, the lines of the text block after it, or []) for each line of each sh block but the first."""
    blocks = list(re.finditer(r"^```(\w*)\n(.*?)^```\n", text, flags=re.S | re.M))
    out: list[tuple[str, list[str]]] = []
    sh_seen = 0
    for i, b in enumerate(blocks):
        if b.group(1) != "sh":
            continue
        sh_seen += 1
        if sh_seen == 1:
            continue  # the set-up
        lines = [ln for ln in b.group(2).splitlines() if ln.strip()]
        bad = [ln for ln in lines if not ln.startswith("hil ")]
        assert not bad, f"{PAGE.name}: a command the test would not run: {bad}"
        expected: list[str] = []
        nxt = blocks[i + 1] if i + 1 < len(blocks) else None
        if nxt is not None and nxt.group(1) == "text" and not text[b.end():nxt.start()].strip():
            expected = [ln.strip() for ln in nxt.group(2).splitlines() if ln.strip() and ln.strip() != "..."]
        for j, ln in enumerate(lines):
            out.append((ln, expected if j == len(lines) - 1 else []))
    return out


def test_the_page_has_the_steps_it_promises():
    """The parser finds the commands: the negative control for the run below (a page whose blocks it
    missed would pass there having run nothing)."""
    s = steps(PAGE.read_text())
    names = [c.split()[1] for c, _ in s]
    assert names == ["design", "gains", "validate-gains", "firmware", "sweep", "run", "replay", "test"], names
    assert sum(1 for _, e in s if e) == 5  # five commands whose output the page shows
    assert _matches("gains-v3: ... of 7 cases", "gains-v3: 6 passed of 7 cases")
    assert not _matches("gains-v3: ... of 7 cases", "gains-v3: 6 passed of 8 cases")
    with pytest.raises(AssertionError, match="would not run"):
        steps("```sh\nmake\n```\n```sh\nrm -rf runs\n```\n")


def _matches(shown: str, printed: str) -> bool:
    """A line the page shows against one printed: the same, where ``...`` inside it stands for any text."""
    return re.fullmatch(".*?".join(re.escape(part) for part in shown.split("...")), printed) is not None


def _scratch(tmp: pathlib.Path) -> pathlib.Path:
    tree = tmp / "checkout"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, tree / name)
    (tree / "build").symlink_to(ROOT / "build")
    return tree


def test_the_tutorial_runs_as_written(tmp_path):
    netns = netns_argv()
    if subprocess.run([*netns, "true"], capture_output=True).returncode != 0:
        pytest.skip("cannot make a network namespace (unshare --net)")
    tree = _scratch(tmp_path)
    env = {**os.environ, "PATH": f"{ROOT / '.venv' / 'bin'}{os.pathsep}{os.environ['PATH']}",
           "MPLBACKEND": "Agg"}
    ran = 0
    for command, expected in steps(PAGE.read_text()):
        r = subprocess.run([*netns, "sh", "-c", f"ip link set lo up && {command}"], cwd=tree, env=env,
                           capture_output=True, text=True, timeout=600)
        said = re.search(r"#\s*exit (\d+)\s*$", command)
        ok = (int(said.group(1)),) if said else (0, 3) if command.startswith(MAY_BE_NOT_CLEAN) else (0,)
        assert r.returncode in ok, (command, r.returncode, r.stdout[-1500:], r.stderr[-1500:])
        assert "Traceback" not in r.stderr, (command, r.stderr[-2000:])
        printed = [ln.strip() for ln in r.stdout.splitlines()]
        missing = [ln for ln in expected if not any(_matches(ln, p) for p in printed)]
        assert not missing, (command, missing, r.stdout[:2000])
        ran += 1
    assert ran == 8
    # what the page says each step leaves behind
    assert (tree / "gains.bin").stat().st_size > 0 and (tree / "check.png").stat().st_size > 0
    assert (tree / "runs" / "tutorial-sweep" / "SUMMARY.md").exists()
    rig = tree / "runs" / "tutorial-rig"
    for name in ("summary.json", "capture.log", "capture.asc", "capture.blf", "capture.csv", "capture.mf4",
                 "rig.png"):
        assert (rig / name).exists(), name
    from junitparser import JUnitXml

    cases = {c.name: c for s in JUnitXml.fromfile(str(tree / "runs" / "tutorial-junit.xml")) for c in s}
    assert len(cases) == 7 and [n for n, c in cases.items() if not c.is_passed] == ["LAT-MAP[latency_ms=55]"]
