"""The SocketCAN guest (tests/guest.py): its boot, the round trip of one
8-byte frame inside it over socketcan (vcan0) and, as the baseline measured
in the same guest, over udp_multicast; and the rig over vcan0 at the tick
rates the guest can hold (it emulates the CPU: Python runs about 10x slower
than on the host).

    .venv/bin/python bench/bench_guest.py [--n 500] [--json]      # as root; about 4 min
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import guest  # noqa: E402

INSIDE = r"""
import json, sys
sys.path.insert(0, "ROOT/bench")  # here and in the echo process spawned from this file
import numpy as np
from bench_rig import rt_process, pct
from bus.transports import vcan_up
if __name__ == "__main__":
    vcan_up("vcan0")
    out = {}
    for name, spec in (("socketcan vcan0, 2 processes", dict(interface="socketcan", channel="vcan0")),
                       ("udp_multicast, 2 processes (baseline)", dict(port=43180))):
        out[name] = pct(rt_process(spec, N))
    print("RESULT " + json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=500, help="round trips per transport")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory(prefix="bench-guest-") as tmp:
        tmp = pathlib.Path(tmp)
        _, _, res["boot_and_shut_down_s"] = guest.run("true", work=tmp / "boot")
        code, out, wall = guest.run(f"cd {ROOT} && .venv/bin/python /mnt/rt.py", work=tmp / "rt", files={
            "rt.py": INSIDE.replace("ROOT", str(ROOT)).replace("N))", f"{args.n}))")})
        line = next((ln for ln in out.splitlines() if ln.startswith("RESULT ")), None)
        if code != 0 or line is None:
            raise SystemExit(f"the round trips failed in the guest (exit {code}): {out[-2000:]}")
        rt = json.loads(line[7:])
        base = rt["udp_multicast, 2 processes (baseline)"]["p50_us"]
        res["round_trip_us"] = {k: dict(v, x_baseline=v["p50_us"] / base) for k, v in rt.items()}
        rates = []
        for period, cutoff in ((0.01, 20), (0.02, 10)):
            script = (f"cd {ROOT} && .venv/bin/hil vcan up >/dev/null && .venv/bin/hil run --interface socketcan "
                      f"--channel vcan0 --duration 10 --period {period} --cutoff {cutoff} --scenario fixed-point "
                      f"--no-lockstep --quiet --out /run/tmp/r >/dev/null; cat /run/tmp/r/summary.json")
            code, out, wall = guest.run(script, work=tmp / f"rig{period}")
            s = json.loads(out[out.index("{"):])
            rates.append({"tick_hz": 1 / period, "completed": s["completed"], "verdict": s["verdict"]["status"],
                          "on_time_percent": s["on_time_percent"], "tick_lateness_us": s["tick_lateness_us"],
                          "frames_lost": sum(f["lost"] for f in s["frames"].values()),
                          "command_age_median_ticks": s["command_age_ticks"]["median"], "guest_wall_s": wall})
        res["rig_over_vcan0"] = rates
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"guest boot and shut down (script 'true'): {res['boot_and_shut_down_s']:.1f} s")
    print("| transport, inside the guest | p50 | p99 | p50 x baseline |\n|---|---|---|---|")
    for k, v in res["round_trip_us"].items():
        print(f"| {k} | {v['p50_us']:.0f} us | {v['p99_us']:.0f} us | {v['x_baseline']:.2f} |")
    print("| rig over vcan0 in the guest | completed | verdict | on time | lateness p50 / p99 / max | frames lost |"
          "\n|---|---|---|---|---|---|")
    for r in res["rig_over_vcan0"]:
        lt = r["tick_lateness_us"]
        print(f"| {r['tick_hz']:g} Hz, 10 s | {r['completed']} | {r['verdict']} | {r['on_time_percent']:.1f} % | "
              f"{lt['p50'] / 1e3:.1f} / {lt['p99'] / 1e3:.1f} / {lt['max'] / 1e3:.1f} ms | {r['frames_lost']} |")


if __name__ == "__main__":
    main()
