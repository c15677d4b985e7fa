"""The plant's solver under quantized commands: steps per tick, cost and
accuracy of each mode (the FMU parameter solver_substeps, docs/explanation/solver.md)
against scipy Radau (rtol 1e-9, atol 1e-12) on the numpy equations, in
closed loop, over scenarios 4.1 and 4.2, with the float law and with the q31
firmware (the C reference: sensors, 1 tick of latency, 12-bit DACs).

    .venv/bin/python bench/bench_solver.py [--horizon 10] [--modes 0,2,3,3@10] [--json]

A mode is 0 (adaptive, the default), N (N equal steps a tick) or N@US (N
steps, the first US microseconds long, the rest growing geometrically).

Each Radau closed loop is computed once per scenario and controller (it
takes minutes: 10,000 tick-long integrations) and every FMU mode is
compared with it: the largest angle difference over the run. With the q31
firmware that comparison measures the loop's sensitivity more than the
solver: its feedback is quantized, so a difference of 1e-12 rad can move an
encoder count across a boundary, after which the two runs take different
codes. So the firmware rows also give the one-tick error: from the FMU's own
state at every 10th tick, Radau over the tick with the same currents,
against the FMU's next state. With --replay they also give the replay
error: Radau from the initial state with the currents the FMU run held,
tick by tick (the closed loop with its commands held to the run's), against
the run's states over the whole horizon. The FMU runs in the native engine
(hil/engine/native.py); the baseline of the cost columns is the adaptive mode,
measured in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
from scipy.integrate import solve_ivp

ANGLES = [0, 2, 4, 6]


def radau(params, scenario, controller, n: int):
    """The closed loop on scipy Radau: ``controller(k, x)`` gives the currents
    held over [t_k, t_k+1)."""
    from plant_fmu.reference import derivatives

    x = np.asarray(scenario.x0, dtype=float)
    xs = [x]
    _, base = scenario.disturbance_signals(n, scenario.period_s)
    for k in range(n):
        u = np.asarray(controller(k, x), dtype=float)
        sol = solve_ivp(lambda t, y: derivatives(params, y, u, base[k]), (0.0, scenario.period_s), x,
                        method="Radau", rtol=1e-9, atol=1e-12)
        if not sol.success:
            raise RuntimeError(sol.message)
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


def one_tick_error(params, scenario, run, latency_ticks: int, every: int = 10) -> float:
    """Largest angle difference between the FMU's state after a tick and Radau
    over the same tick from the FMU's state before it, with the currents the
    run held then (commanded ``latency_ticks`` whole ticks before), at every
    ``every``-th tick."""
    from plant_fmu.reference import derivatives

    n = len(run.u_a)
    _, base = scenario.disturbance_signals(n, scenario.period_s)
    worst = 0.0
    for k in range(0, n, every):
        u = run.u_a[k - latency_ticks] if k >= latency_ticks else np.zeros(2)
        sol = solve_ivp(lambda t, y: derivatives(params, y, u, base[k]), (0.0, scenario.period_s), run.x[k],
                        method="Radau", rtol=1e-10, atol=1e-13)
        worst = max(worst, float(np.abs(sol.y[ANGLES, -1] - run.x[k + 1, ANGLES]).max()))
    return worst


def replay_error(params, scenario, run, latency_ticks: int) -> dict:
    """Radau (rtol 1e-9) from the run's initial state with the currents it
    held (``latency_ticks`` whole ticks after they were commanded), tick by
    tick: the largest angle difference from the run's states, by 1 s and
    over the run."""
    held = np.zeros_like(run.u_a)
    held[latency_ticks:] = run.u_a[:len(run.u_a) - latency_ticks]
    ref = radau(params, scenario, lambda k, x: held[k], len(run.u_a))
    err = np.abs(ref[:, ANGLES] - run.x[:len(ref), ANGLES]).max(axis=1)
    per_s = int(round(1.0 / scenario.period_s))
    return {"by_1_s": float(err[:per_s + 1].max()), "whole_run": float(err.max())}


def float_law(scenario, gains, n):
    from firmware_model.law import LqrKiLaw

    law = LqrKiLaw(gains.k_lqr, gains.k_i, scenario.desired_state, scenario.period_s)
    offset, _ = scenario.disturbance_signals(n, scenario.period_s)
    return lambda k, x: law.tick(x + offset[k] if offset is not None else x)


def q31_firmware(scenario, cfg, table, n):
    """The C tick behind the board's sensors and drivers, latency cfg.latency_ticks (whole ticks)."""
    from firmware_model.backends import create
    from plant_fmu.sensors import CurrentDriver, Sensors

    fw = create("c", cfg, table, scenario.theta1_rad, scenario.theta2_rad)
    fw.reset()
    sensors, driver = Sensors(cfg.io), CurrentDriver(cfg.io)
    offset, _ = scenario.disturbance_signals(n, scenario.period_s)
    m = int(cfg.latency_ticks)
    history = []

    def controller(k, x):
        y = x + offset[k] if offset is not None else x
        history.append(driver.currents(fw.tick(sensors.counts(y))))
        return history[k - m] if k >= m else (0.0, 0.0)
    return controller


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--modes", default="0,1,2,3,3@10,4@10")
    ap.add_argument("--scenarios", default="fixed-point,vibration")
    ap.add_argument("--controllers", default="float law,q31 firmware")
    ap.add_argument("--replay", action="store_true", help="the q31 rows also give the replay error (minutes a mode)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from firmware_model import gains as G
    from firmware_model.backends import create
    from firmware_model.firmware import FirmwareConfig
    from hil.design import paper
    from hil.engine import scenario as S
    from hil.engine.native import run_native
    from hil.engine.spec import RunSpec, plant_params
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.reference import Params

    modes = []
    for v in args.modes.split(","):
        n_sub, _, first_us = v.partition("@")
        modes.append((v, int(n_sub), float(first_us or 0) * 1e-6))
    k_aug = paper.K_AUG
    table = G.quantize(k_aug, "q31")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=1.0, velocity_source="estimate")
    rows = []
    for name in args.scenarios.split(","):
        sc = dataclasses.replace(S.load(name), horizon_s=args.horizon)
        n = sc.n_steps
        params = Params(g=sc.g_mps2)
        gains = S.gains_for(sc, "lqr_ki", params)
        for controller in args.controllers.split(","):
            t0 = time.perf_counter()
            ctl = float_law(sc, gains, n) if controller == "float law" else q31_firmware(sc, cfg, table, n)
            ref = radau(params, sc, ctl, n)
            radau_s = time.perf_counter() - t0
            for label, n_sub, first_s in modes:
                values = plant_params(RunSpec(sc, table, cfg, solver_substeps=n_sub, solver_first_step_s=first_s),
                                      params)
                with PlantFMU(fmi_version=3) as plant:
                    t = time.perf_counter()
                    if controller == "float law":
                        run = S.run_closed_loop(plant, sc, "lqr_ki", values, gains=gains)
                    else:
                        run = run_native(plant, sc, create("c", cfg, table), cfg, values).run
                    wall = time.perf_counter() - t
                    steps = plant.get(["solver_steps", "solver_rejected"])
                x = run.x
                err = float(np.abs(x[:, ANGLES] - ref[: len(x), ANGLES]).max())
                one_tick = one_tick_error(params, sc, run, int(cfg.latency_ticks)) if controller != "float law" \
                    else None
                replay = replay_error(params, sc, run, int(cfg.latency_ticks)) \
                    if args.replay and controller != "float law" else None
                rows.append({"scenario": name, "controller": controller, "mode": label,
                             "max_angle_error_rad": err, "one_tick_angle_error_rad": one_tick,
                             "replay_angle_error_rad": replay,
                             "steps_per_tick": steps["solver_steps"] / n,
                             "rejected_per_tick": steps["solver_rejected"] / n, "us_per_tick": wall / n * 1e6,
                             "radau_s": radau_s})
                if not args.json:
                    r = rows[-1]
                    extra = f", one tick {one_tick:.2e} rad" if one_tick is not None else ""
                    if replay is not None:
                        extra += f", replay {replay['by_1_s']:.2e} rad by 1 s, {replay['whole_run']:.2e} rad in all"
                    print(f"{name:<12} {controller:<13} mode {label:<6}: closed loop {err:.2e} rad{extra}, "
                          f"{r['steps_per_tick']:.2f} steps ({r['rejected_per_tick']:.2f} rejected) a tick, "
                          f"{r['us_per_tick']:.1f} us a tick", flush=True)
    if args.json:
        print(json.dumps({"horizon_s": args.horizon, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
