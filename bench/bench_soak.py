"""Soak: the rig at 1 kHz for 10 minutes or more with its defaults (C node
and tick, q31, scenario 4.2 repeated, udp_multicast on this host), and what a
long run shows that a short one hides: ticks on time, frames lost, false
faults (the controller's safe-state entries and the plant's command
timeouts with no fault injected), the host's stolen time and stalls, and
each process's resident memory at the start and the end (a leak shows as
growth). The baseline, in the same run, is a 30 s run of the same rig: the
long run's figures are set against it as ratios.

    .venv/bin/python bench/bench_soak.py [--minutes 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

from _common import rig_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = rig_run(30.0, pathlib.Path(tmp) / "base")
        soak = rig_run(args.minutes * 60.0, pathlib.Path(tmp) / "soak")
    if args.json:
        print(json.dumps({"baseline": base, "soak": soak}, indent=2))
        return
    print(f"| figure | {base['seconds']:g} s (baseline) | {soak['seconds']:g} s | ratio |\n|---|---|---|---|")
    for key in ("on_time_percent", "overruns", "frames_lost", "frames_bad_crc", "false_safe_entries",
                "false_command_timeouts", "steal_s", "others_kernel_s", "stalls", "stalls_in_steal_windows"):
        a, b = base[key], soak[key]
        ratio = f"{b / a:.2f}" if isinstance(a, (int, float)) and a else "-"
        print(f"| {key} | {a} | {b} | {ratio} |")
    for key in ("p99", "p99.9", "max"):
        a, b = base["tick_lateness_us"][key], soak["tick_lateness_us"][key]
        print(f"| tick lateness {key} (us) | {a:.0f} | {b:.0f} | {b / a:.2f} |" if a else f"| {key} | {a} | {b} | - |")
    for node in soak["memory_kb"]:
        m = soak["memory_kb"][node]
        print(f"| {node} RSS start -> end (kB) | {base['memory_kb'][node]['start_kb']} -> "
              f"{base['memory_kb'][node]['end_kb']} | {m['start_kb']} -> {m['end_kb']} | "
              f"{m['end_kb'] / m['start_kb']:.3f} |")
    print(f"\nverdicts: baseline {base['verdict']} (exit {base['exit_code']}), soak {soak['verdict']} "
          f"(exit {soak['exit_code']}); wall {base['wall_s']} s and {soak['wall_s']} s")


if __name__ == "__main__":
    main()
