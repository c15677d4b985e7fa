"""Firmware in the loop, in lock-step virtual time.

Each control period T, at t_k = k T:

1. the sensors (``plant_fmu.sensors``) turn the plant state (plus a measurement
   disturbance, if the scenario has one) into encoder counts and rate words;
2. the firmware back-end (the Python emulator or the C reference) turns them
   into DAC codes;
3. those codes reach the current drivers ``latency_ticks`` (L = m + f, f in
   [0, 1)) periods later: over [t_k, t_k+1) the plant sees the codes of tick
   k - m - 1 for the first f T and those of tick k - m for the rest. The FMU
   steps to the switching instant and on, so a fractional latency is exact.
   Before the first command arrives the drivers output 0 A.

No wall clock is involved: the result is the same on any machine.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from firmware_model.firmware import FirmwareConfig, split_latency
from firmware_model.law import desired_state
from hil.scenario import ENERGY_OUTPUTS, Run, Scenario
from plant_fmu.fmu import PlantError
from plant_fmu.reference import Params
from plant_fmu.sensors import CurrentDriver, Sensors

#: a run stops as diverged when an angle error passes this
DIVERGED_RAD = 20.0


@dataclasses.dataclass
class LoopRun:
    run: Run
    codes: np.ndarray  # (N, 2) DAC codes written at t_k
    counts: np.ndarray  # (N, 4) encoder counts read at t_k
    rates: np.ndarray | None  # (N, 4) rate words, None when the firmware estimates velocities
    diverged_at_s: float | None
    backend: str

    @property
    def completed(self) -> bool:
        return self.diverged_at_s is None


def run_firmware_loop(plant, scenario: Scenario, firmware, config: FirmwareConfig, params: Params | None = None,
                      label: str | None = None, progress: Callable[[float], None] | None = None,
                      n_steps: int | None = None) -> LoopRun:
    """Run ``scenario`` with ``firmware`` (anything with ``reset``, ``set_reference``
    and ``tick(counts, rates) -> codes``) on an open PlantFMU, reset here. The
    loop ticks at the firmware's period (the plant steps at it too) for
    ``n_steps`` ticks, or as many whole ticks as fit in the scenario's horizon."""
    params = params or Params(g=scenario.g_mps2)
    if scenario.period_s != config.period_s:
        scenario = dataclasses.replace(scenario, period_s=config.period_s)
    x_d = desired_state(scenario.theta1_rad, scenario.theta2_rad)
    firmware.set_reference(scenario.theta1_rad, scenario.theta2_rad)
    firmware.reset()
    sensors, driver = Sensors(config.io), CurrentDriver(config.io)
    plant.step_s = config.period_s
    x = plant.reset(params=params, x0=np.asarray(scenario.x0))
    n = n_steps or int(scenario.horizon_s / config.period_s + 1e-9)
    h = scenario.period_s
    m, frac = split_latency(config.latency_ticks)
    xs = np.empty((n + 1, 8))
    currents = np.zeros((n, 2))
    codes = np.zeros((n, 2), dtype=np.int64)
    xs[0] = x
    offset, base = scenario.disturbance_signals(n)
    measured = offset is not None
    history: list[tuple[float, float]] = []
    zero = (0.0, 0.0)
    read_counts, read_rates, tick = sensors.counts, sensors.rates, firmware.tick
    with_rates = config.velocity_source == "sensor"
    report_every = max(1, n // 50)
    diverged = None
    k_end = n
    words = []
    for k in range(n):
        y = x + offset[k] if measured else x
        w = (read_counts(y), read_rates(y) if with_rates else None)
        words.append(w)
        c = tick(*w)
        codes[k] = c
        i_now = driver.currents(c)
        currents[k] = i_now
        history.append(i_now)
        after = history[k - m] if k >= m else zero
        try:
            if frac:
                before = history[k - m - 1] if k >= m + 1 else zero
                x = plant.step_split(before, after, frac, base[k, 0], base[k, 1])
            else:
                x = plant.step(after[0], after[1], base[k, 0], base[k, 1])
        except PlantError:
            diverged, k_end = k * h, k
            break
        xs[k + 1] = x
        if k % 10 == 9 or k == n - 1:  # every 10 ticks is soon enough, and cheaper
            lo = max(0, k - 9)
            ok = np.all(np.abs(xs[lo:k + 2] - x_d) <= DIVERGED_RAD, axis=1)  # False for NaN too
            if not ok.all():
                bad = lo + int(np.argmin(ok))
                diverged, k_end = bad * h, bad
                break
        if progress and k % report_every == 0:
            progress(k / n)
    energy = plant.get(ENERGY_OUTPUTS) if diverged is None else {k: math.nan for k in ENERGY_OUTPUTS}
    run = Run(label or f"firmware_{config.fmt}", "lqr_ki", "flexible", np.arange(k_end + 1) * h,
              xs[:k_end + 1], currents[:k_end], x_d, energy, plant.params["kt"])
    words = words[:k_end]
    counts = np.array([w[0] for w in words], dtype=np.int64).reshape(-1, 4)
    rates = np.array([w[1] for w in words], dtype=np.int64).reshape(-1, 4) if with_rates else None
    return LoopRun(run, codes[:k_end], counts, rates, diverged, getattr(firmware, "backend", "python"))
