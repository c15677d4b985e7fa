"""Each fault of hil/engine/faults.py injected in lock-step on scenario 4.1 (2 s,
q31, the C node, estimated velocities (rate sensors for rate-saturated);
seeded, so every run gives the same table): how often it
acted, how the nodes detected it, whether the loop survived, how soon the
controller reached its safe state, and the frames lost. The table goes in
docs/RELIABILITY.md.

    .venv/bin/python bench/bench_faults.py [--backend c|python] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from bus.board import IoSpec
from firmware_model import gains as G
from firmware_model.firmware import FirmwareConfig
from hil.engine import faults as X
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.spec import RunSpec, run_spec
from plant_fmu.fmu import PlantFMU

SENSE = " (current sense)"

CASES = [
    "none", "drop:p=0.05", "drop:id=FA_ENC_LINK,p=0.2", "delay:id=FA_ENC_MOTOR,delay_ms=2,p=0.1", "duplicate:p=0.05",
    "corrupt:p=0.05", "burst:id=FA_ENC_LINK,n=3,at_s=1", "burst:id=FA_ENC_LINK,n=30,at_s=1",
    "burst:id=FA_CMD,n=40,at_s=1", "replay:id=FA_ENC_LINK,p=0.05", "busoff:at_s=1,for_ms=50",
    "encoder-stuck:channel=1,at_s=1,for_ms=100", "encoder-jump:channel=2,counts=50,at_s=1",
    "encoder-jump:channel=2,counts=500,at_s=1", "rate-saturated:channel=3,at_s=1,for_ms=20",
    "driver-stuck:motor=1,code=200,at_s=1,for_ms=50", "driver-stuck:motor=1,code=200,at_s=1",
    "driver-stuck:motor=1,code=0,at_s=1,for_ms=200", "driver-stuck:motor=2,code=50,at_s=1,for_ms=300",
    "driver-stuck:motor=2,code=100,at_s=1,for_ms=300",
    # a board whose drivers read their output back (FA_DRIVE)
    "none" + SENSE, "burst:id=FA_CMD,n=40,at_s=1" + SENSE, "driver-stuck:motor=1,code=200,at_s=1,for_ms=50" + SENSE,
    "driver-stuck:motor=1,code=200,at_s=1" + SENSE,
]


def run_case(plant, text: str, backend: str) -> dict:
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=2.0)
    table = G.quantize(paper.K_AUG, "q31")
    spec_text = text.removesuffix(SENSE)
    fault = X.parse(spec_text) if spec_text != "none" else None
    config = FirmwareConfig(velocity_source="sensor" if fault and fault.kind == "rate-saturated" else "estimate",
                            io=IoSpec(current_sense=text.endswith(SENSE)))
    spec = RunSpec(sc, table, config, backend, framed=True, engine="python",  # the baseline through the node too
                   faults=X.FaultPlan((fault,) if fault else (), seed=1))
    lr, fw = run_spec(spec, plant)
    node = fw.node.to_json()
    injected = sum(lr.injector.counts.values()) if lr.injector is not None else 0
    codes = lr.codes
    k0 = int(round(fault.at_s / spec.config.period_s)) if fault else 0
    safe_at = None
    if node["safe_entries"]:
        zero = np.flatnonzero(np.all(codes[k0:] == 0, axis=1))
        safe_at = int(zero[0]) if zero.size else None
    err = float(np.max(np.abs(lr.run.x[-1, [0, 2]] - lr.run.x_d[[0, 2]]))) if lr.completed else float("inf")
    return {"fault": text, "injected": injected, "ctrl_rx_errors": node["rx_errors"] + node["implausible"],
            "ctrl_joint_faults": node["joint_faults"], "ctrl_drive_faults": node["drive_faults"],
            "ctrl_lost_frames": node["lost_frames"], "ctrl_held_ticks": node["held_ticks"],
            "ctrl_safe_entries": node["safe_entries"], "ctrl_safe_ticks": node["safe_ticks"],
            "ticks_to_safe": safe_at, "plant_rejected": fw.receiver.rejected,
            "plant_zero_current_ticks": fw.receiver.zeroed_ticks, "survived": bool(lr.completed),
            "final_link_error_rad": err}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", choices=("c", "python"), default="c")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with PlantFMU(fmi_version=3) as plant:
        rows = [run_case(plant, c, args.backend) for c in CASES]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("| fault | injected | ctrl refused | ctrl lost | held ticks | safe entries (joint, drive) | safe ticks "
          "| ticks to safe | plant refused | plant ticks at 0 A | survived | final link error (rad) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| `{r['fault'].removesuffix(SENSE)}`{SENSE if r['fault'].endswith(SENSE) else ''} | {r['injected']} | {r['ctrl_rx_errors']} | {r['ctrl_lost_frames']} | "
              f"{r['ctrl_held_ticks']} | {r['ctrl_safe_entries']} ({r['ctrl_joint_faults']}, {r['ctrl_drive_faults']}) | "
              f"{r['ctrl_safe_ticks']} | "
              f"{'' if r['ticks_to_safe'] is None else r['ticks_to_safe']} | {r['plant_rejected']} | "
              f"{r['plant_zero_current_ticks']} | {'yes' if r['survived'] else 'NO'} | "
              f"{r['final_link_error_rad']:.2e} |")


if __name__ == "__main__":
    main()
