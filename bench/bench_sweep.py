"""Sweep throughput: points per minute for 10 s and 20 s scenarios, on 1 and
2 workers, and the parallel efficiency (the 1-worker time over twice the
2-worker time, measured in the same run).

    .venv/bin/python bench/bench_sweep.py [--points N] [--json]

Each point is a q31 firmware-in-the-loop run through the C back-end and the
rig's frames (no bus timing), a latency axis of N values. The 2-worker time
includes starting the worker processes (each opens its FMU once). A warm-up
point first (imports and the parent's FMU, paid once by any sweep); then
1 and 2 workers alternately, ``--repeat`` times. The host's speed drifts by
10 % and more within a minute (the same 16 points took 14.4 to 17.8 s on one
worker in three consecutive runs), so one pair can read 79 % or 96 %: the
efficiency is the median of the pairs' ratios, with their range; the
throughputs are the medians.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.campaigns import sweep as W  # noqa: E402


def sweep_file(folder: pathlib.Path, scenario: str, horizon_s: float, n: int) -> pathlib.Path:
    p = folder / f"{scenario}_{horizon_s:g}.toml"
    lat = ", ".join(f"{0.25 * i:g}" for i in range(n))
    p.write_text(f'name = "bench"\nscenario = "{scenario}"\nhorizon_s = {horizon_s}\nbackend = "c"\n'
                 f'[fixed]\nformat = "q31"\n[axes]\nlatency_ticks = [{lat}]\n')
    return p


def timed(path: pathlib.Path, out: pathlib.Path, workers: int) -> float:
    sweep = W.load(path)
    t = time.perf_counter()
    W.execute(sweep, out, workers=workers)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = []
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        for scenario in ("fixed-point", "vibration"):
            for horizon in (10.0, 20.0):
                path = sweep_file(d, scenario, horizon, args.points)
                if not res:  # warm-up: one short point
                    timed(sweep_file(d, scenario, 1.0, 1), d / "warm", 1)
                pairs = []
                for i in range(args.repeat):
                    pairs.append((timed(path, d / f"{scenario}{horizon}-1-{i}", 1),
                                  timed(path, d / f"{scenario}{horizon}-2-{i}", 2)))
                t1 = statistics.median(a for a, _ in pairs)
                t2 = statistics.median(b for _, b in pairs)
                eff = [a / (2 * b) for a, b in pairs]
                res.append({"scenario": scenario, "horizon_s": horizon, "points": args.points, "t1_s": t1, "t2_s": t2,
                            "points_per_min_1": 60 * args.points / t1, "points_per_min_2": 60 * args.points / t2,
                            "efficiency": statistics.median(eff), "efficiency_range": [min(eff), max(eff)],
                            "pairs": pairs})
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print("| scenario | horizon | 1 worker | 2 workers | speed-up | parallel efficiency (median, range) |\n"
          "|---|---|---|---|---|---|")
    for r in res:
        lo, hi = r["efficiency_range"]
        print(f"| {r['scenario']} | {r['horizon_s']:g} s | {r['points_per_min_1']:.1f} points/min | "
              f"{r['points_per_min_2']:.1f} points/min | {r['t1_s'] / r['t2_s']:.2f}x | {100 * r['efficiency']:.0f} % "
              f"({100 * lo:.0f}-{100 * hi:.0f} %) |")


if __name__ == "__main__":
    main()
