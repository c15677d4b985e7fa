"""The rig's timing on a host that is quiet, busy with CPU work, and busy
writing to the disk: a 10 s `hil run` with its defaults under each, and what
its summary says of the host (stolen time, kernel time for other processes, stalls of 1 ms or more and how many
fell where the host stole time, whether the figures are marked). The quiet
run, in the same invocation, is the baseline.

    .venv/bin/python bench/bench_host.py [--seconds 10] [--disk-gb 3] [--json]

CPU load: two processes spinning at normal priority (as many as this
machine's CPUs). Disk load: one process writing --disk-gb GB in 64 MB
blocks, each followed by fdatasync, into a temporary folder, removed after.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _disk_writer(folder: str, gb: float) -> str:
    return ("import os, sys\n"
            f"path = os.path.join({folder!r}, 'fill.bin')\n"
            "block = os.urandom(64 << 20)\n"
            "with open(path, 'wb') as f:\n"
            f"    for _ in range(int({gb} * 16)):\n"
            "        f.write(block); f.flush(); os.fdatasync(f.fileno())\n"
            "os.unlink(path)\n")


@contextlib.contextmanager
def load(kind: str, tmp: str, gb: float):
    procs = []
    if kind == "cpu":
        procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    elif kind == "disk":
        procs = [subprocess.Popen([sys.executable, "-c", _disk_writer(tmp, gb)])]
    time.sleep(1.0 if procs else 0.0)
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(os.path.join(tmp, "fill.bin"))


def run(seconds: float, out: pathlib.Path) -> dict:
    r = subprocess.run([sys.executable, "-m", "hil", "run", "--duration", repr(seconds), "--out", str(out),
                        "--quiet", "--no-lockstep"], capture_output=True, text=True, cwd=ROOT)
    s = json.loads((out / "summary.json").read_text())
    h = s["host"]
    return {"exit_code": r.returncode, "verdict": s["verdict"]["status"], "on_time_percent": round(s["on_time_percent"], 2),
            "overruns": s["overruns"], "late_max_us": round(s["tick_lateness_us"]["max"]),
            "steal_s": h["steal"].get("steal_s"), "others_kernel_s": h["steal"].get("others_kernel_s"),
            "stalls": h["stall_count"], "stalls_in_steal_windows": h["stalls_in_steal_windows"],
            "marked": h["interfered"],
            "safe_entries": s["watchdogs"]["controller_safe_entries"] or 0,
            "command_timeouts": s["watchdogs"]["command_timeouts"] or 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--disk-gb", type=float, default=3.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory(dir=ROOT / "build") as tmp:
        for kind in ("quiet", "cpu", "disk"):
            with load(kind, tmp, args.disk_gb):
                rows[kind] = run(args.seconds, pathlib.Path(tmp) / kind)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    keys = list(rows["quiet"])
    print("| host | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for kind, r in rows.items():
        print(f"| {kind} | " + " | ".join(str(r[k]) for k in keys) + " |")


if __name__ == "__main__":
    main()
