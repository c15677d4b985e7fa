"""The rig at 2 kHz over CAN FD, against classic CAN in the same run, and a
profile of the plant node at 2 kHz.

    .venv/bin/python bench/bench_fd.py [--short] [--json] [--skip-1khz]

1. ``hil run --fd --period 0.0005`` for 60 s (--short: 10 s): ticks on time,
   lateness, stalls, worst-case and measured bus load (CAN FD, 1 Mbit/s
   nominal, 5 Mbit/s data), the rig's RMSE against lock-step; the baselines,
   in the same run, are the same rig in the former layout (``--cpu-layout
   none --idle poll``, as long) and on classic CAN (``hil run --period
   0.0005``, 10 s; --short 5 s), whose tick frames do not fit the bus.
2. ``hil run`` at 1 kHz on classic CAN, the default, for 180 s (--short
   30 s): the target is 99.9 % of ticks on time.
3. Lock-step, ``hil firmware run --fd --period 0.0005`` against ``--bitrate
   1000000`` at the same period: the bus load and the latency of the model.
4. The plant node's profile at 2 kHz over CAN FD (20 s; --short 5 s): the
   plant node (hil.rig.plant.run_node) in this process at SCHED_FIFO 20, the
   controller node (hil controller --fd) in its own; each stage of every tick
   timed (the wait for the deadline, the sensors, the bus exchange, the FMU
   step, the tick log), and every late tick put down to its cause: the tick
   before ran past the deadline (the plant's own work), or the plant woke
   late from its sleep (the host: the scheduler, the hypervisor).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

HIL = [sys.executable, "-m", "hil"]
#: a tick later than this is not on time (hil.rig.plant's on-time figure, which also wants the tick's command back
#: before the next tick)
LATE_US = 200.0


#: the rig's layout before --cpu-layout shared became the default: the OS placed the nodes, a SCHED_IDLE
#: keeper spun on every CPU
FORMER_LAYOUT = ("--cpu-layout", "none", "--idle", "poll")


def rig(duration_s: float, period_s: float, fd: bool, extra=()) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "rig"
        cmd = [*HIL, "run", "--duration", repr(duration_s), "--period", repr(period_s), "--out", str(out),
               "--quiet", *(["--fd"] if fd else []), *extra]
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        s = json.loads((out / "summary.json").read_text())
    host = s.get("host") or {}
    ls = s.get("lockstep") or {}
    return {"tick_hz": round(1 / period_s), "fd": fd, "duration_s": duration_s, "exit_code": r.returncode,
            "layout": "former (none, poll)" if extra else "default (shared)",
            "completed": s["completed"], "on_time_percent": s["on_time_percent"], "overruns": s["overruns"],
            "tick_lateness_us": s["tick_lateness_us"], "latency_us": s["latency_us"],
            "bus_load_percent": s["bus_load_percent"], "bus_load_worst_case_percent": s["bus_load_worst_case_percent"],
            "ticks_without_new_command": s["ticks_without_new_command"],
            "rmse_difference_percent": ls.get("difference_percent"),
            "stalls": {"count": host.get("stall_count"), "in_steal_windows": host.get("stalls_in_steal_windows"),
                       "worst_us": (host.get("worst_stall") or {}).get("late_us"),
                       "stolen_s": (host.get("steal") or {}).get("steal_s"),
                       "plant_involuntary_switches": ((host.get("nodes") or {}).get("plant") or {}).get(
                           "involuntary_switches")}}


def lockstep(fd: bool, period_s: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        table = pathlib.Path(d) / "g.bin"
        subprocess.run([*HIL, "gains", "export", "--format", "q31", "--period", repr(period_s), "--out", str(table)],
                       cwd=ROOT, check=True, capture_output=True)
        cmd = [*HIL, "firmware", "run", str(table), "--scenario", "vibration", "--period", repr(period_s), "--json",
               "--quiet", *(["--fd"] if fd else ["--bitrate", "1000000"])]
        out = json.loads(subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    b = out["bus"]
    return {"fd": fd, "load_percent": b["load_percent"], "latency_us": b["latency_us"], "rmse": out["rmse"],
            "wall_time_s": out["wall_time_s"]}


def profile(duration_s: float, period_s: float = 0.0005) -> dict:
    """The plant node in this process, each stage of each tick timed (see the module doc)."""
    from bus.transports import BusSpec
    from firmware_model.firmware import FirmwareConfig
    from hil.engine import scenario as S
    from hil.rig import plant as P
    from hil.rig.process import set_realtime
    from plant_fmu import fmu as FMU

    n = int(duration_s / period_s)
    stages = ("wait", "exchange", "step", "log")
    spent = {s: np.zeros(n) for s in stages}
    woke_late = np.zeros(n, dtype=bool)  # the sleep before the deadline ended after it
    late_us = np.zeros(n)
    tick = {"k": 0}
    clock_call, exchange, step, log_call = P.RealTimeClock.__call__, P.BusLink.exchange, FMU.PlantFMU.step, \
        P.TickLog.__call__

    def timed(name, f, k_of=None):
        def wrapper(self, *a, **kw):
            t0 = time.perf_counter()
            try:
                return f(self, *a, **kw)
            finally:
                k = tick["k"] if k_of is None else k_of(a)
                if k < n:
                    spent[name][k] += time.perf_counter() - t0
        return wrapper

    sleep = time.sleep

    def clock(self, k):
        tick["k"] = k
        deadline = self.start_s + k * self.period_s

        def watched_sleep(s):
            sleep(s)
            if k < n and time.time() > deadline:
                woke_late[k] = True
        P.time.sleep = watched_sleep
        try:
            return clock_call(self, k)
        finally:
            P.time.sleep = sleep
            if k < n:
                late_us[k] = (time.time() - deadline) * 1e6

    P.RealTimeClock.__call__ = timed("wait", clock, lambda a: a[0])
    P.BusLink.exchange = timed("exchange", exchange, lambda a: a[0])
    FMU.PlantFMU.step = timed("step", step)
    P.TickLog.__call__ = timed("log", log_call, lambda a: a[0])
    port = 43190
    spec = BusSpec(interface="udp_multicast", port=port, data_bitrate=5_000_000)
    cfg = FirmwareConfig(fmt="q31", period_s=period_s)
    ctrl = subprocess.Popen([*HIL, "controller", "--fd", "--interface", "udp_multicast", "--port", str(port),
                             "--period", repr(period_s), "--scenario", "vibration", "--ready", "--rt-priority", "20",
                             "--duration", repr(duration_s + 20)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert ctrl.stdout.readline().strip() == "READY"
        sched = set_realtime(20, None)
        with tempfile.TemporaryDirectory() as d:
            rep = P.run_node(S.load("vibration"), cfg, spec, n, d, scheduling=sched)
    finally:
        ctrl.terminate()
        ctrl.wait(20)
        P.RealTimeClock.__call__, P.BusLink.exchange, FMU.PlantFMU.step, P.TickLog.__call__ = \
            clock_call, exchange, step, log_call
    work = spent["exchange"] + spent["step"] + spent["log"]
    out = {"ticks": n, "period_us": period_s * 1e6, "scheduling": sched,
           "on_time_percent": rep.get("on_time_percent"), "tick_lateness_us": rep.get("tick_lateness_us"),
           "stall_count": rep.get("stall_count")}
    out["stage_us"] = {s: {"mean": float(spent[s].mean() * 1e6), "p99": float(np.percentile(spent[s], 99) * 1e6),
                           "max": float(spent[s].max() * 1e6)} for s in stages}
    out["work_us"] = {"mean": float(work.mean() * 1e6), "p99": float(np.percentile(work, 99) * 1e6),
                      "p99.9": float(np.percentile(work, 99.9) * 1e6), "max": float(work.max() * 1e6)}
    out["work_fraction_of_period"] = float(work.mean() / period_s)
    # a late tick k: the work of tick k - 1 ran past k's deadline (the plant's), or the sleep before it ended late
    over = np.zeros(n, dtype=bool)
    over[1:] = spent["exchange"][:-1] + spent["step"][:-1] + spent["log"][:-1] > period_s
    late = late_us > LATE_US
    out["late_ticks"] = {"total": int(late.sum()), "after_a_long_tick": int((late & over).sum()),
                         "woke_late_from_the_sleep": int((late & ~over & woke_late).sum()),
                         "late_in_the_last_spin": int((late & ~over & ~woke_late).sum())}
    out["longest_work_ticks"] = [{"tick": int(k), "work_us": float(work[k] * 1e6),
                                  **{s: float(spent[s][k] * 1e6) for s in ("exchange", "step", "log")}}
                                 for k in np.argsort(work)[::-1][:5]]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--short", action="store_true", help="shorter runs (see the module doc)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--skip-1khz", action="store_true", help="leave out the 180 s run at 1 kHz")
    args = ap.parse_args()
    res = {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()}
    res["rig_2khz_fd"] = rig(10.0 if args.short else 60.0, 0.0005, True)
    res["rig_2khz_fd_former_layout"] = rig(10.0 if args.short else 60.0, 0.0005, True, FORMER_LAYOUT)
    res["rig_2khz_classic_baseline"] = rig(5.0 if args.short else 10.0, 0.0005, False)
    if not args.skip_1khz:
        res["rig_1khz_classic"] = rig(30.0 if args.short else 180.0, 0.001, False)
    res["lockstep_2khz"] = {"fd": lockstep(True, 0.0005), "classic": lockstep(False, 0.0005)}
    res["plant_profile_2khz_fd"] = profile(5.0 if args.short else 20.0)
    if args.json:
        print(json.dumps(res, indent=2, default=float))
        return
    print(f"{res['machine']}, Python {res['python']}, {res['cpus']} CPUs\n")
    print("| run | on time | overruns | lateness p99.9 / max | stalls >= 1 ms (with stolen time) | bus load "
          "measured / worst case | RMSE rig - lock-step |\n|---|---|---|---|---|---|---|")
    for key in ("rig_2khz_fd", "rig_2khz_fd_former_layout", "rig_2khz_classic_baseline", "rig_1khz_classic"):
        if key not in res:
            continue
        r = res[key]
        lt, st = r["tick_lateness_us"], r["stalls"]
        d = r["rmse_difference_percent"] or {}
        print(f"| {r['tick_hz']} Hz {'CAN FD' if r['fd'] else 'classic'}, {r['duration_s']:g} s, {r['layout']} | "
              f"{r['on_time_percent']:.2f} % | {r['overruns']} | {lt['p99.9']:.0f} / {lt['max']:.0f} us | "
              f"{st['count']} ({st['in_steal_windows']}) | {r['bus_load_percent']:.1f} / "
              f"{r['bus_load_worst_case_percent']:.1f} % | "
              f"{', '.join(f'{k} {v:.2f} %' for k, v in d.items() if k.startswith('link'))} |")
    ls = res["lockstep_2khz"]
    print(f"\nlock-step at 2 kHz: bus load {ls['fd']['load_percent']:.1f} % on CAN FD against "
          f"{ls['classic']['load_percent']:.1f} % on classic CAN; latency (tick start to its command's end) mean "
          f"{ls['fd']['latency_us']['mean']:.0f} us against {ls['classic']['latency_us']['mean']:.0f} us")
    p = res["plant_profile_2khz_fd"]
    print(f"\nthe plant node at 2 kHz over CAN FD, {p['ticks']} ticks ({p['scheduling']}): on time "
          f"{p['on_time_percent']:.2f} %; work a tick mean {p['work_us']['mean']:.0f} us "
          f"({100 * p['work_fraction_of_period']:.0f} % of the period), p99.9 {p['work_us']['p99.9']:.0f}, max "
          f"{p['work_us']['max']:.0f} us")
    print("| stage | mean | p99 | max |\n|---|---|---|---|")
    for s, v in p["stage_us"].items():
        print(f"| {s} | {v['mean']:.1f} us | {v['p99']:.1f} us | {v['max']:.0f} us |")
    lt = p["late_ticks"]
    print(f"late ticks (> {LATE_US:g} us): {lt['total']}; after a tick whose work ran past its period (the plant's "
          f"own) {lt['after_a_long_tick']}, woke from the sleep past the deadline {lt['woke_late_from_the_sleep']}, "
          f"late within the last {1e6 * 0.0003:.0f} us of spinning (the process off its CPU) "
          f"{lt['late_in_the_last_spin']}")


if __name__ == "__main__":
    main()
