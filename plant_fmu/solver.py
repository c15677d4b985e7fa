"""The plant's solver modes by name, and the error each one is known to make
(docs/explanation/solver.md, "Solver modes").

The FMU takes two parameters, ``solver_substeps`` (0: adaptive Rodas4 with
error control; N: N Rodas4 steps a communication step without it) and
``solver_first_step`` (with N > 0: 0 for equal steps, h0 > 0 for steps that
grow geometrically from h0; a communication step whose inputs are those of
the step before, with no jump for the graded mesh to resolve, takes one
step). The tools name two settings of them:

* ``fast`` (the tools' default): 2 steps a tick from a 10 us first step (1
  where the inputs repeat);
* ``accurate``: the adaptive mode, the FMU's own default.

Any other N and h0 may be given; their error is stated where it was measured
(``KNOWN_ERRORS``) and said to be unmeasured otherwise. Every result that a
tool writes carries :meth:`SolverMode.to_json`, so that a figure is never
read without the solver that produced it.
"""

from __future__ import annotations

import dataclasses

from plant_fmu.errors import PlantFmuError

#: the largest angle difference against scipy Radau (rtol 1e-9) measured for each mode, in rad:
#: over 10 s of scenarios 4.1 and 4.2 in closed loop with the float law, and over one tick under the
#: q31 firmware's codes (the worse of the two scenarios); bench/bench_solver.py, docs/explanation/solver.md
KNOWN_ERRORS = {
    (0, 0.0): {"float_law_closed_loop_10s_rad": 3.3e-12, "q31_one_tick_rad": 3.2e-13},
    (1, 0.0): {"float_law_closed_loop_10s_rad": 8.5e-7, "q31_one_tick_rad": 3.6e-9},
    (2, 0.0): {"float_law_closed_loop_10s_rad": 2.1e-7, "q31_one_tick_rad": 1.4e-9},
    (2, 1e-5): {"float_law_closed_loop_10s_rad": 5.0e-8, "q31_one_tick_rad": 2.4e-10},
    (3, 1e-5): {"float_law_closed_loop_10s_rad": 5.2e-9, "q31_one_tick_rad": 2.8e-11},
}
#: the FMU's accuracy contract: the closed loop with the float law within this of Radau over 10 s
CONTRACT_RAD = 1e-6


class SolverError(PlantFmuError, ValueError):
    """Solver parameters a user gave that make no mode; ``field`` names the one at fault
    (``solver_substeps`` or ``solver_first_step_us``), for a message in the user's own terms."""

    exit_code = 2

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


@dataclasses.dataclass(frozen=True)
class SolverMode:
    """One setting of the FMU's solver parameters."""

    substeps: int  # 0: adaptive; N: N steps a tick without error control
    first_step_s: float = 0.0  # with N > 0: 0 equal steps, h0 > 0 graded from h0

    def __post_init__(self):
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or not 0 <= self.substeps <= 1000:
            raise ValueError(f"solver_substeps: expected a whole number in [0, 1000] (0: adaptive), "
                             f"got {self.substeps!r}")
        if not (isinstance(self.first_step_s, (int, float)) and 0.0 <= self.first_step_s <= 1.0):
            raise ValueError(f"solver_first_step_s: expected 0 (equal steps) to 1 s, got {self.first_step_s!r}")

    @property
    def key(self) -> tuple[int, float]:
        """(substeps, first step in s rounded to 1e-12 s): what tells two modes apart."""
        return self.substeps, round(self.first_step_s, 12) if self.substeps else 0.0

    @property
    def name(self) -> str:
        """``fast``, ``accurate``, or the parameters (``3 steps from 10 us``)."""
        for name, mode in MODES.items():
            if mode.key == self.key:
                return name
        if self.substeps == 0:
            return "accurate"
        if self.first_step_s:
            return f"{self.substeps} steps from {self.first_step_s * 1e6:g} us"
        return f"{self.substeps} equal steps"

    @classmethod
    def parse(cls, substeps, first_step_us) -> "SolverMode":
        """The mode of ``solver_substeps`` and ``solver_first_step_us`` as a user
        gives them (an option, a sweep file's keys); SolverError names the bad one."""
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 0 <= substeps <= 1000:
            raise SolverError("solver_substeps", f"expected a whole number in [0, 1000] (0: adaptive), got {substeps!r}")
        if isinstance(first_step_us, bool) or not isinstance(first_step_us, (int, float)) \
                or not 0 <= first_step_us <= 1e6:
            raise SolverError("solver_first_step_us", f"expected 0 (equal steps) to 1e6 us, got {first_step_us!r}")
        return cls(substeps, first_step_us * 1e-6 if substeps else 0.0)

    @property
    def fmu_params(self) -> dict[str, float]:
        """The FMU parameters of this mode."""
        return {"solver_substeps": float(self.substeps),
                "solver_first_step": float(self.first_step_s) if self.substeps else 0.0}

    def plant_values(self, params) -> dict[str, float]:
        """``params`` (a :class:`plant_fmu.reference.Params` or a mapping of FMU
        parameters) with this mode's solver parameters, for ``PlantFMU.reset``."""
        return {**(params.as_dict() if hasattr(params, "as_dict") else dict(params)), **self.fmu_params}

    @property
    def known_error(self) -> dict[str, float] | None:
        return KNOWN_ERRORS.get(self.key)

    def describe(self) -> str:
        """One line for a report: the mode and its measured error."""
        head = ("adaptive Rodas4" if self.substeps == 0 else
                f"{self.substeps} Rodas4 step{'s' if self.substeps > 1 else ''} a tick"
                + (f" from {self.first_step_s * 1e6:g} us" if self.first_step_s else "")
                + (", 1 where the inputs repeat" if self.first_step_s and self.substeps > 1 else ""))
        err = self.known_error
        tail = (f"within {err['float_law_closed_loop_10s_rad']:.1e} rad of Radau over 10 s (float law), "
                f"{err['q31_one_tick_rad']:.1e} rad a tick under q31 codes" if err else
                "error not measured (docs/explanation/solver.md: bench/bench_solver.py measures it)")
        return f"solver {self.name} ({head}; {tail})"

    def to_json(self) -> dict:
        err = self.known_error
        return {"mode": self.name, "substeps": self.substeps,
                "first_step_us": self.first_step_s * 1e6 if self.substeps else 0.0,
                "error_against_radau": err, "contract_rad": CONTRACT_RAD,
                "within_contract": None if err is None else err["float_law_closed_loop_10s_rad"] <= CONTRACT_RAD,
                "reference": "docs/explanation/solver.md, Solver modes"}


FAST = SolverMode(2, 1e-5)
ACCURATE = SolverMode(0)
#: the named modes; the tools' default is the first
MODES = {"fast": FAST, "accurate": ACCURATE}
DEFAULT = FAST


def by_name(name: str) -> SolverMode:
    try:
        return MODES[name]
    except KeyError:
        raise ValueError(f"solver: expected one of {', '.join(MODES)}, got {name!r}") from None
