"""The contract: the DBC's frames through the Python codecs, cantools' own
decoder and the C code cantools generates; the CRC-8 against its catalogue
check value; the 24-bit counts; exact frame lengths against the standard
bounds; the bus load of the frame set; the loopback transport."""

import pathlib
import random
import socket
import subprocess
import sys

import numpy as np
import pytest

from bus import frames as F
from bus import transports as T
from firmware_model import cref

CONTRACT = F.Contract()


def random_values(spec: F.FrameSpec, rng: random.Random) -> dict:
    msg = CONTRACT.db.get_message_by_name(spec.name)
    out = {}
    for s in msg.signals[2:]:
        lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        out[s.name] = rng.choice([lo, hi, 0, rng.randint(lo, hi), rng.randint(lo, hi)])
    return out


def test_crc8_is_sae_j1850():
    """The catalogue check value of CRC-8/SAE-J1850 is 0x4B for "123456789"."""
    assert F.crc8(b"123456789") == 0x4B
    assert F.crc8(b"") == 0x00  # init 0xFF, final XOR 0xFF


@pytest.mark.parametrize("name", list(CONTRACT.specs))
def test_every_frame_round_trips_python_cantools_and_generated_c(name):
    """Python encode -> cantools decode_message and C unpack give the values;
    the values -> C pack gives the Python bytes, bit for bit; the C CRC is the
    Python CRC."""
    spec = CONTRACT.spec(name)
    msg = CONTRACT.db.get_message_by_name(name)
    order = [s.name for s in msg.signals]
    rng = random.Random(name)
    for _ in range(200):
        values = random_values(spec, rng)
        alive = rng.randrange(16)
        fid, data = CONTRACT.encode(name, values, alive)
        assert fid == spec.frame_id and len(data) == spec.dlc
        want = dict(values, alive=alive, crc=data[0])
        assert CONTRACT.decode(fid, data)[1] == want
        assert CONTRACT.db.decode_message(fid, data, decode_choices=False) == want
        assert cref.c_unpack(fid, data) == [want[s] for s in order]
        assert cref.c_pack(fid, [want[s] for s in order]) == data
        assert cref.load_library().fa_frame_crc(fid, data, len(data)) == data[0] == F.frame_crc(fid, data)


def test_decode_refuses_bad_frames_by_name():
    fid, data = CONTRACT.encode(F.CMD, dict(code1=1, code2=2, tick=3), 0)
    with pytest.raises(F.FrameError, match=rf"^frame FA_CMD \(0x010\): CRC 0x{data[0] ^ 1:02X}, computed "
                                           rf"0x{data[0]:02X}$"):
        CONTRACT.decode(fid, bytes([data[0] ^ 1]) + data[1:])
    for bit in range(8, 64):  # every single-bit error in the covered bytes is caught
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(F.FrameError, match="CRC"):
            CONTRACT.decode(fid, bytes(bad))
    with pytest.raises(F.FrameError, match="7 data bytes, expected 8"):
        CONTRACT.decode(fid, data[:7])
    with pytest.raises(F.FrameError, match="0x123: not in flexarm.dbc"):
        CONTRACT.decode(0x123, data)
    # the ID is covered: the same bytes under another frame's ID fail
    _, enc = CONTRACT.encode(F.ENC_LINK, dict(count1=5, count2=6), 1)
    with pytest.raises(F.FrameError, match="CRC"):
        CONTRACT.decode(CONTRACT.frame_id(F.ENC_MOTOR), enc)


def test_24_bit_counts_extend_back_to_the_count():
    rng = np.random.default_rng(1)
    for step_max in (10, 1 << 20, (1 << 23) - 1):
        c = int(rng.integers(-(1 << 23), 1 << 23))
        prev = F.extend_count(F.wrap_count(c), None)
        assert prev == c
        for _ in range(2000):
            c += int(rng.integers(-step_max, step_max + 1))
            w = F.wrap_count(c)
            assert -(1 << 23) <= w < (1 << 23)
            prev = F.extend_count(w, prev)
            assert prev == c


def _crc15_bit_serial(bits):
    """ISO 11898-1's CRC-15 as the standard writes it: a 15-bit shift register, polynomial 0x4599, one bit at a
    time."""
    crc = 0
    for b in bits:
        fb = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if fb:
            crc ^= 0x4599
    return crc


def _destuffed_length(frame_id, data, extended=False):
    """An independent count: build the stuffed stream bit by bit, then check
    that removing the stuff bits gives the raw stream back."""
    if extended:  # ISO 11898-1: base ID, SRR, IDE recessive, 18-bit extension, RTR, r1, r0
        head = [0] + [(frame_id >> (28 - i)) & 1 for i in range(11)] + [1, 1] + \
               [(frame_id >> (17 - i)) & 1 for i in range(18)] + [0, 0, 0]
    else:
        head = [0] + [(frame_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]
    raw = head + [(len(data) >> (3 - i)) & 1 for i in range(4)] + [(b >> (7 - i)) & 1 for b in data for i in range(8)]
    crc = _crc15_bit_serial(raw)
    raw += [(crc >> (14 - i)) & 1 for i in range(15)]
    out, run = [], []
    for b in raw:
        out.append(b)
        run = run + [b] if run and run[-1] == b else [b]
        if len(run) == 5:
            out.append(1 - b)
            run = [1 - b]
    back, i, run = [], 0, []
    while i < len(out):
        b = out[i]
        back.append(b)
        run = run + [b] if run and run[-1] == b else [b]
        if len(run) == 5:
            i += 1
            run = [out[i]]
        i += 1
    assert back == raw
    return len(out) + 10 + 3


def test_frame_bits_between_the_standard_bounds():
    """Exact length of random frames: never above the worst case 8n + 44 +
    floor((34 + 8n - 1) / 4), never below 8n + 44, and equal to an
    independently built stuffed stream; the 8-byte worst case is 135 bits with
    the interframe space (7,407 frames/s at 1 Mbit/s)."""
    assert F.worst_case_bits(8) == 135 and F.unstuffed_bits(8) == 111
    assert 1_000_000 // F.worst_case_bits(8) == 7407
    rng = random.Random(5)
    for _ in range(3000):
        n = rng.randint(0, 8)
        fid = rng.randrange(2048)
        data = bytes(rng.choice([0, 0xFF, rng.randrange(256)]) for _ in range(n))
        bits = F.frame_bits(fid, data)
        assert F.unstuffed_bits(n) <= bits <= F.worst_case_bits(n)
        assert bits == _destuffed_length(fid, data)


def test_extended_frame_bits_between_the_standard_bounds():
    """29-bit frames (a capture may hold them beside the contract's): never
    above the worst case 8n + 67 + floor((54 + 8n - 1) / 4) with the
    interframe space (Davis et al., 2007: g = 54 bits of stuffable header), never below 8n + 67, and
    equal to the stuffed stream built bit by bit; the all-ones and all-zeros
    frames that stuff the most among them."""
    rng = random.Random(6)
    cases = [(0, bytes(8)), ((1 << 29) - 1, b"\xff" * 8), (0x15555555, b"\x55" * 8)]
    cases += [(rng.randrange(1 << 29), bytes(rng.choice([0, 0xFF, rng.randrange(256)]) for _ in range(rng.randint(0, 8))))
              for _ in range(2000)]
    for fid, data in cases:
        n = len(data)
        bits = F.frame_bits(fid, data, extended=True)
        assert 8 * n + 67 <= bits <= 8 * n + 67 + (54 + 8 * n - 1) // 4, (hex(fid), data.hex())
        assert bits == _destuffed_length(fid, data, extended=True), (hex(fid), data.hex())
    with pytest.raises(F.FrameError, match="extended"):
        F.frame_bits(1 << 29, b"", extended=True)


def test_bus_load_of_the_frame_set():
    """At 1 kHz: 2 encoder frames (8 B), FA_SYNC (5 B), FA_CMD (8 B) a tick;
    FA_STATUS (8 B) every 10 ticks; two 2-byte heartbeats at 10 Hz."""
    per_tick = 2 * 135 + (40 + 44 + (34 + 40 - 1) // 4 + 3) + 135
    bits_s = 1000 * per_tick + 100 * 135 + 2 * 10 * (16 + 44 + (34 + 16 - 1) // 4 + 3)
    load = F.worst_case_load(CONTRACT, 1000.0, 1_000_000, with_rates=False)
    assert load["bits_per_s"] == bits_s and load["fits"]
    assert load["load_percent"] == pytest.approx(52.5, abs=0.05)
    with_rates = F.worst_case_load(CONTRACT, 1000.0, 1_000_000, with_rates=True)
    rate_frames = 2 * (48 + 44 + (34 + 48 - 1) // 4 + 3)  # FA_RATE_LINK and FA_RATE_MOTOR, 6 B each: 230 bits a tick
    assert with_rates["fits"] and with_rates["bits_per_s"] == bits_s + 1000 * rate_frames
    assert with_rates["load_percent"] == pytest.approx(75.5, abs=0.05)
    assert not F.worst_case_load(CONTRACT, 1000.0, 500_000, with_rates=False)["fits"]
    assert not F.worst_case_load(CONTRACT, 2000.0, 1_000_000, with_rates=False)["fits"]
    # current sense: FA_DRIVE (6 B) a tick more
    drive = F.worst_case_load(CONTRACT, 1000.0, 1_000_000, with_rates=False, with_drive=True)
    assert drive["bits_per_s"] == bits_s + 1000 * (48 + 44 + (34 + 48 - 1) // 4 + 3) and drive["fits"]
    assert F.DRIVE not in load["frames_per_s"] and F.DRIVE in drive["frames_per_s"]


def test_can_crc15_is_the_standards():
    """The table-driven CRC-15 of the frame bits against the catalogue's check value (CRC-15/CAN: 0x059E for
    "123456789") and against the bit-serial register for streams of every length from 1 to 140 bits (a whole
    byte or not: the bits above the bytes go one at a time)."""
    assert F._can_crc15(int.from_bytes(b"123456789", "big"), 72) == 0x059E
    rng = random.Random(15)
    checked = 0
    for n_bits in range(1, 141):
        for _ in range(20):
            value = rng.getrandbits(n_bits)
            bits = [(value >> (n_bits - 1 - i)) & 1 for i in range(n_bits)]
            assert F._can_crc15(value, n_bits) == _crc15_bit_serial(bits), (n_bits, value)
            checked += 1
    assert checked == 140 * 20


def test_frame_length_bounds_are_the_standards():
    """The bounds of a base frame's length without the interframe space, as the literature tabulates them
    (Davis et al., 2007: 8n + 44 bits and at most floor((34 + 8n - 1) / 4) stuff bits), and 3 bits more with
    it; frame_time_s is the exact length at the bit rate, classic or FD (nominal bits at the nominal rate,
    the data phase at the data rate where BRS, else every bit at the nominal rate)."""
    assert [F.worst_case_bits(n, with_interframe=False) for n in range(9)] == [52, 62, 72, 82, 92, 102, 112, 122, 132]
    assert [F.unstuffed_bits(n, with_interframe=False) for n in range(9)] == [44, 52, 60, 68, 76, 84, 92, 100, 108]
    assert [F.worst_case_bits(n) for n in (0, 8)] == [55, 135] and [F.unstuffed_bits(n) for n in (0, 8)] == [47, 111]
    assert F.frame_bits(0x123, b"\x01\x02", with_interframe=False) + 3 == F.frame_bits(0x123, b"\x01\x02")
    data = bytes(range(8))
    assert F.frame_time_s(0x10, data, 500_000) == F.frame_bits(0x10, data) / 500_000
    assert F.frame_time_s(0x10, data, 500_000, extended=True) == F.frame_bits(0x10, data, extended=True) / 500_000
    nominal, fast = F.fd_frame_bits(0x29, bytes(32), True)
    assert fast > 0 and F.frame_time_s(0x29, bytes(32), 1_000_000, 4_000_000, fd=True, brs=True) == \
        nominal / 1_000_000 + fast / 4_000_000
    assert F.frame_time_s(0x29, bytes(32), 1_000_000, 4_000_000, fd=True) == \
        F.fd_frame_bits(0x29, bytes(32), False)[0] / 1_000_000
    assert F.frame_time_s(0x29, bytes(32), 1_000_000, fd=True) == F.fd_frame_bits(0x29, bytes(32), False)[0] / 1e6
    assert F.load_bits(0x29, bytes(32), 1_000_000, 4_000_000, fd=True) == F.fd_frame_bits(0x29, bytes(32), False)[0]
    for fid, data, extended, word in ((0x10, bytes(9), False, "base"), (0x800, b"", False, "base"),
                                      (1 << 29, b"", True, "extended")):
        with pytest.raises(F.FrameError, match=rf"^frame 0x{fid:X}: not a classic {word} frame \({len(data)} bytes\)$"):
            F.frame_bits(fid, data, extended=extended)
    assert F.frame_bits(0x7FF, bytes(8)) > 0 and F.frame_bits(0x800, bytes(8), extended=True) > 0
    with pytest.raises(F.FrameError, match=r"frame 0x29: extended CAN FD frames are not modelled"):
        F.frame_time_s(0x29, bytes(8), 1_000_000, 5_000_000, fd=True, extended=True)
    # a capture's load bits: the exact bits of a classic frame; an FD frame's time in nominal bit times, or
    # None where the data phase's rate is unknown, the frame extended or its length no FD frame's
    assert F.load_bits(0x10, data, 1_000_000) == F.frame_bits(0x10, data)
    assert F.load_bits(0x10, data, 1_000_000, extended=True) == F.frame_bits(0x10, data, extended=True)
    assert F.load_bits(0x29, bytes(32), 1_000_000, 4_000_000, fd=True, brs=True) == \
        pytest.approx(nominal + fast / 4, rel=1e-12)
    assert F.load_bits(0x29, bytes(32), 1_000_000, None, fd=True, brs=True) is None
    assert F.load_bits(0x29, bytes(9), 1_000_000, 4_000_000, fd=True) is None
    assert F.load_bits(0x29, bytes(8), 1_000_000, 4_000_000, fd=True, extended=True) is None


def test_frame_sets_and_ages():
    """Which frames a tick sends with each sensor set, which the rig sends in all, and FA_SYNC's cmd_age."""
    assert F.tick_frame_names(False) == (F.ENC_LINK, F.ENC_MOTOR, F.SYNC)
    assert F.tick_frame_names(True) == (F.ENC_LINK, F.ENC_MOTOR, F.RATE_LINK, F.RATE_MOTOR, F.SYNC)
    assert F.tick_frame_names(False, True) == (F.ENC_LINK, F.ENC_MOTOR, F.DRIVE, F.SYNC)
    assert F.tick_frame_names(True, True) == (F.ENC_LINK, F.ENC_MOTOR, F.RATE_LINK, F.RATE_MOTOR, F.DRIVE, F.SYNC)
    assert F.tick_frame_names(True, True, fd=True) == F.tick_frame_names(False, fd=True) == (F.TICK,)
    fd = F.Contract(F.FD_DBC_PATH)
    assert [s.name for s in F.frame_set(CONTRACT, False)] == [F.CMD, F.ENC_LINK, F.ENC_MOTOR, F.SYNC, F.STATUS,
                                                               F.HB_PLANT, F.HB_CTRL]
    assert [s.name for s in F.frame_set(CONTRACT, True, True)] == [F.CMD, F.ENC_LINK, F.ENC_MOTOR, F.RATE_LINK,
                                                                    F.RATE_MOTOR, F.DRIVE, F.SYNC, F.STATUS,
                                                                    F.HB_PLANT, F.HB_CTRL]
    assert [s.name for s in F.frame_set(fd, True, True)] == [F.CMD, F.TICK, F.STATUS, F.HB_PLANT, F.HB_CTRL]
    assert F.command_age(100, None) == F.CMD_AGE_ZERO == 255
    assert [F.command_age(100, e) for e in (100, 99, 98, 101, 0, -1000)] == [0, 1, 2, 0, 100, 253]
    assert F.command_age(253, 0) == 253 and F.command_age(254, 0) == 253 == F.CMD_AGE_UNKNOWN - 1


def test_the_load_report_says_what_it_counted():
    """worst_case_load's fields: the settings it was given back, the frames per second, the bits of one tick's
    frames (FA_CMD, the tick frames), and whether the load fits (below 100 %)."""
    load = F.worst_case_load(CONTRACT, 1000.0, 1_000_000, with_rates=False)
    assert {k: load[k] for k in ("tick_hz", "bitrate", "data_bitrate", "fd", "with_rates", "with_drive")} == \
        {"tick_hz": 1000.0, "bitrate": 1_000_000, "data_bitrate": None, "fd": False, "with_rates": False,
         "with_drive": False}
    assert load["frames_per_s"] == {F.CMD: 1000.0, F.ENC_LINK: 1000.0, F.ENC_MOTOR: 1000.0, F.SYNC: 1000.0,
                                    F.STATUS: 100.0, F.HB_PLANT: 10.0, F.HB_CTRL: 10.0}
    assert load["tick_frames_us"] == pytest.approx(3 * 135 + 105, abs=1e-9)  # FA_CMD, 2 encoders (8 B), FA_SYNC (5 B)
    # the data bit rate is reported for an FD contract only; without it, FD frames are all at the nominal rate
    assert F.worst_case_load(CONTRACT, 1000.0, 1_000_000, False, data_bitrate=5_000_000)["data_bitrate"] is None
    fd = F.Contract(F.FD_DBC_PATH)
    nominal_only = F.worst_case_load(fd, 2000.0, 1_000_000, True, True)
    tick, cmd = sum(F.fd_worst_case_bits(32, brs=False)), sum(F.fd_worst_case_bits(8, brs=False))
    assert nominal_only["tick_frames_us"] == pytest.approx(tick + cmd, abs=1e-9) and not nominal_only["fits"]
    fast = F.worst_case_load(fd, 2000.0, 1_000_000, True, True, data_bitrate=5_000_000)
    assert fast["data_bitrate"] == 5_000_000 and fast["fd"] and fast["fits"]
    # fits: below 100 % (a bus exactly full has no room for a retransmission or a late frame)
    exactly_full = F.worst_case_load(CONTRACT, 1000.0, 525_000, False)  # 525,000 bits a second at 525 kbit/s
    assert exactly_full["load_percent"] == 100.0 and not exactly_full["fits"]
    over = F.worst_case_load(CONTRACT, 1917.0, 1_000_000, False)
    assert 100.0 < over["load_percent"] < 101.0 and not over["fits"]
    spec = CONTRACT.spec(F.CMD)
    assert F.spec_worst_case_s(spec, 1_000_000, 5_000_000) == 135e-6
    fd_cmd = fd.spec(F.CMD)
    a, b = F.fd_worst_case_bits(8)
    assert F.spec_worst_case_s(fd_cmd, 1_000_000, 5_000_000) == pytest.approx(a / 1e6 + b / 5e6, rel=1e-12)
    assert F.spec_worst_case_s(fd_cmd, 1_000_000) == pytest.approx(sum(F.fd_worst_case_bits(8, False)) / 1e6,
                                                                  rel=1e-12)


def test_the_contract_is_the_dbc_as_cantools_reads_it(tmp_path):
    """A Contract built here (not the suite's shared one) from each DBC against cantools' own reading: every
    frame's ID, length, cycle, sender, payload signals, FD and BRS attributes; the XCP IDs kept outside the
    framing; the python-can arguments of each ID. And the DBCs it refuses, each named."""
    import cantools

    assert 'BA_DEF_DEF_  "CANFD_BRS" "1";' in F.FD_DBC_PATH.read_text()

    for path, fd in ((F.DBC_PATH, False), (F.FD_DBC_PATH, True)):
        c = F.Contract(path)
        db = cantools.database.load_file(str(path))
        assert c.path == pathlib.Path(path) and c.fd == fd and c.sync_name == (F.TICK if fd else F.SYNC)
        assert c.xcp_ids == {"XCP_CMD": 0x7F0, "XCP_RES": 0x7F1}
        framed = [m for m in db.messages if not m.name.startswith("XCP_")]
        assert sorted(c.specs) == sorted(m.name for m in framed)
        for m in framed:
            s = c.spec(m.name)
            assert (s.frame_id, s.dlc, s.cycle_ms, s.sender) == (m.frame_id, m.length, m.cycle_time or 0,
                                                                 m.senders[0])
            assert s.signals == tuple(x.name for x in m.signals[2:]) and s.fd == m.is_fd == fd
            brs = fd  # the FD file's default, CANFD_BRS "1", which no framed frame overrides
            assert s.brs == brs and c.name_of(m.frame_id) == m.name and c.frame_id(m.name) == m.frame_id
            want = {"is_extended_id": False, **({"is_fd": True, "bitrate_switch": brs} if fd else {})}
            assert c.message_kwargs(m.frame_id) == want
            assert c.fd_kwargs.get(m.frame_id) == ({"is_fd": True, "bitrate_switch": brs} if fd else None)
        assert c.message_kwargs(0x7F0) == {"is_extended_id": False} and 0x7F0 not in c.fd_kwargs
        assert c.name_of(0x7F0) is None and c.name_of(0x5A5) is None
    fd_text = F.FD_DBC_PATH.read_text()
    own = tmp_path / "own_brs.dbc"  # FA_STATUS an FD frame without bit rate switching; FA_CMD with no sender
    own.write_text(fd_text.replace('BA_DEF_DEF_  "CANFD_BRS" "1";', 'BA_DEF_DEF_  "CANFD_BRS" "1";\nBA_ "CANFD_BRS" BO_ 48 0;')
                   .replace("BO_ 16 FA_CMD: 8 CONTROLLER", "BO_ 16 FA_CMD: 8 Vector__XXX"))
    c = F.Contract(own)
    assert (c.spec(F.STATUS).fd, c.spec(F.STATUS).brs) == (True, False) and c.spec(F.TICK).brs
    assert c.message_kwargs(0x30) == {"is_extended_id": False, "is_fd": True, "bitrate_switch": False}
    assert c.spec(F.CMD).sender == "" and c.spec(F.TICK).sender == "PLANT"
    no_default = tmp_path / "no_default.dbc"  # without the file's default, an FD frame has no BRS
    no_default.write_text(fd_text.replace('BA_DEF_DEF_  "CANFD_BRS" "1";\n', ""))
    c = F.Contract(no_default)
    assert not any(sp.brs for sp in c.specs.values()) and all(sp.fd for sp in c.specs.values())
    assert c.message_kwargs(0x10)["bitrate_switch"] is False
    with pytest.raises(F.FrameError, match=r"nothing\.dbc: not a readable DBC file"):
        F.Contract(tmp_path / "nothing.dbc")
    text = F.DBC_PATH.read_text()
    swapped = tmp_path / "swapped.dbc"  # FA_CMD's byte 0 under another name
    swapped.write_text(text.replace(" SG_ crc : 0|8@1+", " SG_ check : 0|8@1+", 1))
    with pytest.raises(F.FrameError, match=r"swapped\.dbc: frame FA_CMD: byte 0 must be 'crc' and bits 8..11 "
                                           r"'alive'"):
        F.Contract(swapped)
    moved = tmp_path / "moved.dbc"  # FA_CMD's alive counter at bits 12..15
    moved.write_text(text.replace(" SG_ alive : 8|4@1+", " SG_ alive : 12|4@1+", 1))
    with pytest.raises(F.FrameError, match=r"moved\.dbc: frame FA_CMD: byte 0 must be 'crc'"):
        F.Contract(moved)
    sync = text[text.index("BO_ 40 FA_SYNC"):]
    both = tmp_path / "both.dbc"
    both.write_text(fd_text.replace("BO_ 16 FA_CMD", sync[:sync.index("\n\n") + 2] + "BO_ 16 FA_CMD", 1))
    with pytest.raises(F.FrameError, match=r"both\.dbc: FA_TICK and FA_SYNC in one contract"):
        F.Contract(both)


def test_tick_frames_carry_the_words():
    counts, rates = [5_000_000, -3, 2 ** 30 + 7, -(2 ** 25)], [32767, -32768, 0, 12]
    frames = F.tick_frames(CONTRACT, 0x12345, counts, rates)
    names = [CONTRACT.name_of(fid) for fid, _ in frames]
    assert names == list(F.TICK_FRAMES_WITH_RATES)
    got = {n: CONTRACT.decode(fid, d)[1] for n, (fid, d) in zip(names, frames)}
    assert {v["alive"] for v in got.values()} == {0x5}
    assert got[F.SYNC]["tick"] == 0x2345 and got[F.SYNC]["rates"] == 1
    assert [got[F.ENC_LINK]["count1"], got[F.ENC_LINK]["count2"], got[F.ENC_MOTOR]["count3"],
            got[F.ENC_MOTOR]["count4"]] == [F.wrap_count(c) for c in counts]
    assert F.echo_tick(0x12345 + 3, 0x2345) == 0x12345


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_tick_frames_carry_every_word_with_every_sensor_set(fd):
    """Every word of a tick decoded back from its frames, classic or FD, with and without rate and sense words:
    the counts (24 bits), the rates and senses where given and 0 in FA_TICK where not, the flags, the 16-bit
    tick, cmd_age (FA_SYNC's default: unknown), the alive counter (tick mod 16) and a CRC that checks."""
    c = F.Contract(F.FD_DBC_PATH) if fd else CONTRACT
    counts, rates, drive = [2 ** 23 + 5, -7, 123456, -(2 ** 23) - 1], [-32768, 32767, 1234, -5], [-2048, 2047]
    checked = 0
    for with_rates in (False, True):
        for with_drive in (False, True):
            tick = 0x2ABCD + 17 * with_rates + 5 * with_drive
            frames = F.tick_frames(c, tick, counts, rates if with_rates else None, drive if with_drive else None,
                                   **({"cmd_age": 7} if with_drive else {}))
            names = [c.name_of(fid) for fid, _ in frames]
            assert names == list(F.tick_frame_names(with_rates, with_drive, fd))
            words: dict = {}
            for fid, data in frames:
                name, values = c.decode(fid, data)  # the CRC checked
                assert values["alive"] == tick & 0xF, name
                words.update({k: v for k, v in values.items() if k not in ("crc", "alive")})
            want = {"count1": F.wrap_count(counts[0]), "count2": counts[1], "count3": counts[2],
                    "count4": F.wrap_count(counts[3]), "tick": tick & 0xFFFF, "rates": int(with_rates),
                    "drive": int(with_drive), "cmd_age": 7 if with_drive else F.CMD_AGE_UNKNOWN}
            if with_rates or fd:
                want.update(zip(("rate1", "rate2", "rate3", "rate4"), rates if with_rates else (0, 0, 0, 0)))
            if with_drive or fd:
                want.update(zip(("sense1", "sense2"), drive if with_drive else (0, 0)))
            assert words == want, (with_rates, with_drive)
            checked += 1
    assert checked == 4


def test_the_alive_check_counts_gaps_and_repeats():
    """A receiver's alive counter (AUTOSAR E2E's counter check, 4 bits): the first frame taken as it comes; a
    step of one loses nothing; a gap of k loses k - 1 frames, across the wrap at 16; the same counter again is a
    repeat, refused and counted, and the counter stays where it was."""
    a = F.AliveCheck()
    assert (a.last, a.errors) == (None, 0)
    assert [a.step(v) for v in (9, 10, 12, 15, 0, 0, 0, 1, 1, 6)] == [0, 0, 1, 2, 0, None, None, 0, None, 4]
    assert (a.last, a.errors) == (6, 3)
    assert a.step(5) == 14 and a.step(6) == 0 and a.errors == 3  # one behind is 14 lost, not a repeat


# -- transports -------------------------------------------------------------------------------------------
_EXCHANGE = """
import sys, can
from bus import transports as T
hop = int(sys.argv[1])
if hop:  # python-can's own set-up, as anyone would open it: joins on every interface, sends with a TTL of hop
    open_ = lambda: can.Bus(interface="udp_multicast", channel=T.DEFAULT_GROUP, port=43113, hop_limit=hop)
else:  # the rig's
    open_ = lambda: T.open_bus(T.BusSpec(port=43113))
a, b = open_(), open_()
got = 0
for i in range(500):
    a.send(can.Message(arbitration_id=0x10, data=bytes([i & 0xFF] * 8), is_extended_id=False))
    m = b.recv(1.0)
    got += m is not None and m.arbitration_id == 0x10 and m.data[0] == i & 0xFF
a.shutdown(); b.shutdown()
print(got)
"""


@pytest.mark.parametrize("hop_limit, leaves", [(0, False), (1, True)], ids=["the-rig", "python-can-hop-1"])
def test_udp_multicast_stays_on_this_host(hop_limit, leaves):
    """Two buses on the default transport exchange 500 frames, in a network
    namespace with an uplink of its own (tests/conftest.py: uplinked): not one
    byte goes out on it, the join's membership reports included. The negative
    control: python-can's own udp_multicast with a hop limit of 1, in the
    same kind of namespace, puts its frames on the uplink."""
    from conftest import off_host_bytes, uplinked

    r = subprocess.run(uplinked([sys.executable, "-c", _EXCHANGE, str(hop_limit)]), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "500", (r.stdout, r.stderr[-1500:])
    sent = off_host_bytes(r.stderr)
    assert (sent >= 500 * 8) if leaves else (sent == 0), sent


def test_a_host_without_the_multicast_group_is_told_the_other_transports():
    with pytest.raises(T.TransportError, match="socketcan .*remote .*slcan"):
        T.open_bus(T.BusSpec(channel="127.0.0.1"))  # not a multicast group: the join fails


def test_bus_spec_refuses_bad_options():
    with pytest.raises(T.TransportError, match="--bitrate"):
        T.BusSpec(bitrate=2_000_000)
    with pytest.raises(T.TransportError, match="--interface"):
        T.BusSpec(interface="carrier-pigeon")
    with pytest.raises(T.TransportError, match="--hop-limit"):
        T.BusSpec(hop_limit=-1)


SOCKETCAN, WHY = T.socketcan_available()


def test_socketcan_refusal_names_the_alternatives():
    if SOCKETCAN:
        pytest.skip("SocketCAN works here")
    with pytest.raises(T.TransportError, match="udp_multicast"):
        T.open_bus(T.BusSpec(interface="socketcan"))
    with pytest.raises(T.TransportError, match="CAN"):
        T.vcan_up()
    assert T.default_interface() == "udp_multicast"
    assert not hasattr(socket, "AF_CAN") or "AF_CAN" in WHY or "CAN" in WHY


def _af_can_works() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except (OSError, AttributeError):
        return False


@pytest.mark.skipif(_af_can_works(), reason="this kernel has CAN: hil vcan is exercised in the SocketCAN guest")
def test_hil_vcan_says_what_this_kernel_lacks():
    """On a kernel without CAN (AF_CAN sockets fail, checked here with the
    socket module): `hil vcan up` and `status` say so in one line, name the
    transport to use instead, exit 1, and create nothing."""
    import subprocess
    import sys

    for action in ("up", "status"):
        r = subprocess.run([sys.executable, "-m", "hil", "vcan", action], capture_output=True, text=True, timeout=60)
        said = (r.stderr + r.stdout).strip()
        assert r.returncode == 1 and "Traceback" not in said, (action, r.returncode, said)
        assert "CONFIG_CAN" in said and "udp_multicast" in said and len(said.splitlines()) == 1, said
    assert not pathlib.Path("/sys/class/net/vcan0").exists()
