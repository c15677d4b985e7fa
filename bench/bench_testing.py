"""`hil test` throughput: a suite of N lock-step cases of 10 s (the fixed-point
scenario on the C back-end, a matrix of 25 whole-tick latencies, q31 and q15, estimated and
measured velocities; three
assertions a case: settle, bound, rmse) on 2 workers, as the command runs it
(process start, imports, the pool, the reports), against the baseline of
the same points as a sweep (`hil sweep`, the same engine and pool, no
assertions, no case folders) measured in the same run; and the cost of a
case's reports measured apart (series.csv, one PNG per assertion, the
replay bundle; then the JUnit and the HTML of the suite); and ``--coverage``
(the instrumented build, built once before, each case's counts dumped, gcovr
over every case and every requirement) against the same command without it.

    .venv/bin/python bench/bench_testing.py [--cases N] [--repeat R] [--json]

The targets: 100 cases of 10 s in at most 60 s on 2 workers; ``--coverage``
at most 2x the same command without it. Medians of ``--repeat`` alternating runs (the host's speed drifts
by 10 % within a minute).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def files(folder: pathlib.Path, n: int) -> tuple[pathlib.Path, pathlib.Path]:
    lat_ticks = list(range(max(1, n // 4)))  # whole ticks, all inside the delay margin; x 2 formats x 2 estimators
    fmts = ["q31", "q15"]
    suite = folder / "bench.hil.toml"
    suite.write_text(
        '[suite]\nname = "bench"\nscenario = "fixed-point"\nhorizon_s = 10\nbackend = "c"\n'
        f'[[case]]\nid = "LAT"\n[case.matrix]\nlatency_ticks = {lat_ticks}\nformat = {json.dumps(fmts)}\n'
        'velocity_source = ["estimate", "sensor"]\n'
        '[[case.assert]]\nkind = "settle"\nsignal = "link1_error_rad"\nband = 0.02\nwithin_s = 5\nhold_s = 1\n'
        '[[case.assert]]\nkind = "bound"\nsignal = "current1_a"\nlimit = 1500\n'
        '[[case.assert]]\nkind = "rmse"\nsignal = "link2_error_rad"\nmax = 0.5\n')
    sweep = folder / "bench.toml"
    sweep.write_text(f'name = "bench"\nscenario = "fixed-point"\nhorizon_s = 10\nbackend = "c"\n'
                     f'[axes]\nlatency_ticks = {lat_ticks}\nformat = {json.dumps(fmts)}\n'
                     'velocity_source = ["estimate", "sensor"]\n')
    return suite, sweep


def wall(argv: list[str]) -> tuple[float, int]:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hil", *argv], capture_output=True, text=True, cwd=ROOT)
    return time.perf_counter() - t, r.returncode


def report_cost(folder: pathlib.Path, suite_path: pathlib.Path) -> dict:
    """Per case: the run, then its reports, timed apart (one worker, in this process)."""
    from hil.campaigns.testing import report, runner
    from hil.campaigns.testing import suite as T

    cases = T.load(suite_path).cases[:10]
    runner.run_lockstep(cases[0])  # warm-up: the FMU, the engine, the imports
    run_s, write_s, write_np_s, results = [], [], [], []
    for i, c in enumerate(cases):
        t = time.perf_counter()
        spec, series, info = runner.run_lockstep(c)
        outcomes = runner.evaluate(c, series)
        run_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        results.append(runner.write_case(c, spec, series, outcomes, info, folder / f"c{i}", plots=True))
        write_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        runner.write_case(c, spec, series, outcomes, info, folder / f"n{i}", plots=False)
        write_np_s.append(time.perf_counter() - t)
    t = time.perf_counter()
    report.junit("bench", results, folder / "junit.xml", "lockstep", 1.0)
    junit_s = time.perf_counter() - t
    t = time.perf_counter()
    report.html_report("bench", "", results, folder / "report.html", "lockstep", 1.0)
    html_s = time.perf_counter() - t
    return {"case_run_s": statistics.median(run_s), "case_reports_s": statistics.median(write_s),
            "case_reports_no_plots_s": statistics.median(write_np_s),
            "junit_per_case_ms": 1e3 * junit_s / len(results), "html_per_case_ms": 1e3 * html_s / len(results),
            "html_kb_per_case": (folder / "report.html").stat().st_size / 1024 / len(results)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-testing-") as tmp:
        tmp = pathlib.Path(tmp)
        suite, sweep = files(tmp, args.cases)
        n = len(__import__("hil.campaigns.testing.suite", fromlist=["load"]).load(suite).cases)
        from hil.campaigns.testing import coverage

        coverage.build()  # once, as a CI job's first coverage run would
        test_s, test_np_s, sweep_s, cov_s, cov_np_s, codes = [], [], [], [], [], set()
        for i in range(args.repeat):
            s, code = wall(["test", str(suite), "--workers", "2", "--quiet", "--out", str(tmp / f"t{i}"),
                            "--junit", str(tmp / f"t{i}.xml"), "--html", str(tmp / f"t{i}.html")])
            test_s.append(s)
            codes.add(code)
            s, _ = wall(["test", str(suite), "--workers", "2", "--quiet", "--no-plots", "--out", str(tmp / f"p{i}")])
            test_np_s.append(s)
            s, _ = wall(["sweep", str(sweep), "--workers", "2", "--quiet", "--out", str(tmp / f"s{i}")])
            sweep_s.append(s)
            s, code = wall(["test", str(suite), "--workers", "2", "--quiet", "--out", str(tmp / f"c{i}"), "--coverage",
                            "--junit", str(tmp / f"c{i}.xml"), "--html", str(tmp / f"c{i}.html")])
            cov_s.append(s)
            codes.add(code)
            s, _ = wall(["test", str(suite), "--workers", "2", "--quiet", "--no-plots", "--coverage", "--out",
                         str(tmp / f"d{i}")])
            cov_np_s.append(s)
        cov = json.loads((tmp / "c0" / "results.json").read_text())["coverage"]
        cost = report_cost(tmp / "cost", suite)
    med = statistics.median
    out = {"cases": n, "horizon_s": 10, "workers": 2, "exit_codes": sorted(codes),
           "hil_test_s": round(med(test_s), 2), "hil_test_runs_s": [round(x, 2) for x in test_s],
           "hil_test_no_plots_s": round(med(test_np_s), 2), "hil_sweep_same_points_s": round(med(sweep_s), 2),
           "ratio_test_to_sweep": round(med(test_s) / med(sweep_s), 2),
           "ratio_no_plots_to_sweep": round(med(test_np_s) / med(sweep_s), 2),
           "target_s": 60, "met": med(test_s) <= 60,
           "hil_test_coverage_s": round(med(cov_s), 2), "hil_test_coverage_runs_s": [round(x, 2) for x in cov_s],
           "hil_test_coverage_no_plots_s": round(med(cov_np_s), 2),
           "ratio_coverage": round(med(cov_s) / med(test_s), 2),
           "ratio_coverage_no_plots": round(med(cov_np_s) / med(test_np_s), 2),
           "coverage_target_ratio": 2.0, "coverage_met": med(cov_s) <= 2 * med(test_s),
           "coverage_line_percent": cov["line_percent"], "coverage_branch_percent": cov["branch_percent"],
           **{k: round(v, 4) for k, v in cost.items()}}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for k, v in out.items():
        print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
