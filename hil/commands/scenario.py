"""Run the paper's scenarios in lock-step through the plant FMU.

NAME is fixed-point (4.1, Table 2), vibration (4.2, Table 3), energy (4.3,
Table 4), 'all', or the path of a scenario TOML file. Each run prints its
table with the paper's values beside the project's, and writes CSV time
series, PNG plots and results.json into a run folder (--out).

The float controller runs at the scenario's period (1 kHz) with zero-order
hold, LQR alone and LQR-KI.

examples:
  hil scenario fixed-point
  hil scenario vibration --disturbance base --out runs/vib-base
  hil scenario all --json > results.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from hil.commands import FMU_LIBRARIES

HELP = "run the paper's scenarios 4.1-4.3 and print Tables 2-4 beside the paper"


def IMPORTS(args) -> tuple[str, ...]:  # noqa: N802 - the name hil.cli looks for
    """The libraries it loads (hil.cli imports them with the signals held)."""
    return ("numpy",) if args.list else ("numpy", *FMU_LIBRARIES) if args.no_plots else \
        ("numpy", *FMU_LIBRARIES, "matplotlib")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", nargs="?", help="fixed-point | vibration | energy | all | path/to/scenario.toml")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=3, help="FMI version of the plant FMU")
    p.add_argument("--disturbance", choices=("none", "measurement", "base"),
                   help="override the scenario's disturbance reading")
    p.add_argument("--gains", choices=("paper", "design"), help="override the scenario's gains")
    p.add_argument("--out", metavar="DIR", default="runs", help="run folder root")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    import dataclasses

    from hil import outputs
    from hil.engine import scenario as S
    from hil.errors import InputError
    from plant_fmu.fmu import PlantFMU

    if args.list:
        for name in S.available():
            sc = S.load(name)
            print(f"{name:<12} {sc.title}")
        return 0
    if not args.name:
        raise InputError("give a scenario NAME (or --list)")
    names = S.available() if args.name == "all" else [args.name]
    scenarios = [S.load(n) for n in names]
    if args.disturbance:
        scenarios = [s.with_disturbance_mode(args.disturbance) for s in scenarios]
    if args.gains:
        scenarios = [dataclasses.replace(s, gains=args.gains) for s in scenarios]
    from bus.files import run_folder
    from hil.errors import check_output_folder

    for sc in scenarios:
        check_output_folder(pathlib.Path(args.out) / sc.name)
        if sc.faults:
            raise InputError(f"{sc.source}: [faults] act on the firmware's frames, sensors and drivers; run this "
                             f"scenario with `hil firmware run` or `hil run`, not with the float law")
    out_json = {}
    show = not args.quiet and sys.stderr.isatty()
    with PlantFMU(fmi_version=args.fmi) as plant:
        for sc in scenarios:
            folder = pathlib.Path(args.out) / sc.name
            with run_folder(folder, "hil scenario", {"scenario": sc.name, "source": str(sc.source),
                                                     "solver": "accurate"}):
                out_json[sc.name] = _run_one(sc, plant, folder, args, show)
    if args.json:
        print(json.dumps(outputs.json_safe(out_json if len(out_json) > 1 else next(iter(out_json.values()))),
                         indent=2))
    return 0


def _run_one(sc, plant, folder: pathlib.Path, args, show: bool) -> dict:
    """One scenario into its folder: CSVs, plots, results.json; returns its numbers."""
    from hil import outputs
    from hil.engine import report
    from hil.engine import scenario as S
    from plant_fmu.solver import ACCURATE

    t0 = time.perf_counter()

    def progress(what, frac, name=sc.name):
        if show:
            print(f"\r[{name}] {what:<18} {frac * 100:5.1f} %", end="", file=sys.stderr, flush=True)

    result = S.run(sc, plant=plant, progress=progress)
    wall_s = time.perf_counter() - t0
    if show:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    data = result.to_json()
    data["solver"] = ACCURATE.to_json()  # the FMU's default: the paper's tables are reproduced with it
    data["wall_time_s"] = wall_s
    data["real_time_factor"] = sum(len(r.u_a) for r in result.runs.values()) * sc.period_s / wall_s
    files = report.write_csv(result, folder)
    if not args.no_plots:
        files += report.write_plots(result, folder)
    outputs.write_json(folder / "results.json", outputs.json_safe(data))
    if not args.json:
        print(report.format_tables(result))
        print(f"{sc.name}: {wall_s:.2f} s wall, {data['real_time_factor']:.0f}x real time; "
              f"{len(files) + 1} files in {folder}/\n")
    elif not args.quiet:
        print(f"[{sc.name}] done in {wall_s:.2f} s, files in {folder}/", file=sys.stderr)
    return data
