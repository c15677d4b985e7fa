"""Plant benchmarks: the cost of one 1 ms FMU step and the lock-step
real-time factor of the scenarios.

    .venv/bin/python bench/bench_plant.py [--steps N] [--json]

Baseline, measured in the same run: fmpy's high-level calls (setReal /
doStep / getReal, which build ctypes arrays on every call). Reported as
microseconds and as ratios against that baseline.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time


def time_per_call(fn, n: int, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best


def bench_step(version: int, n: int) -> dict:
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.variables import INPUT_NAMES, STATE_NAMES

    with PlantFMU(fmi_version=version) as p:
        fast = time_per_call(lambda: p.step(10.0, 5.0), n)
        fmu = p._fmu
        vr_in = [p._vr[k] for k in INPUT_NAMES]
        vr_out = [p._vr[k] for k in STATE_NAMES]
        setr = fmu.setReal if version == 2 else fmu.setFloat64
        getr = fmu.getReal if version == 2 else fmu.getFloat64
        state = {"t": p.time_s}

        def high_level():
            setr(vr_in, [10.0, 5.0, 0.0, 0.0])
            fmu.doStep(currentCommunicationPoint=state["t"], communicationStepSize=0.001)
            state["t"] += 0.001
            return getr(vr_out)

        p.reset()
        state["t"] = 0.0
        base = time_per_call(high_level, n)
        p.reset()
        do_step = p._calls.do_step  # the doStep call PlantFMU.step makes, nothing around it
        t = [0.0]

        def raw():
            do_step(t[0], 0.001)
            t[0] += 0.001

        raw_s = time_per_call(raw, n)
    return {"fmi": version, "step_us": fast * 1e6, "fmpy_high_level_us": base * 1e6, "do_step_only_us": raw_s * 1e6,
            "speedup_vs_fmpy_high_level": base / fast}


def bench_scenario(name: str, horizon_s: float) -> dict:
    from hil.engine import scenario as S
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.reference import Params

    sc = dataclasses.replace(S.load(name), horizon_s=horizon_s)
    out = {"scenario": name, "horizon_s": horizon_s}
    with PlantFMU(fmi_version=3) as p:
        for ctrl in sc.controllers:
            t = time.perf_counter()
            S.run_closed_loop(p, sc, ctrl, Params(g=sc.g_mps2))
            wall = time.perf_counter() - t
            out[ctrl] = {"wall_s": wall, "real_time_factor": horizon_s / wall,
                         "solver_steps_per_ms": p.get(["solver_steps"])["solver_steps"] / sc.n_steps}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
           "step": [bench_step(v, args.steps) for v in (2, 3)],
           "scenarios": [bench_scenario(n, args.horizon) for n in ("fixed-point", "vibration")]}
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{'FMI':>3} {'step (ours) us':>15} {'doStep only us':>15} {'fmpy high-level us':>19} {'speed-up':>9}")
    for r in res["step"]:
        print(f"{r['fmi']:>3} {r['step_us']:>15.2f} {r['do_step_only_us']:>15.2f} {r['fmpy_high_level_us']:>19.2f}"
              f" {r['speedup_vs_fmpy_high_level']:>8.2f}x")
    print()
    for s in res["scenarios"]:
        for ctrl in ("lqr", "lqr_ki"):
            r = s[ctrl]
            print(f"{s['scenario']:<12} {ctrl:<7} {s['horizon_s']:g} s in {r['wall_s']:.3f} s: "
                  f"{r['real_time_factor']:.1f}x real time, {r['solver_steps_per_ms']:.1f} solver steps/ms")


if __name__ == "__main__":
    main()
