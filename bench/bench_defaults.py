"""What a user waits for with no option given: whole commands, timed as a
user runs them, against the old defaults (the Python emulator and the
adaptive solver, one option away) in the same run.

    .venv/bin/python bench/bench_defaults.py [--repeat 3] [--sweep-points 1000] [--rig-runs 3] [--json]

* ``hil firmware run TABLE --scenario vibration``: the whole command's wall
  time and the run's own real-time factor (its JSON), against
  ``--backend python --solver accurate``;
* ``hil validate-gains TABLE`` (all five checks) against the same;
* ``hil --help`` and ``hil COMMAND --help`` for every command;
* ``hil run``: from the command's start to the first FA_SYNC in
  ``capture.log`` (its candump timestamps are the host's clock), with what
  the nodes took alone, one after the other (how the rig started before);
* ``hil sweep`` of N points of 20 s scenarios (4.2, no solver key) on 2
  workers, once with whole-tick latencies and once with fractional ones (a
  fractional latency splits each tick's plant step in two at the switching
  instant: twice the solver steps), against 20 points with ``solver =
  "accurate"`` scaled to N.

Times are medians over ``--repeat`` runs (the best is printed too); q31
table from ``hil gains export``. The machine's load is not controlled: run it
on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.campaigns import sweep as W  # noqa: E402

HIL = [sys.executable, "-m", "hil"]
OLD = ["--backend", "python", "--solver", "accurate"]  # the defaults before they became c and fast


def timed(argv: list[str], cwd=ROOT) -> tuple[float, subprocess.CompletedProcess]:
    t = time.perf_counter()
    r = subprocess.run(argv, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(argv)}: exit {r.returncode}\n{r.stderr[-2000:]}")
    return wall, r


def median_best(values: list[float]) -> dict:
    return {"median": statistics.median(values), "best": min(values), "runs": values}


def firmware_run(table: pathlib.Path, repeat: int) -> dict:
    out = {}
    for name, extra in (("default", []), ("old default", OLD)):
        walls, rtf = [], []
        for _ in range(repeat):
            wall, r = timed([*HIL, "firmware", "run", str(table), "--scenario", "vibration", "--json", "--quiet",
                             *extra])
            walls.append(wall)
            rtf.append(json.loads(r.stdout)["real_time_factor"])
        out[name] = {"wall_s": median_best(walls), "real_time_factor": statistics.median(rtf)}
    return out


def validate(table: pathlib.Path, repeat: int) -> dict:
    out = {}
    for name, extra in (("default", []), ("old default", OLD)):
        out[name] = {"wall_s": median_best([timed([*HIL, "validate-gains", str(table), "--quiet", *extra])[0]
                                            for _ in range(repeat)])}
    return out


def helps(repeat: int) -> dict:
    from hil.commands import discover

    out = {"hil --help": median_best([timed([*HIL, "--help"])[0] for _ in range(repeat)])["median"]}
    for name, _ in discover():
        out[f"hil {name} --help"] = median_best([timed([*HIL, name, "--help"])[0] for _ in range(repeat)])["median"]
    return out


def _first_sync_s(capture_log: pathlib.Path, start_s: float) -> float:
    from bus import frames as F

    sync = f"{F.Contract().frame_id(F.SYNC):03X}#"
    with open(capture_log) as f:
        for line in f:
            if sync in line:
                return float(line[1:line.index(")")]) - start_s
    raise SystemExit(f"{capture_log}: no FA_SYNC")


def _alone_ready_s(argv: list[str]) -> float:
    """A node started by itself (--ready): seconds to READY."""
    t = time.time()
    p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for line in p.stdout:
            if line.strip() == "READY":
                return time.time() - t
        raise SystemExit(f"{' '.join(argv)}: no READY")
    finally:
        p.terminate()
        p.wait(10)


def rig(runs: int, folder: pathlib.Path) -> dict:
    first = []
    for i in range(runs):
        out = folder / f"rig{i}"
        t = time.time()
        timed([*HIL, "run", "--duration", "2", "--no-lockstep", "--out", str(out), "--quiet"])
        first.append(_first_sync_s(out / "capture.log", t))
    # the nodes alone, one after the other, as the supervisor started them before (the plant waits for a
    # controller heartbeat: the controller runs beside it)
    capture = _alone_ready_s([*HIL, "capture", "--out", str(folder / "cap"), "--ready", "--duration", "5"])
    ctrl = subprocess.Popen([*HIL, "controller", "--ready", "--duration", "8"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    t = time.time()
    ctrl.stdout.readline()
    controller = time.time() - t
    plant = _alone_ready_s([*HIL, "plant", "--ready", "--duration", "1", "--out", str(folder / "plant")])
    ctrl.terminate()
    ctrl.wait(10)
    return {"first_sync_s": median_best(first), "alone_ready_s": {"capture": capture, "controller": controller,
                                                                  "plant": plant},
            "alone_one_after_another_s": capture + controller + plant}


def sweep(points: int, folder: pathlib.Path) -> dict:
    """N points of 4.2 on 2 workers, no solver key: whole-tick latencies (0 to 49 ticks by N / 50 disturbance
    amplitudes) and fractional ones (a latency axis in 0.05-tick steps), against 20 whole-tick points with
    solver = "accurate" scaled to N."""
    amps = max(1, points // 50)
    whole = (f"latency_ticks = {{start = 0, stop = 49, step = 1}}\n"
             f"disturbance_amplitude_rad = {{start = 0.05, stop = {0.05 + 0.001 * (amps - 1):.3f}, step = 0.001}}\n")
    frac = "latency_ticks = [" + ", ".join(f"{0.05 * i:.2f}" for i in range(points)) + "]\n"
    res = {}
    for name, axes, extra in (("whole-tick latencies", whole, ""), ("fractional latencies", frac, ""),
                              ("accurate", "latency_ticks = [" + ", ".join(str(i) for i in range(20)) + "]\n",
                               'solver = "accurate"\n')):
        path = folder / f"sweep_{name.split()[0]}.toml"
        path.write_text(f'name = "bench"\nscenario = "vibration"\n{extra}[fixed]\nformat = "q31"\n[axes]\n{axes}')
        n = len(W.load(path).points())
        wall, _ = timed([*HIL, "sweep", str(path), "--workers", "2", "--out", str(folder / f"out_{name.split()[0]}"),
                         "--quiet"])
        res[name] = {"points": n, "wall_s": wall, "s_per_point": wall / n, "scaled_s": wall / n * points}
    return res


def make_run(repeat: int) -> dict:
    """`make run` as a whole (the build already done), its run folders removed before each."""
    import shutil

    walls = []
    for _ in range(repeat):
        shutil.rmtree(ROOT / "runs" / "rig", ignore_errors=True)
        t = time.time()
        r = subprocess.run(["make", "run"], cwd=ROOT, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"make run: exit {r.returncode}\n{r.stderr[-2000:]}")
        walls.append(time.time() - t)
    return median_best(walls)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sweep-points", type=int, default=1000)
    ap.add_argument("--rig-runs", type=int, default=3)
    ap.add_argument("--only", choices=("firmware", "validate", "help", "rig", "sweep", "make"), action="append",
                    help="run only these parts (repeatable)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        table = d / "g.bin"
        timed([*HIL, "gains", "export", "--format", "q31", "--out", str(table)])
        parts = {"firmware": ("firmware_run", lambda: firmware_run(table, args.repeat)),
                 "validate": ("validate_gains", lambda: validate(table, args.repeat)),
                 "help": ("help_s", lambda: helps(args.repeat)), "rig": ("rig", lambda: rig(args.rig_runs, d)),
                 "sweep": ("sweep", lambda: sweep(args.sweep_points, d)),
                 "make": ("make_run_s", lambda: make_run(args.repeat))}
        res = {key: fn() for part, (key, fn) in parts.items() if not args.only or part in args.only}
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print("| command | default | old default (--backend python --solver accurate) | target |\n|---|---|---|---|")
    if "firmware_run" in res:
        f = res["firmware_run"]
        print(f"| `hil firmware run TABLE --scenario vibration`, whole command | {f['default']['wall_s']['median']:.2f} s "
              f"(best {f['default']['wall_s']['best']:.2f}) | {f['old default']['wall_s']['median']:.2f} s | <= 1.0 s |")
        print(f"| the same, the run itself | {f['default']['real_time_factor']:.0f}x real time | "
              f"{f['old default']['real_time_factor']:.0f}x | >= 200x |")
    if "validate_gains" in res:
        v = res["validate_gains"]
        print(f"| `hil validate-gains TABLE` | {v['default']['wall_s']['median']:.2f} s (best "
              f"{v['default']['wall_s']['best']:.2f}) | {v['old default']['wall_s']['median']:.2f} s | <= 3 s |")
    if "rig" in res:
        r = res["rig"]
        a = r["alone_ready_s"]
        print(f"| `hil run`: first FA_SYNC after the command's start | {r['first_sync_s']['median']:.2f} s (best "
              f"{r['first_sync_s']['best']:.2f}) | nodes alone one after another: "
              f"{r['alone_one_after_another_s']:.2f} s (capture {a['capture']:.2f}, controller "
              f"{a['controller']:.2f}, plant {a['plant']:.2f}) | <= 1.5 s |")
    if "sweep" in res:
        s = res["sweep"]
        for name in ("whole-tick latencies", "fractional latencies"):
            print(f"| `hil sweep`, {s[name]['points']} points of 20 s (4.2), {name}, 2 workers | "
                  f"{s[name]['wall_s']:.1f} s | {s['accurate']['scaled_s']:.0f} s (20 points with solver = "
                  f"\"accurate\", scaled) | <= 60 s |")
    if "help_s" in res:
        worst = max(res["help_s"].items(), key=lambda kv: kv[1])
        print(f"| `hil --help`, `hil COMMAND --help` (slowest) | {worst[1]:.2f} s ({worst[0]}) | | < 0.3 s |")
    if "make_run_s" in res:
        m = res["make_run_s"]
        print(f"| `make run` as a whole (build done) | {m['median']:.1f} s (best {m['best']:.1f}) | 38.8 s (7527f1c) "
              f"| <= 19.4 s |")

if __name__ == "__main__":
    main()
