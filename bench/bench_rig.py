"""Rig benchmarks: the round trip of each transport, the rig's tick lateness
at 1 kHz over 60 s, and the tick rates it holds, set against the physical
limits of classic CAN.

    .venv/bin/python bench/bench_rig.py [--quick] [--json]

Round trip: one process sends an 8-byte frame, another echoes it, N times.
The baseline, measured in the same run, is python-can's in-process
``virtual`` bus (a thread echoes); the physical reference is one 8-byte frame
each way on a classic CAN bus at 1 Mbit/s with worst-case stuffing
(2 x 135 us = 270 us, no software). The rig runs are `hil run` with its
defaults (C node and tick, q31, scenario 4.2, udp_multicast on this host,
SCHED_FIFO 20 where permitted, both nodes on one CPU, `--cpu-layout
shared`); the 1 kHz run's baseline, in the same run, is the former layout,
`--cpu-layout none --idle poll` (the OS places the nodes, a keeper spins on
every CPU).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import pathlib
import platform
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bus import frames as F  # noqa: E402
from bus.transports import BusSpec, open_bus  # noqa: E402

N_RT = 3000


def _echo(spec_kw: dict, ready, n: int, slcan: bool = False, port_out=None):
    """Echo every frame with ID 0x100 as 0x101, n times."""
    import can

    bus = open_bus(BusSpec(**spec_kw))
    adapter = adapter_bus = None
    if slcan:
        from bus.slcan_adapter import SlcanAdapter

        adapter_bus = open_bus(BusSpec(**spec_kw))
        adapter = SlcanAdapter(adapter_bus).start()
        port_out.put(adapter.port)
    ready.set()
    done = 0
    while done < n:
        m = bus.recv(5.0)
        if m is None:
            break
        if m.arbitration_id == 0x100:
            bus.send(can.Message(arbitration_id=0x101, data=m.data, is_extended_id=False))
            done += 1
    time.sleep(0.2)
    if adapter:
        adapter.close()
        adapter_bus.shutdown()
    bus.shutdown()


def _round_trips(bus, n: int) -> np.ndarray:
    import can

    out = np.empty(n)
    data = bytes(range(8))
    for i in range(n):
        t = time.perf_counter()
        bus.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
        while True:
            m = bus.recv(2.0)
            if m is None:
                raise RuntimeError(f"no echo for round trip {i}")
            if m.arbitration_id == 0x101:
                break
        out[i] = time.perf_counter() - t
    return out * 1e6


def rt_virtual(n: int) -> np.ndarray:
    import can

    a = can.Bus(interface="virtual", channel="bench")
    b = can.Bus(interface="virtual", channel="bench")

    def echo():
        for _ in range(n):
            m = b.recv(2.0)
            b.send(can.Message(arbitration_id=0x101, data=m.data, is_extended_id=False))

    t = threading.Thread(target=echo)
    t.start()
    r = _round_trips(a, n)
    t.join()
    a.shutdown()
    b.shutdown()
    return r


def rt_process(spec_kw: dict, n: int, client_spec: dict | None = None, slcan: bool = False) -> np.ndarray:
    ctx = mp.get_context("spawn")
    ready, q = ctx.Event(), ctx.Queue()
    p = ctx.Process(target=_echo, args=(spec_kw, ready, n, slcan, q))
    p.start()
    ready.wait(20)
    if slcan:
        client_spec = dict(interface="slcan", channel=q.get(timeout=10))
    bus = open_bus(BusSpec(**(client_spec or spec_kw)))
    time.sleep(0.3)
    try:
        return _round_trips(bus, n)
    finally:
        bus.shutdown()
        p.join(10)


def rt_remote(n: int) -> np.ndarray:
    port = 54777
    srv = subprocess.Popen([sys.executable, "-m", "bus.remote", "--port", str(port), "--ready"], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert srv.stdout.readline().strip() == "READY"
        ch = dict(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        return rt_process(ch, n)
    finally:
        srv.terminate()
        srv.wait(10)


@contextlib.contextmanager
def cpus_kept_awake():
    """The keepers ``hil run --idle poll`` starts (hil.rig.idle), one per CPU, for a block."""
    import os

    from hil.rig import idle

    procs = [subprocess.Popen(idle.argv(c, os.getpid()), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT,
                              text=True) for c in sorted(os.sched_getaffinity(0))]
    try:
        for p in procs:
            p.stdout.readline()
        yield
    finally:
        for p in procs:
            p.terminate()
            p.wait()


def pct(a: np.ndarray) -> dict:
    p = np.percentile(a, [50, 99])
    return {"p50_us": float(p[0]), "p99_us": float(p[1])}


def rig_run(duration_s: float, period_s: float = 0.001, extra=()) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "rig"
        cmd = [sys.executable, "-m", "hil", "run", "--duration", repr(duration_s), "--period", repr(period_s),
               "--out", str(out), "--no-lockstep", "--quiet", *extra]
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        s = json.loads((out / "summary.json").read_text())
        s["exit_code"] = r.returncode
        return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="10 s instead of 60 s, 3 s per rate")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    n = 500 if args.quick else N_RT
    contract = F.Contract()
    res = {"machine": platform.platform(), "python": platform.python_version()}

    rt = {"virtual (in-process, baseline)": rt_virtual(n),
          "udp_multicast (2 processes, this host)": rt_process(dict(port=43170), n)}
    with cpus_kept_awake():
        rt["udp_multicast, CPUs kept awake (hil run's --idle poll)"] = rt_process(dict(port=43172), n)
    rt["slcan (emulated adapter on a pty, 2 processes)"] = rt_process(dict(port=43171), n, slcan=True)
    rt["remote (python-can-remote on 127.0.0.1, 2 clients)"] = rt_remote(n)
    base = np.percentile(rt["virtual (in-process, baseline)"], 50)
    res["round_trip"] = {k: dict(pct(v), x_baseline=float(np.percentile(v, 50) / base)) for k, v in rt.items()}
    res["round_trip_classic_can_1mbit_us"] = 2 * F.worst_case_bits(8)

    dur = 10.0 if args.quick else 60.0
    keys = ("completed", "ticks", "tick_lateness_us", "overruns", "on_time_percent", "latency_us",
            "command_age_ticks", "ticks_without_new_command", "bus_load_percent", "bus_load_worst_case_percent",
            "scheduling")
    s = rig_run(dur)
    res["rig_1khz"] = {k: s[k] for k in keys}
    s = rig_run(dur, extra=("--cpu-layout", "none", "--idle", "poll"))  # the baseline: the former layout
    res["rig_1khz_former_layout"] = {k: s[k] for k in keys}
    rates = []
    for period in (0.001, 0.0005, 0.00025):
        s = rig_run(3.0 if args.quick else 10.0, period)
        load = F.worst_case_load(contract, 1.0 / period, 1_000_000, False)
        rates.append({"tick_hz": 1.0 / period, "completed": s["completed"], "overruns": s["overruns"],
                      "on_time_percent": s["on_time_percent"], "tick_lateness_us": s["tick_lateness_us"],
                      "latency_us": s["latency_us"], "ticks_without_new_command": s["ticks_without_new_command"],
                      "classic_can_1mbit_load_percent": load["load_percent"], "fits_classic_can": load["fits"]})
    res["rates"] = rates
    est = F.worst_case_load(contract, 1000.0, 1_000_000, False)
    sen = F.worst_case_load(contract, 1000.0, 1_000_000, True)
    res["classic_can_limit_hz"] = {"estimated_velocities": 1000.0 * 100.0 / est["load_percent"],
                                   "rate_sensors": 1000.0 * 100.0 / sen["load_percent"]}
    if args.json:
        print(json.dumps(res, indent=2, default=float))
        return
    print(f"{res['machine']}, Python {res['python']}")
    print(f"\nround trip of one 8-byte frame ({n} each); classic CAN at 1 Mbit/s, worst case: "
          f"{res['round_trip_classic_can_1mbit_us']} us")
    print("| transport | p50 | p99 | p50 x baseline |\n|---|---|---|---|")
    for k, v in res["round_trip"].items():
        print(f"| {k} | {v['p50_us']:.0f} us | {v['p99_us']:.0f} us | {v['x_baseline']:.1f} |")
    for key, what in (("rig_1khz", "--cpu-layout shared (default)"),
                      ("rig_1khz_former_layout", "--cpu-layout none --idle poll (baseline)")):
        r = res[key]
        lt, lat = r["tick_lateness_us"], r["latency_us"]
        print(f"\nrig at 1 kHz for {dur:g} s, {what}: on time {r['on_time_percent']:.2f} %, overruns "
              f"{r['overruns']}, lateness p50 {lt['p50']:.0f} p99 {lt['p99']:.0f} p99.9 {lt['p99.9']:.0f} max "
              f"{lt['max']:.0f} us; sensor-to-command p50 {lat['p50']:.0f} p99 {lat['p99']:.0f} p99.9 "
              f"{lat['p99.9']:.0f} max {lat['max']:.0f} us; {r['ticks_without_new_command']} ticks without a new "
              f"command; bus load {r['bus_load_percent']:.1f} % measured, {r['bus_load_worst_case_percent']:.1f} % "
              f"worst case")
    base, new = res["rig_1khz_former_layout"], res["rig_1khz"]
    print(f"missed ticks, shared against the former layout: {100 - new['on_time_percent']:.3f} % / "
          f"{100 - base['on_time_percent']:.3f} % = "
          f"{(100 - new['on_time_percent']) / max(100 - base['on_time_percent'], 1e-9):.2f}")
    print("\n| tick rate | on time | overruns | lateness p99.9 | sensor-to-command p99 | ticks without a command | "
          "classic CAN 1 Mbit/s load |\n|---|---|---|---|---|---|---|")
    for x in rates:
        print(f"| {x['tick_hz']:.0f} Hz | {x['on_time_percent']:.2f} % | {x['overruns']} | "
              f"{x['tick_lateness_us']['p99.9']:.0f} us | {x['latency_us']['p99']:.0f} us | "
              f"{x['ticks_without_new_command']} | {x['classic_can_1mbit_load_percent']:.1f} %"
              f"{'' if x['fits_classic_can'] else ' (does not fit)'} |")
    lim = res["classic_can_limit_hz"]
    print(f"\nclassic CAN at 1 Mbit/s carries this frame set up to {lim['estimated_velocities']:.0f} Hz "
          f"(estimated velocities) or {lim['rate_sensors']:.0f} Hz (rate sensors) at 100 % load")


if __name__ == "__main__":
    main()
