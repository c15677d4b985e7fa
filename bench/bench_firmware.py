"""Firmware benchmarks: the cost of one emulated controller tick per format
and back-end, and what the firmware adds to a lock-step tick.

    .venv/bin/python bench/bench_firmware.py [--ticks N] [--json]

Baseline, measured in the same run: the float64 law of the scenarios
(``LqrKiLaw.tick`` on the true state, no sensors), the controller the
lock-step loop ran before the firmware existed. Words are recorded from a
closed-loop run of scenario 4.2 and replayed, so every back-end computes the
same realistic ticks. Whole lock-step runs are timed best of 3.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

from _common import best_per_call, vibration_states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from firmware_model import gains as G
    from firmware_model.backends import create
    from firmware_model.firmware import FirmwareConfig
    from firmware_model.law import LqrKiLaw, desired_state
    from hil.design import paper
    from hil.engine import scenario as S
    from hil.engine.lockstep import run_firmware_loop
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.sensors import Sensors

    k_aug = paper.K_AUG
    sc, xs = vibration_states(args.ticks)
    th1, th2 = sc.theta1_rad, sc.theta2_rad
    sensors = Sensors(FirmwareConfig().io)
    words = [sensors.read(x) for x in xs]
    states = [(x,) for x in xs]

    law = LqrKiLaw(paper.K_LQR, paper.K_I, desired_state(th1, th2), sc.period_s)
    baseline = best_per_call(law.tick, states)
    sensor_cost = best_per_call(sensors.read, states)
    rows = []
    for velocity in ("estimate", "sensor"):
        for fmt in ("q31", "q15", "float32", "float64"):
            cfg = FirmwareConfig(fmt=fmt, velocity_source=velocity)
            g = k_aug if fmt == "float64" else G.quantize(k_aug, fmt)
            row = {"format": fmt, "velocity": velocity}
            for backend in ("python", "c"):
                fw = create(backend, cfg, g, th1, th2)
                row[f"{backend}_us"] = best_per_call(fw.tick, words) * 1e6
            rows.append(row)

    # what the firmware adds to a whole lock-step tick (plant FMU included), scenario 4.1, latency 1
    fp = dataclasses.replace(S.load("fixed-point"), horizon_s=args.ticks * sc.period_s)
    loop = {}
    with PlantFMU(fmi_version=3) as plant:
        def best_of_3(fn):
            best = float("inf")
            for _ in range(3):
                t = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t)
            return best / args.ticks * 1e6

        loop["float_law"] = best_of_3(lambda: S.run_closed_loop(plant, fp, "lqr_ki", S.Params(g=fp.g_mps2)))
        loop["float_law_solver_steps_per_tick"] = plant.get(["solver_steps"])["solver_steps"] / args.ticks
        from bus.board import IoSpec

        for backend, dac_bits in (("python", 12), ("c", 12), ("c", 16)):
            cfg = FirmwareConfig(fmt="q31", io=IoSpec(dac_bits=dac_bits))
            fw = create(backend, cfg, G.quantize(k_aug, "q31"))
            key = f"q31_{backend}_dac{dac_bits}"
            loop[key] = best_of_3(lambda: run_firmware_loop(plant, fp, fw, cfg))
            loop[f"{key}_solver_steps_per_tick"] = plant.get(["solver_steps"])["solver_steps"] / args.ticks

    out = {"machine": platform.machine(), "python": platform.python_version(), "ticks": args.ticks,
           "baseline_float_law_us": baseline * 1e6, "sensors_us": sensor_cost * 1e6, "ticks_us": rows,
           "lockstep_tick_us": loop}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"baseline, float64 law on the true state: {baseline * 1e6:.2f} us/tick; sensors (8 words): "
          f"{sensor_cost * 1e6:.2f} us")
    print(f"{'format':<8} {'velocity':<9} {'python':>9} {'x base':>7} {'C ctypes':>9} {'x base':>7}")
    for r in rows:
        print(f"{r['format']:<8} {r['velocity']:<9} {r['python_us']:>7.2f}us {r['python_us'] / (baseline * 1e6):>6.2f}x"
              f" {r['c_us']:>7.2f}us {r['c_us'] / (baseline * 1e6):>6.2f}x")
    print("lock-step tick of scenario 4.1 with the plant FMU (FMI 3), q31, latency 1 tick:")
    for k, v in loop.items():
        if not k.endswith("_per_tick"):
            steps = loop[f"{k}_solver_steps_per_tick"]
            print(f"  {k:<16} {v:7.2f} us/tick  ({v - loop['float_law']:+6.2f} us against the float law), "
                  f"{steps:.1f} solver steps/tick")


if __name__ == "__main__":
    main()
