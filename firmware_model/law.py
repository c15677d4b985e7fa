"""The LQR-KI control law in float64: the reference every firmware format is
compared against.

    u = -K_LQR (x - x_d) - K_I z,     z[k+1] = z[k] + period_s * (C_q x[k] - r)

with ``x_d = [th1d, 0, th2d, 0, th1d, 0, th2d, 0]`` and ``r = [th1d, th2d]``.
The integrator is forward Euler at the sample period (what the firmware
does). ``K_I = None`` gives LQR alone.
"""

from __future__ import annotations

import numpy as np


def desired_state(theta1_rad: float, theta2_rad: float) -> np.ndarray:
    """x_d for link (and motor) set points theta1_rad, theta2_rad."""
    return np.array([theta1_rad, 0.0, theta2_rad, 0.0, theta1_rad, 0.0, theta2_rad, 0.0])


class LqrKiLaw:
    """Float64 LQR(-KI) law. ``tick(x)`` returns the currents [i1, i2] in A."""

    def __init__(self, k_lqr: np.ndarray, k_i: np.ndarray | None, x_d: np.ndarray, period_s: float = 0.001,
                 i_max_a: float = np.inf):
        self.k_lqr = np.asarray(k_lqr, dtype=float)
        if self.k_lqr.shape != (2, 8):
            raise ValueError(f"K_LQR must be 2x8, got {self.k_lqr.shape}")
        self.k_i = None if k_i is None else np.asarray(k_i, dtype=float)
        if self.k_i is not None and self.k_i.shape != (2, 2):
            raise ValueError(f"K_I must be 2x2, got {self.k_i.shape}")
        self.x_d = np.asarray(x_d, dtype=float)
        self.period_s = float(period_s)
        self.i_max_a = float(i_max_a)
        self.z = np.zeros(2)

    def reset(self) -> None:
        self.z[:] = 0.0

    def tick(self, x: np.ndarray) -> np.ndarray:
        """One sample: currents [i1, i2] in A from the measured state x (8,)."""
        e = x - self.x_d
        u = self.k_lqr @ e
        if self.k_i is not None:
            u += self.k_i @ self.z
            self.z[0] += self.period_s * e[0]  # link errors: x_d[0], x_d[2] are the set points
            self.z[1] += self.period_s * e[2]
        u = -u
        if self.i_max_a != np.inf:
            np.clip(u, -self.i_max_a, self.i_max_a, out=u)
        return u
