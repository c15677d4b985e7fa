"""Plain numpy version of the flexible-joint arm (the independent check of the FMU).

The equations are those of ``MODEL.md``: link angles measured from the
downward vertical, point masses at ``lc1``/``lc2``, joint torque
``T_j = kb (thm - th) + bs (thm' - th')``.

State ``x = [th1, th1', th2, th2', th3, th3', th4, th4']`` (rad, rad/s; 3 and 4
are the motors), input ``u = [i1, i2]`` in A, disturbance
``d = [d_theta1, d_omega1]`` (rad, rad/s): a base excitation added to link 1's
position and velocity as seen by joint 1's spring/damper, link friction and
gravity.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

N_STATES = 8
N_INPUTS = 2
STATE_NAMES = ("theta1", "omega1", "theta2", "omega2", "theta3", "omega3", "theta4", "omega4")


@dataclasses.dataclass(frozen=True)
class Params:
    """Physical parameters in SI units (defaults: MODEL.md)."""

    m1: float = 10.0  # kg
    m2: float = 10.0  # kg
    l1: float = 0.8  # m
    l2: float = 0.8  # m
    lc1: float = 0.4  # m
    lc2: float = 0.4  # m
    g: float = 9.81  # m/s^2
    kb: float = 400.0  # N m/rad
    bs: float = 520.0  # N m s/rad
    ka: float = 5.0  # N m s/rad
    bv: float = 0.02  # N m s/rad
    J: float = 0.001  # kg m^2
    kt: float = 0.8  # N m/A
    Ra: float = 0.0  # ohm, winding resistance (the paper gives none)
    gravity_on: float = 1.0  # 1 = gravity acts, 0 = switched off

    def replace(self, **changes: float) -> "Params":
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


PAPER_G_MPS2 = 9.8  # the value under which the paper's Table 2 comes out


def mass_matrix(p: Params, th2: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """M(th2) as nested tuples ((m11, m12), (m21, m22)) in kg m^2."""
    c2 = math.cos(th2)
    m22 = p.m2 * p.lc2**2
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.m1 * p.lc1**2 + p.m2 * p.l1**2 + m22 + 2.0 * p.m2 * p.l1 * p.lc2 * c2
    return ((m11, m12), (m12, m22))


def derivatives(p: Params, x: np.ndarray, u: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
    """dx/dt for state ``x`` (8,), currents ``u`` (2,) in A, disturbance ``d`` (2,)."""
    th1, w1, th2, w2, th3, w3, th4, w4 = x
    d_th1, d_w1 = (0.0, 0.0) if d is None else d
    th1e = th1 + d_th1
    w1e = w1 + d_w1
    tj1 = p.kb * (th3 - th1e) + p.bs * (w3 - w1e)
    tj2 = p.kb * (th4 - th2) + p.bs * (w4 - w2)
    h = p.m2 * p.l1 * p.lc2 * math.sin(th2)
    v1 = -h * (2.0 * w1 * w2 + w2 * w2)
    v2 = h * w1 * w1
    gg = p.g * p.gravity_on
    s12 = math.sin(th1e + th2)
    g1 = (p.m1 * p.lc1 + p.m2 * p.l1) * gg * math.sin(th1e) + p.m2 * p.lc2 * gg * s12
    g2 = p.m2 * p.lc2 * gg * s12
    r1 = tj1 - p.ka * w1e - v1 - g1
    r2 = tj2 - p.ka * w2 - v2 - g2
    (m11, m12), (_, m22) = mass_matrix(p, th2)
    det = m11 * m22 - m12 * m12
    a1 = (m22 * r1 - m12 * r2) / det
    a2 = (m11 * r2 - m12 * r1) / det
    am1 = (p.kt * u[0] - p.bv * w3 - tj1) / p.J
    am2 = (p.kt * u[1] - p.bv * w4 - tj2) / p.J
    return np.array([w1, a1, w2, a2, w3, am1, w4, am2])


def tip_position(p: Params, x: np.ndarray) -> tuple[float, float]:
    """Tip (x, y) in m; angles from the downward vertical, y up."""
    th1, th12 = x[0], x[0] + x[2]
    return (p.l1 * math.sin(th1) + p.l2 * math.sin(th12), -p.l1 * math.cos(th1) - p.l2 * math.cos(th12))


def linearize(p: Params, x0: np.ndarray, u0: np.ndarray | None = None, rel_step: float = 1e-6):
    """Central-difference Jacobians ``(A, B)`` of :func:`derivatives` at ``(x0, u0)``."""
    x0 = np.asarray(x0, dtype=float)
    u0 = np.zeros(N_INPUTS) if u0 is None else np.asarray(u0, dtype=float)
    a = np.zeros((N_STATES, N_STATES))
    b = np.zeros((N_STATES, N_INPUTS))
    for j in range(N_STATES):
        dx = rel_step * max(1.0, abs(x0[j]))
        e = np.zeros(N_STATES)
        e[j] = dx
        a[:, j] = (derivatives(p, x0 + e, u0) - derivatives(p, x0 - e, u0)) / (2 * dx)
    for j in range(N_INPUTS):
        du = rel_step * max(1.0, abs(u0[j]))
        e = np.zeros(N_INPUTS)
        e[j] = du
        b[:, j] = (derivatives(p, x0, u0 + e) - derivatives(p, x0, u0 - e)) / (2 * du)
    return a, b
