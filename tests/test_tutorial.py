"""docs/tutorial/index.md, run from its own text: every `hil` line of its
``sh`` blocks, in the page's order, from the root of a scratch copy of the
checkout (the files git tracks; this checkout's .venv and build), in a
network namespace of its own (the rig's default UDP port is then private to
it). A command exits 0 unless its line ends in ``# exit N``. A ``text``
block right after a command is what it prints: each of its lines, other
than ``...``, must be a line of the command's output (``...`` inside a line
stands for any text). A line that ends in ``&`` runs in the background, as a
reader would run it in a second terminal: its block then runs as one shell
script in one namespace, each line's exit code read from the script's own
record. Only the page's first block (the set-up, which make test has done)
may hold lines that are not `hil` commands. With FLEXARM_DOC_PICTURES=DIR
(`make pictures`) the pictures the page shows are copied there from what
its commands drew."""

from __future__ import annotations

import json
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


def blocks(text: str) -> list[tuple[list[str], list[str]]]:
    """(the commands, the lines of the text block after them, or []) for each sh block but the first."""
    found = list(re.finditer(r"^```(\w*)\n(.*?)^```\n", text, flags=re.S | re.M))
    out: list[tuple[list[str], list[str]]] = []
    sh_seen = 0
    for i, b in enumerate(found):
        if b.group(1) != "sh":
            continue
        sh_seen += 1
        if sh_seen == 1:
            continue  # the set-up
        lines = [ln for ln in b.group(2).splitlines() if ln.strip()]
        bad = [ln for ln in lines if not ln.startswith("hil ")]
        assert not bad, f"{PAGE.name}: a command the test would not run: {bad}"
        expected: list[str] = []
        nxt = found[i + 1] if i + 1 < len(found) else None
        if nxt is not None and nxt.group(1) == "text" and not text[b.end():nxt.start()].strip():
            expected = [ln.strip() for ln in nxt.group(2).splitlines() if ln.strip() and ln.strip() != "..."]
        out.append((lines, expected))
    return out


def steps(text: str) -> list[tuple[str, list[str]]]:
    """(command, the lines the page shows it prints, or []) for each command, in the page's order."""
    return [(ln, expected if j == len(lines) - 1 else []) for lines, expected in blocks(text)
            for j, ln in enumerate(lines)]


def _allowed(command: str) -> tuple[int, ...]:
    said = re.search(r"#\s*exit (\d+)\s*$", command)
    return (int(said.group(1)),) if said else (0, 3) if command.startswith(MAY_BE_NOT_CLEAN) else (0,)


def _script(lines: list[str]) -> str:
    """One shell script for a block with background lines: each line's exit code echoed as ``__rc N CODE``
    (a background line's once it has ended, its output in ``bg-N.txt``)."""
    out, waits = ["ip link set lo up"], []
    for n, ln in enumerate(lines):
        if ln.rstrip().endswith("&"):
            out.append(f"{ln.rstrip()[:-1]} > bg-{n}.txt 2>&1 & p{n}=$!")
            waits.append(f"wait $p{n}; echo \"__rc {n} $?\"")
        else:
            out.append(f"{ln}\necho \"__rc {n} $?\"")
    return "\n".join(out + waits) + "\n"


def test_the_page_has_the_steps_it_promises():
    """The parser finds the commands: the negative control for the run below (a page whose blocks it
    missed would pass there having run nothing)."""
    s = steps(PAGE.read_text())
    names = [c.split()[1] for c, _ in s]
    assert names == ["design", "gains", "validate-gains", "firmware", "sweep", "run", "replay", "view", "test",
                     "design", "gains", "run", "gains"], names
    assert sum(1 for _, e in s if e) == 7  # seven commands whose output the page shows
    assert sum(1 for c, _ in s if c.endswith("&")) == 1  # the rig the flash goes into
    assert _matches("gains-v3: ... of 7 cases", "gains-v3: 6 passed of 7 cases")
    assert not _matches("gains-v3: ... of 7 cases", "gains-v3: 6 passed of 8 cases")
    with pytest.raises(AssertionError, match="would not run"):
        steps("```sh\nmake\n```\n```sh\nrm -rf runs\n```\n")


def _shows(command: str, expected: list[str], stdout: str) -> None:
    printed = [ln.strip() for ln in stdout.splitlines()]
    missing = [ln for ln in expected if not any(_matches(ln, p) for p in printed)]
    assert not missing, (command, missing, stdout[:2000])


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
    ran, background = 0, ""
    for lines, expected in blocks(PAGE.read_text()):
        if not any(ln.rstrip().endswith("&") for ln in lines):
            for j, command in enumerate(lines):
                r = subprocess.run([*netns, "sh", "-c", f"ip link set lo up && {command}"], cwd=tree, env=env,
                                   capture_output=True, text=True, timeout=600)
                assert r.returncode in _allowed(command), (command, r.returncode, r.stdout[-1500:],
                                                           r.stderr[-1500:])
                assert "Traceback" not in r.stderr, (command, r.stderr[-2000:])
                _shows(command, expected if j == len(lines) - 1 else [], r.stdout)
                ran += 1
            continue
        r = subprocess.run([*netns, "sh", "-c", _script(lines)], cwd=tree, env=env, capture_output=True,
                           text=True, timeout=600)
        codes = dict(map(int, m.groups()) for m in re.finditer(r"^__rc (\d+) (\d+)$", r.stdout, flags=re.M))
        assert sorted(codes) == list(range(len(lines))), (lines, r.stdout[-2000:], r.stderr[-2000:])
        for n, command in enumerate(lines):
            said = (tree / f"bg-{n}.txt").read_text() if command.rstrip().endswith("&") else ""
            assert codes[n] in _allowed(command), (command, codes[n], r.stdout[-1500:], said[-1500:])
            ran += 1
        assert "Traceback" not in r.stderr, r.stderr[-2000:]
        _shows(lines[-1], expected, r.stdout)
        background = r.stdout
    assert ran == 13
    # what the page says each step leaves behind
    assert (tree / "gains.bin").stat().st_size > 0 and (tree / "check.png").stat().st_size > 0
    assert (tree / "runs" / "tutorial-sweep" / "SUMMARY.md").exists()
    rig = tree / "runs" / "tutorial-rig"
    for name in ("summary.json", "capture.log", "capture.asc", "capture.blf", "capture.csv", "capture.mf4",
                 "rig.png"):
        assert (rig / name).exists(), name
    # the flash went into the running loop: the switch tick the command printed is the rig's own record
    flash = json.loads((tree / "runs" / "tutorial-flash" / "summary.json").read_text())
    switched = re.search(r"the loop runs it from tick (\d+)", background)
    assert switched and flash["controller"]["switch_tick"] == int(switched.group(1)) > 0, background[-1500:]
    assert flash["controller"]["ecu_page"] == 1 and flash["controller"]["safe_entries"] == 0
    assert flash["controller"]["missed_ticks"] == 0 and flash["completed"]
    # the negative control of --design: held against the paper's gains, the retuned table fails validation
    r = subprocess.run(["hil", "gains", "flash", "retuned.bin", "--interface", "virtual"], cwd=tree, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "retuned.bin FAILS validate-gains (check 2" in r.stderr, (r.stdout, r.stderr)
    pictures = os.environ.get("FLEXARM_DOC_PICTURES")
    if pictures:
        for src, name in (("check.png", "validate.png"), ("runs/tutorial-rig/rig.png", "rig.png"),
                          ("runs/tutorial-sweep/map_latency_ms_period_ms_spectral_radius.png", "sweep.png")):
            shutil.copy2(tree / src, pathlib.Path(pictures) / name)
    from junitparser import JUnitXml

    cases = {c.name: c for s in JUnitXml.fromfile(str(tree / "runs" / "tutorial-junit.xml")) for c in s}
    assert len(cases) == 8 and [n for n, c in cases.items() if not c.is_passed] == ["LAT-MAP[latency_ms=55]"]
