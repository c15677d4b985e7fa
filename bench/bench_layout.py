"""The cost of the code's layout: whole commands of this checkout against
another commit's (the baseline, by default the commit before the packages
by concern, a9b6092), alternating, in one run.

    .venv/bin/python bench/bench_layout.py [--base a9b6092] [--repeat 5] [--rig-s 10] [--only WORDS] [--json]

The baseline is checked out into a temporary worktree with this checkout's
build/ (the same C sources: the FMUs, the C reference, the engine) and run
with this venv's Python, its packages first on PYTHONPATH. For each command,
the median and best wall time over ``--repeat`` alternating pairs:

* ``hil --help`` and ``hil run --help`` (the parser: every command module);
* ``hil firmware run TABLE --scenario vibration --json`` (20 s of 4.2 in the
  native engine; the run's real-time factor from its JSON);
* ``hil validate-gains TABLE`` (all five checks);
* ``hil sweep`` of 40 points of 4.2 on 2 workers;
* ``hil run --duration S --no-lockstep``: on-time ticks from its summary
  (the rig at real-time pace: a figure of the host as much as of the code).

The ratio is this checkout's over the baseline's: 1.00 is no change.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _worktree(base: str, into: pathlib.Path) -> pathlib.Path:
    tree = into / "base"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), base], cwd=ROOT, check=True,
                   capture_output=True)
    shutil.copytree(ROOT / "build", tree / "build", symlinks=True)
    for f in (tree / "build").rglob("*"):  # newer than the checkout's sources, which are these sources
        if f.is_file():
            f.touch()
    return tree


def _run(tree: pathlib.Path, argv: list[str], cwd: pathlib.Path) -> tuple[float, subprocess.CompletedProcess]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hil", *argv], capture_output=True, text=True, cwd=cwd, env=env)
    return time.perf_counter() - t0, r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="a9b6092", help="the baseline commit")
    ap.add_argument("--repeat", type=int, default=5, help="alternating pairs per command")
    ap.add_argument("--rig-s", type=float, default=10.0, help="seconds of each hil run")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--only", metavar="WORDS", help="only the commands whose name holds these words (e.g. help)")
    args = ap.parse_args()
    scratch = pathlib.Path(tempfile.mkdtemp(prefix="bench-layout-"))
    base = _worktree(args.base, scratch)
    try:
        table = scratch / "q31.bin"
        _, r = _run(ROOT, ["gains", "export", "--format", "q31", "--out", str(table)], scratch)
        assert r.returncode == 0, r.stderr
        sweep = scratch / "s.toml"
        sweep.write_text('name = "s"\nscenario = "vibration"\nhorizon_s = 20\n[axes]\n'
                         'latency_ticks = {start = 0, stop = 3.9, step = 0.1}\n')
        commands = {
            "hil --help": ["--help"],
            "hil run --help": ["run", "--help"],
            "hil firmware run TABLE --scenario vibration": ["firmware", "run", str(table), "--scenario", "vibration",
                                                            "--json", "--quiet"],
            "hil validate-gains TABLE": ["validate-gains", str(table), "--quiet"],
            "hil sweep, 40 points of 20 s, 2 workers": ["sweep", str(sweep), "--workers", "2", "--quiet", "--out",
                                                        "{out}"],
            f"hil run --duration {args.rig_s:g}": ["run", "--duration", repr(args.rig_s), "--quiet", "--no-lockstep",
                                                   "--out", "{out}"],
        }
        rows = []
        for name, argv in commands.items():
            if args.only and args.only not in name:
                continue
            times = {"this": [], "base": []}
            extra = {"this": [], "base": []}
            for i in range(args.repeat):
                for side, tree in (("this", ROOT), ("base", base)) if i % 2 == 0 else (("base", base), ("this", ROOT)):
                    out = scratch / f"out-{side}-{i}"
                    shutil.rmtree(out, ignore_errors=True)
                    wall, r = _run(tree, [a.replace("{out}", str(out)) for a in argv], scratch)
                    if r.returncode not in (0, 3):
                        raise SystemExit(f"{side}: hil {' '.join(argv)} exited {r.returncode}: {r.stderr[-500:]}")
                    times[side].append(wall)
                    if argv[0] == "firmware":
                        extra[side].append(json.loads(r.stdout)["real_time_factor"])
                    elif argv[0] == "run" and "--duration" in argv:
                        extra[side].append(json.loads((out / "summary.json").read_text())["on_time_percent"])
            row = {"command": name}
            for side in ("this", "base"):
                row[f"{side}_median_s"] = round(statistics.median(times[side]), 3)
                row[f"{side}_best_s"] = round(min(times[side]), 3)
                if extra[side]:
                    row[f"{side}_{'real_time_factor' if argv[0] == 'firmware' else 'on_time_percent'}"] = \
                        round(statistics.median(extra[side]), 2)
            row["ratio_median"] = round(row["this_median_s"] / row["base_median_s"], 3)
            rows.append(row)
            if not args.json:
                print(f"{name:<48} this {row['this_median_s']:7.3f} s  base {row['base_median_s']:7.3f} s  "
                      f"ratio {row['ratio_median']:.3f}  "
                      + " ".join(f"{k}={v}" for k, v in row.items() if k.endswith(("factor", "percent"))),
                      flush=True)
        if args.json:
            print(json.dumps({"base": args.base, "repeat": args.repeat, "rows": rows}, indent=2))
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
