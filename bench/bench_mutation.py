"""How many of the mistakes one could make in a module the suite catches:
mutation testing with mutmut (3.x) of the modules whose mistakes a user
would not see (a frame packed one bit off, a margin with its sign turned,
an XCP answer of the wrong kind, a saturation one LSB short).

    .venv/bin/python bench/bench_mutation.py [--module NAME ...] [--max-children 2] [--json]
    .venv/bin/python bench/bench_mutation.py --module bus/frames.py --mutants 'bus.frames.x_frame_bits*'

For each module, in a scratch copy of this checkout (a git worktree of HEAD
with its working changes, its files not yet committed and this build/), mutmut mutates that one file and
runs, against each mutant, the tests of its own that cover the mutated
function (from the test files named in MODULES). A mutant is killed where a
test fails, survives where every test passes; "no tests" means no test runs
that function at all (tests/conftest.py empties the project's caches under
mutmut, so that a mutant builds its own contracts and tables rather than
using those the unmutated code built). The score is the share caught (killed; the tests'
process crashed: "segfault"; or it never ended: "timeout") of all mutants; the survivors are listed with
their change, for a person to read: equivalent
mutants (the same behaviour written another way) or a test to write.
mutmut is installed into the scratch venv's site (pip), not into the
project's dependencies: it is a tool of this benchmark only.
"""

from __future__ import annotations

import argparse
import collections
import fnmatch
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
MUTMUT = "mutmut==3.10.0"

#: the modules and the test files that check them
MODULES = {
    "bus/frames.py": ["tests/test_bus.py", "tests/test_properties.py", "tests/test_fd.py"],
    "hil/campaigns/testing/asserts.py": ["tests/test_testing.py"],
    "firmware_model/xcp.py": ["tests/test_xcp.py"],
    "firmware_model/fixedpoint.py": ["tests/test_fixedpoint.py", "tests/test_firmware.py"],
    "bus/capture.py": ["tests/test_capture.py", "tests/test_replay.py", "tests/test_bus.py", "tests/test_fd.py"],
    "hil/view/model.py": ["tests/test_view_model.py", "tests/test_view_index.py", "tests/test_replay.py",
                          "tests/test_fd.py"],
}


#: mutmut's verdicts that count as caught: a test failed, the tests' process crashed (a mutant that makes the
#: C library or the interpreter fall over is as visible as a failing assertion), or the tests never ended (mutmut
#: stops them at many times their unmutated duration: a suite that hangs fails CI's time limit, and mutation
#: tools such as Stryker count a timeout as detected for that reason)
DETECTED = ("killed", "segfault", "timeout")


def _scratch_copy(into: pathlib.Path) -> pathlib.Path:
    tree = into / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), "HEAD"], cwd=ROOT, check=True,
                   capture_output=True)
    diff = subprocess.run(["git", "diff", "HEAD"], cwd=ROOT, capture_output=True, check=True).stdout
    if diff:
        subprocess.run(["git", "apply"], cwd=tree, input=diff, check=True)
    new = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "-z"], cwd=ROOT, capture_output=True,
                         check=True).stdout.decode().split("\0")
    for name in filter(None, new):  # files not yet committed (a new test file) are part of the working state too
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, tree / name)
    shutil.copytree(ROOT / "build", tree / "build", symlinks=True)
    # the build is refused when older than its sources (firmware_model.cref.open_built_library), and the copies
    # mutmut makes of the tree give the sources new times: the scratch build is dated after any of them
    later = time.time() + 365 * 86400
    for p in (tree / "build").rglob("*"):
        if p.is_file() and not p.is_symlink():
            os.utime(p, (later, later))
    return tree


def _run_module(tree: pathlib.Path, module: str, tests: list[str], max_children: int,
                mutants: list[str] | None = None) -> dict:
    """mutmut over one module in ``tree``; returns its counts and survivors."""
    shutil.rmtree(tree / "mutants", ignore_errors=True)
    lines = "\n    ".join
    (tree / "setup.cfg").write_text(
        "[mutmut]\n"
        f"source_paths=\n    {lines(['bus', 'firmware_model', 'hil', 'plant_fmu'])}\n"
        f"only_mutate=\n    {module}\n"
        f"pytest_add_cli_args_test_selection=\n    {lines(tests)}\n"
        "pytest_add_cli_args=\n    -p no:cacheprovider\n    -m\n    not serial\n"
        f"also_copy=\n    {lines(['build', 'sweeps', 'examples', 'docs', 'bench'])}\n")
    env = {**os.environ, "PYTHONPATH": ""}
    run = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children),
                          *(mutants or [])], cwd=tree, capture_output=True, text=True, env=env)
    if "BadTestExecutionCommandsException" in run.stderr:  # the unmutated tests did not pass: no score to give
        sys.exit(f"bench_mutation: {module}: the tests {' '.join(tests)} do not pass unmutated under mutmut:\n"
                 + "\n".join(run.stderr.strip().splitlines()[-5:]))
    res = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=tree,
                         capture_output=True, text=True, env=env)
    statuses = collections.Counter()
    survivors = []
    for line in res.stdout.splitlines():
        name, _, status = line.strip().rpartition(": ")
        if not name or mutants and not any(fnmatch.fnmatchcase(name, m) for m in mutants):
            continue
        statuses[status] += 1
        if status not in DETECTED:
            shown = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=tree, capture_output=True,
                                   text=True, env=env).stdout
            change = [ln for ln in shown.splitlines() if ln[:1] in "+-" and ln[:3] not in ("+++", "---")]
            survivors.append({"mutant": name, "status": status, "change": change})
    total = sum(statuses.values())
    detected = sum(statuses[s] for s in DETECTED)
    return {"module": module, "tests": tests, "mutants": total, "statuses": dict(statuses),
            "score_percent": round(100.0 * detected / total, 1) if total else None,
            "survivors": survivors, "mutmut_exit": run.returncode,
            "mutmut_said": run.stdout.strip().splitlines()[-3:] + run.stderr.strip().splitlines()[-3:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", choices=list(MODULES), help="only these (default: all six)")
    ap.add_argument("--max-children", type=int, default=2, help="mutants tested at once")
    ap.add_argument("--mutants", nargs="+", metavar="GLOB",
                    help="only the mutants of these names (mutmut's, e.g. 'bus.frames.x_frame_bits*'), one module")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()
    if args.mutants and len(args.module or []) != 1:
        ap.error("--mutants needs one --module")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the scratch worktree removed on a kill too
    have = subprocess.run([sys.executable, "-m", "mutmut", "--version"], capture_output=True, text=True)
    if have.returncode != 0:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", MUTMUT], check=True)
    scratch = pathlib.Path(tempfile.mkdtemp(prefix="bench-mutation-"))
    rows = []
    try:
        tree = _scratch_copy(scratch)
        for module in args.module or list(MODULES):
            row = _run_module(tree, module, MODULES[module], args.max_children, args.mutants)
            rows.append(row)
            if not args.json:
                print(f"{module:<36} {row['mutants']:5d} mutants  {row['score_percent']} % killed  "
                      f"{row['statuses']}", flush=True)
                for s in row["survivors"]:
                    print(f"    {s['mutant']}: {s['status']}")
                    for line in s["change"]:
                        print(f"        {line.strip()}")
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(scratch / "tree")], cwd=ROOT, capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
