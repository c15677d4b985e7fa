"""The controller node's process (``hil controller``): a back-end of
:mod:`firmware_model.backends` behind :class:`firmware_model.node.ControllerNode`
on the bus, as an MCU would sit there.

* triggered by FA_SYNC (default): the node ticks when a tick's words are
  complete; or by its own timer (``trigger="timer"``): every period it
  answers the newest complete tick it has not answered yet;
* the modelled latency (``--latency`` ticks) adds to the real one: a command
  goes out ``latency * period`` after the FA_SYNC it answers was received;
* it starts with an empty receive queue: what came while it was set up
  (XCP commands of a master already trying) is dropped, not answered;
* a heartbeat every 100 ms; on SIGTERM or SIGINT it sends 'stopping', writes
  its statistics and closes the bus.
"""

from __future__ import annotations

import heapq
import time

from bus import frames as F
from hil.rig.process import Stop, collector_paused

#: at the start, how long the node may take to drop what came before it ran (a real bus may not fall quiet)
DRAIN_MAX_S = 0.2


def serve(bus, node, period_s: float, latency_ticks: float, stop: Stop, trigger: str = "sync",
          duration_s: float | None = None, on_ready=None, injector=None, heartbeat_stop_s: float | None = None,
          contract=None) -> dict:
    """Run the node on ``bus`` until ``stop`` (or ``duration_s``); returns its
    statistics. ``contract``: the frames the node speaks (default its own, or
    the classic DBC); an FD contract's frames go out as CAN FD frames. ``injector`` (:class:`hil.engine.faults.Injector`) puts its frame
    faults on the frames this node sends, at the plant's time (the newest
    FA_SYNC's tick times the period); ``heartbeat_stop_s``: from that plant
    time on, no more heartbeats (the commands go on)."""
    import can

    from bus.frames import Contract
    from hil.rig import host

    contract = contract or getattr(node, "contract", None) or Contract()
    counted = host.counters()
    # the frame that completes a plant tick (FA_SYNC, or FA_TICK on CAN FD): its tick number in bytes 2..3
    sync_id, hb_plant_id = contract.frame_id(contract.sync_name), contract.frame_id(F.HB_PLANT)
    kwargs = contract.message_kwargs  # an FD contract's frames as CAN FD frames
    xcp_rx_id = contract.xcp_ids.get("XCP_CMD", 0x7F0)
    plant_tick = -1
    worst_lag_s = 0.0
    last_plant_hb, plant_lost = None, None
    delay_s = latency_ticks * period_s
    hb_alive, next_hb = 0, 0.0
    queue: list = []  # (due_s, seq, frame_id, data, already through the faults)
    seq = 0
    held: list = []  # timer trigger: the newest complete tick's answer, waiting for the timer
    next_timer = time.time() + period_s
    end = time.time() + duration_s if duration_s else None

    def put(fid, data):
        bus.send(can.Message(arbitration_id=fid, data=data, **kwargs(fid)))

    def send(fid, data):
        if injector is None:
            return put(fid, data)
        nonlocal seq
        t_s = max(plant_tick, 0) * period_s
        for due, f, d in injector.transmit(t_s, [(fid, data)]):
            if due <= t_s:
                put(f, d)
            else:  # a delay fault: the plant's time runs with the wall clock
                heapq.heappush(queue, (time.time() + due - t_s, seq, f, d, True))
                seq += 1

    # a node with its own clock (the emulated board: firmware_model.board.mcu.McuNode) runs on the wall clock
    # and sends FA_HB_CTRL from its own timer
    own_heartbeat, advance, t0 = getattr(node, "own_heartbeat", False), getattr(node, "advance_to", None), time.time()

    def heartbeat(state):
        nonlocal hb_alive, next_hb
        next_hb = time.time() + F.HEARTBEAT_PERIOD_S
        if own_heartbeat:
            return
        if heartbeat_stop_s is not None and plant_tick * period_s >= heartbeat_stop_s and state != "stopping":
            return
        put(*contract.encode(F.HB_CTRL, {"state": F.HEARTBEAT_STATES[state]}, hb_alive))
        hb_alive = (hb_alive + 1) & 0xF

    if on_ready:
        on_ready()  # before the first frame: a supervised node waits here for the word to go
    # the node starts with an empty receive queue, as a board out of reset: what came while it was set up and
    # waited for GO (XCP commands of a master already trying) is not answered once it runs
    before_start, drain_end = 0, time.time() + DRAIN_MAX_S
    while time.time() < drain_end and bus.recv(0.0) is not None:
        before_start += 1
    heartbeat("ready")
    with collector_paused():
        while not stop.requested and (end is None or time.time() < end):
            now = time.time()
            while queue and queue[0][0] <= now:
                _, _, fid, data, faulted = heapq.heappop(queue)
                (put if faulted else send)(fid, data)
            if trigger == "timer" and now >= next_timer:
                for fid, data in held:
                    send(fid, data)
                held = []
                next_timer += period_s
                if next_timer < now:  # we fell behind: skip to the next period
                    node.note_overrun()
                    next_timer = now + period_s
            if now >= next_hb:
                heartbeat("running" if node.fw_tick else "ready")
                if last_plant_hb is not None and plant_lost is None and now - last_plant_hb > F.HEARTBEAT_TIMEOUT_S:
                    plant_lost = {"last_heartbeat_tick": plant_tick, "detected_after_s": round(now - last_plant_hb, 3)}
            wake = min([next_hb] + ([queue[0][0]] if queue else []) + ([next_timer] if trigger == "timer" else []))
            if advance is not None:
                for fid, data in advance(time.time() - t0):
                    send(fid, data)
                wake = min(wake, time.time() + 0.01)
            msg = bus.recv(max(0.0, min(wake - time.time(), 0.05)))
            if msg is None:
                continue
            fid = msg.arbitration_id
            if fid == sync_id and len(msg.data) >= 4:
                echo = msg.data[2] | (msg.data[3] << 8)
                plant_tick = echo if plant_tick < 0 else plant_tick + ((echo - plant_tick) & 0xFFFF)
            elif fid == hb_plant_id:
                last_plant_hb = msg.timestamp
            out = node.on_frame(fid, bytes(msg.data))
            if not out:
                continue
            if fid == xcp_rx_id:  # an XCP answer: at once, outside the tick's latency and the faults
                for f, d in out:
                    put(f, d)
                continue
            lag_s = time.time() - msg.timestamp
            if lag_s > period_s:
                node.note_overrun()  # answered more than a period after the tick frame arrived
            worst_lag_s = max(worst_lag_s, lag_s)
            if trigger == "timer":
                held = out
            elif delay_s > 0:
                for fid, data in out:
                    heapq.heappush(queue, (msg.timestamp + delay_s, seq, fid, data, False))
                    seq += 1
            else:
                for fid, data in out:
                    send(fid, data)
    heartbeat("stopping")
    stats = node.to_json()
    stats["plant_heartbeat_lost"] = plant_lost
    stats["host"] = host.delta(counted)
    stats["worst_answer_lag_ms"] = round(worst_lag_s * 1e3, 3)  # from a tick frame's arrival to its answer
    stats["frames_before_start"] = before_start  # received before it ran, left unanswered
    if injector is not None:
        stats["faults"] = injector.report()
    return stats
