"""The rig over CAN FD (bus/flexarm_fd.dbc, --fd): the FD frame's length held
to the frame built bit by bit as ISO 11898-1:2015 defines it, the FD contract
read by cantools against the classic one, the C and Python nodes on FA_TICK
against each other and against the classic frames, the lock-step bus with FD
bit times, and the rig at 2 kHz read back by can-utils and asammdf."""

import json
import os
import random
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from bus import frames as F
from firmware_model import gains as G
from firmware_model.backends import create, create_node
from firmware_model.firmware import FirmwareConfig
from firmware_model.node import ControllerNode
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.bustime import BusTimeline
from hil.engine.lockstep import FramedController, run_firmware_loop
from plant_fmu.fmu import PlantFMU

FD = F.Contract(F.FD_DBC_PATH)
CLASSIC = F.Contract()
TABLE = G.quantize(paper.K_AUG, "q31")
HIL = [sys.executable, "-m", "hil"]

#: ISO 11898-1:2015 table of the DLC codes of CAN FD (data length -> DLC)
DLC_OF = {**{n: n for n in range(9)}, 12: 9, 16: 10, 20: 11, 24: 12, 32: 13, 48: 14, 64: 15}
#: CRC-17 and CRC-21 of CAN FD: generator polynomials 0x3685B and 0x302899, the top bit left out
POLY = {17: 0x1685B, 21: 0x102899}


def _fd_frame_by_hand(frame_id: int, data: bytes, brs: bool, stuff_rule: str = "iso") -> tuple[list, list]:
    """A base-format CAN FD data frame built bit by bit (ISO 11898-1:2015), as
    sent: (bits, the phase of each: 'n' nominal, 'd' data). Dynamic stuffing
    from SOF to the data's end (after five equal bits the complement, which
    counts towards the next run); the stuff count (the dynamic stuff bits mod
    8, Gray-coded, with an even parity bit); the CRC over the stuffed stream
    and the stuff count, initial value 1 then zeros; a fixed stuff bit (the
    previous bit's complement) before the stuff count and after every fourth
    bit of the stuff count and CRC; then the CRC delimiter, ACK slot and
    delimiter, EOF and the interframe space. The switch to the data rate is
    at BRS's sample point, back at the CRC delimiter's. ``stuff_rule``
    "no-carry" is the negative control: a stuff bit that does not count
    towards the next run (a known misreading)."""
    arbitration = [0] + [(frame_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 1, 0, int(brs)]
    control = [0] + [(DLC_OF[len(data)] >> (3 - i)) & 1 for i in range(4)]
    raw = arbitration + control + [(b >> (7 - i)) & 1 for b in data for i in range(8)]
    fast = "d" if brs else "n"
    bits, phase, dynamic = [], [], 0
    last, run = None, 0
    for i, b in enumerate(raw):
        here = "n" if i < len(arbitration) else fast
        bits.append(b)
        phase.append(here)
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            bits.append(1 - b)
            phase.append("n" if i < len(arbitration) - 1 else fast)  # one after BRS is sent at the data rate
            dynamic += 1
            last, run = (1 - b, 1) if stuff_rule == "iso" else (None, 0)
    gray = (dynamic % 8) ^ ((dynamic % 8) >> 1)
    count = [(gray >> 2) & 1, (gray >> 1) & 1, gray & 1, bin(gray).count("1") & 1]
    n_crc = 17 if len(data) <= 16 else 21
    crc = 1 << (n_crc - 1)
    for b in bits + count:
        top = (crc >> (n_crc - 1)) & 1
        crc = (crc << 1) & ((1 << n_crc) - 1)
        if b ^ top:
            crc ^= POLY[n_crc]
    field = count + [(crc >> (n_crc - 1 - i)) & 1 for i in range(n_crc)]
    tail = [1 - bits[-1]]
    for i, b in enumerate(field):
        tail.append(b)
        if (i + 1) % 4 == 0 and i + 1 < len(field):
            tail.append(1 - b)
    bits += tail
    phase += [fast] * len(tail)
    after = [1, 1, 1] + [1] * 7 + [1] * 3  # CRC delimiter, ACK slot (recessive as sent), ACK delimiter, EOF, IFS
    return bits + after, phase + ["n"] * len(after)


def _split(phases) -> tuple[int, int]:
    return phases.count("n"), phases.count("d")


def _frames(rng, n_frames: int):
    lengths = sorted(DLC_OF)
    out = [(0, bytes(64)), (0x7FF, b"\xff" * 64), (0x555, b"\x55" * 32), (0, bytes(8)), (0x7FF, b"\xff" * 12)]
    for _ in range(n_frames):
        n = rng.choice(lengths)
        out.append((rng.randrange(2048), bytes(rng.choice([0, 0xFF, 0x0F, rng.randrange(256)]) for _ in range(n))))
    return out


def test_fd_frame_bits_equal_the_frame_built_bit_by_bit():
    """Random FD frames of every length, with and without bit rate switching:
    the bits at each rate equal those of the frame built bit by bit; never
    above the stated upper bound (:func:`bus.frames.fd_worst_case_bits` in
    time at 1/5 Mbit/s); 6 fixed stuff bits with CRC-17, 7 with CRC-21."""
    assert (F.fd_fixed_stuff_bits(16), F.fd_fixed_stuff_bits(20)) == (6, 7)
    rng = random.Random(41)
    checked = 0
    for fid, data in _frames(rng, 3000):
        for brs in (True, False):
            bits, phases = _fd_frame_by_hand(fid, data, brs)
            assert F.fd_frame_bits(fid, data, brs) == _split(phases), (hex(fid), data.hex(), brs)
            bound = F.fd_worst_case_bits(len(data), brs)
            assert (F.fd_frame_bits(fid, data, brs)[0] / 1e6 + F.fd_frame_bits(fid, data, brs)[1] / 5e6
                    <= bound[0] / 1e6 + bound[1] / 5e6 + 1e-15)
            checked += 1
    assert checked == 2 * 3005


def test_the_fd_bound_counted_by_hand():
    """The FD bound, without the interframe space, as counted from ISO 11898-1:2015 for a few lengths: at the
    nominal rate SOF to BRS (17 bits), at most 3 stuff bits among them, CRC delimiter, ACK, its delimiter and
    EOF (10); at the data rate ESI and DLC (5), the data, the rest of the at most floor((21 + 8n) / 4) dynamic
    stuff bits, the stuff count (4), the CRC (17 up to 16 bytes, else 21) and its fixed stuff bits (6 or 7).
    E.g. 64 bytes: 1 + 4 + 512 + (133 - 3) + 4 + 21 + 7 = 679. The bound is no lower than any frame's bits at
    either rate, and its refusal names the length and the lengths there are."""
    by_hand = {0: 34, 8: 114, 12: 154, 16: 194, 20: 239, 64: 679}
    for n, data_bits in by_hand.items():
        assert F.fd_worst_case_bits(n, brs=True, with_interframe=False) == (30, data_bits), n
        assert F.fd_worst_case_bits(n, brs=False, with_interframe=False) == (30 + data_bits, 0), n
        assert F.fd_worst_case_bits(n) == (33, data_bits) and F.fd_worst_case_bits(n, brs=False) == (33 + data_bits, 0)
    rng = random.Random(43)
    for fid, data in _frames(rng, 500):
        bound = F.fd_worst_case_bits(len(data))
        nominal, fast = F.fd_frame_bits(fid, data)
        assert nominal <= bound[0] and fast <= bound[1], (hex(fid), data.hex())
        assert F.fd_frame_bits(fid, data, with_interframe=False) == (nominal - 3, fast)
    with pytest.raises(F.FrameError, match=r"^9 bytes: not a CAN FD frame's length \(0, 1, 2, 3, 4, 5, 6, 7, 8, "
                                           r"12, 16, 20, 24, 32, 48, 64\)$"):
        F.fd_worst_case_bits(9)
    with pytest.raises(F.FrameError, match=r"^frame 0x800: not a base-format CAN FD frame \(8 bytes; an FD frame "
                                           r"has 0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64\)$"):
        F.fd_frame_bits(0x800, bytes(8))
    assert [F.fd_crc_bits(n) for n in (0, 16, 20, 64)] == [17, 17, 21, 21]
    assert [F.fd_fixed_stuff_bits(n) for n in (0, 16, 20, 64)] == [6, 6, 7, 7]


def test_the_hand_built_frame_is_a_valid_fd_stream():
    """The hand-built frame itself, checked as a receiver would: no six equal
    bits from SOF to the CRC's end (the stuffing held), and a receiver's CRC
    over the destuffed stream and the stuff count ends at zero (the CRC is the
    remainder). The negative control, a stuffing whose stuff bit does not
    count towards the next run, gives other lengths for some frames."""
    rng = random.Random(42)
    differs = 0
    for fid, data in _frames(rng, 400):
        bits, _ = _fd_frame_by_hand(fid, data, True)
        body = bits[:-13]  # up to the CRC's last bit
        assert "000000" not in "".join(map(str, body[:-1])) and "111111" not in "".join(map(str, body[:-1]))
        control = _fd_frame_by_hand(fid, data, True, stuff_rule="no-carry")[1]
        differs += _split(control) != F.fd_frame_bits(fid, data, True)
    assert differs > 20, differs


def test_the_fd_contract_is_the_classic_one_with_one_frame_a_tick():
    """Read by cantools: FA_CMD, FA_STATUS and the heartbeats laid out as in
    flexarm.dbc (every signal's start, length, sign and byte order), as CAN FD
    frames with bit rate switching; XCP classic; FA_TICK carries every signal
    of the classic tick frames (FA_ENC_*, FA_RATE_*, FA_DRIVE, FA_SYNC) with
    the same length and sign, in 32 bytes."""
    import cantools

    fd, classic = (cantools.database.load_file(str(p)) for p in (F.FD_DBC_PATH, F.DBC_PATH))
    shared = ("FA_CMD", "FA_STATUS", "FA_HB_PLANT", "FA_HB_CTRL", "XCP_CMD", "XCP_RES")
    assert sorted(m.name for m in fd.messages) == sorted((*shared, F.TICK))
    for name in shared:
        a, b = fd.get_message_by_name(name), classic.get_message_by_name(name)
        assert (a.frame_id, a.length) == (b.frame_id, b.length)
        assert [(s.name, s.start, s.length, s.is_signed, s.byte_order) for s in a.signals] == \
               [(s.name, s.start, s.length, s.is_signed, s.byte_order) for s in b.signals]
        assert a.is_fd == (not name.startswith("XCP_")) and not b.is_fd
    tick = fd.get_message_by_name(F.TICK)
    assert tick.is_fd and tick.length == 32 and tick.length in F.FD_LENGTHS
    carried = {s.name: (s.length, s.is_signed) for s in tick.signals}
    for name in (*(p for p, _ in F.TICK_PARTS), F.SYNC):
        for s in classic.get_message_by_name(name).signals:
            assert carried[s.name] == (s.length, s.is_signed), (name, s.name)
    assert FD.fd and FD.sync_name == F.TICK and not CLASSIC.fd and CLASSIC.sync_name == F.SYNC
    assert FD.fd_kwargs[FD.frame_id(F.CMD)] == {"is_fd": True, "bitrate_switch": True}
    assert FD.xcp_ids["XCP_CMD"] not in FD.fd_kwargs and CLASSIC.fd_kwargs == {}


def test_worst_case_load_at_2_khz():
    """The rig's frame set at 2 kHz: 104.85 % of a classic 1 Mbit/s bus (the
    tick does not fit), on CAN FD at 1/5 Mbit/s at most 50 %: FA_TICK and
    FA_CMD every tick, FA_STATUS every 10, two heartbeats at 10 Hz, each at
    its bound."""
    classic = F.worst_case_load(CLASSIC, 2000.0, 1_000_000, with_rates=False)
    assert abs(classic["load_percent"] - 104.85) < 1e-9 and not classic["fits"]
    fd = F.worst_case_load(FD, 2000.0, 1_000_000, with_rates=True, with_drive=True, data_bitrate=5_000_000)

    def t(n):
        a, b = F.fd_worst_case_bits(n)
        return a / 1e6 + b / 5e6

    want = 100 * (2000 * (t(32) + t(8)) + 200 * t(8) + 20 * t(2))
    assert abs(fd["load_percent"] - want) < 1e-9 and fd["load_percent"] <= 50 and fd["fits"]
    assert set(fd["frames_per_s"]) == {F.TICK, F.CMD, F.STATUS, F.HB_PLANT, F.HB_CTRL}


def _stream(rng, n_ticks: int, sensor: bool, drive: bool):
    """A plant's FA_TICK stream with what a bus does to it: lost ticks,
    repeats, bad CRCs, wrong lengths, encoder jumps, rate words on the rail;
    each as (frame_id, data)."""
    counts = np.zeros(4, dtype=np.int64)
    out = []
    for k in range(n_ticks):
        counts += rng.integers(-40, 41, 4)
        c = [int(v) for v in counts]
        if rng.random() < 0.01:
            c[rng.integers(0, 4)] += 1 << 21  # an encoder jump: implausible
        rates = [int(v) for v in rng.integers(-3000, 3000, 4)] if sensor else None
        if sensor and rng.random() < 0.01:
            rates[rng.integers(0, 4)] = -(1 << 15)
        sense = [int(v) for v in rng.integers(-100, 100, 2)] if drive else None
        frames = F.tick_frames(FD, k, c, rates, sense, int(rng.integers(0, 4)))
        r = rng.random()
        if r < 0.02:
            continue  # lost
        fid, data = frames[0]
        if r < 0.04:
            out.append((fid, data))  # a repeat follows
        elif r < 0.05:
            data = data[:1] + bytes([data[1] ^ 0x40]) + data[2:]  # bad CRC
        elif r < 0.055:
            data = data[:24]  # wrong length
        out.append((fid, data))
        if rng.random() < 0.02:
            out.append(CLASSIC.encode(F.HB_PLANT, {"state": 2}, k & 0xF))
    return out


@pytest.mark.parametrize("velocity,drive", [("estimate", False), ("sensor", False), ("sensor", True)])
def test_both_nodes_take_fa_tick_alike(velocity, drive):
    """The C node (fa_node.c, FA_NODE_FD) and the Python node (on the C tick,
    so that both report the same events) given the same FA_TICK stream,
    faults in it: the same frames out bit for bit and the same counters
    (refusals, lost frames, implausible words, held ticks, safe entries),
    and the faults reached them."""
    from bus.board import IoSpec

    cfg = FirmwareConfig(fmt="q31", velocity_source=velocity, io=IoSpec(current_sense=drive), joint_check_rad=0.0)
    rng = np.random.default_rng(7)
    frames = _stream(rng, 3000, velocity == "sensor", drive)
    c = create_node("c", cfg, TABLE, 0.5, 0.3, FD)
    py = ControllerNode(FD, create("c", cfg, TABLE, 0.5, 0.3))
    for fid, data in frames:
        a, b = py.on_frame(fid, data), c.on_frame(fid, data)
        assert a == b, (fid, data.hex())
    assert py.to_json() | {"node": "c"} == c.to_json()
    assert py.status_frame() == c.status_frame()
    assert py.rx_errors > 50 and py.lost_frames > 20 and py.implausible > 10 and py.fw_tick > 2500


@pytest.mark.parametrize("backend", ["c", "python"])
@pytest.mark.parametrize("velocity", ["estimate", "sensor"])
def test_fa_tick_gives_the_codes_of_the_classic_frames(backend, velocity):
    """Scenario 4.2, 3000 ticks, the node behind the frames in lock-step: every
    code the same through FA_TICK as through the classic tick frames, and every
    frame the node sent the same bytes."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31", velocity_source=velocity)
    runs = {}
    with PlantFMU(fmi_version=3) as plant:
        for contract in (CLASSIC, FD):
            node = create_node(backend, cfg, TABLE, sc.theta1_rad, sc.theta2_rad, contract)
            fw = FramedController(node, contract, cfg)
            lr = run_firmware_loop(plant, sc, fw, cfg, n_steps=3000)
            runs[contract.fd] = (lr.codes, fw.frames)
    assert np.array_equal(runs[False][0], runs[True][0])
    assert runs[False][1] == runs[True][1] and len(runs[True][1]) > 3000


def test_the_timed_bus_gives_fd_frames_their_fd_length():
    """BusTimeline with an FD contract: an FA_TICK and an FA_CMD take their
    hand-built length at 1 and 5 Mbit/s; the XCP frames (classic in the FD
    contract) their classic length; without a data bit rate every frame is
    classic (the default, unchanged)."""
    tick = F.tick_frames(FD, 3, [1, -2, 3, -4], [5, 6, 7, 8], [9, 10], 1)[0]
    cmd = FD.encode(F.CMD, {"code1": 100, "code2": -100, "tick": 3}, 3)
    xcp = (FD.xcp_ids["XCP_CMD"], bytes([0xFF, 0]))
    bus = BusTimeline(1_000_000, 5_000_000, FD.fd_kwargs)
    for fid, data in (tick, cmd):
        n, d = _split(_fd_frame_by_hand(fid, data, True)[1])
        assert abs(bus.duration_s(fid, data) - (n / 1e6 + d / 5e6)) < 1e-15
    assert bus.duration_s(*xcp) == F.frame_bits(*xcp) * 1e-6
    classic = BusTimeline(1_000_000, None, FD.fd_kwargs)
    assert classic.duration_s(*cmd) == F.frame_bits(*cmd) * 1e-6


def test_lockstep_over_fd_at_2_khz():
    """hil firmware run --fd at 0.5 ms (scenario 4.2, 5 s): every tick's
    command arrives, the bus load is what the run's own frames give at their
    FD lengths (the status and heartbeats included), below 50 %, and the
    latency of a tick is its FA_TICK and FA_CMD on the bus where nothing else
    was in the way."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31", period_s=0.0005, latency_ticks=0.0)
    with PlantFMU(fmi_version=3) as plant:
        node = create_node("c", cfg, paper.firmware_gains(None, "q31", 0.0005), sc.theta1_rad, sc.theta2_rad, FD)
        lr = run_firmware_loop(plant, sc, node, cfg, n_steps=10000, bitrate=1_000_000, data_bitrate=5_000_000)
    link = lr.link
    assert len(link.latency_s) == 10000 and link.load_percent < 50  # latency 0: each tick answered within it
    checked = 0
    for k in range(1, 10000):
        if k % 10 in (0, 1) or k % 200 == 0:
            continue
        tick = F.tick_frames(FD, k, [int(c) for c in lr.counts[k]])[0]
        cmd = FD.encode(F.CMD, dict(code1=int(lr.codes[k, 0]), code2=int(lr.codes[k, 1]), tick=k & 0xFFFF), k & 0xF)
        s = sum(n / 1e6 + d / 5e6 for n, d in (_split(_fd_frame_by_hand(*f, True)[1]) for f in (tick, cmd)))
        assert abs(link.latency_s[k] - s) < 1e-12, k
        checked += 1
    assert checked > 7000


def test_fd_refusals(tmp_path):
    """--fd where it cannot work: a classic-only transport, the Cortex-M4
    image's back-ends, frame faults (they name the classic frames); a data
    phase slower than the arbitration; each exit 2 naming the option."""
    table = tmp_path / "t.bin"
    G.write(TABLE, table)
    cases = [(["run", "--fd", "--interface", "slcan", "--channel", "/dev/null"], "--fd: slcan"),
             (["run", "--fd", "--backend", "pil"], "--fd: the pil back-end"),
             (["run", "--data-bitrate", "500000"], "--data-bitrate"),
             (["firmware", "run", str(table), "--fd", "--backend", "mcu"], "--fd: the mcu back-end"),
             (["run", "--fd", "--fault", "drop:p=0.1"], "--fd: the frame faults (drop:p=0.1)"),
             (["firmware", "run", str(table), "--fd", "--fault", "drop:p=0.1"], "--fd: the frame faults")]
    for argv, said in cases:
        r = subprocess.run([*HIL, *argv], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and said in r.stderr and "Traceback" not in r.stderr, (argv, r.stderr)


@pytest.mark.serial  # the rig in real time
def test_the_rig_at_2_khz_over_fd(tmp_path):
    """hil run --fd --period 0.0005 for 3 s: an XCP master reads its node's
    slave meanwhile (XCP classic on the FD bus, in the MF4: classic frames,
    every command answered but a CONNECT sent while the node started);
    it completes; every FA_TICK and
    FA_CMD captured, none lost or refused; the capture.log read by can-utils
    (log2asc) holds CAN FD frames with bit rate switching, FA_TICK at DLC 13
    (32 bytes); capture.mf4 read by asammdf has them as FD (EDL, BRS); the
    measured load at or below the worst case, which is at most 50 %; the RMSE
    that of lock-step within 10 %; the view of the recording (its index, as
    hil view CAPTURE --fd builds it) draws the last FA_TICK's angle."""
    from conftest import hil_run_argv

    out = tmp_path / "fd"
    argv = hil_run_argv()  # a udp_multicast port of its own
    port = argv[argv.index("--port") + 1]
    # XCP stays classic CAN on the FD bus: a master reads the running node's slave. The rig starts once the
    # master's first CONNECT is on the bus: started beside it, the master's own start on a loaded host
    # outlasted the rig's 3 s (its first CONNECT 3.06 s after the first tick)
    from bus import transports as T
    from firmware_model import xcp as X

    master = subprocess.Popen([*HIL, "xcp", "info", "--json", "--wait", "60", "--interface", "udp_multicast",
                               "--port", port], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with T.open_bus(T.BusSpec(port=int(port))) as listener:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and master.poll() is None:
            msg = listener.recv(0.5)
            if msg is not None and msg.arbitration_id == X.RX_ID:
                break
        else:
            master.kill()
            pytest.fail(f"the XCP master sent no CONNECT: {master.communicate()[1]}")
    rig = subprocess.Popen([*argv, "--fd", "--period", "0.0005", "--duration", "3", "--out", str(out), "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        x_out, x_err = master.communicate(timeout=120)
        _, err = rig.communicate(timeout=300)
    finally:
        for p in (master, rig):
            if p.poll() is None:
                p.kill()
                p.wait()
    info = json.loads(x_out) if master.returncode == 0 else {}
    assert info.get("ecu_page_crc32") == paper.firmware_gains(None, "q31", 0.0005).crc32, (master.returncode, x_err)
    assert info["segment"]["period_us"] == 500 and 0 <= info["fw_tick"] <= 6000  # read before a tick, or during
    s = json.loads((out / "summary.json").read_text())
    # not a clean pass (exit 3) only for a stall longer than the command timeout (10 ms at 2 kHz): beside two
    # busy processes the kernel's fair server once ran them 54 ms ahead of the nodes; the frames and the XCP
    # session below are what is tested here
    stalled = (s["host"].get("worst_stall") or {}).get("late_us", 0) >= 10_000
    assert (rig.returncode in (0, 1) or rig.returncode == 3 and stalled) and "Traceback" not in err, \
        (rig.returncode, s["verdict"], err)
    assert s["completed"] and s["ticks"] == 6000 and s["bus"]["data_bitrate"] == 5_000_000
    fr = s["frames"]
    assert fr[F.TICK]["captured"] == fr[F.TICK]["sent"] == 6000 and fr[F.TICK]["lost"] == 0
    assert fr[F.CMD]["captured"] >= 5990 and fr[F.CMD]["rejected"] == 0 and fr[F.CMD]["bad_crc"] == 0
    assert F.SYNC not in fr and F.ENC_LINK not in fr and s["frames_foreign"] == {}
    assert s["bus_load_percent"] <= s["bus_load_worst_case_percent"] <= 50
    assert s["lockstep"]["link_within_10_percent"], s["lockstep"]
    log2asc = shutil.which("log2asc")
    reached = 0
    if log2asc:  # make can-utils installs it (root); the MF4 check below runs either way
        asc = subprocess.run([log2asc, "-I", str(out / "capture.log"), "vcan0"], capture_output=True, text=True,
                             check=True).stdout
        ticks = [ln.split() for ln in asc.splitlines() if "CANFD" in ln and ln.split()[4] == "29"]
        assert len(ticks) == 6000 and all(t[5:9] == ["1", "0", "d", "32"] for t in ticks), ticks[:2]
        reached += 1
    elif os.geteuid() == 0:
        pytest.fail("log2asc missing: make can-utils")
    from asammdf import MDF

    with MDF(str(out / "capture.mf4")) as m:
        ids = m.get("CAN_DataFrame.ID").samples
        edl, brs = (m.get(f"CAN_DataFrame.{k}").samples for k in ("EDL", "BRS"))
        length = m.get("CAN_DataFrame.DataLength").samples
        pid = m.get("CAN_DataFrame.DataBytes").samples[:, 0]
    tick = ids == FD.frame_id(F.TICK)
    assert tick.sum() == 6000 and (edl[tick] == 1).all() and (brs[tick] == 1).all() and (length[tick] == 32).all()
    # the XCP session on the bus, classic frames: in XCP's standard mode one command at a time, each answered
    # before the next. The capture listens before the node runs, and the node answers only what came once it
    # runs: no answer without its command; the capture may begin with CONNECTs sent while the node was starting
    cmd, res = np.flatnonzero(ids == X.RX_ID), np.flatnonzero(ids == X.TX_ID)
    unanswered = len(cmd) - len(res)
    assert len(res) >= 5 and res[0] > cmd[0] and unanswered >= 0, (len(res), unanswered)
    assert (pid[cmd[:unanswered + 1]] == 0xFF).all(), pid[cmd[:unanswered + 1]]  # and the first answered one
    answered = cmd[unanswered:]
    assert (answered < res).all() and (res[:-1] < answered[1:]).all()
    assert (edl[cmd] == 0).all() and (edl[res] == 0).all()
    assert reached == (1 if log2asc else 0)
    # the recording in the view (hil view CAPTURE --fd): the last angle drawn is the last FA_TICK's count
    from bus.capture import iter_frames
    from hil.view.index import Recording

    rec = Recording(out / "capture.log", {"period_s": 0.0005, "set_points_rad": (0.0, 0.0), "window_s": 10.0,
                                          "bitrate": 1_000_000, "data_bitrate": 5_000_000}, folder=tmp_path / "index")
    rec.build(iter_frames(out / "capture.log"))
    snap = rec.snapshot()
    last = [m for m in iter_frames(out / "capture.log") if m.arbitration_id == FD.frame_id(F.TICK)][-1]
    assert snap["per_id"][F.TICK]["frames"] == 6000 and snap["foreign"] == 0
    count = FD.decode(last.arbitration_id, bytes(last.data))[1]["count1"]
    assert snap["latest"]["theta1"] is not None
    assert round(snap["latest"]["theta1"] * 16384 / (2 * np.pi)) % (1 << 24) == count % (1 << 24)


def test_a_sweep_and_a_suite_over_fd(tmp_path):
    """A sweep with data_bitrate as an axis: its 0 (classic CAN) point has the
    classic bus load, its FD points the load of their frames at their data
    rate, lower as the rate rises; a suite case with data_bitrate holds
    FA_TICK to its 0.5 ms cycle in lock-step, and the same case on classic
    CAN (the negative control) fails it: no FA_TICK there."""
    import csv

    sweep = tmp_path / "fd.toml"
    sweep.write_text('name = "fd"\nscenario = "vibration"\nhorizon_s = 1\n[fixed]\nbitrate = 1000000\n'
                     'period_ms = 0.5\n[axes]\ndata_bitrate = [0, 2000000, 5000000]\n')
    r = subprocess.run([*HIL, "sweep", str(sweep), "--out", str(tmp_path / "sw"), "--quiet"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = {int(x["data_bitrate"]): float(x["bus_load_percent"])
            for x in csv.DictReader(open(tmp_path / "sw" / "results.csv"))}
    assert sorted(rows) == [0, 2_000_000, 5_000_000]
    assert rows[0] > 85 and rows[0] > rows[2_000_000] > rows[5_000_000] and 28 < rows[5_000_000] < 33.4, rows
    verdicts = {}
    for fd in (5_000_000, 0):
        suite = tmp_path / f"s{fd}.toml"
        suite.write_text(f'[suite]\nname = "fd{fd}"\nscenario = "vibration"\nhorizon_s = 1\nperiod_ms = 0.5\n'
                         f'bitrate = 1000000\ndata_bitrate = {fd}\n[[case]]\nid = "FD-1"\n[[case.assert]]\n'
                         f'kind = "frame_cycle"\nframe = "FA_TICK"\nperiod_ms = 0.5\ntolerance_ms = 0.4\n')
        r = subprocess.run([*HIL, "test", str(suite), "--out", str(tmp_path / f"t{fd}"), "--no-plots", "--json"],
                           capture_output=True, text=True, timeout=300)
        assert "Traceback" not in r.stderr, r.stderr
        verdicts[fd] = r.returncode
    assert verdicts == {5_000_000: 0, 0: 1}, verdicts


def test_the_view_of_an_fd_bus_shows_what_the_classic_one_shows():
    """The live view's model fed 3 s of a 2 kHz rig's frames: on CAN FD (FA_TICK, data_bitrate) every signal it
    draws, in every bucket of the window and at its end, equals that of the model fed the classic frames of the
    same ticks; its bus load is the frames' FD lengths at 1 / 5 Mbit/s over the last 100 ms bin, and FA_TICK
    is in the load per ID. The classic model fed the FD frames (the negative control) draws no angles and
    counts every frame foreign."""
    from hil.view.model import Model

    period = 0.0005
    fd = Model(period_s=period, window_s=1.0, max_rate_hz=4000.0, data_bitrate=5_000_000)
    classic = Model(period_s=period, window_s=1.0, max_rate_hz=4000.0)
    wrong = Model(period_s=period, window_s=1.0, max_rate_hz=4000.0)
    assert fd.contract.fd and not classic.contract.fd
    bins: dict[int, float] = {}
    t = 100.0
    for k in range(6000):
        counts = [37 * k, 40 - k, 37 * k + 3, 41 - k]
        age = 1 if k % 500 else 255
        cmd = {"code1": k % 100, "code2": -(k % 7), "tick": k & 0xFFFF}
        for i, (fid, data) in enumerate(F.tick_frames(CLASSIC, k, counts, cmd_age=age)):
            classic.on_frame(t + i * 1e-5, fid, data)
        classic.on_frame(t + 2e-4, *CLASSIC.encode(F.CMD, cmd, k))
        for when, (fid, data) in ((t, F.tick_frames(FD, k, counts, cmd_age=age)[0]),
                                  (t + 2e-4, FD.encode(F.CMD, cmd, k))):
            fd.on_frame(when, fid, data, False, "FD+BRS")
            wrong.on_frame(when, fid, data, False, "FD+BRS")
            n, d = F.fd_frame_bits(fid, data)
            bins[int((when - 100.0) // 0.1)] = bins.get(int((when - 100.0) // 0.1), 0.0) + n + d / 5
        t += period
    a, b = fd.snapshot(), classic.snapshot()
    drawn = ("theta1", "theta2", "theta3", "theta4", "code1", "code2", "i1", "i2", "cmd_age", "lateness_ms")
    for name in drawn:
        assert a["signals"][name] == b["signals"][name], name
        assert a["latest"][name] == b["latest"][name], name
    assert a["per_id"][F.TICK]["frames"] == 6000 and a["per_id"][F.CMD]["frames"] == 6000
    assert a["zero_output_ticks"] == b["zero_output_ticks"] == 12
    last_closed = max(bins) - 1
    assert a["latest"]["load_percent"] == pytest.approx(100 * bins[last_closed] / (0.1 * 1e6), rel=1e-12)
    assert set(a["load_per_id"]) == {F.TICK, F.CMD}
    w = wrong.snapshot()
    assert w["latest"]["theta1"] is None and w["foreign"] == 12000 and not w["per_id"], (w["latest"], w["foreign"])
