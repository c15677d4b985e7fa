"""A closed-loop run's data, below both loops that make it (hil.engine.scenario's
Python loop, hil.engine.native's engine): :class:`Run` (every row), and
:class:`Tally` and :class:`Streamed` (the metrics alone, for a run of any length)."""

from __future__ import annotations

import dataclasses

import numpy as np

ELEMENT_INDEX = {"link1": 0, "link2": 2, "motor1": 4, "motor2": 6}


@dataclasses.dataclass
class Run:
    """One closed-loop run: samples at t_k = k * period_s, k = 0..N."""

    label: str
    controller: str
    variant: str  # "flexible" or "rigid"
    t_s: np.ndarray
    x: np.ndarray  # (N+1, 8) true plant states
    u_a: np.ndarray  # (N, 2) currents held over [t_k, t_k+1)
    x_d: np.ndarray
    energy: dict[str, float]  # FMU energy outputs at T
    kt_nm_per_a: float

    def errors(self) -> np.ndarray:
        return self.x - self.x_d

    @property
    def ticks(self) -> int:
        return len(self.u_a)

    @property
    def peak_current_a(self) -> np.ndarray:
        """The largest |current| of each driver (zeros for a run of no tick)."""
        return np.max(np.abs(self.u_a), axis=0) if len(self.u_a) else np.zeros(2)

    def metrics(self) -> dict[str, dict[str, float]]:
        e = self.errors()
        return {
            "final_abs_error": {k: float(abs(e[-1, i])) for k, i in ELEMENT_INDEX.items()},
            "rmse": {k: float(np.sqrt(np.mean(e[:, i] ** 2))) for k, i in ELEMENT_INDEX.items()},
        }


class Tally:
    """A run's metrics without its rows (a run of any length in constant memory): per element the sum of
    the squared errors and the last error, the peak |current|, the rows seen; :meth:`metrics` as
    :meth:`Run.metrics` gives it (the RMSE summed chunk by chunk, within 1e-12 relative of the stored run's
    one-pass mean: tests/test_engine.py)."""

    def __init__(self, x_d):
        self.x_d = np.asarray(x_d, dtype=float)
        self.sq = np.zeros(8)
        self.comp = np.zeros(8)  # Kahan compensation of sq
        self.last = None
        self.rows = 0
        self.peak_a = np.zeros(2)

    def add(self, x_rows: np.ndarray, u_rows: np.ndarray | None = None) -> None:
        if len(x_rows):
            e = x_rows - self.x_d
            y = np.sum(e * e, axis=0) - self.comp
            t = self.sq + y
            self.comp = (t - self.sq) - y
            self.sq = t
            self.last = e[-1].copy()
            self.rows += len(x_rows)
        if u_rows is not None and len(u_rows):
            self.peak_a = np.maximum(self.peak_a, np.max(np.abs(u_rows), axis=0))

    def metrics(self) -> dict[str, dict[str, float]]:
        return {"final_abs_error": {k: float(abs(self.last[i])) for k, i in ELEMENT_INDEX.items()},
                "rmse": {k: float(np.sqrt(self.sq[i] / self.rows)) for k, i in ELEMENT_INDEX.items()}}


class Streamed:
    """A run whose rows were not kept: the :class:`Run` fields a report reads, with the metrics of a
    :class:`Tally` (constant memory whatever the horizon)."""

    def __init__(self, label, controller, variant, tally, ticks: int, energy, kt, x_d):
        self.label, self.controller, self.variant, self.tally = label, controller, variant, tally
        self.ticks, self.energy, self.kt_nm_per_a, self.x_d = ticks, energy, kt, x_d

    def metrics(self):
        return self.tally.metrics()

    @property
    def peak_current_a(self) -> np.ndarray:
        return self.tally.peak_a
