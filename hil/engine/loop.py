"""The one control loop. Every closed-loop run, the float law in lock-step,
the firmware in lock-step and the real-time CAN rig, is this loop with its
stages chosen:

    sense -> link (transport, tick, transport back, actuate) -> plant -> pace

Each control period T, at t_k = k T:

1. **sense**: the plant state (plus the scenario's measurement disturbance)
   becomes what the controller reads: encoder counts and rate words
   (:class:`plant_fmu.sensors.Sensors`), or the state itself for the float law;
2. **link**: carries those words to a controller and its command back, and
   says which currents the plant sees over [t_k, t_k+1). :class:`LockstepLink`
   ticks an in-process controller and holds its commands for
   ``latency_ticks`` (L = m + f, f in [0, 1): the codes of tick k - m - 1 for
   the first f T, those of tick k - m for the rest; before the first command
   arrives the drivers output 0 A). The rig's bus link (``hil.rig``) sends the
   words as CAN frames and applies the newest valid command that arrived
   before the tick. Latency belongs to this stage; the actuator (DAC codes to
   amperes, :class:`plant_fmu.sensors.CurrentDriver`) sits at its plant end;
3. **plant**: the FMU steps over the period, split at the switching instant
   when the command changes inside it (a fractional latency is exact);
4. **pace**: nothing in lock-step (virtual time, the same result on any
   machine); the rig's real-time clock waits for t_k+1.

A run stops as diverged at the first tick where an error passes
:data:`DIVERGED_RAD` (or is not finite), or where the plant fails.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from firmware_model.firmware import split_latency
from plant_fmu.fmu import PlantError

#: a run stops as diverged when an angle error passes this
DIVERGED_RAD = 20.0
#: the FMU's energy outputs read at the end of a run
ENERGY_OUTPUTS = ("torque_integral1", "torque_integral2", "work1", "work2", "abs_work1", "abs_work2",
                  "elec_energy1", "elec_energy2")
ZERO_A = (0.0, 0.0)


class StopRun(Exception):
    """Raised by a stage to end the run early (SIGTERM, a dead peer); the
    ticks so far are kept and the result says why it stopped."""


class Link(abc.ABC):
    """The transport stage, controller included: words of tick k in, the
    currents the plant applies over [t_k, t_k+1) out."""

    def start(self) -> None:
        """Before tick 0 (the controller is reset by whoever owns it)."""

    @abc.abstractmethod
    def exchange(self, k: int, words) -> tuple[tuple | None, tuple, tuple, float | tuple]:
        """(the command computed from these words, in A, or None where it is not
        known yet; currents for the first ``fraction`` of the period; currents
        for the rest; fraction in [0, 1), 0: the second pair throughout).

        A link whose commands can switch more than once in a period returns a
        schedule as the fraction: ``((f0, currents0), (f1, currents1), ...)``
        with f0 = 0 < f1 < ... < 1, each pair held from its fraction on (the
        two middle items are then ignored)."""

    def finish(self) -> None:
        """After the last tick, or when the run stops early."""


class LockstepLink(Link):
    """An in-process controller behind a latency of ``latency_ticks`` (fractions
    exact). ``actuate`` turns a command into currents (a DAC code pair into
    amperes; identity for a controller that commands amperes)."""

    def __init__(self, controller, latency_ticks: float, actuate: Callable[[Sequence], tuple]):
        self.tick = controller.tick
        self.actuate = actuate
        self.m, self.frac = split_latency(latency_ticks)
        self.commands: list = []  # what the controller returned, tick by tick
        self._currents: list[tuple] = []

    def start(self) -> None:
        self.commands.clear()
        self._currents.clear()

    def exchange(self, k, words):
        command = self.tick(*words)
        self.commands.append(command)
        now = self.actuate(command)
        self._currents.append(now)
        m, hist = self.m, self._currents
        after = hist[k - m] if k >= m else ZERO_A
        if self.frac:
            return now, (hist[k - m - 1] if k >= m + 1 else ZERO_A), after, self.frac
        return now, after, after, 0.0


@dataclasses.dataclass
class LoopResult:
    t_s: np.ndarray  # (N+1,) t_k = k period_s
    x: np.ndarray  # (N+1, 8) true plant states
    u_a: np.ndarray  # (N, 2) the currents commanded at t_k (applied ones where the command is remote)
    words: list  # what the controller read each tick (empty unless recorded)
    diverged_at_s: float | None
    energy: dict[str, float]  # FMU energy outputs at the end (nan if diverged or stopped)
    stopped: str | None = None  # why a stage ended the run early

    @property
    def completed(self) -> bool:
        return self.diverged_at_s is None and self.stopped is None

    @property
    def n_ticks(self) -> int:
        return len(self.u_a)


def run(plant, scenario, sense: Callable, link: Link, params, *, period_s: float | None = None,
        n_steps: int | None = None, pace: Callable[[int], None] | None = None,
        progress: Callable[[float], None] | None = None, record_words: bool = False,
        observe: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
        readback: Callable[[tuple], tuple] | None = None) -> LoopResult:
    """Run ``scenario`` on an open :class:`plant_fmu.fmu.PlantFMU` (reset here,
    its step set to ``period_s``, default the scenario's) for ``n_steps`` ticks
    (default: as many whole ticks as fit in the horizon). ``sense(y)`` returns
    the words as a tuple of the controller tick's arguments. ``observe(k, x_k,
    u_k)``, if given, sees each tick once it is done (the rig's per-tick log).
    ``readback(currents)``, if given, turns the currents the drivers output at
    the end of the tick before (zero before the first) into the words of a
    board with current sense, added to the tick's words."""
    h = period_s or scenario.period_s
    n = n_steps or int(scenario.horizon_s / h + 1e-9)
    plant.step_s = h
    x = plant.reset(params=params, x0=np.asarray(scenario.x0))
    x_d = np.array(scenario.desired_state)
    offset, base = scenario.disturbance_signals(n, h)
    measured = offset is not None
    xs = np.empty((n + 1, 8))
    us = np.empty((n, 2))
    xs[0] = x
    words_log: list = []
    keep = words_log.append if record_words else None
    exchange, step, step_split = link.exchange, plant.step, plant.step_split
    report_every = max(1, n // 50)
    diverged, k_end, stopped = None, n, None
    last = ZERO_A  # the drivers' output at the end of the tick before
    link.start()
    try:
        for k in range(n):
            if pace is not None:
                try:
                    pace(k)
                except StopRun as e:
                    stopped, k_end = str(e) or "stopped", k
                    break
            y = x + offset[k] if measured else x
            try:
                words = sense(y)
            except (ValueError, OverflowError):  # a state the sensors cannot read: not finite
                if np.all(np.isfinite(y)):
                    raise
                diverged, k_end = k * h, k
                break
            if readback is not None:
                words = (*words, readback(last))
            if keep:
                keep(words)
            try:
                command, before, after, frac = exchange(k, words)
            except StopRun as e:  # a dead peer, seen by the link
                stopped, k_end = str(e) or "stopped", k
                break
            us[k] = command if command is not None else after
            last = after
            try:
                if frac.__class__ is tuple:
                    x = plant.step_segments(frac, base[k, 0], base[k, 1])
                elif frac:
                    x = step_split(before, after, frac, base[k, 0], base[k, 1])
                else:
                    x = step(after[0], after[1], base[k, 0], base[k, 1])
            except PlantError:
                diverged, k_end = k * h, k
                break
            xs[k + 1] = x
            if observe is not None:
                observe(k, xs[k], us[k])
            if k % 10 == 9 or k == n - 1:  # every 10 ticks is soon enough, and cheaper
                lo = max(0, k - 9)
                ok = np.all(np.abs(xs[lo:k + 2] - x_d) <= DIVERGED_RAD, axis=1)  # False for NaN too
                if not ok.all():
                    bad = lo + int(np.argmin(ok))
                    diverged, k_end = bad * h, bad
                    break
            if progress and k % report_every == 0:
                progress(k / n)
    finally:
        link.finish()
    done = diverged is None and stopped is None
    energy = plant.get(ENERGY_OUTPUTS) if done else {e: math.nan for e in ENERGY_OUTPUTS}
    return LoopResult(np.arange(k_end + 1) * h, xs[:k_end + 1], us[:k_end], words_log[:k_end], diverged, energy,
                      stopped)
