"""The native lock-step engine against the Python loop (the baseline,
measured in the same run): a whole firmware-in-the-loop tick of scenarios
4.1 and 4.2 (FMU, q31 C tick, sensors, drivers, latency 1 tick,
disturbance), with the plant's accurate adaptive solver and with its graded
fixed steps (solver_substeps 2 or 3, first step 10 us); the cost split of the
native tick (solver, firmware, sensors, loop); the same tick behind the
timed CAN bus (hil/engine/bustime.py: the C node acting on each frame as it ends,
the plant's step split at each command's end); and a sweep of 20 s points
on two workers.

    .venv/bin/python bench/bench_engine.py [--points 1000] [--json]

Per-tick figures: best of 3 whole runs (4.1: 10 s, 4.2: 20 s of simulated
time; behind the bus 10 s of 4.2). The sweep: about --points points of 20 s of 4.2 (a quantization map:
encoder bits by DAC bits by velocity cut-off, 1 tick of latency, and its
float references), solver 2@10us, through `hil.campaigns.sweep.execute` with 2
workers, wall time including the workers' start. A fractional latency splits
every plant step at the command's arrival and doubles the solver's work.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

MODES = {"adaptive": (0, 0.0), "graded 2@10us": (2, 1e-5), "graded 3@10us": (3, 1e-5)}


def per_tick(runs: int = 3) -> list[dict]:

    from firmware_model import gains as G
    from firmware_model.backends import create
    from firmware_model.firmware import FirmwareConfig
    from hil.design import paper
    from hil.engine import scenario as S
    from hil.engine.lockstep import run_firmware_loop
    from hil.engine.native import run_native
    from hil.engine.spec import RunSpec, plant_params
    from plant_fmu.fmu import PlantFMU

    table = G.quantize(paper.K_AUG, "q31")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=1.0)
    rows = []
    with PlantFMU(fmi_version=3) as plant:
        for name in ("fixed-point", "vibration"):
            sc = S.load(name)
            for mode, (n_sub, first) in MODES.items():
                values = plant_params(RunSpec(sc, table, cfg, solver_substeps=n_sub, solver_first_step_s=first))
                best = {}
                for engine in ("python", "native"):
                    for _ in range(runs):
                        fw = create("c", cfg, table, sc.theta1_rad, sc.theta2_rad)
                        t = time.perf_counter()
                        if engine == "python":
                            lr = run_firmware_loop(plant, sc, fw, cfg, values)
                        else:
                            lr = run_native(plant, sc, fw, cfg, values, profile=True)
                        wall = time.perf_counter() - t
                        steps = plant.get(["solver_steps"])["solver_steps"]
                        if engine not in best or wall < best[engine][0]:
                            best[engine] = (wall, lr, steps)
                n = len(best["native"][1].codes)
                prof = best["native"][1].profile
                rows.append({
                    "scenario": name, "solver": mode, "ticks": n,
                    "python_us": best["python"][0] / n * 1e6, "native_us": best["native"][0] / n * 1e6,
                    "speedup": best["python"][0] / best["native"][0],
                    "real_time_factor": n * cfg.period_s / best["native"][0],
                    "solver_steps_per_tick": best["native"][2] / n,
                    "split_us": {"solver": prof["plant_s"] / n * 1e6, "firmware": prof["tick_s"] / n * 1e6,
                                 "sensors": prof["sense_s"] / n * 1e6,
                                 "loop": (prof["wall_s"] - prof["plant_s"] - prof["tick_s"] - prof["sense_s"]) / n
                                 * 1e6}})
    return rows


def bus_per_tick(runs: int = 3, horizon_s: float = 10.0) -> list[dict]:
    """10 s of 4.2 with the C node behind the timed bus at 1 Mbit/s and
    500 kbit/s (modelled latency 0: the bus's own), native against Python."""
    import dataclasses

    import numpy as np

    from firmware_model import gains as G
    from firmware_model.firmware import FirmwareConfig
    from hil.design import paper
    from hil.engine import scenario as S
    from hil.engine.lockstep import run_firmware_loop
    from hil.engine.native import run_native
    from firmware_model.backends import create_node
    from hil.engine.spec import RunSpec, plant_params
    from plant_fmu.fmu import PlantFMU

    table = G.quantize(paper.K_AUG, "q31")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    sc = dataclasses.replace(S.load("vibration"), horizon_s=horizon_s)
    rows = []
    with PlantFMU(fmi_version=3) as plant:
        for bitrate in (1_000_000, 500_000):
            for mode in ("adaptive", "graded 2@10us"):
                n_sub, first = MODES[mode]
                values = plant_params(RunSpec(sc, table, cfg, solver_substeps=n_sub, solver_first_step_s=first))
                best = {}
                for engine, run in (("python", run_firmware_loop), ("native", run_native)):
                    for _ in range(runs):
                        node = create_node("c", cfg, G.convert(table, "q31"), sc.theta1_rad, sc.theta2_rad)
                        t = time.perf_counter()
                        lr = run(plant, sc, node, cfg, values, bitrate=bitrate)
                        wall = time.perf_counter() - t
                        best[engine] = min(best.get(engine, wall), wall)
                n = len(lr.codes)
                rows.append({"bitrate": bitrate, "solver": mode, "ticks": n, "python_us": best["python"] / n * 1e6,
                             "native_us": best["native"] / n * 1e6, "speedup": best["python"] / best["native"],
                             "real_time_factor": n * cfg.period_s / best["native"],
                             "mean_latency_us": float(np.mean(lr.link.latency_s)) * 1e6,
                             "bus_load_percent": lr.link.load_percent})
    return rows


def sweep(points: int, workers: int = 2) -> dict:
    """A quantization map of ``points`` points (plus its float references):
    encoder bits by DAC bits by velocity cut-off, 1 tick of latency."""
    from hil.campaigns import sweep as W

    side = max(1, round(points ** (1 / 3)))
    enc = ", ".join(str(10 + i) for i in range(side))
    dac = ", ".join(str(8 + i % 9) for i in range(side)) if side <= 9 else ", ".join(str(6 + i) for i in range(side))
    cut = ", ".join(f"{100 + 25 * i:g}" for i in range(max(1, points // (side * side))))
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        path = d / "engine.toml"
        path.write_text(f'name = "engine"\nscenario = "vibration"\nhorizon_s = 20\nbackend = "c"\n'
                        f'solver_substeps = 2\nsolver_first_step_us = 10\n'
                        f'[fixed]\nformat = "q31"\nlatency_ticks = 1\n'
                        f'[axes]\nencoder_bits = [{enc}]\ndac_bits = [{dac}]\nvelocity_cutoff_hz = [{cut}]\n')
        s = W.load(path)
        points = len(s.points())
        t = time.perf_counter()
        res = W.execute(s, d / "out", workers=workers)
        wall = time.perf_counter() - t
    return {"points": points, "workers": workers, "horizon_s": 20.0, "wall_s": wall, "done": res["done"],
            "points_per_minute": points / wall * 60}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = per_tick()
    bus_rows = bus_per_tick()
    sw = sweep(args.points) if args.points else None
    out = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
           "per_tick": rows, "bus_per_tick": bus_rows, "sweep": sw}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print("a whole firmware-in-the-loop tick (FMU, q31 C tick, sensors, drivers, latency 1, disturbance), best of 3")
    for r in rows:
        s = r["split_us"]
        print(f"{r['scenario']:<12} {r['solver']:<14} Python {r['python_us']:6.1f} us  native {r['native_us']:5.2f} us "
              f"({r['speedup']:4.1f}x, {r['real_time_factor']:4.0f}x real time)  {r['solver_steps_per_tick']:5.2f} "
              f"solver steps/tick; split: solver {s['solver']:.2f}, firmware {s['firmware']:.2f}, sensors "
              f"{s['sensors']:.2f}, loop {s['loop']:.2f} us")
    print("the same tick behind the timed CAN bus (C node, 10 s of 4.2, modelled latency 0), best of 3")
    for r in bus_rows:
        print(f"{r['bitrate'] // 1000:>5} kbit/s {r['solver']:<14} Python {r['python_us']:6.1f} us  native "
              f"{r['native_us']:5.2f} us ({r['speedup']:4.1f}x, {r['real_time_factor']:4.0f}x real time)  latency "
              f"{r['mean_latency_us']:.0f} us, bus load {r['bus_load_percent']:.1f} %")
    if sw:
        print(f"sweep: {sw['done']} of {sw['points']} points of 20 s (4.2, solver 2@10us) on {sw['workers']} workers "
              f"in {sw['wall_s']:.1f} s ({sw['points_per_minute']:.0f} points a minute)")


if __name__ == "__main__":
    main()
