"""The run folder's summary (``summary.json``, ``summary.txt``, plots): the
plant's errors and timing, the controller's counters, what the capture saw on
the bus, and the same scenario in lock-step at the rig's measured latency.

``summary.json`` keys: ``completed``, ``reason``, ``rmse`` (per link and
motor), ``tick_lateness_us`` and ``latency_us`` (each ``p50``, ``p99``,
``p99.9``, ``max``), ``overruns``, ``on_time_percent``, ``command_age_ticks``,
``frames`` (per frame: sent, received by the capture, lost, bad CRC),
``bus_load_percent`` (measured, from each frame's exact bit length) and
``bus_load_worst_case_percent``, ``lockstep`` (the agreement), ``files``.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from bus import capture as C
from bus import frames as F
from plant_fmu.solver import ACCURATE

ELEMENTS = ("link1", "link2", "motor1", "motor2")


def load_json(path: pathlib.Path):
    """A node's JSON file, or None where it is missing or unreadable (a node that died)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _reason(outcome: dict, plant: dict) -> str | None:
    """Why the run did not complete: the supervisor's word, unless the plant
    stopped itself and said why (a lost heartbeat)."""
    said = outcome.get("reason")
    if plant.get("stopped") and (said is None or said.startswith("plant exited")):
        return f"plant stopped: {plant['stopped']}"
    return said


def build(out: pathlib.Path, outcome: dict, bus_json: dict, config, scenario, lockstep=None) -> dict:
    contract = F.Contract()
    plant = load_json(out / "plant.json") or {}
    ctrl = load_json(out / "controller.json") or {}
    log = out / "capture.log"
    cap = C.analyse(C.read(log), contract, bus_json["bitrate"]) if log.exists() else None
    with_rates, with_drive = config.velocity_source == "sensor", config.io.current_sense
    worst = F.worst_case_load(contract, 1.0 / config.period_s, bus_json["bitrate"], with_rates, with_drive)
    frames = {}
    if cap:
        ticks = plant.get("ticks", 0)
        tick_frames = F.tick_frame_names(with_rates, with_drive)
        for name, e in cap["frames"].items():
            frames[name] = {"captured": e["frames"], "lost": e["lost"], "bad_crc": e["bad_crc"]}
            if name in tick_frames:
                frames[name]["sent"] = ticks
        if F.CMD in frames:
            frames[F.CMD].update(sent=ctrl.get("ticks"), received=plant.get("commands_received"),
                                 late=plant.get("commands_late"), rejected=plant.get("commands_rejected"))
    summary = {
        "completed": bool(outcome["completed"] and plant.get("completed")),
        "reason": _reason(outcome, plant),
        "exit_codes": outcome.get("exit_codes"),
        "scenario": scenario.name, "desired_rad": [scenario.theta1_rad, scenario.theta2_rad], "ticks": plant.get("ticks"), "period_s": config.period_s,
        "firmware": config.to_json(), "bus": bus_json,
        "rmse": plant.get("rmse"), "final_abs_error": plant.get("final_abs_error"),
        "tick_lateness_us": plant.get("tick_lateness_us"), "overruns": plant.get("overruns"),
        "on_time_percent": plant.get("on_time_percent"), "command_age_ticks": plant.get("command_age_ticks"),
        "ticks_without_new_command": plant.get("ticks_without_new_command"),
        "commands_rejected": plant.get("commands_rejected"), "commands_late": plant.get("commands_late"),
        "latency_us": cap["latency_us"] if cap else None,
        "frames": frames, "frames_total": cap["frames_total"] if cap else 0,
        "bus_load_percent": cap["bus_load_percent"] if cap else None,
        "bus_load_worst_case_percent": worst["load_percent"], "bus_fits": worst["fits"],
        "controller": ctrl, "lockstep": lockstep, "solver": ACCURATE.to_json(),  # the plant node's, the FMU's default
        "faults": {"plant": plant.get("faults", []), "controller": ctrl.get("faults", []),
                   "nodes": outcome.get("node_faults", [])},
        "watchdogs": {"ticks_at_zero_current": plant.get("ticks_at_zero_current"),
                      "command_timeouts": plant.get("command_timeouts"),
                      "controller_heartbeat_lost": plant.get("controller_heartbeat_lost"),
                      "plant_heartbeat_lost": ctrl.get("plant_heartbeat_lost"),
                      "controller_safe_entries": ctrl.get("safe_entries"),
                      "controller_held_ticks": ctrl.get("held_ticks"),
                      "controller_joint_faults": ctrl.get("joint_faults"),
                      "controller_drive_faults": ctrl.get("drive_faults")},
        "scheduling": {"plant": plant.get("scheduling"), "controller": ctrl.get("scheduling"),
                       "idle": outcome.get("idle")},
        "files": sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith(".")),
    }
    return summary


def _idle_text(idle: dict | None) -> str:
    """'; idle CPUs: poll (0, 1)', naming any keeper that did not keep its CPU awake."""
    if not idle:
        return ""
    keepers = idle.get("keepers") or []
    awake = [k["cpu"] for k in keepers if k.get("exit_code") == 0]
    text = f"; idle CPUs: {idle['mode']}" + (f" ({', '.join(map(str, awake))})" if awake else "")
    failed = [k for k in keepers if k.get("exit_code") != 0]
    if failed:
        text += "; not kept awake: " + ", ".join(f"CPU {k['cpu']} ({k.get('said') or k.get('exit_code')})"
                                                   for k in failed)
    return text


def lockstep_agreement(scenario, config, table, backend_name: str, median_age: float | None, n_ticks: int,
                       rig_rmse: dict, fmi_version: int = 3) -> dict | None:
    """The same scenario, firmware and ticks in lock-step, with the latency the
    rig's plant measured (the median command age): the link RMSE of both."""
    if median_age is None or not rig_rmse:
        return None
    from firmware_model.backends import create
    from hil.native import run_native
    from plant_fmu.fmu import PlantFMU

    cfg = config.replace(latency_ticks=float(median_age))
    fw = create(backend_name, cfg, table, scenario.theta1_rad, scenario.theta2_rad)
    with PlantFMU(fmi_version=fmi_version) as plant:  # the compiled loop, the rig plant's (adaptive) solver
        lr = run_native(plant, scenario, fw, cfg, n_steps=n_ticks)
    m = lr.run.metrics()["rmse"]
    diff = {el: abs(rig_rmse[el] - m[el]) / m[el] * 100.0 for el in ELEMENTS if m[el] > 0}
    return {"latency_ticks": float(median_age), "rmse": m, "rig_rmse": rig_rmse, "difference_percent": diff,
            "link_within_10_percent": all(diff.get(el, 0.0) <= 10.0 for el in ("link1", "link2"))}


def text(s: dict) -> str:
    def pct(d, unit="us"):
        if not d or d.get("p50") is None:
            return "-"
        return f"p50 {d['p50']:.0f} {unit}, p99 {d['p99']:.0f} {unit}, p99.9 {d['p99.9']:.0f} {unit}, " \
               f"max {d['max']:.0f} {unit}"

    b = s["bus"]
    lines = [f"hil run: {s['scenario']}, {s['ticks']} ticks at {s['period_s'] * 1e3:g} ms, firmware "
             f"{s['firmware']['format']}, bus {b['interface']} {b['channel']} ({b['bitrate'] / 1e6:g} Mbit/s)"]
    lines.append("completed" if s["completed"] else f"NOT COMPLETED: {s['reason']}")
    if s.get("rmse"):
        ls = s.get("lockstep") or {}
        lines.append(f"{'element':<8} {'RMSE rig':>12} {'lock-step':>12} {'diff %':>8}")
        for el in ELEMENTS:
            ref = ls.get("rmse", {}).get(el)
            d = ls.get("difference_percent", {}).get(el)
            ref_text = "-" if ref is None else f"{ref:.6f}"
            d_text = "" if d is None else f"{d:.2f}"
            lines.append(f"{el:<8} {s['rmse'][el]:>12.6f} {ref_text:>12} {d_text:>8}")
        if ls:
            lines.append(f"lock-step at the rig's median command age of {ls['latency_ticks']:g} tick(s): link RMSE "
                         f"{'within' if ls['link_within_10_percent'] else 'NOT within'} 10 %")
    lines.append(f"tick lateness:   {pct(s['tick_lateness_us'])}; overruns {s['overruns']}; "
                 f"on time {s['on_time_percent']:.2f} %" if s.get("on_time_percent") is not None else
                 "tick lateness:   -")
    lines.append(f"sensor-to-command on the bus: {pct(s['latency_us'])}")
    sched = s.get("scheduling") or {}
    lines.append(f"scheduling: plant {sched.get('plant')}; controller {sched.get('controller')}"
                 + _idle_text(sched.get("idle")))
    age = s.get("command_age_ticks") or {}
    lines.append(f"command age: median {age.get('median')} ticks, max {age.get('max')}; "
                 f"{s.get('ticks_without_new_command')} ticks without a new command, "
                 f"{s.get('commands_late')} late, {s.get('commands_rejected')} rejected")
    load = s.get("bus_load_percent")
    lines.append(f"bus load: {'-' if load is None else f'{load:.1f} %'} measured, "
                 f"{s['bus_load_worst_case_percent']:.1f} % worst case at {b['bitrate'] / 1e6:g} Mbit/s"
                 + ("" if s["bus_fits"] else " (DOES NOT FIT)"))
    lines.append(f"{'frame':<14} {'sent':>7} {'captured':>9} {'lost':>5} {'bad CRC':>8} {'received':>9} "
                 f"{'late':>5}")
    for name, e in sorted(s["frames"].items()):
        sent = "" if e.get("sent") is None else e["sent"]
        got = "" if e.get("received") is None else e["received"]
        late = "" if e.get("late") is None else e["late"]
        lines.append(f"{name:<14} {sent:>7} {e['captured']:>9} {e['lost']:>5} {e['bad_crc']:>8} {got:>9} {late:>5}")
    fl = s.get("faults") or {}
    injected = [(who, f) for who in ("plant", "controller") for f in fl.get(who, []) if f.get("injected")]
    if injected or fl.get("nodes"):
        lines.append("faults injected:")
        lines += [f"  {who}: {f['fault']} x{f['injected']}" for who, f in injected]
        lines += [f"  at {n['done_at_s']:.3f} s: {n['fault']}: {n['result']}" for n in fl.get("nodes", [])]
    w = s.get("watchdogs") or {}
    if any(w.get(k) for k in w):
        lines.append(f"watchdogs: plant {w.get('ticks_at_zero_current')} ticks at zero current "
                     f"({w.get('command_timeouts')} timeouts); controller safe state entered "
                     f"{w.get('controller_safe_entries')} times "
                     f"({w.get('controller_joint_faults')} by the joint check, "
                     f"{w.get('controller_drive_faults')} by current sense), "
                     f"{w.get('controller_held_ticks')} ticks on held words")
        for who in ("controller_heartbeat_lost", "plant_heartbeat_lost"):
            if w.get(who):
                lines.append(f"  {who.replace('_', ' ')}: {w[who]}")
    return "\n".join(lines)


def plot(out: pathlib.Path, s: dict) -> pathlib.Path | None:
    """rig.png: link errors against time, tick lateness and command age."""
    import csv

    path = out / "ticks.csv"
    if not path.exists():
        return None
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.report import _save

    t = np.array([float(r["t_s"]) for r in rows])
    late = np.array([float(r["lateness_us"]) for r in rows])
    age = np.array([int(r["command_age_ticks"]) for r in rows])
    th = np.array([[float(r[f"theta{i}_rad"]) for i in (1, 2)] for r in rows])
    fw = s["firmware"]
    x_d = np.array([s["desired_rad"]])
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax = axes[0]
    th = th - x_d
    ax.plot(t, th[:, 0], lw=0.8, label="link 1")
    ax.plot(t, th[:, 1], lw=0.8, label="link 2")
    ax.set_ylabel("error [rad]")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, late, lw=0.5)
    ax.axhline(200, color="C3", lw=0.8, ls="--", label="200 us")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_ylabel("tick lateness [us]")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t, age, ".", ms=1)
    ax.set_ylabel("command age [ticks]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    fig.suptitle(f"rig: {s['scenario']}, {fw['format']}, {s['bus']['interface']}")
    return _save(fig, out / "rig.png")
