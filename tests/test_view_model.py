"""The live view's model (hil/view/model.py) in this process, frame by
frame: min/max buckets against a brute force, memory that does not grow with
the run, every counter and the timeline's cap against frames made to raise
them, and an update's size independent of the sample rate. The server, the
page and the browser: tests/test_view.py."""

import json
import math

import numpy as np
import pytest

from bus import frames as F
from hil.view.model import Model, buckets

C = F.Contract()


def test_min_max_buckets_keep_a_spike_and_equal_a_brute_force():
    rng = np.random.default_rng(1)
    t = np.arange(0, 10, 1e-3)
    v = np.sin(t) + 0.01 * rng.standard_normal(len(t))
    v[4321] = 9.0  # one sample at 1 kHz
    v[100:200] = np.nan  # 100 ms of nothing: three buckets (0.1-0.2 s) with no value
    start, mn, mx, last = buckets(t, v, 0.0, 10.0, 300)
    assert np.nanmax(mx) == 9.0
    edges = np.linspace(0, 10, 301)
    empty = 0
    for i in range(300):
        sel = (t >= edges[i]) & (t < edges[i + 1]) if i < 299 else (t >= edges[i]) & (t <= edges[i + 1])
        vals = v[sel][~np.isnan(v[sel])]
        if len(vals):
            assert mn[i] == vals.min() and mx[i] == vals.max() and last[i] == vals[-1]
        else:
            assert math.isnan(mn[i]) and math.isnan(mx[i]) and math.isnan(last[i])
            empty += 1
    assert empty == 3
    assert start.tolist() == edges[:-1].tolist()
    # samples at the window's two ends are in it; those after it are not
    t2, v2 = np.array([1.0, 2.0, 3.0, 3.5]), np.array([5.0, 6.0, 7.0, 99.0])
    start, mn, mx, last = buckets(t2, v2, 1.0, 3.0, 4)
    assert mn.tolist()[0] == 5.0 and mx.tolist()[-1] == last.tolist()[-1] == 7.0


def test_memory_is_bounded_and_the_frames_decode():
    """A live model with a 1 s window fed 60 s of 1 kHz ticks: the memory it
    holds (tracemalloc, over 5 s after the first 20) does not grow with the
    run, the counters count every frame, a lost frame is counted, and the bus load is
    the frames' exact bits over the last 100 ms bin."""
    import tracemalloc

    m = Model(window_s=1.0, max_rate_hz=1000.0)
    t = 1000.0
    bits: dict[int, int] = {}  # per 100 ms bin, as the frames were fed
    held = []
    for k in range(60_000):
        if k == 20_000:  # the first 20 s fill the rings and the caches; then it must hold still
            tracemalloc.start()
            held.append(tracemalloc.get_traced_memory()[0])
        elif k == 25_000:
            held.append(tracemalloc.get_traced_memory()[0])
            tracemalloc.stop()  # (it slows every allocation tenfold)
        frames = F.tick_frames(C, k, [100 * k, 50, 100 * k, 50])
        if k == 500:
            frames = frames[1:]  # the link encoder frame of tick 500 lost
        frames.append(C.encode(F.CMD, {"code1": k % 100, "code2": -5, "tick": k & 0xFFFF}, k))
        for i, (fid, d) in enumerate(frames):
            at = t + 2e-4 if i == len(frames) - 1 else t
            m.on_frame(at, fid, d)
            if k >= 59_700:  # the last bins, [n, n + 1) x 100 ms from the first frame: the load the snapshot shows
                us = 1000 * k + (200 if i == len(frames) - 1 else 0)  # the frame's time by construction
                bits[us // 100_000] = bits.get(us // 100_000, 0) + F.frame_bits(fid, d)
        t += 1e-3
    # 5 s more of frames (25,000): a store that kept one pointer a frame would have grown by 200 kB
    assert held[1] - held[0] < 16 * 1024, held
    last_closed = max(bits) - 1
    assert last_closed - 1 in bits  # a whole bin before it was counted here
    s = m.snapshot()
    assert s["latest"]["load_percent"] == pytest.approx(100 * bits[last_closed] / (0.1 * 1e6), rel=1e-12)
    assert s["per_id"]["FA_SYNC"]["frames"] == 60_000 and s["per_id"]["FA_ENC_LINK"]["lost"] == 1
    assert s["latest"]["code1"] == 59_999 % 100 and s["latest"]["i1"] == pytest.approx(99 * 1500 / 2048)
    assert s["latest"]["theta1"] == pytest.approx(100 * 59_999 * 2 * math.pi / 16384)
    assert s["latest"]["lateness_ms"] == pytest.approx(0.0, abs=1e-6)


def test_the_counters_and_the_timeline_cap():
    """Every counter the page shows, against frames made to raise it a known number of times: bad CRC,
    foreign, XCP, late commands, zero-output ticks; the timeline keeps its first 2,000 events and counts
    the rest as dropped, the first fault kept."""
    from hil.view.model import MAX_EVENTS

    m = Model()
    m.on_frame(0.0, *C.encode(F.STATUS, {**STATUS, "mode": 1}, 0))  # run: the mode event
    t, pairs = 0.001, 1100
    for k in range(2 * pairs):  # the drivers at zero, then following again: two events a pair
        m.on_frame(t, *C.encode(F.SYNC, {**SYNC, "tick": k, "cmd_age": 255 if k % 2 == 0 else 1}, k))
        t += 0.001
    last = 2 * pairs - 1
    for j in range(7):  # commands answering a tick older than the one before the newest FA_SYNC
        m.on_frame(t, *C.encode(F.CMD, {"code1": 1, "code2": 1, "tick": last - 5}, j))
    fid, good = C.encode(F.SYNC, {**SYNC, "tick": last + 1, "cmd_age": 1}, 3)
    bad = bytearray(good)
    bad[0] ^= 0xFF
    for _ in range(4):
        m.on_frame(t, fid, bytes(bad))
    for _ in range(3):
        m.on_frame(t, 0x123, b"\x01\x02")
    for _ in range(5):
        m.on_frame(t, 0x7F0, b"\xff\x00")
    s = m.snapshot()
    assert (s["bad_crc"], s["foreign"], s["xcp"], s["late_commands"], s["zero_output_ticks"]) == (4, 3, 5, 7, pairs)
    assert s["n_events"] == MAX_EVENTS == 2000 and s["events_dropped"] == 1 + 2 * pairs - MAX_EVENTS
    assert s["first_fault"]["text"].startswith("the drivers output zero") and s["first_fault"]["t"] == 0.001


def test_an_update_costs_the_same_at_any_sample_rate():
    """The page gets a fixed number of buckets a signal: a snapshot of 2 s at 4 kHz is no larger than
    at 1 kHz (each signal's lists 300 long in both, the JSON within 10 %)."""
    sizes = []
    for rate_hz in (1000, 4000):
        m = Model(window_s=2.0, max_rate_hz=rate_hz, period_s=1.0 / rate_hz)
        for k in range(2 * rate_hz):
            for fid, d in F.tick_frames(C, k, [3 * k, 50 + k, 3 * k, 50]):
                m.on_frame(k / rate_hz, fid, d)
        snap = m.snapshot(n_buckets=300)
        assert all(len(v["min"]) == len(v["max"]) == 300 for v in snap["signals"].values())
        snap.pop("samples")
        sizes.append(len(json.dumps(snap)))
    assert sizes[1] <= 1.1 * sizes[0], sizes


STATUS = dict.fromkeys(("sat_output", "clamp_integrator", "sat_state", "overflow", "rx_error", "held", "implausible",
                        "joint", "overruns", "fw_tick", "rx_errors", "safe_entries"), 0)
SYNC = {"rates": 0, "drive": 0}


def test_the_timeline_of_a_run_event_by_event():
    """The events a run's frames make, each once and in order, against the definition of each: a mode
    change (a fault when it leaves run once the node ran), a flag rising (a fault except sat_output; held
    high: no new event; falling and rising again: a new one), the drivers at zero and following again
    (after the node ran), a heartbeat silent for more than HEARTBEAT_TIMEOUT_S (once, until it is heard
    again); the first fault marked; the snapshot's mode, heartbeats and counters at the end."""
    m = Model()
    alive = {}

    def feed(t, name, values):
        a = alive[name] = (alive.get(name, -1) + 1) & 0xF
        m.on_frame(t, *C.encode(name, values, a))

    feed(0.000, F.STATUS, {**STATUS, "mode": 0})
    feed(0.001, F.SYNC, {**SYNC, "tick": 1, "cmd_age": 255})  # zero output before the node ran: no event
    feed(0.002, F.HB_PLANT, {"state": 1})
    feed(0.010, F.STATUS, {**STATUS, "mode": 1})
    feed(0.012, F.SYNC, {**SYNC, "tick": 12, "cmd_age": 1})  # the first command followed, once the node runs
    feed(0.020, F.STATUS, {**STATUS, "mode": 1, "sat_output": 1})
    feed(0.030, F.STATUS, {**STATUS, "mode": 1, "sat_output": 1})  # held: no event
    feed(0.040, F.STATUS, {**STATUS, "mode": 1, "joint": 1})  # sat_output falls, joint rises: a fault
    feed(0.050, F.STATUS, {**STATUS, "mode": 1, "sat_output": 1})
    feed(0.060, F.SYNC, {**SYNC, "tick": 60, "cmd_age": 255})
    feed(0.070, F.SYNC, {**SYNC, "tick": 70, "cmd_age": 255})  # still zero: no event
    feed(0.080, F.SYNC, {**SYNC, "tick": 80, "cmd_age": 3})
    feed(0.300, F.HB_CTRL, {"state": 2})
    feed(0.352, F.SYNC, {**SYNC, "tick": 352, "cmd_age": 3})  # 0.350 s since the plant's: not yet
    feed(0.360, F.SYNC, {**SYNC, "tick": 360, "cmd_age": 3})  # 0.358 s: lost
    feed(0.370, F.SYNC, {**SYNC, "tick": 370, "cmd_age": 3})  # still lost: no event
    feed(0.380, F.HB_PLANT, {"state": 1})  # heard again
    feed(0.700, F.STATUS, {**STATUS, "mode": 2})  # safe; the controller's heartbeat 0.400 s old: lost
    s = m.snapshot()
    got = [(e["t"], e["kind"], e["text"], e["fault"]) for e in s["events"]]
    assert got == [(0.0, "mode", "init", False), (0.01, "mode", "run", False),
                   (0.012, "watchdog", "the drivers follow the commands again", False),
                   (0.02, "flag", "sat_output", False),
                   (0.04, "flag", "joint", True), (0.05, "flag", "sat_output", False),
                   (0.06, "watchdog", "the drivers output zero (the plant's command timeout)", True),
                   (0.08, "watchdog", "the drivers follow the commands again", False),
                   (0.36, "heartbeat", "FA_HB_PLANT lost (0.36 s since the last)", True),
                   (0.7, "mode", "safe", True),  # the frame first, then the silence it ends
                   (0.7, "heartbeat", "FA_HB_CTRL lost (0.40 s since the last)", True)], got
    assert s["first_fault"] == {"t": 0.04, "kind": "flag", "text": "joint", "fault": True, "first": True}
    assert [e.get("first", False) for e in s["events"]].count(True) == 1
    assert (s["mode"], s["mode_name"], s["zero_output_ticks"], s["n_events"], s["events_dropped"]) == \
        (2, "safe", 3, 11, 0)
    assert s["heartbeats"] == {F.HB_PLANT: {"age_s": 0.32, "state": 1}, F.HB_CTRL: {"age_s": 0.4, "state": 2}}
    assert s["latest"]["mode"] == 2 and s["latest"]["cmd_age"] == 3
    assert s["per_id"][F.STATUS]["frames"] == 7 and s["frames"] == 18
    assert m.snapshot(since_event=8)["events"] == s["events"][8:] and len(s["events"][8:]) == 3
    fine = Model()  # an event's time to the microsecond
    fine.on_frame(5.0, *C.encode(F.STATUS, {**STATUS, "mode": 1}, 0))
    fine.on_frame(5.1234567, *C.encode(F.STATUS, {**STATUS, "mode": 2}, 1))
    fine.on_frame(5.2, *C.encode(F.STATUS, {**STATUS, "mode": 7}, 2))  # a mode the DBC's 4 bits hold, unnamed
    assert [(e["t"], e["text"]) for e in fine.snapshot()["events"]] == [(0.0, "run"), (0.123457, "safe"), (0.2, "7")]
    assert fine.snapshot()["mode_name"] == "-" and fine.snapshot()["mode"] == 7
    unknown = Model()
    unknown.on_frame(0.0, *C.encode(F.SYNC, {**SYNC, "tick": 0, "cmd_age": F.CMD_AGE_UNKNOWN}, 0))
    assert unknown.snapshot()["latest"]["cmd_age"] is None and unknown.snapshot()["mode_name"] == "-"


def test_a_ring_keeps_its_last_samples_in_order():
    """A live ring of capacity 5 after 12 samples: the last 5, oldest first; before it wraps, what it has; a
    recording's ring (capacity 0) grows and keeps every sample."""
    from hil.view.model import Ring

    r = Ring(5)
    for k in range(3):
        r.add(float(k), 10.0 * k)
    assert [a.tolist() for a in r.ordered()] == [[0.0, 1.0, 2.0], [0.0, 10.0, 20.0]]
    for k in range(3, 12):
        r.add(float(k), 10.0 * k)
    t, v = r.ordered()
    assert t.tolist() == [7.0, 8.0, 9.0, 10.0, 11.0] and v.tolist() == [70.0, 80.0, 90.0, 100.0, 110.0]
    assert r.n == 12 and len(r.t) == 5
    for k in range(5, 11):  # exactly full, and one past
        r = Ring(5)
        for i in range(k):
            r.add(float(i), float(i))
        assert r.ordered()[0].tolist() == [float(i) for i in range(k - 5, k)], k
    rec = Ring(0)
    for k in range(10_000):
        rec.add(k * 1e-3, float(k))
    t, v = rec.ordered()
    assert len(t) == 10_000 and v[0] == 0.0 and v[-1] == 9999.0 and np.all(np.diff(t) > 0)
    assert len(Ring(0).ordered()[0]) == 0


def test_the_load_per_frame_and_the_frames_of_python_can_messages():
    """The load over each closed 100 ms bin, per frame name, from the frames' exact bits (XCP as one,
    extended and unknown IDs as "other"), frames given as python-can messages (an FD one counted as foreign
    on the classic contract and left out of the load); the load's sample at the bin's end."""
    import can

    m = Model(bitrate=500_000)
    sent = []
    for i in range(10):
        t = 0.01 * i
        for fid, data, ext in ((C.frame_id(F.SYNC), C.encode(F.SYNC, {**SYNC, "tick": i, "cmd_age": 1}, i)[1], False),
                               (0x7F0, b"\xff\x00", False), (0x7F1, b"\xff", False), (0x123, b"\x01", False),
                               (0x18FF0000, b"\x02", True)):
            m.on_message_received(can.Message(timestamp=100.0 + t, arbitration_id=fid, data=data, is_extended_id=ext))
            sent.append((fid, data, ext))
    m.on_message_received(can.Message(timestamp=100.05, arbitration_id=0x124, data=bytes(12), is_fd=True))
    m.on_message_received(can.Message(timestamp=100.15, arbitration_id=0x123, data=b""))  # closes the first bin
    bits = lambda fid, d, ext: F.frame_bits(fid, d, extended=ext)  # noqa: E731
    per = {}
    for fid, data, ext in sent:
        key = F.SYNC if fid == C.frame_id(F.SYNC) else "XCP" if fid in (0x7F0, 0x7F1) else "other"
        per[key] = per.get(key, 0) + bits(fid, data, ext)
    s = m.snapshot()
    assert s["load_per_id"] == {k: round(100.0 * b / (0.1 * 500_000), 3) for k, b in per.items()}
    assert s["latest"]["load_percent"] == pytest.approx(100.0 * sum(per.values()) / (0.1 * 500_000), rel=1e-12)
    t, v = m.rings["load_percent"].ordered()
    assert t.tolist() == [pytest.approx(0.1)] and s["foreign"] == 10 + 10 + 1 + 1 and s["xcp"] == 20


def test_a_frame_on_a_load_bins_edge_opens_the_bin_it_starts():
    """The load's bins are [n, n + 1) x 100 ms from the first frame: a frame exactly on an edge is the first
    of its bin, at a capture's timestamps (seconds since 1970 to the microsecond, where a float's rounding
    puts (t0 + 0.3) - t0 a little above or below 0.3). Frames of one SYNC every 50 ms, so each bin holds
    exactly two, the one on its edge and the one in its middle; 20 bins closed, every one with two."""
    t0 = 1798166871.190272
    m = Model()
    sync = lambda i: C.encode(F.SYNC, {**SYNC, "tick": i, "cmd_age": 1}, i)[1]  # noqa: E731
    for i in range(41):  # 0, 50, ..., 2000 ms: the last opens bin 20 and closes bin 19
        m.on_frame(t0 + 0.05 * i, C.frame_id(F.SYNC), sync(i))
    t, v = m.rings["load_percent"].ordered()
    bits = [F.frame_bits(C.frame_id(F.SYNC), sync(i)) for i in range(40)]  # each its own stuff bits
    two = [round(100.0 * (bits[2 * n] + bits[2 * n + 1]) / (0.1 * 1e6), 3) for n in range(20)]
    assert v.tolist() == pytest.approx(two, abs=1e-12), v
    assert np.allclose(t, 0.1 * np.arange(1, 21))  # each sample at its bin's end


def test_fd_messages_count_in_the_load_with_their_bit_rate_switch():
    """On an FD bus (data rate known), a python-can FD message counts in the load with its exact length at
    the rates its bit rate switch says: with the switch its data phase at 5 Mbit/s, without it at 1 Mbit/s."""
    import can

    fd = F.Contract(F.FD_DBC_PATH)
    fid, data = fd.encode(F.CMD, {"code1": 1, "code2": 2, "tick": 3}, 0)
    for brs in (True, False):
        m = Model(data_bitrate=5_000_000)
        m.on_message_received(can.Message(timestamp=1.0, arbitration_id=fid, data=data, is_fd=True,
                                          bitrate_switch=brs, is_extended_id=False))
        m.on_message_received(can.Message(timestamp=1.2, arbitration_id=0x123, data=b"", is_extended_id=False))
        want = F.load_bits(fid, data, 1_000_000, 5_000_000, True, brs)
        assert m.snapshot()["load_per_id"] == {F.CMD: round(100.0 * want / (0.1 * 1_000_000), 3)}, brs
        assert m.snapshot()["per_id"][F.CMD]["frames"] == 1
    assert F.load_bits(fid, data, 1_000_000, 5_000_000, True, True) < F.load_bits(fid, data, 1_000_000, 5_000_000,
                                                                                  True, False)


def test_a_snapshot_at_a_time_is_the_window_ending_there():
    """snapshot(t_end): the window [t_end - window_s, t_end] in n buckets of window_s / n, the values at
    t_end (not the newest), the heartbeats' ages at t_end to the millisecond; the frame times from the
    first frame (t_first 0), the first FA_SYNC's time; without t_end, the window ends at the newest frame."""
    m = Model(window_s=1.0)
    m.on_frame(50.0, *C.encode(F.HB_PLANT, {"state": 1}, 0))
    for k in range(300):  # 3 s of FA_SYNC and FA_CMD, 10 ms apart, from 0.5 s on
        t = 50.5 + 0.01 * k
        m.on_frame(t, *C.encode(F.SYNC, {**SYNC, "tick": k, "cmd_age": 1}, k))
        m.on_frame(t + 0.001, *C.encode(F.CMD, {"code1": k, "code2": -k, "tick": k}, k))
    s = m.snapshot(t_end=2.0, n_buckets=100)
    assert (s["t0"], s["t1"], s["t_first"], s["t_first_tick"], s["bucket_s"]) == (1.0, 2.0, 0.0, 0.5, 0.01)
    assert s["t_last"] == pytest.approx(0.5 + 0.01 * 299 + 0.001)
    assert s["latest"]["code1"] == 149  # the last command at or before 2.0 s: tick 149 at 1.991 s
    assert s["heartbeats"][F.HB_PLANT] == {"age_s": 2.0, "state": 1} and s["heartbeats"][F.HB_CTRL] is None
    code1 = s["signals"]["code1"]
    assert len(code1["min"]) == 100 and code1["max"][-1] == 149 and code1["min"][0] == 50  # tick 50 at 1.001 s
    newest = m.snapshot(n_buckets=100)
    assert newest["t1"] == s["t_last"] and newest["latest"]["code1"] == 299
    assert newest["t0"] == pytest.approx(newest["t1"] - 1.0)
    odd = m.snapshot(t_end=1.2345678)
    assert odd["heartbeats"][F.HB_PLANT]["age_s"] == 1.235


@pytest.mark.parametrize("period_s", [0.001, 0.002])
def test_angles_ticks_and_lateness_across_their_wraps(period_s):
    """The plant's frames across the 16-bit tick's wrap and the 24-bit counts' (up through +2^23, down
    through -2^23), with encoders of four resolutions and set points of their own: each angle is its
    unwrapped count over its own counts per revolution; FA_SYNC's lateness is its arrival after its tick's
    slot, the earliest slot seen so far setting the slots (in ms, the jitter given, the tick period the
    model's: 1 ms by default); a command one tick behind the newest FA_SYNC is on time, two behind is late,
    across the wrap too; frames the view draws nothing from (rates, drivers' read-back) only counted."""
    from bus.board import IoSpec

    cpr = (16384, 8192, 4096, 2048)
    kw = {} if period_s == 0.001 else {"period_s": period_s}
    m = Model(io=IoSpec(counts_per_rev=cpr), set_points_rad=(0.1, -0.2), **kw)
    m.on_frame(9.0, *C.encode(F.CMD, {"code1": 0, "code2": 0, "tick": 7}, 0))  # before any FA_SYNC: not late
    jitter_s = [3e-4, 1e-4, 5e-4, 0.0, 2e-4, 4e-4, 1e-4, 6e-4, 0.0, 3e-4, 2e-4, 5e-4, 1e-4, 0.0, 4e-4, 2e-4]
    first = 65_528
    late = 0
    want = {name: [] for name in ("theta1", "theta2", "theta3", "theta4", "lateness_ms")}
    for i, jit in enumerate(jitter_s):
        tick = first + i  # 65,528 .. 65,543: the wire's tick wraps to 0 at i = 8
        counts = [(1 << 23) - 8 + 3 * i, -(1 << 23) + 5 - 2 * i, 1000 * i, -7 * i]
        t = 10.0 + i * period_s + jit
        for fid, d in F.tick_frames(C, tick, counts, rates=(1, 2, 3, 4), drive=(5, 6), cmd_age=1):
            m.on_frame(t, fid, d)
        for k, c in enumerate(counts):
            want[f"theta{k + 1}"].append(c * 2 * math.pi / cpr[k])
        want["lateness_ms"].append((jit - min(jitter_s[:i + 1])) * 1e3)
        for behind in (0, 1, 2, 3):
            m.on_frame(t + 1e-4, *C.encode(F.CMD, {"code1": 1, "code2": 1, "tick": (tick - behind) & 0xFFFF}, i))
            late += behind > 1
    for name, values in want.items():
        t, v = m.rings[name].ordered()
        assert v.tolist() == pytest.approx(values, abs=1e-9), name
    s = m.snapshot()
    assert late == 2 * len(jitter_s) and s["late_commands"] == late
    assert s["t_first_tick"] == pytest.approx(1.0 + jitter_s[0], abs=1e-12)  # the first frame was at 9.0 s
    assert (s["latest"]["theta1_ref"], s["latest"]["theta2_ref"]) == (0.1, -0.2)
    assert [s["per_id"][n]["frames"] for n in (F.RATE_LINK, F.RATE_MOTOR, F.DRIVE)] == [len(jitter_s)] * 3
    assert max(want["lateness_ms"]) == pytest.approx(0.6)  # non-vacuous: the jitter reached the figure


def test_a_live_model_holds_one_window_at_the_top_rate_and_a_recording_all():
    """The defaults: a 10 s window whose rings hold 10 s at 2 kHz (the sample at the window's start kept,
    none before it needed); a recorded model keeps every sample; a fresh model has no mode; the live
    rings' arrays hold the same bytes after 10 s as after 1 s."""
    m = Model()
    fid = C.frame_id(F.SYNC)
    rate_hz = 2000
    sizes = []
    for k in range(int(10.5 * rate_hz) + 1):
        if k == rate_hz:
            sizes.append(sum(r.t.nbytes + r.v.nbytes for r in m.rings.values()))
        m.on_frame(k / rate_hz, fid, C.encode(F.SYNC, {**SYNC, "tick": k & 0xFFFF, "cmd_age": k % 200}, k)[1])
    sizes.append(sum(r.t.nbytes + r.v.nbytes for r in m.rings.values()))
    s = m.snapshot(n_buckets=1000)
    assert (s["t0"], s["t1"], s["mode"], s["mode_name"]) == (0.5, 10.5, None, "-")
    age = s["signals"]["cmd_age"]
    assert (age["min"][0], age["max"][0]) == (0, 19)  # ticks 1,000-1,019 from 0.5 s: the first at the window's start
    assert sizes[0] == sizes[1] and all(r.capacity == 10 * rate_hz + 1 for r in m.rings.values())
    assert Model().snapshot()["mode"] is None
    rec = Model(recorded=True, window_s=1.0, max_rate_hz=10.0)
    for k in range(5000):  # past the recording's first allocation (4,096): it grows
        rec.on_frame(k * 0.01, fid, C.encode(F.SYNC, {**SYNC, "tick": k, "cmd_age": k % 200}, k)[1])
    t, v = rec.rings["cmd_age"].ordered()
    assert len(t) == 5000 and t.dtype == v.dtype == np.float64 and v[-1] == 4999 % 200


def test_extended_and_fd_frames_on_a_classic_bus_and_the_figures_decimals():
    """An extended frame with a contract frame's ID is foreign (not decoded, "other" in the load); a data
    bit rate given with the classic contract is ignored (an FD frame foreign, not in the load); the load per
    frame name to 0.001 % at a bit rate whose figure has more decimals; the page's figures to 6 decimals."""
    import can

    m = Model(contract=F.Contract(), data_bitrate=5_000_000, bitrate=300_000)
    assert m.data_bitrate is None
    sync_id = C.frame_id(F.SYNC)
    fid, data = C.encode(F.SYNC, {**SYNC, "tick": 1, "cmd_age": 1}, 0)
    m.on_message_received(can.Message(timestamp=0.0, arbitration_id=sync_id, data=data, is_extended_id=True))
    m.on_message_received(can.Message(timestamp=0.01, arbitration_id=0x124, data=bytes(12), is_fd=True,
                                      bitrate_switch=True))
    link = F.tick_frames(C, 0, [1, 3, 0, 0])[0]
    m.on_frame(0.02, *link)
    m.on_frame(0.15, 0x123, b"")  # closes the first bin
    s = m.snapshot()
    assert s["foreign"] == 3 and F.SYNC not in s["per_id"] and len(m.rings["lateness_ms"].ordered()[0]) == 0
    other = F.frame_bits(sync_id, data, extended=True)
    assert s["load_per_id"] == {"other": round(100.0 * other / 30_000, 3),
                                F.ENC_LINK: round(100.0 * F.frame_bits(*link) / 30_000, 3)}
    assert s["load_per_id"]["other"] != 100.0 * other / 30_000  # the rounding was needed
    theta1 = 2 * math.pi / 16384  # count 1: 0.000383495...
    drawn = lambda name, key: [x for x in s["signals"][name][key] if x is not None]  # noqa: E731
    assert drawn("theta1", "max") == [round(theta1, 6)] and s["latest"]["theta1"] == theta1
    assert drawn("theta2", "min") == [round(3 * theta1, 6)]
