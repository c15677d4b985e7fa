"""Linearisation and LQR / LQR-KI design (section 3 and the appendix).

The augmented model adds the integrals of the link position errors:
``A_aug = [[A, 0], [C_q, 0]]``, ``B_aug = [[B], [0]]`` with ``C_q`` picking
theta1 and theta2, and ``K_aug = [K_LQR | K_I]`` from ``control.lqr``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hil.design import paper
from hil.signals import held_signals
from plant_fmu.reference import Params, linearize


def _control():
    """python-control, imported where a design or a margin is computed (about 1 s
    of imports: scipy.signal, matplotlib), not by every command that reads this
    module. It looks for its optional Slycot (an import inside a bare except)
    the first time control.lqr runs: an interrupt landing there was swallowed
    with it, and the command ran on to exit 0. Looked for here, with the
    signals held, the interrupt acts once the look is done."""
    with held_signals():
        import control

        control.exception.slycot_check()
    return control

CQ = np.zeros((2, 8))
CQ[0, 0] = CQ[1, 2] = 1.0


def load_gains(path) -> np.ndarray:
    """K = [K_LQR | K_I] (2 x 10) from a design JSON written by ``hil design --out``."""
    import json
    import pathlib

    from hil.errors import InputError

    from bus.files import UnreadableFile, read_input

    p = pathlib.Path(path)
    try:
        d = json.loads(read_input(p, "a design JSON (hil design --out)"))
    except UnreadableFile as e:
        raise InputError(str(e)) from None
    except (json.JSONDecodeError, RecursionError) as e:
        raise InputError(f"{p}: not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a JSON object with K_lqr and K_i")
    out = []
    for key, shape in (("K_lqr", (2, 8)), ("K_i", (2, 2))):
        if key not in d or d[key] is None:
            raise InputError(f"{p}: field '{key}' missing (an LQR-KI design is needed)")
        try:
            v = np.asarray(d[key], dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{p}: field '{key}': not a matrix of numbers") from None
        if v.shape != shape:
            raise InputError(f"{p}: field '{key}': expected {shape[0]}x{shape[1]}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError(f"{p}: field '{key}': values must be finite")
        out.append(v)
    return np.hstack(out)


def operating_point(theta1_rad: float, theta2_rad: float) -> np.ndarray:
    """x0 with links and motors at the same angles, at rest."""
    return np.array([theta1_rad, 0, theta2_rad, 0, theta1_rad, 0, theta2_rad, 0], dtype=float)


def linear_model(params: Params | None = None, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the nonlinear model at x0 (default: the paper's [pi/2, 0] point)."""
    return linearize(params or Params(), paper.X0_WORST_CASE if x0 is None else x0)


def augment(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a_aug = np.block([[a, np.zeros((8, 2))], [CQ, np.zeros((2, 2))]])
    b_aug = np.vstack([b, np.zeros((2, 2))])
    return a_aug, b_aug


@dataclasses.dataclass
class Design:
    k_lqr: np.ndarray  # 2x8
    k_i: np.ndarray | None  # 2x2, None for LQR alone
    a: np.ndarray
    b: np.ndarray
    source: str

    @property
    def k_aug(self) -> np.ndarray:
        return np.hstack([self.k_lqr, self.k_i if self.k_i is not None else np.zeros((2, 2))])

    def closed_loop_matrix(self) -> np.ndarray:
        if self.k_i is None:
            return self.a - self.b @ self.k_lqr
        a_aug, b_aug = augment(self.a, self.b)
        return a_aug - b_aug @ self.k_aug

    def poles(self) -> np.ndarray:
        p = np.linalg.eigvals(self.closed_loop_matrix())
        return p[np.lexsort((p.imag, -p.real))]  # slowest first, like Table 5

    def to_json(self) -> dict:
        p = self.poles()
        wn = np.abs(p)
        return {
            "source": self.source,
            "K_lqr": self.k_lqr.tolist(),
            "K_i": None if self.k_i is None else self.k_i.tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in p],
            "damping": [float(-z.real / w) if w > 0 else 1.0 for z, w in zip(p, wn)],
            "natural_frequency_rad_s": wn.tolist(),
            "margins": input_margins(self),
        }


def design_lqr_ki(q: np.ndarray | None = None, r: np.ndarray | None = None, params: Params | None = None,
                  x0: np.ndarray | None = None, integral: bool = True) -> Design:
    """LQR-KI on the 10-state augmented model (or LQR on the 8-state one)."""
    a, b = linear_model(params, x0)
    r = paper.R if r is None else np.asarray(r, dtype=float)
    if integral:
        q = paper.Q_MODEL if q is None else np.asarray(q, dtype=float)
        _check_weights(q, r, 10)
        k, _, _ = _control().lqr(*augment(a, b), q, r)
        return Design(np.asarray(k)[:, :8], np.asarray(k)[:, 8:], a, b, "lqr_ki design")
    q = paper.Q_MODEL[:8, :8] if q is None else np.asarray(q, dtype=float)
    _check_weights(q, r, 8)
    k, _, _ = _control().lqr(a, b, q, r)
    return Design(np.asarray(k), None, a, b, "lqr design")


def _check_weights(q: np.ndarray, r: np.ndarray, n: int) -> None:
    if q.shape != (n, n):
        raise ValueError(f"Q must be {n}x{n} for this design, got {q.shape}")
    if r.shape != (2, 2):
        raise ValueError(f"R must be 2x2, got {r.shape}")
    if np.any(np.linalg.eigvalsh((q + q.T) / 2) < 0):
        raise ValueError("Q must be positive semi-definite")
    if np.any(np.linalg.eigvalsh((r + r.T) / 2) <= 0):
        raise ValueError("R must be positive definite")


def paper_design(params: Params | None = None, integral: bool = True) -> Design:
    """The appendix K_LQR and K_I on the model linearised at [pi/2, 0]."""
    a, b = linear_model(params)
    return Design(paper.K_LQR.copy(), paper.K_I.copy() if integral else None, a, b, "paper appendix")


def _db(gm: float) -> float:
    if gm is None or not np.isfinite(gm):
        return math.inf
    return 20 * math.log10(gm) if gm > 0 else -math.inf


def _margins(sys) -> dict:
    gm, pm, wcg, wcp = _control().stability_margins(sys)[:4]
    return {"gain_margin_db": _db(gm), "phase_margin_deg": float(pm) if np.isfinite(pm) else math.inf,
            "phase_crossover_rad_s": float(wcg) if np.isfinite(wcg) else None,
            "gain_crossover_rad_s": float(wcp) if np.isfinite(wcp) else None}


def input_margins(d: Design) -> dict:
    """Continuous loop-at-the-plant-input margins, one channel broken at a time
    (the other loop closed): L_j(s) = K_j (sI - A_cl,j)^-1 B_j."""
    a, b = (augment(d.a, d.b) if d.k_i is not None else (d.a, d.b))
    k = d.k_aug if d.k_i is not None else d.k_lqr
    out = {}
    for j, name in enumerate(("motor1", "motor2")):
        o = 1 - j
        a_j = a - np.outer(b[:, o], k[o])  # other channel closed
        loop = _control().ss(a_j, b[:, [j]], k[[j]], 0)
        out[name] = _margins(loop)
    return out


def open_loop_margins(theta1_rad: float, theta2_rad: float, params: Params | None = None) -> dict:
    """Table 1 under this project's loop definition: the plant linearised at
    [theta1, theta2] alone, SISO from motor current i_j to link angle theta_j
    with the other current held at zero, closed by unity negative feedback."""
    a, b = linear_model(params, operating_point(theta1_rad, theta2_rad))
    out = {"open_loop_poles": sorted(np.linalg.eigvals(a).tolist(), key=lambda z: -z.real)}
    for j, (name, row) in enumerate((("link1", 0), ("link2", 2))):
        c = np.zeros((1, 8))
        c[0, row] = 1.0
        out[name] = _margins(_control().ss(a, b[:, [j]], c, 0))
    unstable = any(z.real > 1e-9 for z in out["open_loop_poles"])
    out["open_loop_stable"] = not unstable
    return out
