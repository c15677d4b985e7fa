"""What the benchmarks share: the best time per call over repeated passes,
a closed-loop run of scenario 4.2 to replay ticks from, and a `hil run`
with its figures read from its summary."""

from __future__ import annotations

import dataclasses
import time


def best_per_call(fn, items, repeat: int = 5) -> float:
    """Seconds per call of ``fn(*item)`` over ``items``, the best of ``repeat`` passes."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for it in items:
            fn(*it)
        best = min(best, (time.perf_counter() - t) / len(items))
    return best


def vibration_states(ticks: int):
    """Scenario 4.2 and the plant states of ``ticks`` closed-loop ticks of it
    (float64 law, FMI 3 plant)."""
    from hil.engine import scenario as S
    from plant_fmu.fmu import PlantFMU

    sc = S.load("vibration")
    with PlantFMU(fmi_version=3) as plant:
        ref = S.run_closed_loop(plant, dataclasses.replace(sc, horizon_s=ticks * sc.period_s), "lqr_ki",
                                S.Params(g=sc.g_mps2))
    return sc, ref.x[:-1]


def rig_run(seconds: float, out) -> dict:
    """`hil run` with its defaults for ``seconds`` (no lock-step twin) into
    ``out``, and the figures its summary.json gives of the run and the host."""
    import json
    import pathlib
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parent.parent
    t0 = time.time()
    r = subprocess.run([sys.executable, "-m", "hil", "run", "--duration", repr(seconds), "--out", str(out),
                        "--quiet", "--no-lockstep"], capture_output=True, text=True, cwd=root)
    wall = time.time() - t0
    s = json.loads((pathlib.Path(out) / "summary.json").read_text())
    w, h = s["watchdogs"], s["host"]
    return {"seconds": seconds, "wall_s": round(wall, 1), "exit_code": r.returncode, "verdict": s["verdict"]["status"],
            "ticks": s["ticks"], "on_time_percent": round(s["on_time_percent"], 3), "overruns": s["overruns"],
            "tick_lateness_us": s["tick_lateness_us"], "frames_lost": sum(e["lost"] for e in s["frames"].values()),
            "frames_bad_crc": sum(e["bad_crc"] for e in s["frames"].values()),
            "false_safe_entries": w["controller_safe_entries"] or 0,
            "false_command_timeouts": w["command_timeouts"] or 0,
            "steal_s": h["steal"].get("steal_s"), "others_kernel_s": h["steal"].get("others_kernel_s"),
            "stalls": h["stall_count"], "stalls_in_steal_windows": h["stalls_in_steal_windows"],
            "host_interfered": h["interfered"], "memory_kb": s["memory_kb"]}
