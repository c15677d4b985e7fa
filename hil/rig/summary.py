"""The run folder's summary (``summary.json``, ``summary.txt``, plots): the
plant's errors and timing, the controller's counters, what the capture saw on
the bus, and the same scenario in lock-step at the rig's measured latency.

``summary.json`` keys: ``completed``, ``reason``, ``rmse`` (per link and
motor), ``tick_lateness_us`` and ``latency_us`` (each ``p50``, ``p99``,
``p99.9``, ``max``), ``overruns``, ``on_time_percent``, ``command_age_ticks``,
``frames`` (per frame: sent, received by the capture, lost, bad CRC),
``bus_load_percent`` (measured, from each frame's exact bit length) and
``bus_load_worst_case_percent``, ``lockstep`` (the agreement), ``host``
(stolen time, each node's major page faults and involuntary switches, the
plant's stalls, ``interfered``: whether the timing figures were taken while
the host took the time), ``verdict`` (``status`` pass, not clean or failed,
its ``findings`` and the ``exit_code``), ``files``.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from bus import capture as C
from bus import frames as F
from firmware_model.xcp import BUS_BUDGET as XCP_BUDGET
from plant_fmu.solver import ACCURATE

ELEMENTS = ("link1", "link2", "motor1", "motor2")


def load_json(path: pathlib.Path):
    """A node's JSON file, or None where it is missing or unreadable (a node that died)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _rates(bus_json: dict) -> str:
    """The bus's bit rates in words: "1 Mbit/s", or "CAN FD, 1 Mbit/s nominal, 5 Mbit/s data"."""
    nominal = f"{bus_json['bitrate'] / 1e6:g} Mbit/s"
    if not bus_json.get("data_bitrate"):
        return nominal
    return f"CAN FD, {nominal} nominal, {bus_json['data_bitrate'] / 1e6:g} Mbit/s data"


def _reason(outcome: dict, plant: dict) -> str | None:
    """Why the run did not complete: the supervisor's word, unless the plant
    stopped itself and said why (a lost heartbeat)."""
    said = outcome.get("reason")
    if plant.get("stopped") and (said is None or said.startswith("plant exited")):
        return f"plant stopped: {plant['stopped']}"
    if plant.get("diverged_at_s") is not None and (said is None or said.startswith("plant exited")):
        from hil.engine.loop import DIVERGED_RAD

        return (f"the arm diverged {plant['diverged_at_s']:.3f} s into the run (an angle error past "
                f"{DIVERGED_RAD:g} rad, or the plant failed), and the plant stopped")
    return said


def build(out: pathlib.Path, outcome: dict, bus_json: dict, config, scenario, lockstep=None) -> dict:
    data_bitrate = bus_json.get("data_bitrate")  # CAN FD (--fd): the nodes spoke flexarm_fd.dbc
    contract = F.default_contract(bool(data_bitrate))
    plant = load_json(out / "plant.json") or {}
    ctrl = load_json(out / "controller.json") or {}
    log = out / "capture.log"
    cap = None
    if log.exists():
        a = C.Analysis(contract, bus_json["bitrate"], data_bitrate)
        try:
            for msg in C.iter_frames(log):
                a.add(msg)
        except C.CaptureError as e:  # a capture cut off mid-line (its process killed): what was read counts
            capture_error = str(e)
        else:
            capture_error = None
        cap = a.result()
        cap["read_error"] = capture_error
    with_rates, with_drive = config.velocity_source == "sensor", config.io.current_sense
    worst = F.worst_case_load(contract, 1.0 / config.period_s, bus_json["bitrate"], with_rates, with_drive,
                              data_bitrate)
    frames = {}
    if cap:
        ticks = plant.get("ticks", 0)
        tick_frames = F.tick_frame_names(with_rates, with_drive, contract.fd)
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
        "frames_foreign": cap["foreign"] if cap else {}, "frames_xcp": cap.get("xcp", {}) if cap else {},
        "capture_read_error": cap["read_error"] if cap else None,
        "bus_load_percent": cap["bus_load_percent"] if cap else None,
        "bus_load_worst_case_percent": worst["load_percent"], "bus_fits": worst["fits"],
        "bus_load_with_xcp_budget_percent": round(worst["load_percent"] + 100 * XCP_BUDGET, 2),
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
                       "idle": outcome.get("idle"), "layout": outcome.get("cpu_layout")},
        "files": sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith(".")),
    }
    summary["host"] = host_report(outcome.get("steal"), plant, ctrl, outcome.get("rig_system_s", 0.0))
    summary["memory_kb"] = outcome.get("rss") or {}
    summary["verdict"] = verdict(summary, config)
    return summary


def host_report(monitor, plant: dict, ctrl: dict, rig_system_s: float = 0.0) -> dict:
    """What the host did during the run (:mod:`hil.rig.host`): stolen time,
    each node's page faults and involuntary switches, the plant's stalls and
    how many fell where the host stole time, and whether that marks the
    timing figures."""
    from hil.rig import host

    steal = monitor.report(own_kernel_s=rig_system_s) if monitor is not None else {"available": False}
    stalls = [dict(st) for st in plant.get("stalls") or []]
    period_s = plant.get("period_s") or 0.001
    for st in stalls:
        st["in_steal"] = bool(monitor is not None and monitor.stolen_during(
            st["t_s"] - period_s, st["t_s"] + st["late_us"] * 1e-6) > 0)
    nodes = {"plant": plant.get("host"), "controller": ctrl.get("host")}
    v = host.verdict(steal, stalls, nodes, plant.get("stall_count"))
    return {"steal": steal, "nodes": nodes, "stalls": stalls, **v}


def _injected(s: dict) -> bool:
    fl = s.get("faults") or {}
    return bool(fl.get("nodes")) or any(f.get("injected") for who in ("plant", "controller") for f in fl.get(who, []))


def verdict(s: dict, config) -> dict:
    """The run's outcome in one word and why. ``pass``: it completed, the
    lock-step agreement held (where checked), the controller never entered
    its safe state without an injected fault, and the commands came back
    within the firmware's latency budget. ``not clean``: it completed but
    one of those did not hold (``hil run`` exits 3; with a fault injected,
    only the lock-step agreement counts). ``failed``: it did not
    complete (exit 1). Where the host took the time, the findings say so:
    a stalled host, not the board, is then the likely cause."""
    age = (s.get("command_age_ticks") or {}).get("median")
    budget = math.ceil(config.latency_ticks) + 1 + TRANSPORT_SLACK_TICKS
    slow = age is not None and age > budget and not _injected(s)
    too_slow = (f"the transport is too slow for {1 / config.period_s:g} Hz: commands came back {age:g} ticks after "
                f"their sample (median), beyond the {budget} the firmware's latency of {config.latency_ticks:g} "
                f"tick(s) allows") if slow else ""
    if not s["completed"]:
        findings = [s.get("reason") or "not completed"]
        if slow:  # commands that late destabilise the loop: the likely cause of a divergence
            findings.append(too_slow + (" (the likely cause: a loop that late is not stable)"
                                        if "diverged" in findings[0] else ""))
        return {"status": "failed", "findings": findings, "exit_code": 1}
    findings = []
    ls = s.get("lockstep")
    if ls and not ls.get("link_within_10_percent"):
        worst = max((ls["difference_percent"].get(el, 0.0) for el in ("link1", "link2")), default=0.0)
        findings.append(f"the link RMSE is {worst:.1f} % away from lock-step at the rig's latency (10 % allowed)")
    w = s.get("watchdogs") or {}
    if w.get("controller_safe_entries") and not _injected(s):
        findings.append(f"the controller entered its safe state {w['controller_safe_entries']} times with no fault "
                        f"injected ({w.get('controller_joint_faults') or 0} by the joint check, "
                        f"{w.get('controller_drive_faults') or 0} by current sense)")
    if w.get("command_timeouts") and not _injected(s):
        why = ""
        lag = (s.get("controller") or {}).get("worst_answer_lag_ms")
        timeout_ms = config.command_timeout_ticks * config.period_s * 1e3
        if lag is not None and lag >= timeout_ms:
            why = (f" (the controller answered a tick frame as late as {lag:.1f} ms after it arrived: its process "
                   f"was held up)")
        findings.append(f"the plant's command timeout zeroed the drivers {w['command_timeouts']} times with no fault "
                        f"injected{why}")
    if slow:
        findings.insert(0, too_slow)
    h = s.get("host") or {}
    if findings and h.get("interfered"):
        findings.append("the host took the time: " + "; ".join(h["why"]) + " (likely the cause, not the board)")
    elif findings and (h.get("worst_stall") or {}).get("late_us", 0) >= 5000:
        st = h["worst_stall"]
        where = "in a window where the host stole time" if st.get("in_steal") else "with no time stolen by the host"
        findings.append(f"the plant stalled {st['late_us'] / 1e3:.1f} ms at tick {st['tick']} ({where}): a stall "
                        f"of the host, not of the board, can look like this")
    return {"status": "not clean" if findings else "pass", "findings": findings, "exit_code": 3 if findings else 0}


#: ticks a command may come back beyond the firmware's latency (rounded up) plus the tick it waits for, before
#: the transport is called too slow for the rate
TRANSPORT_SLACK_TICKS = 2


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
    from hil.engine.native import run_native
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
    v = s.get("verdict") or {"status": "pass" if s["completed"] else "failed", "findings": []}
    head = {"pass": "PASS", "not clean": "NOT A CLEAN PASS", "failed": "FAILED"}[v["status"]]
    lines = [head + (": " + "; ".join(v["findings"]) if v["findings"] else ": completed, nothing amiss")]
    lines += [f"hil run: {s['scenario']}, {s['ticks']} ticks at {s['period_s'] * 1e3:g} ms, firmware "
             f"{s['firmware']['format']}, bus {b['interface']} {b['channel']} ({_rates(b)})"]
    if not s["completed"]:
        lines.append(f"NOT COMPLETED: {s['reason']}")
    h = s.get("host") or {}
    mark = " *" if h.get("interfered") else ""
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
                 f"on time {s['on_time_percent']:.2f} %{mark}" if s.get("on_time_percent") is not None else
                 "tick lateness:   -")
    lines.append(f"sensor-to-command on the bus: {pct(s['latency_us'])}{mark}")
    lines.append(_host_text(h))
    sched = s.get("scheduling") or {}
    others = (sched.get("layout") or {}).get("others")
    lines.append(f"scheduling: plant {sched.get('plant')}; controller {sched.get('controller')}"
                 + (f"; the rest on CPU {', '.join(map(str, others))}" if others else "")
                 + _idle_text(sched.get("idle")))
    age = s.get("command_age_ticks") or {}
    lines.append(f"command age: median {age.get('median')} ticks, max {age.get('max')}; "
                 f"{s.get('ticks_without_new_command')} ticks without a new command, "
                 f"{s.get('commands_late')} late, {s.get('commands_rejected')} rejected")
    ctl = s.get("controller") or {}
    xcp = s.get("frames_xcp") or {}
    if xcp:
        lines.append("XCP on the bus: " + ", ".join(f"{k} {v}" for k, v in sorted(xcp.items())) + " frames")
    if ctl.get("xcp_protection") == "open":
        lines.append("XCP slave: open, as on a bench: any node on the bus may calibrate it (--xcp-key FILE locks it)")
    elif ctl.get("xcp_protection"):
        lines.append(f"XCP slave: calibration and DAQ locked behind {ctl['xcp_protection']}")
    if ctl.get("switch_tick"):
        lines.append(f"calibration: the loop ran page {ctl.get('ecu_page')} from tick {ctl['switch_tick']} on (an XCP "
                     f"page switch, bumpless; the lock-step figures are the starting table's)")
    load = s.get("bus_load_percent")
    lines.append(f"bus load: {'-' if load is None else f'{load:.1f} %'} measured, "
                 f"{s['bus_load_worst_case_percent']:.1f} % worst case at {_rates(b)}"
                 + ("" if s["bus_fits"] else " (DOES NOT FIT)")
                 + (f"; {s['bus_load_with_xcp_budget_percent']:.1f} % with the XCP budget"
                    if s.get("bus_load_with_xcp_budget_percent") is not None else ""))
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
        lines += [f"  at {n['done_at_s']:.3f} s: {n['fault']}: {n['result']}"
                  + (f" (resumed at {n['resumed_at_s']:.3f} s)" if "resumed_at_s" in n else "")
                  for n in fl.get("nodes", [])]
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


def _host_text(h: dict) -> str:
    """'host: ...': stolen time, the stalls and how many fell where the host
    stole time; '*' marks the figures taken under host interference."""
    steal = h.get("steal") or {}
    st = (f"{steal['steal_s']:.3f} s stolen ({steal['steal_percent']:.2f} %), kernel for others "
          f"{steal.get('others_kernel_s', 0):.2f} s ({steal.get('others_kernel_percent', 0):.1f} %)"
          if steal.get("available") else "steal time not available")
    from hil.rig.plant import STALL_US

    stalls = f"{h.get('stall_count', 0)} stalls of {STALL_US / 1e3:g} ms or more"
    if h.get("stall_count"):
        listed = h.get("stalls_listed", h["stall_count"])
        of = f" of the worst {listed}" if listed < h["stall_count"] else ""
        stalls += f" ({h.get('stalls_in_steal_windows', 0)}{of} where the host stole time; worst " \
                  f"{h['worst_stall']['late_us'] / 1e3:.1f} ms)"
    nodes = h.get("nodes") or {}
    counts = ", ".join(f"{n} {c.get('major_page_faults', 0)} major faults / {c.get('involuntary_switches', 0)} "
                       f"involuntary switches" for n, c in nodes.items() if c)
    text = f"host: {st}; {stalls}" + (f"; {counts}" if counts else "")
    if h.get("interfered"):
        text += "\n  * taken while the host took the time: " + "; ".join(h["why"])
    return text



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
    from hil.outputs import pyplot, save_png

    plt = pyplot()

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
    return save_png(fig, out / "rig.png")
