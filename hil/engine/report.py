"""Tables in the paper's layout, CSV time series and PNG plots of a scenario.

Every file is written atomically (:func:`bus.files.atomic_write`), so an
interrupted run never leaves a half-written result.
"""

from __future__ import annotations

import csv
import io
import math
import pathlib

import numpy as np

from bus.files import atomic_write
from hil.outputs import pyplot, save_png
from hil.design import paper
from hil.engine.run import ELEMENT_INDEX
from hil.engine.scenario import ScenarioResult

LABELS = {"lqr": "K_LQR", "lqr_ki": "K_LQR+KI"}


def _paper_rmse(table: int):
    return paper.TABLE2 if table == 2 else paper.TABLE3 if table == 3 else None


def rmse_table(result: ScenarioResult) -> str:
    """Table 2 / 3 layout: the paper's value beside the project's."""
    ref = _paper_rmse(result.scenario.paper_table)
    metrics = result.rmse_table()
    ctrls = list(metrics)
    out = io.StringIO()
    title = f"Table {result.scenario.paper_table}" if ref else "Errors"
    out.write(f"{title}: {result.scenario.title} (disturbance: {result.scenario.disturbance.mode}, "
              f"g = {result.scenario.g_mps2} m/s^2, {result.scenario.horizon_s:g} s, FMI {result.fmi_version})\n")
    out.write("final |error| at the horizon (the paper's 'RMSE' column), then the RMSE over the run\n")
    head = f"{'Elements':<10}"
    for c in ctrls:
        head += f" | {LABELS[c] + ' paper':>15} {LABELS[c] + ' here':>15} {'RMSE here':>10}"
    out.write(head + "\n" + "-" * len(head) + "\n")
    for el in ELEMENT_INDEX:
        row = f"{el:<10}"
        for c in ctrls:
            p = f"{ref[c][el]:.6f}" if ref and c in ref else "-"
            row += (f" | {p:>15} {metrics[c]['final_abs_error'][el]:>15.6f}"
                    f" {metrics[c]['rmse'][el]:>10.6f}")
        out.write(row + "\n")
    return out.getvalue()


def energy_table(result: ScenarioResult) -> str:
    e = result.energy_table()
    if e is None:
        return ""
    p = paper.TABLE4
    out = io.StringIO()
    out.write("Table 4: energy, integral of |kt i| dt in N m s ('unit torque'), LQR-KI, "
              f"{result.scenario.horizon_s:g} s\n")
    head = (f"{'Elements':<8} | {'rigid paper':>11} {'rigid here':>11} | {'flex paper':>10} {'flex here':>10} | "
            f"{'saving % paper':>14} {'here':>8} | {'|work| saving % here':>20}")
    out.write(head + "\n" + "-" * len(head) + "\n")
    for k in ("motor1", "motor2", "total"):
        out.write(f"{k:<8} | {p['rigid'][k]:>11.2f} {e['rigid'][k]:>11.2f} | {p['flexible'][k]:>10.2f} "
                  f"{e['flexible'][k]:>10.2f} | {p['saving_percent'][k]:>14.2f} {e['saving_percent'][k]:>8.2f} | "
                  f"{e['abs_work_saving_percent'][k]:>20.2f}\n")
    return out.getvalue()


def format_tables(result: ScenarioResult) -> str:
    text = rmse_table(result)
    if result.energy_table() is not None:
        text += "\n" + energy_table(result)
    return text


def write_csv(result: ScenarioResult, folder: pathlib.Path) -> list[pathlib.Path]:
    """One CSV per run: time, the 8 states, their errors, the currents, torques and |torque| integral."""
    paths = []
    names = ("theta1", "omega1", "theta2", "omega2", "theta3", "omega3", "theta4", "omega4")
    for label, r in result.runs.items():
        kt = r.kt_nm_per_a
        u = np.vstack([r.u_a, r.u_a[-1:]])  # the last sample holds the last command
        e = r.errors()
        cum = np.concatenate([[[0.0, 0.0]], np.cumsum(np.abs(kt * r.u_a) * result.scenario.period_s, axis=0)])
        path = folder / f"{label}.csv"
        with atomic_write(path, "w") as f:
            w = csv.writer(f)
            w.writerow(["t_s", *(f"{n}_{'rad' if n.startswith('theta') else 'rad_s'}" for n in names),
                        *(f"error_{k}_rad" for k in ELEMENT_INDEX), "i1_a", "i2_a", "tau1_nm", "tau2_nm",
                        "torque_integral1_nms", "torque_integral2_nms"])
            for k in range(len(r.t_s)):
                w.writerow([f"{r.t_s[k]:.6f}", *(f"{v:.10g}" for v in r.x[k]),
                            *(f"{e[k, i]:.10g}" for i in ELEMENT_INDEX.values()),
                            f"{u[k, 0]:.10g}", f"{u[k, 1]:.10g}", f"{kt * u[k, 0]:.10g}", f"{kt * u[k, 1]:.10g}",
                            f"{cum[k, 0]:.10g}", f"{cum[k, 1]:.10g}"])
        paths.append(path)
    return paths


def write_plots(result: ScenarioResult, folder: pathlib.Path) -> list[pathlib.Path]:
    """PNG figures like the paper's: errors per controller, the disturbance, energy tracking."""
    plt = pyplot()

    paths = []
    s = result.scenario
    for label, r in result.runs.items():
        fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
        e = r.errors()
        for ax, (el, i) in zip(axes, ELEMENT_INDEX.items()):
            ax.plot(r.t_s, e[:, i], lw=0.8)
            ax.axhline(0, color="k", lw=0.4)
            ax.set_ylabel(f"{el} error [rad]")
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("t [s]")
        variant = "" if r.variant == "flexible" else f", {r.variant} joints"
        fig.suptitle(f"{s.title}: positioning error, {LABELS[r.controller]}{variant}")
        paths.append(save_png(fig, folder / f"error_{label}.png"))
    if s.disturbance.mode != "none":
        t = np.arange(0, min(s.horizon_s, 2 * math.pi), s.period_s)
        z = s.disturbance.at(t)
        fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
        axes[0].plot(t, z[:, 0], lw=0.6)
        axes[0].set_ylabel("Z [rad]")
        axes[1].plot(t, z[:, 1], lw=0.8)
        axes[1].set_ylabel("z [rad/s]")
        axes[1].set_xlabel("t [s]")
        fig.suptitle(f"Disturbance on link 1 ({s.disturbance.mode})")
        paths.append(save_png(fig, folder / "disturbance.png"))
    if result.energy_table() is not None:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
        for ax, label in zip(axes, ("lqr_ki", "lqr_ki_rigid")):
            r = result.runs[label]
            cum = np.cumsum(np.abs(r.kt_nm_per_a * r.u_a) * s.period_s, axis=0)
            ax.plot(r.t_s[1:], cum[:, 0], label="motor 1")
            ax.plot(r.t_s[1:], cum[:, 1], label="motor 2")
            ax.plot(r.t_s[1:], cum.sum(axis=1), label="total")
            ax.set_title(f"{r.variant} joints")
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("integral of |tau| dt [N m s]")
        axes[0].legend()
        fig.suptitle("Energy tracking (Figs. 9-10)")
        paths.append(save_png(fig, folder / "energy.png"))
    return paths

