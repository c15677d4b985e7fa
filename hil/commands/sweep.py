"""Sweep a gain table over latency, sample period, sensor and actuator
resolution, word length, velocity estimator, current limit, bus bitrate,
disturbance or the tables themselves, and map where it stays stable.

  hil sweep sweeps/latency_period.toml                   # all cores, into runs/sweep-NAME/
  hil sweep sweeps/quantization.toml --workers 2 --out runs/q
  hil sweep --resume runs/q                              # only the points results.csv lacks
  hil sweep --plot runs/q --x dac_bits --y encoder_bits --metric rmse_link1
  hil sweep sweeps/bus.toml --dask tcp://127.0.0.1:8786  # the points on a Dask cluster

The sweep file (docs/reference/sweep-file.md) names a base scenario, a gain table and the
axes, each a list or a range {start, stop, step}: latency_ticks or
latency_ms, period_ms, encoder_bits or counts_per_rev, rate_lsb_rad_s,
dac_bits, format, velocity_source, velocity_cutoff_hz, i_max_a, bitrate (a
timed CAN bus; 0 for none), disturbance_amplitude_rad,
disturbance_frequency_rad_s, gains. Every point runs in lock-step through the
FMU, the firmware back-end and the rig's frames.

The folder gets results.csv (one row per point: every setting and metric),
a heatmap PNG for the first two axes (and any --plot), SUMMARY.md (the
stability boundary in words, the best and worst points) and sweep.toml (the
file it ran). Ctrl-C keeps the finished points and their summary, exit 130.

exit status: 0 done, 1 failed, 2 bad input, 130 / 143 interrupted by Ctrl-C / SIGTERM
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import sys

from hil.commands import FMU_LIBRARIES, _values

HELP = "map a gain table over latency, period, quantization, word length, bus: in parallel or on Dask"


def IMPORTS(args) -> tuple[str, ...]:  # noqa: N802 - the name hil.cli looks for
    """The libraries it loads (hil.cli imports them with the signals held); a run imports the points' before the
    workers fork, so that they inherit them."""
    return ("numpy", "matplotlib") if args.plot else ("numpy", "scipy.linalg", *FMU_LIBRARIES, "matplotlib")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", help="sweep file (TOML)")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/sweep-NAME)")
    _values.add_pool(p, "points")
    p.add_argument("--resume", metavar="DIR", help="run only the points missing from DIR/results.csv")
    p.add_argument("--plot", metavar="DIR", help="redraw a map from DIR/results.csv without running")
    p.add_argument("--x", help="--plot: the axis across")
    p.add_argument("--y", help="--plot: the axis up")
    p.add_argument("--metric", default="rmse_link1", help="--plot: the metric")
    p.add_argument("--latency", choices=("auto",),
                   help="auto: every point's latency is the worst tick's execution time of the Cortex-M4 build "
                        "at the file's clock_mhz (default 168; docs/explanation/pil.md), in place of the file's latency; "
                        "kept for --resume")
    p.add_argument("--engine", choices=("native", "python"),
                   help="native: the compiled loop (the file's default); python: the reference loop")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from hil.campaigns import sweep as W
    from hil.campaigns import maps as R
    from hil.errors import InputError

    if args.plot:
        folder = pathlib.Path(args.plot)
        base = _manifest_settings(folder).get("gains_base_dir")
        sweep = W.load(folder / "sweep.toml", base_dir=base if isinstance(base, str) else None)
        rows = W.read_results(folder / "results.csv")
        if not rows:
            raise InputError(f"{folder}/results.csv: no points to plot")
        x, y = args.x or sweep.axis_names[0], args.y or (sweep.axis_names[1] if len(sweep.axis_names) > 1 else None)
        for a in (x, y):
            if a is not None and a not in sweep.axis_names:
                raise InputError(f"--x/--y: {a!r} is not an axis of this sweep ({', '.join(sweep.axis_names)})")
        if args.metric not in rows[0]:
            raise InputError(f"--metric: {args.metric!r} is not a column of results.csv")
        print(f"wrote {R.heatmap(folder, sweep, rows, x, y, args.metric)}")
        return 0
    from bus.files import run_folder
    from hil.errors import check_output_folder

    args.workers = _values.workers(args)
    if args.resume:
        folder = pathlib.Path(args.resume)
        source = folder / "sweep.toml"
        if not source.exists():
            raise InputError(f"--resume {folder}: no sweep.toml there (not a sweep folder)")
        before = _manifest_settings(folder)
        latency = args.latency or before.get("latency")
        base = before.get("gains_base_dir")  # where the original file's relative gain-table paths point
        sweep = W.load(source, latency_auto=latency == "auto", base_dir=base if isinstance(base, str) else None)
        with run_folder(folder, "hil sweep --resume", _settings(sweep, latency, base)) as state:
            return _execute(args, sweep, folder, state)
    if not args.file:
        raise InputError("give a sweep file, --resume DIR or --plot DIR")
    auto = args.latency == "auto"
    sweep = W.load(args.file, latency_auto=auto)
    folder = pathlib.Path(args.out or f"runs/sweep-{sweep.name}")
    check_output_folder(folder)
    base = str(sweep.path.resolve().parent)
    with run_folder(folder, "hil sweep", _settings(sweep, args.latency, base)) as state:
        if (folder / "results.csv").exists():
            raise InputError(f"--out {folder}: has results.csv already; use --resume {folder} or another --out")
        shutil.copyfile(sweep.path, folder / "sweep.toml")  # the copy --resume and --plot read
        return _execute(args, sweep, folder, state)


def _settings(sweep, latency, base_dir) -> dict:
    """What the manifest records: the file, --latency, where its gain-table paths
    point, and the plant's solver mode with its error (plant_fmu/solver.py)."""
    return {"sweep": str(sweep.path), "latency": latency, "gains_base_dir": base_dir,
            "solver": sweep.solver.to_json()}


def _manifest_settings(folder: pathlib.Path) -> dict:
    import json

    try:
        settings = json.loads((folder / "manifest.json").read_text()).get("settings", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return settings if isinstance(settings, dict) else {}


def _execute(args, sweep, folder, state) -> int:
    import dataclasses

    from hil.campaigns import sweep as W
    from hil.campaigns import maps as R

    if args.engine:
        sweep = dataclasses.replace(sweep, engine=args.engine)
    total = len(sweep.points())
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, unit="point", desc=sweep.name, file=sys.stderr)

    def progress(done, n):
        if bar is not None:
            bar.n = done
            bar.refresh()

    interrupted = None  # the interrupt, where one stopped it
    try:
        res = W.execute(sweep, folder, workers=args.workers, dask_address=args.dask, progress=progress)
    except KeyboardInterrupt as e:
        interrupted = e
        res = None
    finally:
        if bar is not None:
            bar.close()
    rows = W.read_results(folder / "results.csv")
    paths = R.write_all(folder, sweep, rows, complete=interrupted is None)
    done = len(rows)
    print(f"{sweep.name}: {done} of {total} points in {folder}"
          + (" (interrupted: the finished points and their summary are kept; --resume to go on)"
             if interrupted is not None else ""))
    for p in paths:
        print(f"  {p}")
    print(R.summary_lines(sweep, rows)[0] if rows else "")
    state.completed = bool(interrupted is None and res and res["done"] == total)
    state.reason = f"interrupted ({str(interrupted) or 'SIGINT'}) after {done} of {total} points" \
        if interrupted is not None else \
        f"{done} of {total} points" if not state.completed else None
    if interrupted is not None:
        from hil.signals import interrupted_exit_code

        return interrupted_exit_code(interrupted)  # 128 + the signal, as every command
    return 0 if state.completed else 1
