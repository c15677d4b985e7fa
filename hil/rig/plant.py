"""The plant node: the FMU as the rig's real-time master (``hil plant``).

It runs the loop of :mod:`hil.engine.loop` with two stages swapped in:

* :class:`RealTimeClock` as the pace stage: tick k starts at
  ``start + k period`` (sleep, then spin to the deadline), and records how
  late it started and whether the previous tick overran into it;
* :class:`BusLink` as the link stage: at tick k it applies the newest valid
  command that arrived before the tick's deadline (CRC, alive counter and the
  DAC's range checked; the command's age in ticks recorded), holds the last
  one when none came, and after ``command_timeout_ticks`` ticks without one
  sets the currents to zero; then it sends the tick's sensor frames, FA_SYNC
  last, and the heartbeat every 100 ms.

Times are the host's clock (``time.time()``), the same clock as the bus's
receive timestamps, so the capture can measure latencies across processes.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from bus import frames as F
from bus.files import fresh_output
from hil.engine.loop import Link, StopRun
from hil.errors import HilError
from hil.outputs import write_json

SPIN_S = 0.0003  # sleep until this long before a deadline, then spin


class RealTimeClock:
    """The pace stage: ``clock(k)`` returns at tick k's deadline."""

    def __init__(self, period_s: float, n_ticks: int, start_s: float | None = None, stop=None):
        self.stop = stop
        self.period_s = period_s
        self.start_s = start_s if start_s is not None else time.time() + 0.05
        self.lateness_s = np.zeros(n_ticks)
        self.overrun = np.zeros(n_ticks, dtype=bool)

    def deadline(self, k: int) -> float:
        return self.start_s + k * self.period_s

    def __call__(self, k: int) -> None:
        if self.stop is not None and self.stop.requested:
            raise StopRun(self.stop.reason or f"signal {self.stop.signal}")
        deadline = self.start_s + k * self.period_s
        now = time.time()
        if now > deadline:
            self.overrun[k] = k > 0  # the previous tick's work ran past this deadline
        elif deadline - now > SPIN_S:
            time.sleep(deadline - now - SPIN_S)
        while (now := time.time()) < deadline:
            pass
        self.lateness_s[k] = now - deadline


@dataclasses.dataclass
class Received:
    timestamp_s: float
    codes: tuple[int, int]
    echo16: int


class BusLink(Link):
    """The link stage over a python-can bus (see the module doc). The
    command rules are :class:`hil.engine.receiver.CommandReceiver`'s; an
    ``injector`` (:class:`hil.engine.faults.Injector`) puts its frame faults on the
    frames this node sends (a delayed frame goes out at the first tick at or
    after its time); ``actuate`` turns the drivers' codes into currents
    (default ``driver.currents``; with driver faults, their stage). No
    FA_HB_CTRL for :data:`bus.frames.HEARTBEAT_TIMEOUT_S` ends the run
    (:class:`hil.engine.loop.StopRun`, the reason names the time)."""

    def __init__(self, bus, contract: F.Contract, driver, clock: RealTimeClock, with_rates: bool, n_ticks: int,
                 command_timeout_ticks: int = 20, injector=None, actuate=None):
        import can

        from hil.engine.receiver import CommandReceiver

        self._message = can.Message
        self.bus, self.contract, self.driver, self.clock = bus, contract, driver, clock
        self.with_rates = with_rates
        self.injector = injector
        self.actuate = actuate or driver.currents  # codes -> currents, the driver faults included
        self.receiver = CommandReceiver(contract, driver, command_timeout_ticks)
        self.cmd_id = contract.frame_id(F.CMD)
        self.hb_ctrl_id = contract.frame_id(F.HB_CTRL)
        self.status_id = contract.frame_id(F.STATUS)
        self.command_age = np.full(n_ticks, -1, dtype=np.int64)  # -1: no new command at this tick
        self.pending: list[Received] = []
        self.rejected_status = 0
        self.last_status: dict | None = None
        self.last_ctrl_heartbeat_s: float | None = None
        self.heartbeat_lost: dict | None = None
        self._wire = None
        if injector is not None:
            from hil.engine.faults import Wire

            self._wire = Wire(injector)
        self._hb_alive = 0
        self._next_hb_s = 0.0

    @property
    def accepted(self) -> int:
        return self.receiver.accepted

    @property
    def rejected(self) -> int:
        return self.receiver.rejected + self.rejected_status

    @property
    def zeroed_ticks(self) -> int:
        return self.receiver.zeroed_ticks

    # -- frames in -------------------------------------------------------------------------------------
    def drain(self) -> None:
        recv = self.bus.recv
        while (msg := recv(0.0)) is not None:
            self._take(msg)

    def _take(self, msg) -> None:
        fid = msg.arbitration_id
        if fid == self.cmd_id:
            got = self.receiver.take(bytes(msg.data))
            if got is not None:
                self.pending.append(Received(msg.timestamp, got[0], got[1]))
        elif fid == self.hb_ctrl_id:
            self.last_ctrl_heartbeat_s = msg.timestamp
        elif fid == self.status_id:
            try:
                self.last_status = self.contract.decode(fid, bytes(msg.data))[1]
            except F.FrameError:
                self.rejected_status += 1

    # -- the stage -------------------------------------------------------------------------------------
    def exchange(self, k, words):
        self.drain()
        deadline = self.clock.deadline(k)
        last_hb = self.last_ctrl_heartbeat_s
        if last_hb is not None and deadline - last_hb > F.HEARTBEAT_TIMEOUT_S:
            t0 = self.clock.start_s
            self.heartbeat_lost = {"last_heartbeat_s": round(last_hb - t0, 4), "detected_s": round(deadline - t0, 4),
                                   "tick": k}
            raise StopRun(f"controller heartbeat lost: the last FA_HB_CTRL came {last_hb - t0:.3f} s into the run, "
                          f"none for {F.HEARTBEAT_TIMEOUT_S * 1e3:g} ms (detected at tick {k}, "
                          f"{deadline - t0:.3f} s)")
        take = [r for r in self.pending if r.timestamp_s <= deadline]
        if take:
            newest = take[-1]
            self.pending = [r for r in self.pending if r.timestamp_s > deadline]
            echo = F.echo_tick(k, newest.echo16)
            codes = self.receiver.fresh(newest.codes, echo)
            self.command_age[k] = k - echo
        else:
            codes = self.receiver.idle()
        current = self.actuate(codes)
        counts, rates, *drive = words
        # FA_SYNC says which command the drivers output from this tick on: the joint check steps on it, so that a
        # command that came late (a stalled host, a slow transport) is not taken for a joint that broke
        frames = F.tick_frames(self.contract, k, counts, rates if self.with_rates else None,
                               drive[0] if drive else None, F.command_age(k, self.receiver.echo))
        self._send(k * self.clock.period_s, frames)
        if time.time() >= self._next_hb_s:
            self.heartbeat("running")
        return None, current, current, 0.0

    def _send(self, t_s: float, frames) -> None:
        # an FD contract's frames go out as CAN FD frames (is_fd, bitrate_switch), the others as classic ones
        send, msg, kwargs = self.bus.send, self._message, self.contract.message_kwargs
        for fid, data in (self._wire.carry(t_s, frames) if self._wire is not None else frames):
            send(msg(arbitration_id=fid, data=data, **kwargs(fid)))

    def heartbeat(self, state: str) -> None:
        fid, data = self.contract.encode(F.HB_PLANT, {"state": F.HEARTBEAT_STATES[state]}, self._hb_alive)
        self._hb_alive = (self._hb_alive + 1) & 0xF
        self.bus.send(self._message(arbitration_id=fid, data=data, **self.contract.message_kwargs(fid)))
        self._next_hb_s = time.time() + F.HEARTBEAT_PERIOD_S

    def wait_for_controller(self, timeout_s: float, stop=None) -> bool:
        """Heartbeats ('waiting') until the controller's first heartbeat, the
        timeout, or ``stop``."""
        end = time.time() + timeout_s
        while time.time() < end and not (stop is not None and stop.requested):
            if time.time() >= self._next_hb_s:
                self.heartbeat("waiting")
            msg = self.bus.recv(0.02)
            if msg is not None:
                self._take(msg)
                if self.last_ctrl_heartbeat_s is not None:
                    self.pending.clear()
                    return True
        return False


# -- the node's run ---------------------------------------------------------------------------------------
def run_node(scenario, config, bus_spec, n_ticks: int, out_dir, fmi_version: int = 3, wait_s: float = 10.0,
             command_timeout_ticks: int | None = None, stop=None, on_ready=None, scheduling: str = "",
             faults=None, on_start=None) -> dict:
    """Open the bus and the FMU, wait for the controller's heartbeat, run
    ``n_ticks`` real-time ticks; write ``plant.json`` and ``ticks.csv`` into
    ``out_dir`` (also when stopped early) and return the plant's report.
    ``faults`` (a :class:`hil.engine.faults.FaultPlan`, default the scenario's): its
    frame faults on the frames this node sends, its sensor and driver faults
    on the board. ``on_start`` is called with the first tick's time
    (time.time(), s) before it."""
    import pathlib

    from bus.transports import open_bus
    from hil.engine import loop
    from hil.rig import host
    from hil.rig.process import collector_paused
    from hil.engine.lockstep import sense_stage
    from hil.engine.run import Run
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.reference import Params
    from plant_fmu.sensors import CurrentDriver

    out_dir = pathlib.Path(out_dir)
    contract = F.default_contract(bus_spec.fd)
    params = Params(g=scenario.g_mps2)
    with_rates = config.velocity_source == "sensor"
    plan = faults if faults is not None else scenario.faults
    injector = plan.injector() if plan else None
    timeout = command_timeout_ticks if command_timeout_ticks is not None else config.command_timeout_ticks
    sense = sense_stage(config)
    driver = CurrentDriver(config.io)
    actuate = driver.currents
    if injector is not None:
        from hil.engine.lockstep import FaultStage

        stage = FaultStage(injector, config.period_s)
        sense, actuate = stage.sense(sense), stage.actuate(actuate)
    bus = open_bus(bus_spec)
    try:
        with PlantFMU(fmi_version=fmi_version) as plant:
            clock = RealTimeClock(config.period_s, n_ticks, stop=stop)
            link = BusLink(bus, contract, driver, clock, with_rates, n_ticks, timeout, injector, actuate)
            if on_ready:
                on_ready()
            if not link.wait_for_controller(wait_s, stop):
                stopped = stop is not None and stop.requested
                why = f"{stop.reason or stop.signal} before the first tick" if stopped else \
                    (f"no controller heartbeat (FA_HB_CTRL) on {bus_spec.interface} {bus_spec.resolved_channel} "
                     f"within {wait_s:g} s")
                write_json(out_dir / "plant.json", {"scenario": scenario.name, "ticks": 0, "completed": False,
                                                     "stopped": why, "bus": bus_spec.to_json()})
                raise RigError(why)
            out_dir.mkdir(parents=True, exist_ok=True)
            counted = host.counters()
            log = TickLog(out_dir / "ticks.csv", clock, link, int(round(0.1 / config.period_s)))
            try:
                with collector_paused():
                    clock.start_s = time.time() + 0.02
                    if on_start:
                        on_start(clock.start_s)
                    r = loop.run(plant, scenario, sense, link, params, period_s=config.period_s,
                                 n_steps=n_ticks, pace=clock, observe=log,
                                 readback=driver.read_back if config.io.current_sense else None)
            finally:
                log.close()
            link.heartbeat("stopping")
            run = Run("rig", "lqr_ki", "flexible", r.t_s, r.x, r.u_a, scenario.desired_state, r.energy,
                      plant.params["kt"])
    finally:
        bus.shutdown()
    n = r.n_ticks
    report = plant_report(scenario, config, bus_spec, run, r, clock, link, n)
    report["scheduling"] = scheduling
    report["host"] = host.delta(counted)
    report["faults"] = injector.report() if injector is not None else []
    report["transport"] = bus.to_json() if hasattr(bus, "to_json") else None
    write_json(out_dir / "plant.json", report)
    return report



class RigError(HilError, RuntimeError):
    """The rig could not run (a missing peer, a bus that does not open)."""

    exit_code = 1
    label = "rig"


def plant_report(scenario, config, bus_spec, run, r, clock, link, n: int) -> dict:
    from bus.capture import percentiles

    late_us = clock.lateness_s[:n] * 1e6
    age = link.command_age[:n]
    fresh = age >= 0
    best_age = int(age[fresh].min()) if fresh.any() else None
    on_time = (late_us <= 200.0) & np.concatenate([fresh[1:], [True]])  # its command arrived before the next tick
    m = run.metrics() if n else {"rmse": {}, "final_abs_error": {}}
    return {
        "scenario": scenario.name, "ticks": n, "period_s": config.period_s, "completed": r.completed,
        "stopped": r.stopped, "diverged_at_s": r.diverged_at_s, "bus": bus_spec.to_json(),
        "rmse": m["rmse"], "final_abs_error": m["final_abs_error"],
        "tick_lateness_us": percentiles(late_us), "overruns": int(clock.overrun[:n].sum()),
        **stalls(clock, n),
        "on_time_percent": float(100.0 * on_time.mean()) if n else None,
        "command_age_ticks": {"median": float(np.median(age[fresh])) if fresh.any() else None,
                              "max": int(age[fresh].max()) if fresh.any() else None,
                              "histogram": {int(a): int(c) for a, c in zip(*np.unique(age[fresh], return_counts=True))}},
        "ticks_without_new_command": int((~fresh).sum()), "ticks_at_zero_current": link.zeroed_ticks,
        "commands_received": link.accepted, "commands_rejected": link.rejected,
        # applied a tick or more after the run's best case: it missed the tick it was meant for
        "commands_late": int((age[fresh] > best_age).sum()) if fresh.any() else 0,
        "commands_superseded": link.accepted - int(fresh.sum()) - len(link.pending),
        "command_timeouts": link.receiver.timeouts, "controller_heartbeat_lost": link.heartbeat_lost,
        "last_controller_status": link.last_status, "energy": r.energy,
    }


#: a tick this late is a stall: the whole period lost, more than scheduling noise
STALL_US = 1000.0
STALLS_LISTED = 500


def stalls(clock: RealTimeClock, n: int) -> dict:
    """``stall_count``, the ticks that started :data:`STALL_US` or more late,
    and ``stalls``, the worst :data:`STALLS_LISTED` of them in tick order:
    tick, wall-clock deadline, lateness."""
    late_us = clock.lateness_s[:n] * 1e6
    ks = np.flatnonzero(late_us >= STALL_US)
    count = int(ks.size)
    if ks.size > STALLS_LISTED:
        ks = np.sort(ks[np.argsort(late_us[ks])[-STALLS_LISTED:]])
    return {"stalls": [{"tick": int(k), "t_s": round(clock.deadline(int(k)), 6), "late_us": round(float(late_us[k]), 1)}
                       for k in ks], "stall_count": count}


class TickLog:
    """``ticks.csv``, written as the run goes: one row a tick, handed every
    100 ms of run time to a thread of its own that writes and flushes it, so
    a plant process that dies keeps its log up to its last flush (the run's
    manifest.json says whether it completed), and a write the kernel holds
    up (dirty pages throttled while a disk is busy: seconds) never holds up
    a tick: the thread waits in the write without the interpreter's lock."""

    COLUMNS = ["tick", "t_s", "lateness_us", "overrun", "command_age_ticks", "i1_a", "i2_a",
               "theta1_rad", "theta2_rad", "theta3_rad", "theta4_rad"]

    def __init__(self, path, clock: RealTimeClock, link: BusLink, flush_every: int):
        import queue
        import threading

        self.file = open(fresh_output(path), "w", newline="")
        self.file.write(",".join(self.COLUMNS) + "\n")
        self.clock, self.link, self.every = clock, link, max(1, flush_every)
        self.period_s = clock.period_s
        self._rows: list[str] = []
        self._batches: queue.SimpleQueue = queue.SimpleQueue()
        self._writer = threading.Thread(target=self._write, name="ticks.csv", daemon=True)
        self._writer.start()

    def _write(self) -> None:
        _off_the_tick()
        while (batch := self._batches.get()) is not None:
            self.file.write(batch)
            self.file.flush()

    def __call__(self, k: int, x, u) -> None:
        self._rows.append(f"{k},{k * self.period_s:.6f},{self.clock.lateness_s[k] * 1e6:.1f},"
                          f"{int(self.clock.overrun[k])},{int(self.link.command_age[k])},{u[0]:.6g},{u[1]:.6g},"
                          f"{x[0]:.9g},{x[2]:.9g},{x[4]:.9g},{x[6]:.9g}\n")
        if len(self._rows) >= self.every:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._batches.put("".join(self._rows))
            self._rows.clear()

    def close(self) -> None:
        if not self.file.closed:
            self.flush()
            self._batches.put(None)
            self._writer.join()
            self.file.close()


def _off_the_tick() -> None:
    """This thread (the log's writer) at normal priority and, where the
    plant is pinned, on the other CPUs: under the plant's SCHED_FIFO and on
    its CPU, every write of the log would hold up the next tick, or the
    controller sharing that CPU, for as long as the kernel takes in it."""
    import os

    from hil.rig.process import cpus_before_pinning

    if not hasattr(os, "sched_setscheduler"):
        return
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        others = (cpus_before_pinning() or set()) - os.sched_getaffinity(0)
        if others:
            os.sched_setaffinity(0, others)
    except (OSError, ValueError):
        pass  # where the OS refuses, the log is written as before
