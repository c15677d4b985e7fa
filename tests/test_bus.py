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
    with pytest.raises(F.FrameError, match=r"FA_CMD \(0x010\): CRC"):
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


def _destuffed_length(frame_id, data, extended=False):
    """An independent count: build the stuffed stream bit by bit, then check
    that removing the stuff bits gives the raw stream back."""
    if extended:  # ISO 11898-1: base ID, SRR, IDE recessive, 18-bit extension, RTR, r1, r0
        head = [0] + [(frame_id >> (28 - i)) & 1 for i in range(11)] + [1, 1] + \
               [(frame_id >> (17 - i)) & 1 for i in range(18)] + [0, 0, 0]
    else:
        head = [0] + [(frame_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]
    raw = head + [(len(data) >> (3 - i)) & 1 for i in range(4)] + [(b >> (7 - i)) & 1 for b in data for i in range(8)]
    crc = 0
    for b in raw:
        fb = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if fb:
            crc ^= 0x4599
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
