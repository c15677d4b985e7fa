"""Validation of a firmware gain table before it is flashed (``hil validate-gains``).

Five checks, each PASS or FAIL with the reason (``docs/reference/validation.md``):

1. table: the file parses, its dimensions and CRC are right, its values
   finite, its period the firmware's;
2. quantization: every applied gain within one LSB of the float design;
3. headroom: the fixed-point accumulator and states over the operating
   envelope (a bound) and in the runs of check 5 (observed), against the
   format's range: no silent overflow;
4. stability: the spectral radius of the linearised sampled loop (ZOH at the
   period, latency as delay states, the integrator and the velocity
   estimator), and the latency at which it would go unstable;
5. scenarios: the fixed-point and vibration scenarios in lock-step with the
   emulator against the float design without latency or quantization:
   the RMSE of the difference within ``rmse_tolerance`` of the reference's own
   tracking RMSE, per element.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Callable

import numpy as np

from firmware_model import gains as G
from firmware_model.firmware import FirmwareConfig
from hil.design import lqr as design_mod
from hil.design import discrete
from hil.engine import scenario as S
from hil.engine.loop import DIVERGED_RAD
from hil.engine.run import ELEMENT_INDEX
from hil.engine.spec import RunSpec, run_spec, settle, stats_of
from plant_fmu.reference import Params
from plant_fmu.solver import DEFAULT as DEFAULT_SOLVER, SolverMode

DEFAULT_SCENARIOS = ("fixed-point", "vibration")
DEFAULT_RMSE_TOLERANCE = 0.05
#: the operating envelope of check 3: |angle error| in rad, |velocity| in rad/s
DEFAULT_ENVELOPE = {"angle_error_rad": math.pi / 2, "velocity_rad_s": 6.0}
ELEMENTS = ELEMENT_INDEX
G_MPS2 = 9.8  # the paper's runs (MODEL.md)


def ticks(n: float) -> str:
    return f"{n:g} tick" + ("" if n == 1 else "s")


def gain_name(i: int, j: int) -> str:
    return f"K_LQR({i + 1},{j + 1})" if j < 8 else f"K_I({i + 1},{j - 7})"


@dataclasses.dataclass
class Check:
    number: int
    name: str
    passed: bool | None  # None: not run
    summary: str
    details: dict = dataclasses.field(default_factory=dict)

    @property
    def status(self) -> str:
        return "SKIP" if self.passed is None else "PASS" if self.passed else "FAIL"

    def to_json(self) -> dict:
        return {"check": self.number, "name": self.name, "status": self.status, "summary": self.summary,
                "details": self.details}


@dataclasses.dataclass
class Report:
    file: str
    checks: list[Check]
    table: dict | None
    firmware: dict | None
    design_source: str
    unreadable: bool = False
    solver: SolverMode | None = None  # the plant's solver mode of check 5 (plant_fmu/solver.py)
    backend: str | None = None  # the firmware back-end of check 5

    @property
    def passed(self) -> bool:
        return not self.unreadable and all(c.passed is not False for c in self.checks)

    @property
    def verdict(self) -> str:
        return "PASS" if self.passed else "FAIL"

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.passed is False]

    def to_json(self) -> dict:
        return {"file": self.file, "verdict": self.verdict, "unreadable": self.unreadable,
                "failed_checks": [c.name for c in self.failed], "table": self.table, "firmware": self.firmware,
                "design": self.design_source, "check5_backend": self.backend,
                "solver": self.solver.to_json() if self.solver else None,
                "checks": [c.to_json() for c in self.checks]}

    def text(self) -> str:
        lines = [f"validate-gains {self.file}"]
        if self.table:
            t = self.table
            lines.append(f"  table:    {t['format']}, shift {t['shift']}, period {t['period_us']} us, "
                         f"CRC-32 {t['crc32']}")
        if self.firmware:
            f = self.firmware
            io = f["io"]
            cpr = list(io["counts_per_rev"])
            enc = str(cpr[0]) if len(set(cpr)) == 1 else "/".join(str(c) for c in cpr)
            vel = f"estimated ({f['velocity_cutoff_hz']:g} Hz)" if f["velocity_source"] == "estimate" \
                else "from the rate sensors"
            lines.append(f"  firmware: {f['format']} at {f['period_s'] * 1e3:g} ms, latency {ticks(f['latency_ticks'])}, "
                         f"encoders {enc} counts/rev, "
                         f"{io['dac_bits']}-bit DAC over +/-{io['i_max_a']:g} A, velocity {vel}")
        if self.table:
            lines.append(f"  design:   {self.design_source}")
        if self.solver:
            lines.append(f"  check 5:  {self.backend} back-end; {self.solver.describe()}")
        for c in self.checks:
            lines.append(f"  {c.number} {c.status:<4} {c.name:<13} {c.summary}")
        if self.failed:
            lines.append(f"{self.verdict}: check {', '.join(f'{c.number} ({c.name})' for c in self.failed)}")
        else:
            lines.append(self.verdict)
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------
def check_table(path: pathlib.Path, period_s: float | None, fmt: str | None):
    """Check 1. Returns (Check, applied GainTable or None, the file's GainTable or None)."""
    try:
        table = G.read(path)
    except G.GainTableError as e:
        return Check(1, "table", False, str(e)), None, None
    details = {"format": table.fmt, "shift": table.shift, "period_us": table.period_us,
               "crc32": f"0x{table.crc32:08X}", "dims": [G.ROWS, G.COLS]}
    problems = []
    if period_s is not None and abs(period_s - table.period_s) > 1e-9:
        problems.append(f"the table is for a period of {table.period_us} us, the firmware runs at "
                        f"{period_s * 1e6:g} us")
    applied = G.convert(table, fmt or table.fmt)
    if applied is not table:
        details["converted_to"] = fmt
    if problems:
        return Check(1, "table", False, "; ".join(problems), details), applied, table
    summary = f"parses; {G.ROWS} x {G.COLS}, CRC-32 {details['crc32']} right, values finite"
    if "converted_to" in details:
        summary += f"; converted {table.fmt} -> {fmt} for this firmware"
    return Check(1, "table", True, summary, details), applied, table


def lsb_of(table: G.GainTable) -> np.ndarray:
    if table.fmt == "float32":
        return np.spacing(np.abs(table.raw.astype(np.float32))).astype(float)
    return np.full((G.ROWS, G.COLS), 2.0 ** (table.shift - G.FRACTION_BITS[table.fmt]))


def check_quantization(applied: G.GainTable, design_k: np.ndarray) -> Check:
    """Check 2: each applied gain within one LSB of the design."""
    g = applied.gains
    lsb = lsb_of(applied)
    err = np.abs(g - design_k)
    in_lsb = err / lsb
    worst = np.unravel_index(np.argmax(in_lsb), in_lsb.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(design_k != 0, err / np.abs(design_k), np.where(err == 0, 0.0, np.inf))
    lost = [gain_name(i, j) for i, j in zip(*np.nonzero((np.abs(design_k) < lsb) & (design_k != 0)))]
    details = {"applied": g.tolist(), "max_error_lsb": float(in_lsb.max()), "worst_gain": gain_name(*worst),
               "worst_design": float(design_k[worst]), "worst_applied": float(g[worst]),
               "max_abs_error": float(err.max()), "max_rel_error": float(np.max(rel[np.isfinite(rel)], initial=0.0)),
               "lsb": float(lsb.max()) if applied.fmt != "float32" else "1 ulp of each value",
               "gains_below_one_lsb": lost,
               "errors": {gain_name(i, j): float(g[i, j] - design_k[i, j]) for i in range(2) for j in range(10)}}
    ok = bool(in_lsb.max() <= 1.0 + 1e-9)
    w = gain_name(*worst)
    if ok:
        summary = f"every gain within {in_lsb.max():.2f} LSB of the design (worst {w})"
        if lost:
            summary += f"; {len(lost)} below one LSB: {', '.join(lost)}"
    else:
        sign = " (sign flipped)" if np.sign(g[worst]) == -np.sign(design_k[worst]) != 0 else ""
        ratio = g[worst] / design_k[worst] if design_k[worst] else math.inf
        summary = (f"{w} is {g[worst]:.6g} against the design's {design_k[worst]:.6g}{sign}: "
                   f"{in_lsb.max():.3g} LSB off (ratio {ratio:.4g})")
    return Check(2, "quantization", ok, summary, details)


def check_headroom(applied: G.GainTable, config: FirmwareConfig, stats: list, max_current_a: float,
                   envelope: dict) -> Check:
    """Check 3: accumulator and state range over the envelope, and as observed."""
    fmt = config.fmt
    details = {"envelope": envelope}
    if fmt in ("float32", "float64"):
        details["largest_command_a"] = max_current_a
        return Check(3, "headroom", True, f"{fmt}: no fixed-point range; largest command in the runs "
                                          f"{max_current_a:.4g} A", details)
    fs = config.state_full_scale
    s_max = np.array([envelope["angle_error_rad"], envelope["velocity_rad_s"]] * 4
                     + [config.integrator_limit_rad_s] * 2) / fs
    frac_bits = G.FRACTION_BITS[fmt]
    kq = np.abs(applied.raw.astype(float)) / 2.0 ** frac_bits
    bound = kq @ np.minimum(s_max, 1.0)
    details.update({"observed_runs": len(stats), "state_full_scale": fs, "accumulator_bound": bound.tolist(),
                    "spare_bits": [float(-math.log2(b)) if b > 0 else math.inf for b in bound],
                    "product_range_a": 2.0 ** (applied.shift + config.state_full_scale_log2),
                    "observed_peak_accumulator": max((s.peak_acc_frac for s in stats), default=0.0),
                    "observed_peak_state": max((s.peak_state_frac for s in stats), default=0.0),
                    "observed_product_overflows": sum(s.product_overflows for s in stats),
                    "observed_state_saturations": sum(s.state_saturations for s in stats),
                    "observed_output_saturations": sum(s.output_saturations for s in stats)})
    problems = []
    if np.any(s_max >= 1.0):
        problems.append(f"the envelope ({envelope['angle_error_rad']:.3g} rad, {envelope['velocity_rad_s']:.3g} "
                        f"rad/s) exceeds the state full scale {fs:g}: the conversions saturate")
    worst = int(np.argmax(bound))
    if fmt == "q31" and bound[worst] >= 1.0:
        problems.append(f"row {worst + 1}'s q31 accumulator can reach {bound[worst]:.3g} of its range over the "
                        f"envelope and would wrap silently (sum |K| |x| = {bound[worst]:.3g} >= 1)")
    if details["product_range_a"] < config.io.i_max_a:
        problems.append(f"the product saturates at {details['product_range_a']:g} A, below I_max "
                        f"{config.io.i_max_a:g} A")
    if details["observed_product_overflows"]:
        problems.append(f"the runs saw {details['observed_product_overflows']} product overflow(s)")
    if details["observed_state_saturations"]:
        problems.append(f"the runs saw {details['observed_state_saturations']} saturated state conversion(s): a "
                        f"measured or estimated state passed the full scale {fs:g} (raise --full-scale-log2)")
    if problems:
        return Check(3, "headroom", False, "; ".join(problems), details)
    note = " (q15 saturates, never wraps)" if fmt == "q15" else ""
    return Check(3, "headroom", True,
                 f"accumulator at most {bound.max():.3f} of its range over the envelope "
                 f"({min(details['spare_bits']):.1f} bits spare){note}; observed "
                 f"{details['observed_peak_accumulator']:.3f}, states {details['observed_peak_state']:.3f} of "
                 f"full scale", details)


def check_stability(applied: G.GainTable, design_k: np.ndarray, config: FirmwareConfig) -> Check:
    """Check 4: the sampled, delayed loop's spectral radius and latency margin."""
    a, b = design_mod.linear_model(Params(g=G_MPS2))
    k = applied.gains
    est = config.velocity_source == "estimate"
    alpha = config.filter_alpha
    T = config.period_s
    rho, eig = discrete.spectral_radius(a, b, k, T, config.latency_ticks, est, alpha)
    rho_design, _ = discrete.spectral_radius(a, b, design_k, T, 0.0, False)
    margin = discrete.latency_margin(a, b, k, T, est, alpha)
    tau = -T / math.log(rho) if 0 < rho < 1 else math.inf
    order = np.argsort(-np.abs(eig))
    details = {"spectral_radius": rho, "slowest_time_constant_s": tau, "design_spectral_radius": rho_design,
               "unstable_from_latency_ticks": margin, "latency_ticks": config.latency_ticks,
               "linearised_at": "the paper's point [pi/2, 0, 0, 0, pi/2, 0, 0, 0], g = 9.8",
               "largest_eigenvalues": [[float(z.real), float(z.imag)] for z in eig[order[:6]]]}
    lat_text = ("unstable even without latency" if margin == 0 else
                f"unstable from {ticks(margin)} of latency" if margin is not None else
                "stable up to 60 ticks of latency")
    if rho < 1.0:
        return Check(4, "stability", True, f"spectral radius {rho:.6f} (slowest mode {tau:.3g} s; design "
                                           f"{rho_design:.6f}); {lat_text}", details)
    z = eig[order[0]]
    hz = abs(np.angle(z)) / (2 * math.pi * T)
    return Check(4, "stability", False, f"unstable: spectral radius {rho:.6f} >= 1 (eigenvalue {abs(z):.4f} at "
                                        f"{hz:.3g} Hz) with {ticks(config.latency_ticks)} of latency; {lat_text}",
                 details)


def run_scenarios(applied: G.GainTable, design_k: np.ndarray, config: FirmwareConfig, scenarios, tolerance: float,
                  fmi_version: int = 3, progress: Callable[[str, float], None] | None = None,
                  engine: str = "native", solver=None, backend: str = "c"):
    """Check 5: each scenario with the firmware on ``backend`` (c, the host build
    with the emulator's statistics, or python, the emulator) against the float
    reference, both with the plant's ``solver`` (a SolverMode; None: the fast
    mode). Returns (Check, [TickStats], largest |command| in A, {name: (ref Run, LoopRun)})."""
    from plant_fmu.fmu import PlantFMU

    solver = solver or DEFAULT_SOLVER
    design = design_mod.Design(design_k[:, :8], design_k[:, 8:], None, None, "reference")
    stats, runs, largest = [], {}, 0.0
    details: dict = {"tolerance": tolerance, "scenarios": {}}
    problems, worst_text = [], []
    with PlantFMU(fmi_version=fmi_version) as plant:
        for name in scenarios:
            sc = S.load(name)
            params = Params(g=sc.g_mps2)
            cb = (lambda f, n=name: progress(f"{n} float reference", f)) if progress else None
            ref = S.run_closed_loop(plant, sc, "lqr_ki", params, gains=design, progress=cb, solver=solver,
                                    engine=engine)
            cb = (lambda f, n=name: progress(f"{n} firmware {config.fmt}", f)) if progress else None
            lr, fw = run_spec(RunSpec(sc, applied, config, backend=backend, engine=engine,
                                      solver_substeps=solver.substeps, solver_first_step_s=solver.first_step_s),
                              plant, params, progress=cb)
            fw_stats = stats_of(fw)
            if lr.completed:  # a diverging run saturates everything: that is check 5's finding, not check 3's
                stats.append(fw_stats)
            runs[name] = (ref, lr)
            largest = max(largest, float(np.max(np.abs(lr.run.u_a), initial=0.0)))
            ref_rmse = ref.metrics()["rmse"]
            if not lr.completed:
                problems.append(f"{name}: diverged at t = {lr.diverged_at_s:.3f} s (an error passed "
                                f"{DIVERGED_RAD:g} rad or the plant failed)")
                details["scenarios"][name] = {"diverged_at_s": lr.diverged_at_s}
                continue
            # the reference on the firmware's time grid (the same grid unless --period changed it)
            x_ref = ref.x if len(ref.x) == len(lr.run.x) and config.period_s == sc.period_s else \
                np.column_stack([np.interp(lr.run.t_s, ref.t_s, ref.x[:, i]) for i in range(8)])
            d = lr.run.x - x_ref
            diff = {el: float(np.sqrt(np.mean(d[:, i] ** 2))) for el, i in ELEMENTS.items()}
            ratio = {el: diff[el] / ref_rmse[el] for el in ELEMENTS}
            worst = max(ratio, key=ratio.get)
            details["scenarios"][name] = {
                "difference_rmse": diff, "reference_rmse": ref_rmse, "ratio": ratio,
                "firmware_final_abs_error": lr.run.metrics()["final_abs_error"],
                "reference_final_abs_error": ref.metrics()["final_abs_error"],
                "firmware_stats": fw_stats.to_json()}
            worst_text.append(f"{name} {ratio[worst] * 100:.2f} % ({worst})")
            if ratio[worst] > tolerance:
                problems.append(f"{name}: {worst} differs from the float reference by an RMSE of "
                                f"{diff[worst]:.3g} rad, {ratio[worst] * 100:.1f} % of its tracking RMSE "
                                f"(limit {tolerance * 100:g} %)")
    if problems:
        return Check(5, "scenarios", False, "; ".join(problems), details), stats, largest, runs
    return Check(5, "scenarios", True, f"difference from the float reference at most {', '.join(worst_text)} of "
                                       f"the tracking RMSE (limit {tolerance * 100:g} %)", details), \
        stats, largest, runs


def validate(path: str | pathlib.Path, config: FirmwareConfig | None = None, period_s: float | None = None,
             fmt: str | None = None, design_k: np.ndarray | None = None, design_source: str | None = None,
             scenarios=DEFAULT_SCENARIOS, rmse_tolerance: float = DEFAULT_RMSE_TOLERANCE,
             envelope: dict | None = None, fmi_version: int = 3,
             progress: Callable[[str, float], None] | None = None, keep_runs: bool = False,
             engine: str = "native", solver=None, backend: str = "c"):
    """Run the five checks. ``config`` gives the firmware settings; its format
    and period are overridden by ``fmt`` / ``period_s`` or else taken from the
    table. Returns the :class:`Report` (and the runs, if ``keep_runs``)."""
    path = pathlib.Path(path)
    envelope = dict(DEFAULT_ENVELOPE, **(envelope or {}))
    if design_k is None:
        design_k = design_mod.paper_design(Params(g=G_MPS2)).k_aug
        design_source = design_source or "the paper's appendix K_LQR, K_I"
    c1, applied, table = check_table(path, period_s, fmt)
    if applied is None:
        rep = Report(str(path), [c1], None, None, design_source or "", unreadable=True)
        return (rep, {}) if keep_runs else rep
    fmt, period_s = settle(table, fmt, period_s)
    config = (config or FirmwareConfig()).replace(fmt=fmt, period_s=period_s)
    checks = [c1, check_quantization(applied, design_k)]
    c5, stats, largest, runs = run_scenarios(applied, design_k, config, scenarios, rmse_tolerance, fmi_version,
                                             progress, engine, solver, backend)
    checks += [check_headroom(applied, config, stats, largest, envelope), check_stability(applied, design_k, config),
               c5]
    tinfo = {"format": table.fmt, "shift": table.shift, "period_us": table.period_us,
             "crc32": f"0x{table.crc32:08X}", "gains": table.gains.tolist()}
    rep = Report(str(path), checks, tinfo, config.to_json(), design_source or "", solver=solver or DEFAULT_SOLVER,
                 backend=backend)
    return (rep, runs) if keep_runs else rep


def write_plot(rep: Report, runs: dict, config: FirmwareConfig, path: pathlib.Path) -> pathlib.Path:
    """One PNG: the loop's eigenvalues near z = 1, the spectral radius against
    latency, and each scenario's link errors, firmware over float reference."""
    from hil.outputs import pyplot, save_png

    plt = pyplot()

    k = np.asarray(rep.checks[1].details["applied"] if "applied" in rep.checks[1].details else rep.table["gains"])
    a, b = design_mod.linear_model(Params(g=G_MPS2))
    est = config.velocity_source == "estimate"
    n_sc = len(runs)
    fig, axes = plt.subplots(1, 2 + n_sc, figsize=(5 * (2 + n_sc), 4.2))
    _, eig = discrete.spectral_radius(a, b, k, config.period_s, config.latency_ticks, est, config.filter_alpha)
    th = np.linspace(0, 2 * np.pi, 400)
    ax = axes[0]
    ax.plot(np.cos(th), np.sin(th), "k", lw=0.6)
    ax.plot(eig.real, eig.imag, "x", color="C3")
    ax.set_aspect("equal")
    ax.set_title(f"eigenvalues, latency {ticks(config.latency_ticks)}")
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.grid(alpha=0.3)
    lats = np.arange(0.0, 60.01, 0.5)
    rho = [discrete.spectral_radius(a, b, k, config.period_s, L, est, config.filter_alpha)[0] for L in lats]
    ax = axes[1]
    ax.plot(lats, rho)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.axvline(config.latency_ticks, color="C3", lw=0.8, ls="--", label="this firmware")
    ax.set_xlabel("latency [ticks]")
    ax.set_ylabel("spectral radius")
    ax.set_title("stability against latency")
    ax.legend()
    ax.grid(alpha=0.3)
    for ax, (name, (ref, lr)) in zip(axes[2:], runs.items()):
        for el, c in (("link1", "C0"), ("link2", "C1")):
            i = ELEMENTS[el]
            ax.plot(ref.t_s, ref.errors()[:, i], color=c, lw=0.8, ls="--", label=f"{el} float")
            ax.plot(lr.run.t_s, lr.run.errors()[:, i], color=c, lw=0.8, label=f"{el} {config.fmt}")
        ax.set_title(name + ("" if lr.completed else f" (diverged at {lr.diverged_at_s:.2f} s)"))
        ax.set_xlabel("t [s]")
        ax.set_ylabel("error [rad]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{rep.file}: {rep.verdict}")
    return save_png(fig, path)
