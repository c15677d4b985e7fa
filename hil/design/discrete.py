"""The sampled loop as the firmware closes it, linearised: plant discretised
with a zero-order hold at the period, latency as delay states, the forward-
Euler integrator and (optionally) the velocity estimator.

With latency L = m + f ticks (f in [0, 1)), over [t_k, t_k+1) the plant gets
u[k-m-1] for the first f T and u[k-m] for the rest:

    x[k+1] = Phi x[k] + Gamma_a u[k-m-1] + Gamma_b u[k-m]
    Phi = e^{A T},  Gamma_b = int_0^{(1-f)T} e^{A s} ds B,
    Gamma_a = e^{A (1-f) T} int_0^{f T} e^{A s} ds B

The controller of tick k: u[k] = -K_x xhat[k] - K_z z[k], z[k+1] = z[k] +
T (theta1, theta2)[k]. With estimated velocities xhat's velocities are
v[k] = (1 - alpha) v[k-1] + (alpha / T) (theta[k] - theta[k-1]), which adds
the previous filter output and the previous angles as states. Quantisation
is left out: this is the small-signal loop.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from firmware_model.firmware import split_latency
from bus.board import ANGLE_INDEX, VELOCITY_INDEX


def zoh_pieces(a: np.ndarray, b: np.ndarray, period_s: float, fraction: float):
    """(Phi, Gamma_a, Gamma_b) of the split hold above."""
    n, m = b.shape

    def phi_gamma(tau):
        big = np.zeros((n + m, n + m))
        big[:n, :n], big[:n, n:] = a * tau, b * tau
        e = scipy.linalg.expm(big)
        return e[:n, :n], e[:n, n:]

    phi, _ = phi_gamma(period_s)
    phi_b, gamma_b = phi_gamma((1.0 - fraction) * period_s)
    if fraction > 0:
        _, gamma_f = phi_gamma(fraction * period_s)
        gamma_a = phi_b @ gamma_f
    else:
        gamma_a = np.zeros_like(gamma_b)
    return phi, gamma_a, gamma_b


def closed_loop(a: np.ndarray, b: np.ndarray, k_aug: np.ndarray, period_s: float, latency_ticks: float = 0.0,
                velocity_estimate: bool = False, filter_alpha: float = 1.0) -> np.ndarray:
    """The closed-loop transition matrix of the augmented sampled state."""
    m, f = split_latency(latency_ticks)
    n_buf = m + 1 if f > 0 else m  # u[k-1] .. u[k-n_buf]
    kx, kz = k_aug[:, :8], k_aug[:, 8:]
    ix = slice(0, 8)
    iz = slice(8, 10)
    pos = 10
    if velocity_estimate:
        iv, ip = slice(pos, pos + 4), slice(pos + 4, pos + 8)
        pos += 8
    ibuf = [slice(pos + 2 * i, pos + 2 * i + 2) for i in range(n_buf)]
    n = pos + 2 * n_buf

    # xhat[k] as a map of the augmented state
    xhat = np.zeros((8, n))
    P = np.zeros((4, 8))
    for r, c in enumerate(ANGLE_INDEX):
        P[r, c] = 1.0
        xhat[c, ix] = P[r]
    vel_new = np.zeros((4, n))
    if velocity_estimate:
        vel_new[:, iv] = (1.0 - filter_alpha) * np.eye(4)
        vel_new[:, ix] = filter_alpha / period_s * P
        vel_new[:, ip] = -filter_alpha / period_s * np.eye(4)
        for r, c in enumerate(VELOCITY_INDEX):
            xhat[c] = vel_new[r]
    else:
        for c in VELOCITY_INDEX:
            xhat[c, c] = 1.0
    u_now = -kx @ xhat
    u_now[:, iz] -= kz

    def u_delayed(j):
        if j == 0:
            return u_now
        sel = np.zeros((2, n))
        sel[:, ibuf[j - 1]] = np.eye(2)
        return sel

    phi, gamma_a, gamma_b = zoh_pieces(a, b, period_s, f)
    cl = np.zeros((n, n))
    cl[ix, ix] = phi
    cl[ix] += gamma_b @ u_delayed(m)
    if f > 0:
        cl[ix] += gamma_a @ u_delayed(m + 1)
    cl[iz, iz] = np.eye(2)
    cl[iz] += period_s * xhat[[0, 2]]
    if velocity_estimate:
        cl[iv] = vel_new
        cl[ip, ix] = P
    for i in range(n_buf):
        cl[ibuf[i]] = u_now if i == 0 else u_delayed(i)
    return cl


def spectral_radius(a, b, k_aug, period_s, latency_ticks=0.0, velocity_estimate=False, filter_alpha=1.0):
    eig = np.linalg.eigvals(closed_loop(a, b, k_aug, period_s, latency_ticks, velocity_estimate, filter_alpha))
    return float(np.max(np.abs(eig))), eig


def latency_margin(a, b, k_aug, period_s, velocity_estimate=False, filter_alpha=1.0, step_ticks=0.25,
                   max_ticks=60.0) -> float | None:
    """The smallest latency (to ``step_ticks``) at which the loop is unstable,
    or None if it is stable up to ``max_ticks``."""
    lat = 0.0
    while lat <= max_ticks + 1e-9:
        if spectral_radius(a, b, k_aug, period_s, lat, velocity_estimate, filter_alpha)[0] >= 1.0:
            return lat
        lat += step_ticks
    return None
