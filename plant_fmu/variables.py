"""The FMU's variable table: the one place that names, numbers and documents
every variable. ``build.py`` writes the FMI 2.0 and 3.0 model descriptions and
the C header ``variables.h`` from it, so the C code and the XML cannot drift.
"""

from __future__ import annotations

import dataclasses
import hashlib
import uuid

from plant_fmu.reference import Params

MODEL_IDENTIFIER = "flexarm"
MODEL_NAME = "FlexArm2DOF"
MODEL_VERSION = "1.0.0"


@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    kind: str  # "Real", "Boolean", "Integer"
    causality: str  # parameter | input | output | independent
    variability: str  # fixed | continuous | discrete
    unit: str
    start: float | None
    description: str

    @property
    def c_name(self) -> str:
        return "vr_" + self.name


_P = Params()


def _param(name: str, unit: str, description: str) -> Variable:
    return Variable(name, "Real", "parameter", "fixed", unit, getattr(_P, name), description)


def _out(name: str, unit: str, description: str) -> Variable:
    return Variable(name, "Real", "output", "continuous", unit, None, description)


_STATE_DOC = {
    "theta1": ("rad", "link 1 angle from the downward vertical"),
    "omega1": ("rad/s", "link 1 angular velocity"),
    "theta2": ("rad", "link 2 angle relative to link 1"),
    "omega2": ("rad/s", "link 2 angular velocity"),
    "theta3": ("rad", "motor 1 angle (link side of the gear)"),
    "omega3": ("rad/s", "motor 1 angular velocity"),
    "theta4": ("rad", "motor 2 angle (link side of the gear)"),
    "omega4": ("rad/s", "motor 2 angular velocity"),
}

REAL_VARIABLES: tuple[Variable, ...] = (
    Variable("time", "Real", "independent", "continuous", "s", None, "simulation time"),
    _param("m1", "kg", "link 1 mass, a point mass at lc1"),
    _param("m2", "kg", "link 2 mass, a point mass at lc2"),
    _param("l1", "m", "link 1 length"),
    _param("l2", "m", "link 2 length"),
    _param("lc1", "m", "link 1 centre of mass from joint 1"),
    _param("lc2", "m", "link 2 centre of mass from joint 2"),
    _param("g", "m/s2", "gravitational acceleration"),
    _param("kb", "N.m/rad", "joint stiffness"),
    _param("bs", "N.m.s/rad", "joint damping"),
    _param("ka", "N.m.s/rad", "link viscous friction"),
    _param("bv", "N.m.s/rad", "rotor damping"),
    _param("J", "kg.m2", "rotor inertia"),
    _param("kt", "N.m/A", "motor torque constant"),
    _param("Ra", "Ohm", "winding resistance (electrical power only; the paper gives none)"),
    Variable("rtol", "Real", "parameter", "fixed", "1", 1e-7, "internal solver relative tolerance"),
    Variable("atol", "Real", "parameter", "fixed", "1", 1e-9, "internal solver absolute tolerance"),
    Variable("solver_substeps", "Real", "parameter", "fixed", "1", 0.0,
             "0 (default): adaptive Rodas4 steps under rtol and atol; N (a whole number, 1 to 1000): N equal "
             "L-stable Rodas4 steps per communication step, without error control (docs/explanation/solver.md)"),
    Variable("solver_first_step", "Real", "parameter", "fixed", "s", 0.0,
             "with solver_substeps N > 0: 0 (default) for N equal steps; h0 > 0 for steps growing "
             "geometrically from h0, which resolve the motor-link layer after each jump of the currents"),
    *(
        Variable(f"{n}_start", "Real", "parameter", "fixed", u, 0.0, f"initial value of {n}")
        for n, (u, _) in _STATE_DOC.items()
    ),
    Variable("i1", "Real", "input", "continuous", "A", 0.0, "motor 1 current"),
    Variable("i2", "Real", "input", "continuous", "A", 0.0, "motor 2 current"),
    Variable("d_theta1", "Real", "input", "continuous", "rad", 0.0,
             "base excitation added to link 1's angle as seen by joint 1, friction and gravity"),
    Variable("d_omega1", "Real", "input", "continuous", "rad/s", 0.0,
             "base excitation added to link 1's velocity as seen by joint 1 and friction"),
    *(_out(n, u, d) for n, (u, d) in _STATE_DOC.items()),
    _out("tip_x", "m", "link 2 tip, horizontal"),
    _out("tip_y", "m", "link 2 tip, vertical (up positive, joint 1 at 0)"),
    _out("tau1", "N.m", "motor 1 torque kt*i1"),
    _out("tau2", "N.m", "motor 2 torque kt*i2"),
    _out("p_mech1", "W", "motor 1 mechanical power tau1*omega3"),
    _out("p_mech2", "W", "motor 2 mechanical power tau2*omega4"),
    _out("p_elec1", "W", "motor 1 electrical power Ra*i1^2 + tau1*omega3"),
    _out("p_elec2", "W", "motor 2 electrical power Ra*i2^2 + tau2*omega4"),
    _out("torque_integral1", "N.m.s", "integral of |tau1| dt (Table 4 'unit torque')"),
    _out("torque_integral2", "N.m.s", "integral of |tau2| dt (Table 4 'unit torque')"),
    _out("work1", "J", "integral of tau1*omega3 dt (signed mechanical work)"),
    _out("work2", "J", "integral of tau2*omega4 dt (signed mechanical work)"),
    _out("abs_work1", "J", "integral of |tau1*omega3| dt"),
    _out("abs_work2", "J", "integral of |tau2*omega4| dt"),
    _out("elec_energy1", "J", "integral of p_elec1 dt"),
    _out("elec_energy2", "J", "integral of p_elec2 dt"),
)

BOOLEAN_VARIABLES: tuple[Variable, ...] = (
    Variable("gravity_on", "Boolean", "parameter", "fixed", "", 1.0, "gravity switch"),
)

INTEGER_VARIABLES: tuple[Variable, ...] = (
    Variable("solver_steps", "Integer", "output", "discrete", "", None,
             "accepted internal solver steps since initialisation"),
    Variable("solver_rejected", "Integer", "output", "discrete", "", None,
             "rejected internal solver steps since initialisation"),
)

ALL_VARIABLES = REAL_VARIABLES + BOOLEAN_VARIABLES + INTEGER_VARIABLES
VALUE_REFERENCES: dict[str, int] = {v.name: i for i, v in enumerate(ALL_VARIABLES)}
BY_NAME: dict[str, Variable] = {v.name: v for v in ALL_VARIABLES}

STATE_NAMES = tuple(_STATE_DOC)
INPUT_NAMES = tuple(v.name for v in REAL_VARIABLES if v.causality == "input")
OUTPUT_NAMES = tuple(v.name for v in ALL_VARIABLES if v.causality == "output")

# (kg, m, s, A, rad) exponents of each unit used above
UNITS: dict[str, dict[str, int]] = {
    "s": {"s": 1},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "m/s2": {"m": 1, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "1": {},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "A": {"A": 1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "J": {"kg": 1, "m": 2, "s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
}


def instantiation_token() -> str:
    """A GUID that changes whenever the interface changes."""
    text = MODEL_VERSION + "".join(f"{v.name}:{v.kind}:{v.causality}:{v.unit};" for v in ALL_VARIABLES)
    return "{" + str(uuid.UUID(hashlib.sha256(text.encode()).hexdigest()[:32])) + "}"
