"""Sweeps (``hil sweep``): one gain table's behaviour over a grid of
latencies, sample periods, sensor and actuator resolutions, word lengths,
velocity estimators, current limits, bus bitrates, disturbances and tables.

A sweep file (TOML, docs/SWEEPS.md) names a base scenario and gain table,
fixed settings, and the axes to vary, each a list or a range::

    name = "latency_period"
    scenario = "fixed-point"
    gains = "paper"                 # or a table file (.h, .json, .bin)
    horizon_s = 10                  # optional: shorter than the scenario's
    backend = "c"

    [fixed]
    format = "q31"

    [axes]
    latency_ms = {start = 0, stop = 50, step = 5}
    period_ms = [0.5, 1, 2, 5, 10]

Every point is a :class:`hil.spec.RunSpec`, run in lock-step through the
same FMU, firmware back-end and frame encoding as the rig (with ``bitrate``
the frames also take their bus time, :mod:`hil.bustime`). The points are
independent and deterministic: the same file gives the same ``results.csv``
on one worker or many, locally or on a Dask cluster.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import pathlib
import re
import tomllib

import numpy as np

from bus.board import IoSpec, IoSpecError
from firmware_model import gains as G
from firmware_model.firmware import FirmwareConfig, FirmwareConfigError
from hil import scenario as S
from hil import faults as X
from hil.faults import FaultPlan
from hil.spec import BACKEND_NAMES, ENGINES, METRICS, RunSpec, settle
from plant_fmu.solver import FAST, SolverMode

#: axis or fixed setting -> (type, unit note)
SETTINGS = {
    "latency_ticks": (float, "ticks, fractions allowed; 'auto': the worst tick's execution time of the "
                             "Cortex-M4 build at clock_mhz (docs/PIL.md)"),
    "clock_mhz": (float, "MHz: the MCU clock of latency_ticks = 'auto' (default 168)"),
    "latency_ms": (float, "ms (converted at each point's period)"),
    "period_ms": (float, "ms"),
    "encoder_bits": (int, "bits per revolution, all four encoders"),
    "counts_per_rev": (int, "counts per revolution, all four encoders"),
    "rate_lsb_rad_s": (float, "rad/s"),
    "dac_bits": (int, "bits"),
    "format": (str, "float64, float32, q31, q15"),
    "velocity_source": (str, "estimate or sensor"),
    "velocity_cutoff_hz": (float, "Hz"),
    "i_max_a": (float, "A"),
    "bitrate": (int, "bit/s on a timed CAN bus; 0: no bus"),
    "disturbance_amplitude_rad": (float, "rad, the theta1 displacement of 4.2"),
    "disturbance_frequency_rad_s": (float, "rad/s"),
    "gains": (str, "'paper' or a gain-table file"),
    "drop_probability": (float, "probability that each tick frame and command is lost (0..1)"),
    "fault": (str, "a fault, KIND:key=value,... (docs/RELIABILITY.md); 'none' for none"),
}
#: the axes a float reference is run for
QUANTIZATION_AXES = ("encoder_bits", "counts_per_rev", "rate_lsb_rad_s", "dac_bits", "format")
TOP = {"name", "title", "scenario", "gains", "horizon_s", "backend", "fixed", "axes", "faults", "engine",
       "solver", "solver_substeps", "solver_first_step_us"}
MAX_POINTS = 100_000


class SweepError(ValueError):
    """A sweep file that cannot be run: names the file, line and key."""


@dataclasses.dataclass
class Sweep:
    name: str
    path: pathlib.Path
    scenario: S.Scenario
    backend: str
    fixed: dict
    axes: dict[str, list]
    tables: dict[str, G.GainTable | None]  # gains value -> table (None: the paper's)
    faults: FaultPlan = FaultPlan()  # the file's [faults], in every point
    engine: str = "native"  # hil/native.py for the points it can run (no faults)
    solver: SolverMode = FAST  # the plant's solver for every point (plant_fmu/solver.py)

    @property
    def axis_names(self) -> list[str]:
        return list(self.axes)

    def grid(self) -> list[dict]:
        """Every combination of the axes, in a fixed order (the last axis fastest)."""
        names = self.axis_names
        return [dict(zip(names, combo)) for combo in itertools.product(*(self.axes[n] for n in names))]

    def references(self) -> list[dict]:
        """Where the sweep varies quantization: for each combination of the
        other axes, the float reference: float64 on an ideal board (24-bit
        encoders, 16-bit DAC), everything else as the point's."""
        q = [a for a in self.axis_names if a in QUANTIZATION_AXES]
        if not q:
            return []
        others = [a for a in self.axis_names if a not in QUANTIZATION_AXES]
        refs = []
        for combo in itertools.product(*(self.axes[n] for n in others)):
            ref = dict(zip(others, combo))
            ref.update(format="float64", dac_bits=16, **({"counts_per_rev": 1 << 24} if "counts_per_rev" in
                                                           {**self.axes, **self.fixed} else {"encoder_bits": 24}))
            refs.append(ref)
        return refs

    def points(self) -> list[dict]:
        """The grid, then the float references (marked ``reference``)."""
        return self.grid() + [dict(r, reference=True) for r in self.references()]

    def spec(self, point: dict) -> RunSpec:
        return build_spec(self, point)


# -- loading ----------------------------------------------------------------------------------------------
def _line_of(text: str, key: str, table: str | None = None) -> int | None:
    """The line where ``key`` is set (within ``[table]`` if given), for messages."""
    in_table = table is None
    for i, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("["):
            in_table = table is not None and stripped.strip("[] ") == table
            continue
        if in_table and re.match(rf"^{re.escape(key)}\s*=", stripped):
            return i
    return None


def load(path: str | pathlib.Path, latency_auto: bool = False, base_dir: str | pathlib.Path | None = None) -> Sweep:
    """The sweep of a file, every point checked. ``latency_auto`` (``hil sweep
    --latency auto``): ``latency_ticks = "auto"`` in place of the file's
    latency. Gain-table paths are relative to ``base_dir`` (default: the
    file's folder; a run folder's copy names the original's)."""
    path = pathlib.Path(path)
    base_dir = pathlib.Path(base_dir) if base_dir is not None else path.parent
    from bus.files import UnreadableFile, read_input

    if not path.exists() and not path.is_symlink():
        raise SweepError(f"{path}: no such file")
    try:
        text = read_input(path, "a sweep file (TOML)")
    except UnreadableFile as e:
        raise SweepError(str(e)) from None
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as e:
        raise SweepError(f"{path}: not valid TOML ({'nested too deeply' if isinstance(e, RecursionError) else e})") \
            from None

    def err(key: str, msg: str, table: str | None = None) -> SweepError:
        line = _line_of(text, key, table)
        where = f"{path}:{line}" if line else str(path)
        return SweepError(f"{where}: key '{(table + '.') if table else ''}{key}': {msg}")

    for key in data:
        if key not in TOP:
            raise err(key, f"unknown key (allowed: {', '.join(sorted(TOP))})")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise err("name", f"expected a plain name (letters, digits, _ . -), got {name!r}")
    for key in ("scenario", "gains"):  # the others are checked against their values below
        if key in data and not isinstance(data[key], str):
            raise err(key, f"expected text, got {data[key]!r}")
    try:
        sc = S.load(data.get("scenario", "fixed-point"))
    except S.ScenarioError as e:
        raise err("scenario", str(e)) from None
    if "horizon_s" in data:
        h = data["horizon_s"]
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not 0 < h <= 120:
            raise err("horizon_s", f"expected a number of seconds in (0, 120], got {h!r}")
        sc = dataclasses.replace(sc, horizon_s=float(h))
    backend = data.get("backend", "c")
    if backend not in BACKEND_NAMES:
        raise err("backend", f"expected one of {', '.join(map(repr, BACKEND_NAMES))}, got {backend!r}")
    fixed = data.get("fixed", {})
    axes_raw = data.get("axes", {})
    for tname, t in (("fixed", fixed), ("axes", axes_raw)):
        if not isinstance(t, dict):
            raise err(tname, "expected a table")
        for key in t:
            if key not in SETTINGS:
                raise err(key, f"unknown setting (allowed: {', '.join(SETTINGS)})", tname)
    if not axes_raw:
        raise err("axes", "no axes: a sweep varies at least one setting")
    axes = {}
    for key, v in axes_raw.items():
        axes[key] = _values(v, key, err)
    for key, v in fixed.items():
        fixed[key] = _values([v], key, err)[0]
    if latency_auto:
        for key in ("latency_ticks", "latency_ms"):
            if key in axes:
                raise err(key, "--latency auto: the file varies the latency as an axis; drop one of the two", "axes")
        fixed = {k: v for k, v in fixed.items() if k not in ("latency_ticks", "latency_ms")}
        fixed["latency_ticks"] = "auto"
    both = sorted(set(axes) & set(fixed))
    if both:
        raise err(both[0], "set in both [fixed] and [axes]", "axes")
    for a, b in (("latency_ms", "latency_ticks"), ("encoder_bits", "counts_per_rev")):
        if a in {**axes, **fixed} and b in {**axes, **fixed}:
            raise err(b, f"give {a} or {b}, not both", "axes" if b in axes else "fixed")
    n = math.prod(len(v) for v in axes.values())
    if n > MAX_POINTS:
        raise err(next(iter(axes)), f"{n} points; at most {MAX_POINTS} in one sweep", "axes")
    gains_values = axes.get("gains", [fixed.get("gains", data.get("gains", "paper"))])
    tables = {}
    for g in gains_values:
        if g == "paper":
            tables[g] = None
            continue
        gp = pathlib.Path(g)
        if not gp.is_absolute():
            gp = base_dir / gp
        try:
            tables[g] = G.read(gp)
        except G.GainTableError as e:
            raise err("gains", str(e), "axes" if "gains" in axes else None) from None
    plan = sc.faults
    if "faults" in data:
        line = _line_of(text, "seed", "faults")
        try:
            own = X.from_table(data["faults"], f"{path}:{line}" if line else str(path))
        except X.FaultError as e:
            raise SweepError(str(e)) from None
        plan = X.FaultPlan(plan.faults + own.faults, own.seed if "seed" in data["faults"] else sc.faults.seed)
    for key in ("fault",):
        for v in axes.get(key, []) + ([fixed[key]] if key in fixed else []):
            if v != "none":
                try:
                    X.parse(v)
                except X.FaultError as e:
                    raise err(key, str(e), "axes" if key in axes else "fixed") from None
    for v in axes.get("drop_probability", []) + ([fixed["drop_probability"]] if "drop_probability" in fixed else []):
        if not 0.0 <= v <= 1.0:
            raise err("drop_probability", f"must be in [0, 1], got {v!r}", "axes" if "drop_probability" in axes
                      else "fixed")
    engine = data.get("engine", "native")
    if engine not in ENGINES:
        raise err("engine", f"expected one of {', '.join(map(repr, ENGINES))}, got {engine!r}")
    sweep = Sweep(name, path, sc, backend, fixed, axes, tables, plan, engine, _solver(data, err))
    for point in sweep.points():  # every point must be a valid run, before any work starts
        try:
            build_spec(sweep, point)
        except (FirmwareConfigError, IoSpecError, ValueError) as e:
            key = _blame(str(e), point)
            raise err(key, f"the point {point} is not a valid run: {e}", "axes" if key in axes else
                      "fixed" if key in fixed else None) from None
    return sweep


def _solver(data: dict, err):
    """The SolverMode of ``solver = "fast" | "accurate"`` (default fast), or of
    ``solver_substeps`` and ``solver_first_step_us``."""
    from plant_fmu import solver as P

    if "solver" in data and not isinstance(data["solver"], str):
        raise err("solver", f"expected text, got {data['solver']!r}")
    if "solver_substeps" not in data:
        if "solver_first_step_us" in data:
            raise err("solver_first_step_us", "goes with solver_substeps")
        name = data.get("solver", "fast")
        if name not in P.MODES:
            raise err("solver", f"expected one of {', '.join(map(repr, P.MODES))}, got {name!r}")
        return P.MODES[name]
    if "solver" in data:
        raise err("solver", "give solver or solver_substeps, not both")
    try:
        return P.SolverMode.parse(data["solver_substeps"], data.get("solver_first_step_us", 10.0))
    except P.SolverError as e:
        raise err(e.field, e.message) from None


def _values(v, key: str, err) -> list:
    kind = SETTINGS[key][0]
    if isinstance(v, dict):
        extra = set(v) - {"start", "stop", "step"}
        if extra or not {"start", "stop", "step"} <= set(v):
            raise err(key, "a range is {start = A, stop = B, step = C} (stop included)", "axes")
        a, b, step = v["start"], v["stop"], v["step"]
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in (a, b, step)):
            raise err(key, "range bounds and step must be finite numbers", "axes")
        if step <= 0 or b < a:
            raise err(key, f"range needs step > 0 and stop >= start, got {v}", "axes")
        span = (b - a) / step
        if not math.isfinite(span) or span + 1 > MAX_POINTS:
            raise err(key, f"range of more than {MAX_POINTS} values", "axes")
        n = int(math.floor(span + 1e-9)) + 1
        if n > MAX_POINTS:
            raise err(key, f"range of {n} values", "axes")
        v = [a + i * step for i in range(n)]
        v = [round(x, 12) for x in v]
    if not isinstance(v, list) or not v:
        raise err(key, "expected a non-empty list or a range", "axes")
    out = []
    for x in v:
        if key == "latency_ticks" and x == "auto":
            out.append(x)
            continue
        if kind is str:
            if not isinstance(x, str):
                raise err(key, f"expected text, got {x!r}", "axes")
        elif isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise err(key, f"expected a finite number ({SETTINGS[key][1]}), got {x!r}", "axes")
        elif kind is int and x != int(x):
            raise err(key, f"expected a whole number, got {x!r}", "axes")
        out.append(kind(x))
    if len(set(out)) != len(out):
        raise err(key, "a value appears twice", "axes")
    return out


def _blame(message: str, point: dict) -> str:
    for key in ("latency", "period", "velocity_cutoff", "i_max", "dac_bits", "counts_per_rev", "encoder",
                "rate_lsb", "format", "bitrate", "velocity_source"):
        if message.startswith(key) or f"{key}" in message.split(":")[0]:
            for k in point:
                if k.startswith(key.split("_")[0]):
                    return k
    return next(iter(point))


def build_spec(sweep: Sweep, point: dict) -> RunSpec:
    """The run of one point: [fixed], then the point's axis values."""
    s = {**sweep.fixed, **{k: v for k, v in point.items() if k != "reference"}}
    if point.get("reference"):
        s.pop("encoder_bits" if "counts_per_rev" in point else "counts_per_rev", None)
    sc = sweep.scenario
    given = sweep.tables.get(s.get("gains", "paper"))
    fmt, period_s = settle(given, s.get("format"), s["period_ms"] * 1e-3 if "period_ms" in s else None)
    if not period_s > 0:
        raise ValueError(f"period_s: must be > 0, got {period_s!r}")
    if "latency_ms" in s:
        latency = s["latency_ms"] * 1e-3 / period_s
    else:
        latency = s.get("latency_ticks", 1.0)
    auto = latency == "auto"
    board = {k: s[k] for k in ("rate_lsb_rad_s", "dac_bits", "i_max_a") if k in s}
    if "encoder_bits" in s:
        io = IoSpec.with_encoder_bits(s["encoder_bits"], **board)
    else:
        io = IoSpec(counts_per_rev=(s.get("counts_per_rev", 16384),) * 4, **board)
    cfg = FirmwareConfig(fmt=fmt, period_s=period_s, latency_ticks=1.0 if auto else latency,
                         velocity_source=s.get("velocity_source", "estimate"),
                         velocity_cutoff_hz=s.get("velocity_cutoff_hz", 200.0), io=io)
    if "clock_mhz" in s and not 1 <= s["clock_mhz"] <= 1000:
        raise ValueError(f"clock_mhz: expected 1 to 1000 MHz, got {s['clock_mhz']!r}")
    if auto:  # the Cortex-M4 build's worst tick at the clock (the bus's own time comes from the bus model)
        from hil import budget

        cfg = dataclasses.replace(cfg, latency_ticks=budget.auto_latency_ticks(
            given, cfg, sc, s.get("clock_mhz", 168.0) * 1e6))
    if "disturbance_amplitude_rad" in s or "disturbance_frequency_rad_s" in s:
        d = sc.disturbance
        if d.mode == "none":
            d = dataclasses.replace(d, mode="measurement")
        d = dataclasses.replace(d, theta1_amplitude_rad=s.get("disturbance_amplitude_rad", d.theta1_amplitude_rad),
                                theta1_frequency_rad_s=s.get("disturbance_frequency_rad_s",
                                                             d.theta1_frequency_rad_s))
        sc = dataclasses.replace(sc, disturbance=d)
    table = given
    if table is None and cfg.fmt != "float64":
        from hil import paper

        table = G.quantize(np.hstack([paper.K_LQR, paper.K_I]), cfg.fmt, period_s)
    elif table is not None:
        table = dataclasses.replace(table, period_us=int(round(period_s * 1e6))) if table.period_s != period_s \
            else table
    bitrate = s.get("bitrate") or None
    plan = sweep.faults
    if s.get("drop_probability"):
        plan = plan.plus(X.make("drop", {"p": s["drop_probability"]}))
    if s.get("fault", "none") != "none":
        plan = plan.plus(X.parse(s["fault"]))
    return RunSpec(sc, table, cfg, sweep.backend, bitrate, framed=True, faults=plan, engine=sweep.engine,
                   solver_substeps=sweep.solver.substeps, solver_first_step_s=sweep.solver.first_step_s)


# -- running ----------------------------------------------------------------------------------------------
_PLANT = None


def _worker_plant(fmi_version: int = 3):
    """One FMU per worker process, reset between points."""
    global _PLANT
    if _PLANT is None:
        import atexit
        from multiprocessing import util

        from plant_fmu.fmu import PlantFMU

        _PLANT = PlantFMU(fmi_version=fmi_version)
        # its extracted FMU folder goes with the process: a pool worker ends through multiprocessing's exit
        # function (its finalizers run, atexit's do not), the parent or a Dask worker through atexit
        util.Finalize(None, _PLANT.close, exitpriority=10)
        atexit.register(_PLANT.close)
    return _PLANT


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which keeps the finished points,
    and die at once on the parent's SIGTERM (not through its handler)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


_BLAS_LIMIT = None


def _one_blas_thread() -> None:
    """One BLAS thread in this process. A point's linear algebra (the spectral
    radius) is tiny, and OpenBLAS's idle threads spin on the cores the other
    workers need: with two workers on two cores each point took twice as
    long. threadpoolctl finds and sets the loaded BLAS library's pool."""
    global _BLAS_LIMIT
    if _BLAS_LIMIT is None:
        from threadpoolctl import threadpool_limits

        _BLAS_LIMIT = threadpool_limits(limits=1, user_api="blas")


def run_indexed(item: tuple[int, RunSpec]) -> tuple[int, dict]:
    """(index, spec) -> (index, metrics); what a worker runs."""
    from hil.spec import run_point

    index, spec = item
    _one_blas_thread()  # in every process that runs points: pool workers, Dask workers, the parent on 1 worker
    return index, run_point(spec, _worker_plant(spec.fmi_version))


def columns(sweep: Sweep) -> list[str]:
    return ["point", "reference", *sweep.axis_names, "period_s", "latency_ticks", "format", "velocity_source", "dac_bits",
            "counts_per_rev", "i_max_a", "bitrate", "solver", *METRICS]


def row(spec: RunSpec, index: int, point: dict, metrics: dict) -> dict:
    """One line of results.csv: the point, the settings its spec settled, its metrics."""
    c = spec.config
    r = {"point": index, **point, "reference": int(bool(point.get("reference"))), "period_s": c.period_s, "latency_ticks": c.latency_ticks, "format": c.fmt,
         "velocity_source": c.velocity_source, "dac_bits": c.io.dac_bits, "counts_per_rev": c.io.counts_per_rev[0],
         "i_max_a": c.io.i_max_a, "bitrate": spec.bitrate or 0, "solver": spec.solver.name}
    r.update(metrics)
    return r


def read_results(path: pathlib.Path) -> list[dict]:
    """The rows of a results.csv (none if it does not exist). A file that is not
    one (not text, not CSV, not a regular file) is a SweepError naming it;
    rows without a whole-number ``point`` are left out, so --resume runs them again."""
    from bus.files import UnreadableFile, read_input

    if not path.exists():
        return []
    try:
        text = read_input(path, "a sweep's results.csv", max_bytes=1 << 30)
        rows = list(csv.DictReader(text.splitlines()))
    except (UnreadableFile, csv.Error) as e:
        raise SweepError(f"{path}: not a sweep's results.csv ({e})") from None
    return [r for r in rows if isinstance(r.get("point"), str) and r["point"].isdigit()]


def write_results(path: pathlib.Path, cols: list[str], rows: list[dict]) -> None:
    from bus.files import atomic_write

    rows = sorted(rows, key=lambda r: int(r["point"]))
    with atomic_write(path) as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k, "")) for k in cols})


def _fmt(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return "inf" if v == math.inf else "nan" if v != v else repr(v)
    return v


def number(v) -> float:
    """A results.csv cell as a number (empty: nan)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def run_all(fn, todo: list, take, workers: int = 1, dask_address: str | None = None) -> None:
    """``take(*fn(item))`` for every item, as each finishes: on a Dask
    scheduler, in this process (one worker), or on a pool of forked
    workers that ignore Ctrl-C (the parent keeps what finished; the rest is
    cancelled and the interrupt propagates). What sweeps and ``hil test`` share."""
    if not todo:
        return
    if dask_address:
        from distributed import Client, as_completed

        with Client(dask_address, timeout="10s") as client:
            for fut in as_completed(client.map(fn, todo, pure=False)):
                take(*fut.result())
    elif min(workers, len(todo)) <= 1:
        for item in todo:
            take(*fn(item))
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        # fork: the workers inherit the imports (spawn re-imports numpy, scipy, fmpy: seconds per worker)
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=mp.get_context("fork"),
                                    initializer=_ignore_sigint) as pool:
            futures = [pool.submit(fn, item) for item in todo]
            try:
                for fut in cf.as_completed(futures):
                    take(*fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise


def execute(sweep: Sweep, out: pathlib.Path, workers: int = 1, dask_address: str | None = None,
            progress=None, save_every_s: float = 2.0) -> dict:
    """Run the points missing from ``out/results.csv``; rewrite it (atomically)
    every ``save_every_s`` and at the end, also on Ctrl-C, which then
    propagates. ``progress(done, total)``. Returns {"done", "total", "ran"}."""
    import time

    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.csv"
    cols = columns(sweep)
    points = sweep.points()
    have = {int(r["point"]): r for r in read_results(path)}
    have = {i: r for i, r in have.items() if i < len(points)}
    specs = {i: sweep.spec(p) for i, p in enumerate(points) if i not in have}
    todo = list(specs.items())
    rows = dict(have)
    if progress:
        progress(len(rows), len(points))
    last_save = time.time()

    def take(index, metrics):
        nonlocal last_save
        rows[index] = row(specs[index], index, points[index], metrics)
        if progress:
            progress(len(rows), len(points))
        if time.time() - last_save > save_every_s:
            write_results(path, cols, list(rows.values()))
            last_save = time.time()

    try:
        run_all(run_indexed, todo, take, workers, dask_address)
    finally:
        write_results(path, cols, list(rows.values()))
    return {"done": len(rows), "total": len(points), "ran": len(todo)}
