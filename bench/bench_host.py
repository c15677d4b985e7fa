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

from _common import rig_run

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
    f = rig_run(seconds, out)
    return {"exit_code": f["exit_code"], "verdict": f["verdict"], "on_time_percent": round(f["on_time_percent"], 2),
            "overruns": f["overruns"], "late_max_us": round(f["tick_lateness_us"]["max"]), "steal_s": f["steal_s"],
            "others_kernel_s": f["others_kernel_s"], "stalls": f["stalls"],
            "stalls_in_steal_windows": f["stalls_in_steal_windows"], "marked": f["host_interfered"],
            "safe_entries": f["false_safe_entries"], "command_timeouts": f["false_command_timeouts"]}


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
