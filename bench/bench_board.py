"""The whole board image on the emulated STM32F407 (``--backend mcu``).

Lock-step: the wall time of a run of scenario 4.2 with the board image
against the C node's tick (the baseline) and the Cortex-M4 image called as
functions (``pil``), all measured in this run, and the same board with the
Python models of the NVIC, the exceptions and bxCAN1 (the reference the C
models stand in for); the per-frame cost of the emulated MCU beside the C
node's for the same frames.

The rig: ``hil run --backend mcu`` at 1 kHz against ``hil run --backend c``
(the baseline) in the same run, each ``--rig`` seconds with its lock-step
twin: ticks on time, lateness, ticks without a new command, the link RMSE
against lock-step.

    .venv/bin/python bench/bench_board.py [--seconds S] [--rig S] [--json]

The lock-step command is ``hil firmware run TABLE --scenario vibration
--backend mcu --latency 0``; the figures here are its run alone, best of 3
(the Python models: 1).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def rig(backend: str, seconds: float) -> dict:
    """``hil run --backend BACKEND`` at 1 kHz for ``seconds``, with its lock-step twin."""
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "rig"
        r = subprocess.run([sys.executable, "-m", "hil", "run", "--backend", backend, "--duration", repr(seconds),
                            "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT)
        s = json.loads((out / "summary.json").read_text())
    ls = s.get("lockstep") or {}
    diff = ls.get("difference_percent") or {}
    return {"exit_code": r.returncode, "verdict": s["verdict"]["status"], "ticks": s["ticks"],
            "on_time_percent": round(s["on_time_percent"], 3), "overruns": s["overruns"],
            "tick_lateness_us": s["tick_lateness_us"], "ticks_without_new_command": s["ticks_without_new_command"],
            "rmse_difference_percent": {k: round(v, 4) for k, v in diff.items() if k in ("link1", "link2")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="lock-step, of scenario 4.2 (default 5)")
    ap.add_argument("--rig", type=float, default=30.0, metavar="S",
                    help="seconds of each rig run at 1 kHz (default 30; 0: no rig runs)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))

    import numpy as np

    from bus import frames as F
    from firmware_model import gains as G
    from firmware_model.backends import create
    from firmware_model.board.mcu import McuFirmware, McuNode
    from firmware_model.cref import CNode
    from firmware_model.firmware import FirmwareConfig
    from hil.design import paper
    from hil.engine import scenario as S
    from hil.engine.lockstep import run_firmware_loop
    from plant_fmu.fmu import PlantFMU

    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    table = G.quantize(paper.K_AUG, "q31")
    n = int(round(args.seconds / cfg.period_s))
    out: dict = {"seconds": args.seconds, "ticks": n}
    codes = {}
    makers = {"c": lambda: create("c", cfg, table, sc.theta1_rad, sc.theta2_rad),
              "pil": lambda: create("pil", cfg, table, sc.theta1_rad, sc.theta2_rad),
              "mcu": lambda: create("mcu", cfg, table, sc.theta1_rad, sc.theta2_rad),
              "mcu_python_models": lambda: McuFirmware(cfg, table, sc.theta1_rad, sc.theta2_rad, models="python")}
    with PlantFMU(fmi_version=3) as plant:
        for name, passes in (("c", 3), ("pil", 3), ("mcu", 3), ("mcu_python_models", 1)):
            best = None
            for _ in range(passes):
                backend = makers[name]()
                t = time.perf_counter()
                r = run_firmware_loop(plant, sc, backend, cfg, n_steps=n)
                dt = time.perf_counter() - t
                best = dt if best is None else min(best, dt)
            codes[name] = r.codes
            out[f"{name}_s"] = round(best, 3)
            out[f"{name}_x_real_time"] = round(args.seconds / best, 2)
    out["mcu_codes_equal_c"] = bool(np.array_equal(codes["mcu"], codes["c"]))
    out["mcu_python_models_codes_equal_c"] = bool(np.array_equal(codes["mcu_python_models"], codes["c"]))
    out["mcu_over_c"] = round(out["mcu_s"] / out["c_s"], 2)
    out["mcu_over_pil"] = round(out["mcu_s"] / out["pil_s"], 2)
    out["python_models_over_c_models"] = round(out["mcu_python_models_s"] / out["mcu_s"], 1)
    # per frame: 2000 ticks of recorded-shape frames into each node
    contract = F.default_contract()
    frames = [F.tick_frames(contract, k, [3 * k, 2 * k, 3 * k, 2 * k], [0, 0, 0, 0]) for k in range(2000)]
    per = {}
    for name, node in (("c", CNode(cfg, table)), ("mcu", McuNode(cfg, table)),
                       ("mcu_python_models", McuNode(cfg, table, models="python"))):
        t = time.perf_counter()
        for k, tick in enumerate(frames):
            if name != "c":
                node.advance_to(k * cfg.period_s)
            for fid, data in tick:
                node.on_frame(fid, data)
        per[name] = (time.perf_counter() - t) / sum(len(f) for f in frames)
    out["frame_us"] = {k: round(v * 1e6, 1) for k, v in per.items()}
    if args.rig > 0:
        out["rig_seconds"] = args.rig
        out["rig"] = {b: rig(b, args.rig) for b in ("c", "mcu")}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"lock-step, {args.seconds:g} s of 4.2 at 1 kHz (q31): c {out['c_s']} s ({out['c_x_real_time']}x real time), "
          f"pil {out['pil_s']} s ({out['pil_x_real_time']}x), mcu {out['mcu_s']} s ({out['mcu_x_real_time']}x), "
          f"mcu with the Python models {out['mcu_python_models_s']} s ({out['mcu_python_models_x_real_time']}x); "
          f"mcu/c {out['mcu_over_c']}x, mcu/pil {out['mcu_over_pil']}x; codes equal: {out['mcu_codes_equal_c']}, "
          f"{out['mcu_python_models_codes_equal_c']}")
    print(f"per frame into the node: c {out['frame_us']['c']} us, mcu {out['frame_us']['mcu']} us, "
          f"mcu with the Python models {out['frame_us']['mcu_python_models']} us")
    for b, r in out.get("rig", {}).items():
        lat = r["tick_lateness_us"]
        print(f"rig --backend {b}, {args.rig:g} s at 1 kHz: {r['verdict']}, {r['on_time_percent']} % on time, "
              f"lateness p99 {lat.get('p99')} / max {lat.get('max')} us, {r['overruns']} overruns, "
              f"{r['ticks_without_new_command']} ticks without a new command, RMSE against lock-step "
              f"{r['rmse_difference_percent']} %")


if __name__ == "__main__":
    main()
