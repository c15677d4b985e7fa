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
