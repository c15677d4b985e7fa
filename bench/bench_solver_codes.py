"""The fast solver mode against the accurate one, in closed loop with the
firmware: how far the DAC codes and the errors part over the paper's
scenarios, for each number format (docs/explanation/solver.md, "What the fast mode
changes").

    .venv/bin/python bench/bench_solver_codes.py [--scenarios fixed-point,vibration,energy] [--json]

Each scenario runs whole with the paper's gains quantized to the format (C
back-end, native engine, latency 1 tick, 12-bit DACs, 14-bit encoders),
once with ``solver fast`` (2 steps a tick from 10 us) and once with
``solver accurate`` (adaptive Rodas4). Per pair: the ticks whose codes
differ, the largest code difference, the first tick where they part, the
link RMSE of each, and the difference of the two trajectories as check 5 of
``hil validate-gains`` measures it (the RMSE of the state difference over
the accurate run's tracking RMSE, worst element), with each mode's wall time.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_model import gains as G  # noqa: E402
from firmware_model.firmware import FirmwareConfig  # noqa: E402
from hil.design import paper  # noqa: E402
from hil.engine import scenario as S  # noqa: E402
from hil.engine.spec import RunSpec, run_spec  # noqa: E402
from plant_fmu import solver as P  # noqa: E402
from plant_fmu.fmu import PlantFMU  # noqa: E402

ELEMENTS = {"link1": 0, "link2": 2, "motor1": 4, "motor2": 6}
FORMATS = ("q31", "q15", "float32", "float64")


def pair(plant, sc, fmt: str) -> dict:
    k = paper.K_AUG
    table = None if fmt == "float64" else G.quantize(k, fmt, sc.period_s)
    cfg = FirmwareConfig(fmt=fmt, period_s=sc.period_s)
    runs, walls = {}, {}
    for name, mode in (("fast", P.FAST), ("accurate", P.ACCURATE)):
        spec = RunSpec(sc, table, cfg, "c", solver_substeps=mode.substeps, solver_first_step_s=mode.first_step_s)
        t = time.perf_counter()
        runs[name], _ = run_spec(spec, plant)
        walls[name] = time.perf_counter() - t
    a, b = runs["fast"], runs["accurate"]
    n = min(len(a.codes), len(b.codes))
    diff = np.abs(a.codes[:n] - b.codes[:n])
    parted = np.flatnonzero(np.any(diff > 0, axis=1))
    m = min(len(a.run.x), len(b.run.x))
    d = a.run.x[:m] - b.run.x[:m]
    ref_rmse = b.run.metrics()["rmse"]
    ratio = {el: float(np.sqrt(np.mean(d[:, i] ** 2))) / ref_rmse[el] for el, i in ELEMENTS.items()}
    worst = max(ratio, key=ratio.get)
    return {"scenario": sc.name, "format": fmt, "ticks": n, "completed": [a.completed, b.completed],
            "ticks_codes_differ_percent": 100.0 * parted.size / n, "max_code_difference": int(diff.max(initial=0)),
            "first_parting_tick": int(parted[0]) if parted.size else None,
            "rmse_link_fast": [a.run.metrics()["rmse"][el] for el in ("link1", "link2")],
            "rmse_link_accurate": [ref_rmse[el] for el in ("link1", "link2")],
            "difference_over_tracking_rmse": ratio[worst], "worst_element": worst,
            "wall_s": walls}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default="fixed-point,vibration,energy")
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = []
    with PlantFMU(fmi_version=3) as plant:
        for name in args.scenarios.split(","):
            sc = S.load(name)
            for fmt in args.formats.split(","):
                res.append(pair(plant, sc, fmt))
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print("| scenario | format | ticks with other codes | largest code difference | first parting tick | "
          "link RMSE fast / accurate | trajectory difference (check 5's measure) | wall fast / accurate |\n"
          "|---|---|---|---|---|---|---|---|")
    for r in res:
        f, a = r["rmse_link_fast"], r["rmse_link_accurate"]
        print(f"| {r['scenario']} | {r['format']} | {r['ticks_codes_differ_percent']:.1f} % | "
              f"{r['max_code_difference']} | {r['first_parting_tick']} | {f[0]:.5f}, {f[1]:.5f} / {a[0]:.5f}, "
              f"{a[1]:.5f} rad | {100 * r['difference_over_tracking_rmse']:.2f} % ({r['worst_element']}) | "
              f"{r['wall_s']['fast']:.2f} / {r['wall_s']['accurate']:.2f} s |")


if __name__ == "__main__":
    main()
