"""Processor-in-the-loop benchmark: the wall time of one tick of the
Cortex-M4 build on the emulated core, against the C reference through ctypes
(the baseline, measured in the same run), per format; with the cycle
measurement on and off; a 10 s lock-step run of scenario 4.2 with each.

    .venv/bin/python bench/bench_pil.py [--ticks N] [--json]

Words are recorded from a closed-loop run of scenario 4.2 and replayed, so
every back-end computes the same ticks. Per-tick figures are the best of 5
passes; whole runs best of 3. The rig at 1 kHz with the PIL controller is
`hil run --backend pil --duration 10` (bench/bench_rig.py --backend pil).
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
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from firmware_model import gains as G
    from firmware_model.backends import create
    from firmware_model.firmware import FirmwareConfig
    from firmware_model.pil import PilFirmware
    from hil.design import paper
    from hil.engine.lockstep import run_firmware_loop
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.sensors import Sensors

    k_aug = paper.K_AUG
    sc, xs = vibration_states(args.ticks)
    sensors = Sensors(FirmwareConfig().io)
    words = [tuple(sensors.read(x)) for x in xs]

    rows = []
    for fmt in ("q31", "q15", "float32", "float64"):
        cfg = FirmwareConfig(fmt=fmt, velocity_source="sensor")
        table = k_aug if fmt == "float64" else G.quantize(k_aug, fmt)
        c = create("c", cfg, table, sc.theta1_rad, sc.theta2_rad)
        p = PilFirmware(cfg, table, sc.theta1_rad, sc.theta2_rad)
        m = PilFirmware(cfg, table, sc.theta1_rad, sc.theta2_rad, measure=True)
        for fw in (c, p, m):  # the emulator translates the code on first use: warm it up
            for w in words[:200]:
                fw.tick(*w)
        t_c = best_per_call(c.tick, words)
        t_p = best_per_call(p.tick, words)
        t_m = best_per_call(m.tick, words, repeat=2)
        rows.append({"format": fmt, "c_us": t_c * 1e6, "pil_us": t_p * 1e6, "pil_measured_us": t_m * 1e6,
                     "pil_over_c": t_p / t_c, "measured_over_c": t_m / t_c})

    runs = []
    sc10 = dataclasses.replace(sc, horizon_s=10.0)
    with PlantFMU(fmi_version=3) as plant:
        for fmt in ("q31", "float64"):
            cfg = FirmwareConfig(fmt=fmt, latency_ticks=1.0)
            table = k_aug if fmt == "float64" else G.quantize(k_aug, fmt)
            for backend in ("c", "pil"):
                best = float("inf")
                for _ in range(3):
                    fw = create(backend, cfg, table, sc.theta1_rad, sc.theta2_rad)
                    t = time.perf_counter()
                    lr = run_firmware_loop(plant, sc10, fw, cfg)
                    best = min(best, time.perf_counter() - t)
                    assert lr.completed
                runs.append({"format": fmt, "backend": backend, "wall_s": best, "real_time_factor": 10.0 / best})

    out = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
           "ticks": len(words), "per_tick": rows, "lockstep_10s": runs}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"one tick, {len(words)} recorded ticks of 4.2 replayed, best of 5 (measured: best of 2)")
    print(f"{'format':<8} | {'C (ctypes)':>10} | {'PIL':>9} {'ratio':>6} | {'PIL measured':>12} {'ratio':>6}")
    for r in rows:
        print(f"{r['format']:<8} | {r['c_us']:>7.2f} us | {r['pil_us']:>6.2f} us {r['pil_over_c']:>5.1f}x | "
              f"{r['pil_measured_us']:>9.1f} us {r['measured_over_c']:>5.0f}x")
    print("10 s lock-step run of 4.2 (FMI 3, latency 1 tick), best of 3")
    for r in runs:
        print(f"  {r['format']:<8} {r['backend']:<4} {r['wall_s']:6.2f} s  ({r['real_time_factor']:.1f}x real time)")


if __name__ == "__main__":
    main()
