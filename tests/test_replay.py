"""`hil replay`: captures written by python-can's own writers are read back
and measured; the streamed measurement equals one taken over the whole list;
frames the contract does not know are counted apart; a file no reader can
parse is refused with its name and exit code 2, never a traceback."""

import gzip
import json
import subprocess
import sys

import can
import numpy as np
import pytest

from bus import capture as C
from bus import frames as F

CONTRACT = F.Contract()
TICKS = 300


def _messages(foreign=True):
    """A lock-step-like capture: 20 frames of another node before the first
    tick, then per 1 ms tick the plant's frames and 200 us later the command;
    some foreign frames (an 11-bit ID not in the DBC, a 29-bit one, a CAN FD
    one, an error frame) among them."""
    out, t = [], 1_700_000_000.0
    for i in range(20):
        out.append(can.Message(timestamp=t, arbitration_id=0x700, data=bytes([i] * 3), is_extended_id=False))
        t += 0.00005
    for k in range(TICKS):
        t0 = t
        for fid, data in F.tick_frames(CONTRACT, k, [k, -k, 3 * k, 40000 + k], [k, 0, -k, 7]):
            out.append(can.Message(timestamp=t, arbitration_id=fid, data=data, is_extended_id=False))
            t += 0.000137
        fid, data = CONTRACT.encode(F.CMD, dict(code1=-k, code2=k, tick=k), k)
        out.append(can.Message(timestamp=t + 0.0002, arbitration_id=fid, data=data, is_extended_id=False))
        if foreign and k % 50 == 7:
            out.append(can.Message(timestamp=t + 0.0003, arbitration_id=0x18FF1234, data=b"\x01\x02\x03\x04\x05\x06\x07\x08",
                                   is_extended_id=True))
            out.append(can.Message(timestamp=t + 0.0003, arbitration_id=0x7AB, data=b"\x00\x01", is_extended_id=False))
            out.append(can.Message(timestamp=t + 0.0003, arbitration_id=0x7AC, data=bytes(16), is_fd=True,
                                   is_extended_id=False))
            out.append(can.Message(timestamp=t + 0.0003, is_error_frame=True))
        t = t0 + 0.001
    for i in range(5):  # after the last tick and beyond half a tick
        out.append(can.Message(timestamp=t + 0.0004 * i, arbitration_id=0x700, data=b"\x09", is_extended_id=False))
    return out


def _write(path, messages):
    with can.Logger(str(path)) as w:
        for m in messages:
            w.on_message_received(m)
    return path


def _hil(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hil", "replay", *map(str, args)], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def test_the_streamed_measurement_equals_one_over_the_whole_capture():
    """Bits inside the ticking span (first FA_SYNC minus half a tick to the
    last plus half a tick), latency and counts, computed here over the
    whole list with numpy, against :class:`bus.capture.Analysis` fed one
    frame at a time."""
    msgs = _messages()
    a = C.analyse(iter(msgs), CONTRACT, 500_000)
    data = [m for m in msgs if not m.is_error_frame and not m.is_fd]
    t = np.array([m.timestamp for m in data])
    bits = np.array([F.frame_bits(m.arbitration_id, bytes(m.data), extended=m.is_extended_id) for m in data])
    sync_t = np.array([m.timestamp for m in data if m.arbitration_id == CONTRACT.specs[F.SYNC].frame_id])
    tick = (sync_t[-1] - sync_t[0]) / (len(sync_t) - 1)
    lo, hi = sync_t[0] - tick / 2, sync_t[-1] + tick / 2
    in_span = bits[(t >= lo) & (t <= hi)].sum()
    assert a["bits"] == bits.sum()
    assert a["span_s"] == pytest.approx(hi - lo, rel=1e-12)
    assert a["bus_load_percent"] == pytest.approx(100 * in_span / (hi - lo) / 500_000, rel=1e-12)
    assert a["latency_us"]["p50"] == pytest.approx(137.0 + 200.0, abs=1.0)  # one frame gap after FA_SYNC, then 200 us
    assert a["commands_matched"] == TICKS
    for name in (F.SYNC, F.CMD, F.ENC_LINK, F.ENC_MOTOR):
        assert a["frames"][name] == {"frames": TICKS, "bad_crc": 0, "lost": 0, "stale": 0}
    assert a["foreign"] == {"0x18FF1234 (extended)": 6, "0x700": 25, "0x7AB": 6, "0x7AC (FD)": 6}
    assert a["error_frames"] == 6 and a["fd_frames_not_in_load"] == 6


@pytest.mark.parametrize("suffix", ["log", "asc", "blf", "log.gz", "mf4"])
def test_replay_counts_foreign_frames_apart(tmp_path, suffix):
    """Each of python-can's writers (the MF4 as a capture makes it, from its
    BLF: bus.capture.write_mf4); the counts per ID against the frames
    python-can reads back by itself; foreign frames neither abort the replay
    nor count as bad CRC."""
    if suffix == "mf4":
        from bus import capture as C

        n = C.write_mf4(_write(tmp_path / "c.blf", _messages()), tmp_path / "c.mf4")
        path = tmp_path / "c.mf4"
        assert n == len(list(can.LogReader(str(tmp_path / "c.blf"))))
    else:
        path = _write(tmp_path / f"c.{suffix}", _messages())
    r = _hil(path, "--json", "--plot", tmp_path / "c.png")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    back = list(can.LogReader(str(path)))
    ids = [m.arbitration_id for m in back if not m.is_error_frame]
    for name, e in j["frames"].items():
        assert e == {"frames": ids.count(CONTRACT.specs[name].frame_id), "bad_crc": 0, "lost": 0, "stale": 0}, name
    assert j["foreign_total"] == sum(1 for m in back if not m.is_error_frame) - sum(
        e["frames"] for e in j["frames"].values())
    assert set(j["foreign"]) == {"0x18FF1234 (extended)", "0x700", "0x7AB", "0x7AC (FD)"}
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bad_crc_is_counted_as_one(tmp_path):
    msgs = _messages(foreign=False)
    bad = next(i for i, m in enumerate(msgs) if m.arbitration_id == CONTRACT.specs[F.CMD].frame_id)
    data = bytearray(msgs[bad].data)
    data[3] ^= 0x10
    msgs[bad] = can.Message(timestamp=msgs[bad].timestamp, arbitration_id=msgs[bad].arbitration_id, data=bytes(data),
                            is_extended_id=False)
    r = _hil(_write(tmp_path / "c.log", msgs), "--json", "--no-plot")
    j = json.loads(r.stdout)
    assert j["frames"][F.CMD] == {"frames": TICKS, "bad_crc": 1, "lost": 0, "stale": 0}
    assert j["commands_matched"] == TICKS - 1


def _broken(tmp_path):
    good_blf = _write(tmp_path / "good.blf", _messages(foreign=False)).read_bytes()
    good_gz = _write(tmp_path / "good.log.gz", _messages(foreign=False)).read_bytes()
    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, 6000, dtype=np.uint8).tobytes()
    flipped = bytearray(good_blf)
    flipped[::97] = bytes(b ^ 0x5A for b in flipped[::97])
    return {
        "empty.blf": b"", "random.blf": noise, "truncated.blf": good_blf[:len(good_blf) // 2],
        "flipped.blf": bytes(flipped), "truncated.log.gz": good_gz[:len(good_gz) // 2],
        "random.log.gz": noise, "random.db": noise, "random.mf4": noise, "random.log": noise, "random.asc": noise,
        "gzip-of-random.log.gz": gzip.compress(noise),
    }


def test_a_capture_no_reader_can_parse_is_refused_with_its_name(tmp_path):
    for name, data in _broken(tmp_path).items():
        (tmp_path / name).write_bytes(data)
        r = _hil(name, "--no-plot", cwd=tmp_path)
        assert r.returncode == 2, (name, r.stdout, r.stderr)
        assert r.stderr.startswith(f"hil replay: error: {name}: "), (name, r.stderr)
        assert "Traceback" not in r.stderr and len(r.stderr.splitlines()) == 1, (name, r.stderr)


def test_thinned_series_stay_bounded_and_evenly_spaced(monkeypatch):
    from hil.commands import replay

    monkeypatch.setattr(replay, "PLOT_POINTS_MAX", 100)
    s = replay.Thinned(2, "q")
    for i in range(10_000):
        s.add(float(i), i, -i)
    t, v = s.arrays()
    assert 100 <= len(t) < 200
    steps = np.diff(t)
    assert steps.min() == steps.max() == s.stride  # every stride-th point, from the first
    assert t[0] == 0 and (v[:, 0] == t).all() and (v[:, 1] == -t).all()


def test_a_plot_that_cannot_be_written_is_refused_before_reading(tmp_path):
    path = _write(tmp_path / "c.log", _messages(foreign=False))
    r = _hil(path, "--plot", path / "x.png")
    assert r.returncode == 2 and "--plot" in r.stderr and "is a file, not a folder" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_capture_decode_prints_what_cantools_decodes(tmp_path):
    """`hil capture --decode` on a udp_multicast bus of its own port: the
    frames this test sends (the plant's tick frames and a command, a frame
    with a bad CRC, a foreign ID) come out one line each, their signal
    values those cantools decodes from the same bytes with the DBC, the bad
    CRC and the foreign ID named."""
    import time

    import cantools

    from bus import transports as T
    from conftest import free_port

    port = free_port(udp=True)
    p = subprocess.Popen([sys.executable, "-m", "hil", "capture", "--decode", "--duration", "3", "--port", str(port),
                          "--ready"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "READY", p.stderr.read()
    sent = list(F.tick_frames(CONTRACT, 77, [1000, -2000, 3000, 4000], None, None, 3))
    sent.append(CONTRACT.encode(F.CMD, dict(code1=-123, code2=456, tick=77), 5))
    bad = bytearray(sent[0][1])
    bad[2] ^= 1
    sent.append((sent[0][0], bytes(bad)))
    sent.append((0x555, b"\x01\x02"))
    bus = T.open_bus(T.BusSpec(port=port))
    try:
        time.sleep(0.2)
        for fid, data in sent:
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    finally:
        bus.shutdown()
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    lines = out.strip().splitlines()  # READY was read above
    assert len(lines) == len(sent), out
    db = cantools.database.load_file(str(F.DBC_PATH))
    for (fid, data), line in zip(sent[:-2], lines):
        msg = db.get_message_by_frame_id(fid)
        want = db.decode_message(fid, data, decode_choices=False, scaling=False)
        head, _, decoded = line.partition("  ")
        assert head.split()[1] == f"{fid:03X}" and bytes.fromhex("".join(head.split("] ")[1].split())) == data
        name, *pairs = decoded.split()
        assert name == msg.name
        assert dict(kv.split("=") for kv in pairs) == {k: str(v) for k, v in want.items() if k != "crc"}
    assert "CRC" in lines[-2] and "! frame FA_ENC_LINK" in lines[-2]
    assert "! frame 0x555: not in" in lines[-1]


def test_the_capture_and_the_view_count_frames_alike():
    """One per-ID accounting (bus.capture.FrameCounts) for the capture's
    analysis and the live view: a repeated alive counter is a stale frame
    (the receiver refuses it: bus.frames.AliveCheck), not 15 lost ones, and a
    gap of one counter value is one lost frame. Both are python-can
    listeners, fed here by python-can's own Notifier."""
    from hil.view.model import Model

    alive = [0, 1, 1, 2, 4, 5]  # a duplicate of 1, then 3 missing
    msgs = []
    for i, a in enumerate(alive):
        fid, data = CONTRACT.encode(F.SYNC, {"rates": 0, "drive": 0, "tick": i, "cmd_age": 1}, a)
        msgs.append(can.Message(timestamp=1.0 + i * 1e-3, arbitration_id=fid, data=data, is_extended_id=False))
    msgs.append(can.Message(timestamp=1.01, arbitration_id=0x123, data=b"\x00", is_extended_id=True))
    analysis, view = C.Analysis(CONTRACT, 1_000_000), Model(CONTRACT)
    bus = can.Bus(interface="virtual", channel="counts-alike", receive_own_messages=False)
    sender = can.Bus(interface="virtual", channel="counts-alike")
    notifier = can.Notifier(bus, [analysis, view])
    try:
        for m in msgs:
            sender.send(m)
        import time

        deadline = time.time() + 10
        while view.frames < len(msgs) and time.time() < deadline:
            time.sleep(0.01)
    finally:
        notifier.stop()
        bus.shutdown()
        sender.shutdown()
    want = {"frames": 6, "bad_crc": 0, "lost": 1, "stale": 1}
    assert analysis.result()["frames"][F.SYNC] == want
    snap = view.snapshot()
    assert snap["per_id"][F.SYNC] == want and snap["lost"] == 1 and snap["foreign"] == 1
    assert analysis.result()["foreign"] == {"0x00000123 (extended)": 1}


def _sync(k):
    return {"tick": k, "rates": 1, "drive": 0, "cmd_age": 0}


def _msg(t, fid, data, **kw):
    return can.Message(timestamp=t, arbitration_id=fid, data=bytes(data), is_extended_id=kw.pop("ext", False), **kw)


def test_the_analysis_whole_against_a_count_by_hand():
    """Every figure of one analysis, each from its definition over a capture built frame by frame: five
    ticks 1 ms apart (FA_SYNC, the plant's words, the command 300 us later; tick 2's command missing, tick 3's
    500 us late), frames before the first and after the last FA_SYNC inside and outside half a tick, a CRC
    broken, an alive counter that skips one and one that repeats, XCP both ways, an unknown 11-bit ID, a
    29-bit and a CAN FD frame, an error and a remote frame. The load counts the bits of the frames inside
    [first FA_SYNC - half a tick, last + half a tick] over that span."""
    t0, tick = 1000.0, 0.001
    msgs, alive = [], {}

    def contract_frame(t, name, values, alive_step=1):
        a = alive[name] = (alive.get(name, -1) + alive_step) & 0xF
        fid, data = CONTRACT.encode(name, values, a)
        msgs.append(_msg(t, fid, data))

    msgs.append(_msg(t0 - 0.0100, 0x123, b"\x01"))  # outside the span: not in the load
    msgs.append(_msg(t0 - 0.0004, 0x123, b"\x02\x03"))  # inside half a tick before the first FA_SYNC
    for k in range(5):
        t = t0 + k * tick
        contract_frame(t, F.SYNC, _sync(k))
        contract_frame(t + 0.00002, F.ENC_MOTOR, {"count3": 10 * k, "count4": -k},
                       alive_step=2 if k == 3 else 0 if k == 4 else 1)  # tick 3 skips one, tick 4 repeats
        if k != 2:
            contract_frame(t + (0.0005 if k == 3 else 0.0003), F.CMD, {"code1": k, "code2": -k, "tick": k})
    for k, t in ((9, t0 + 0.0041), (10, t0 + 0.00412)):
        fid, data = CONTRACT.encode(F.SYNC, _sync(k), k)
        msgs.append(_msg(t, fid, bytes([data[0] ^ 0xFF]) + data[1:]))  # the CRC broken, twice
    fid, data = CONTRACT.encode(F.ENC_MOTOR, {"count3": 1, "count4": 2}, alive[F.ENC_MOTOR])
    msgs.append(_msg(t0 + 0.00415, fid, data))  # the alive counter repeated a second time
    edge_lo = t0 - ((t0 + 4 * tick) - t0) / 4 / 2  # exactly where the span begins and ends, as it is computed
    edge_hi = (t0 + 4 * tick) + ((t0 + 4 * tick) - t0) / 4 / 2
    msgs += [_msg(t0 + 0.0042, 0x7F0, b"\xff\x00"), _msg(t0 + 0.00421, 0x7F0, b"\xfd"),
             _msg(t0 + 0.00425, 0x7F1, b"\xff" * 8), _msg(t0 + 0.00426, 0x7F1, b"\xff"),
             _msg(t0 + 0.0043, 0x18FF0000, b"\x00" * 4, ext=True), _msg(t0 + 0.00431, 0x7F0, b"\xff", ext=True),
             _msg(t0 + 0.0044, 0x124, bytes(12), is_fd=True), _msg(t0 + 0.00441, 0x7F1, bytes(12), is_fd=True),
             _msg(t0 + 0.00442, 0, b"", is_error_frame=True), _msg(t0 + 0.00444, 0x125, b"", is_remote_frame=True),
             _msg(t0 + 0.00445, 0x125, b"", is_remote_frame=True),
             _msg(edge_lo, 0x126, b"\x06"), _msg(edge_hi, 0x126, b"\x07"),  # on the span's edges: inside
             _msg(t0 + 0.0046, 0x123, b"\x04"),  # after the last FA_SYNC, inside half a tick
             _msg(t0 + 0.0200, 0x123, b"\x05")]  # outside
    msgs.sort(key=lambda m: m.timestamp)
    r = C.analyse(msgs, CONTRACT, 500_000)

    counted = [m for m in msgs if not (m.is_error_frame or m.is_remote_frame or m.is_fd)]
    bits = {id(m): F.frame_bits(m.arbitration_id, bytes(m.data), extended=m.is_extended_id) for m in counted}
    lo, hi = t0 - tick / 2, t0 + 4 * tick + tick / 2
    in_span = sum(bits[id(m)] for m in counted if lo <= m.timestamp <= hi)
    assert r["bits"] == sum(bits.values()) and r["span_s"] == pytest.approx(5 * tick, abs=1e-9)
    assert r["bus_load_percent"] == pytest.approx(100.0 * in_span / (5 * tick) / 500_000, rel=1e-9)
    assert any(m.timestamp == edge_lo for m in msgs) and any(m.timestamp == edge_hi for m in msgs)
    assert r["frames"] == {F.SYNC: {"frames": 7, "bad_crc": 2, "lost": 0, "stale": 0},
                           F.ENC_MOTOR: {"frames": 6, "bad_crc": 0, "lost": 1, "stale": 2},
                           F.CMD: {"frames": 4, "bad_crc": 0, "lost": 0, "stale": 0}}
    assert r["foreign"] == {"0x123": 4, "0x124 (FD)": 1, "0x126": 2, "0x18FF0000 (extended)": 1,
                            "0x7F1 (FD)": 1, "0x000007F0 (extended)": 1} and r["foreign_total"] == 10
    assert r["xcp"] == {"XCP_CMD": 2, "XCP_RES": 2}
    assert r["frames_total"] == 7 + 6 + 4 + 10 + 4
    assert (r["error_frames"], r["remote_frames"], r["fd_frames_not_in_load"]) == (1, 2, 2)
    lat = np.array([300.0, 300.0, 500.0, 300.0])
    p = np.percentile(lat, [50, 99, 99.9])
    assert r["commands_matched"] == 4 and r["latency_us"]["n"] == 4
    for key, want in zip(("p50", "p99", "p99.9", "max"), (*p, 500.0)):
        assert r["latency_us"][key] == pytest.approx(want, abs=1e-6), key


def test_the_analysis_of_a_can_fd_bus():
    """On the FD contract with its data rate, each CAN FD frame counts in the load with its exact length at
    both rates (a fraction of nominal bit times; with bit rate switching or without, as the frame says), FA_TICK
    stands for FA_SYNC; two ticks make the span; without the data rate the FD frames are left out of the
    load and said to be."""
    fd = F.Contract(F.FD_DBC_PATH)
    msgs = []
    for k in range(2):
        fid, data = fd.encode(F.TICK, {**_sync(k), **{f"count{j}": j + k for j in range(1, 5)},
                                       **{f"rate{j}": 0 for j in range(1, 5)}, "sense1": 0, "sense2": 0}, k)
        msgs.append(_msg(10.0 + 0.0005 * k, fid, data, is_fd=True, bitrate_switch=True))
        fid, data = fd.encode(F.CMD, {"code1": k, "code2": 0, "tick": k}, k)
        msgs.append(_msg(10.0002 + 0.0005 * k, fid, data, is_fd=True, bitrate_switch=k == 0))
    r = C.analyse(msgs, fd, 1_000_000, 5_000_000)
    bits = [F.load_bits(m.arbitration_id, bytes(m.data), 1_000_000, 5_000_000, True, m.bitrate_switch) for m in msgs]
    assert any(b != int(b) for b in bits) and bits[1] != F.load_bits(msgs[1].arbitration_id, bytes(msgs[1].data),
                                                                       1_000_000, 5_000_000, True, False)
    assert r["bits"] == round(sum(bits), 3) and r["span_s"] == pytest.approx(0.001)
    assert r["bus_load_percent"] == pytest.approx(100.0 * sum(bits) / 0.001 / 1_000_000, rel=1e-9)
    assert r["frames"][F.TICK]["frames"] == 2 and r["commands_matched"] == 2 and r["fd_frames_not_in_load"] == 0
    assert r["latency_us"]["p50"] == pytest.approx(200.0, abs=1e-3)
    unknown = C.analyse(msgs, fd, 1_000_000)
    assert unknown["fd_frames_not_in_load"] == 4 and unknown["bits"] == 0 and unknown["foreign_total"] == 4


def test_the_analysis_of_a_capture_without_ticks():
    """No FA_SYNC: the load over the whole capture, first frame to last; one frame or none: no span and no
    load; no command matched: no latency figures, n 0."""
    msgs = [_msg(5.0, 0x123, b"\x01\x02"), _msg(5.004, 0x124, bytes(8)), _msg(5.010, 0x123, b"")]
    r = C.analyse(msgs, CONTRACT, 250_000)
    bits = sum(F.frame_bits(m.arbitration_id, bytes(m.data)) for m in msgs)
    assert r["span_s"] == pytest.approx(0.010) and r["bits"] == bits
    assert r["bus_load_percent"] == pytest.approx(100.0 * bits / 0.010 / 250_000)
    assert r["latency_us"] == {"p50": None, "p99": None, "p99.9": None, "max": None, "n": 0}
    for few in (msgs[:1], []):
        r = C.analyse(few, CONTRACT, 250_000)
        assert r["span_s"] is None and r["bus_load_percent"] is None and r["frames_total"] == len(few)
    same_time = [_msg(5.0, 0x123, b"\x01"), _msg(5.0, 0x124, b"\x02")]
    assert C.analyse(same_time, CONTRACT, 250_000)["bus_load_percent"] is None
    a = C.Analysis(CONTRACT, 250_000)  # frames before any FA_SYNC: only the last few thousand are held
    for i in range(10_000):
        a.add(_msg(5.0 + i * 1e-4, 0x123, b"\x01"))
    assert len(a._before) == 4096 and a.result()["bits"] == 10_000 * F.frame_bits(0x123, b"\x01")
    two = [_msg(7.0, *CONTRACT.encode(F.SYNC, _sync(0), 0)), _msg(7.002, *CONTRACT.encode(F.SYNC, _sync(1), 1))]
    r = C.analyse(two, CONTRACT, 250_000)  # two FA_SYNC: a tick of 2 ms, the span 4 ms
    assert r["span_s"] == pytest.approx(0.004)
    assert r["bus_load_percent"] == pytest.approx(100.0 * r["bits"] / 0.004 / 250_000)


def test_percentiles_by_their_definition():
    """p50, p99, p99.9 of 1..1000 by numpy's linear interpolation, the maximum and the count."""
    v = np.arange(1.0, 1001.0)
    assert C.percentiles(v) == {"p50": 500.5, "p99": pytest.approx(990.01), "p99.9": pytest.approx(999.001),
                                "max": 1000.0, "n": 1000}
    one = C.percentiles(np.array([7.5]))
    assert one == {"p50": 7.5, "p99": 7.5, "p99.9": 7.5, "max": 7.5, "n": 1} and type(one["n"]) is int
    assert C.percentiles(np.zeros(0)) == {"p50": None, "p99": None, "p99.9": None, "max": None, "n": 0}


def test_the_ticks_remembered_for_matching_stay_bounded():
    """FA_SYNC ticks wait for their command in a table of at most 1024: after 1,100 ticks with no command,
    a command of one of the last ticks is matched and one of the first is not."""
    msgs, t = [], 0.0
    for k in range(1100):
        fid, data = CONTRACT.encode(F.SYNC, _sync(k), k & 0xF)
        msgs.append(_msg(t, fid, data))
        t += 0.001
    for k, a in ((1099, 0), (3, 1)):
        fid, data = CONTRACT.encode(F.CMD, {"code1": 0, "code2": 0, "tick": k}, a)
        msgs.append(_msg(t, fid, data))
        t += 0.0001
    a = C.Analysis(CONTRACT, 1_000_000)
    matched = []
    for m in msgs:
        a.add(m)
        matched.append(a.matched_latency_s)
    assert len(a.sync_s) <= 1024 and matched[-2] == pytest.approx(0.001) and matched[-1] is None
    assert a.result()["commands_matched"] == 1


def test_foreign_ids_beyond_the_cap_are_counted_under_other():
    """At most MAX_FOREIGN_KEYS distinct foreign keys are named; the frames of any further ones go to
    "other", none uncounted; a key already named keeps counting after the cap."""
    fc = C.FrameCounts(CONTRACT)
    n = C.MAX_FOREIGN_KEYS + 44
    for i in range(n):
        assert fc.count(0x1000 + i, b"", extended=True) is None
    fc.count(0x1000, b"", extended=True)
    assert len(fc.foreign) == C.MAX_FOREIGN_KEYS + 1 and fc.foreign[C.OTHER_FOREIGN] == 44
    assert fc.foreign["0x00001000 (extended)"] == 2 and fc.foreign_total == n + 1
    assert (fc.xcp_total, fc.bad_crc, fc.lost) == (0, 0, 0)
    fid, data = CONTRACT.encode(F.SYNC, _sync(1), 0)
    assert fc.count(fid, data, kind="FD") is None and fc.foreign[C.OTHER_FOREIGN] == 45  # FD: never the contract's
    assert fc.count(fid, data) == (F.SYNC, CONTRACT.decode(fid, data)[1])


def test_a_capture_csv_reads_back_as_its_frames(tmp_path):
    """capture.csv (DecodedCsvWriter) read as a capture: each row's time, ID and bytes, 29-bit IDs as
    extended and rows over 8 bytes as CAN FD; python-can's own CSV is left to python-can; each bad row is
    refused with its file and line."""
    msgs = [_msg(1.25, 0x123, b"\x01\x02"), _msg(1.5, 0x18FF0001, b"\x03", ext=True),
            _msg(1.75, 0x124, bytes(range(12)), is_fd=True)]
    w = C.DecodedCsvWriter(tmp_path / "capture.csv", CONTRACT)
    for m in msgs:
        w.on_message_received(m)
    w.stop()
    back = list(C.iter_frames(tmp_path / "capture.csv"))
    assert [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_fd) for m in back] == \
        [(1.25, 0x123, b"\x01\x02", False, False), (1.5, 0x18FF0001, b"\x03", True, False),
         (1.75, 0x124, bytes(range(12)), False, True)]
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in C.read(tmp_path / "capture.csv")] == \
        [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in back]
    head = (tmp_path / "capture.csv").read_text().splitlines()[0]
    for row, why in (("x,0x123,X,1,01,1", "could not convert"), ("1.0,0xZZ,X,1,01,1", "invalid literal"),
                     ("1.0,0x123,X,1,0,1", "non-hexadecimal"), ("1.0,0x20000000,X,1,01,1", "out of range"),
                     ("nan,0x123,X,1,01,1", "out of range"), (f"1.0,0x123,X,65,{'00' * 65},1", "out of range"),
                     ("1.0,0x123", "list index out of range")):
        bad = tmp_path / "bad.csv"
        bad.write_text(f"{head}\n1.0,0x123,X,1,01,1\n{row}\n")
        with pytest.raises(C.CaptureError, match=rf"^{bad}: line 3: not a capture.csv row \({why}"):
            list(C.iter_frames(bad))
    edges = tmp_path / "edges.csv"  # the edges of what a row may hold, and a byte that is not ASCII where unread
    edges.write_bytes(f"{head}\n1.0,0x000,X,0,,1\n2.0,0x7FF,X,8,{'11' * 8},1\n3.0,0x800,\xff,9,{'22' * 9},1\n"
                      f"4.0,0x1FFFFFFF,X,64,{'33' * 64},1\n".encode("latin-1"))
    assert [(m.arbitration_id, len(m.data), m.is_extended_id, m.is_fd) for m in C.iter_frames(edges)] == \
        [(0, 0, False, False), (0x7FF, 8, False, False), (0x800, 9, True, True), (0x1FFFFFFF, 64, True, True)]
    cut = tmp_path / "cut.log"  # a candump log whose fourth line is no frame: the frames before it counted
    cut.write_text("(1.000000) vcan0 123#01\n(1.001000) vcan0 123#02\n(1.002000) vcan0 123#03\n"
                   "(1.003000) vcan0 12G#zz\n")
    with pytest.raises(C.CaptureError, match=rf"^{cut}: unreadable after 3 frames \(ValueError: invalid literal"):
        list(C.iter_frames(cut))
    with can.CSVWriter(str(tmp_path / "pc.csv")) as pc:
        for m in msgs[:2]:
            pc.on_message_received(m)
    assert [m.arbitration_id for m in C.iter_frames(tmp_path / "pc.csv")] == [0x123, 0x18FF0001]


def test_a_reader_that_fails_is_named_with_what_it_said(tmp_path):
    """A capture python-can cannot open: the file and the reader's exception, its message where it has one
    (a missing file's, an unknown suffix's); the reader handed to ``opened`` once open; a BLF cut short:
    its header's size against the file's and the frames before the cut."""
    with pytest.raises(C.CaptureError, match=rf"^{tmp_path / 'none.log'}: not a capture python-can reads "
                                             r"\(FileNotFoundError: .*none.log"):
        list(C.iter_frames(tmp_path / "none.log"))
    with pytest.raises(C.CaptureError, match=rf"^{tmp_path / 'none.csv'}: not a capture python-can reads"):
        list(C.iter_frames(tmp_path / "none.csv"))  # a .csv that is not there is no capture.csv either
    (tmp_path / "x.csv").write_text("")  # python-can's CSV reader of an empty file: no frames
    assert list(C.iter_frames(tmp_path / "x.csv")) == []
    assert C._why(ValueError()) == "ValueError" and C._why(KeyError("k")) == "KeyError: 'k'"
    seen = []
    with can.BLFWriter(str(tmp_path / "c.blf")) as w:
        for i in range(3000):
            w.on_message_received(_msg(1.0 + i * 1e-4, 0x123, bytes(8)))
    assert len(list(C.iter_frames(tmp_path / "c.blf", opened=seen.append))) == 3000
    assert len(seen) == 1 and isinstance(seen[0], can.BLFReader)
    blob = (tmp_path / "c.blf").read_bytes()
    (tmp_path / "cut.blf").write_bytes(blob[:len(blob) // 2])
    with pytest.raises(C.CaptureError, match=rf"^{tmp_path / 'cut.blf'}: truncated: its header says {len(blob)} "
                                             rf"bytes, the file has {len(blob) // 2} \(\d+ frames read before"):
        list(C.iter_frames(tmp_path / "cut.blf"))
