"""The controller node, Python (firmware_model/node.py) and C (fa_node.c),
through the rig's frames in lock-step: the same codes as the firmware without
frames, the same frames as each other bit for bit, and the same refusals."""

import random

import numpy as np
import pytest

from bus import frames as F
from firmware_model import gains as G
from firmware_model.backends import create
from firmware_model.cref import CNode
from firmware_model.firmware import FirmwareConfig
from firmware_model.node import ControllerNode
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.lockstep import FramedController, run_firmware_loop
from firmware_model.backends import create_node
from plant_fmu.fmu import PlantFMU

CONTRACT = F.Contract()
K_AUG = paper.K_AUG


def table(fmt):
    return K_AUG if fmt == "float64" else G.quantize(K_AUG, fmt)


@pytest.mark.parametrize("fmt,velocity,latency", [("q31", "estimate", 1.0), ("q15", "sensor", 0.35),
                                                  ("float32", "estimate", 2.0)])
def test_framed_loop_gives_the_codes_of_the_direct_loop(fmt, velocity, latency):
    """Scenario 4.2, 4000 ticks: the words through FA_ENC_* / FA_RATE_* /
    FA_SYNC (24-bit counts extended again), the codes back through FA_CMD:
    every code and every plant state equal to the loop without frames."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=latency, velocity_source=velocity)
    with PlantFMU(fmi_version=3) as plant:
        direct = run_firmware_loop(plant, sc, create("c", cfg, table(fmt)), cfg, n_steps=4000)
        node = ControllerNode(CONTRACT, create("python", cfg, table(fmt), sc.theta1_rad, sc.theta2_rad))
        framed = run_firmware_loop(plant, sc, FramedController(node, CONTRACT), cfg, n_steps=4000)
    assert direct.completed and framed.completed
    assert np.array_equal(direct.codes, framed.codes)
    assert np.array_equal(direct.run.x, framed.run.x)
    assert node.rx_errors == node.missed_ticks == node.lost_frames == 0


def _hostile(frames, rng):
    """The plant's frames with faults mixed in: flipped bits, repeats, short
    frames, unknown IDs, dropped encoder frames, the controller's own frames,
    and bursts of 8 to 40 lost link-encoder frames (safe state and re-arm)."""
    out = []
    burst = 0
    for fid, data in frames:
        if fid == CONTRACT.frame_id(F.ENC_LINK):
            if burst == 0 and rng.random() < 0.004:
                burst = rng.randrange(8, 40)
            if burst:
                burst -= 1
                continue
        r = rng.random()
        if r < 0.03:
            bad = bytearray(data)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            out.append((fid, bytes(bad)))
        elif r < 0.05:
            out += [(fid, data), (fid, data)]  # a repeat: the second is stale
        elif r < 0.06:
            out.append((fid, data[:-1]))
        elif r < 0.07 and fid != CONTRACT.frame_id(F.SYNC):
            continue  # lost
        elif r < 0.08:
            out += [(0x555, data), CONTRACT.encode(F.CMD, dict(code1=1, code2=2, tick=3), 0), (fid, data)]
        else:
            out.append((fid, data))
    return out


@pytest.mark.parametrize("native", ["c", "pil"])
@pytest.mark.parametrize("fmt,velocity", [("q31", "estimate"), ("q15", "sensor"), ("float32", "sensor"),
                                          ("float64", "estimate")])
def test_c_node_sends_the_python_nodes_frames_bit_for_bit(fmt, velocity, native):
    """A recorded closed loop's plant frames, faults mixed in, into both
    nodes (the Python node on the C tick, so that both report the same
    events): every FA_CMD and FA_STATUS byte equal, the counters equal. The
    C node is the host build (c) or the Cortex-M4 build on the emulated core
    (pil). The stream is replayed open loop: once a node's commands differ
    from the recording's (held words, the safe state), the recorded
    deflections no longer follow its commands, which its joint check must
    see. The fixed-point cases keep the check on, the float cases turn it
    off so that the hold and re-arm rules see long runs."""
    sc = S.load("vibration")
    joint = fmt in ("q31", "q15")
    cfg = FirmwareConfig(fmt=fmt, velocity_source=velocity, joint_check_rad=0.015 if joint else 0.0)
    rec = ControllerNode(CONTRACT, create("c", cfg, table(fmt), sc.theta1_rad, sc.theta2_rad))
    framed = FramedController(rec, CONTRACT)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, framed, cfg, n_steps=3000)
    assert lr.completed
    sent = []
    for k, (counts, rates) in enumerate(zip(lr.counts, lr.rates if lr.rates is not None else [None] * len(lr.counts))):
        sent += F.tick_frames(CONTRACT, k, [int(c) for c in counts], None if rates is None else [int(r) for r in rates])
    stream = _hostile(sent, random.Random(fmt))
    py = ControllerNode(CONTRACT, create("c", cfg, table(fmt), sc.theta1_rad, sc.theta2_rad))
    c = create_node(native, cfg, table(fmt), sc.theta1_rad, sc.theta2_rad)
    n_cmd = 0
    for i, (fid, data) in enumerate(stream):
        a, b = py.on_frame(fid, data), c.on_frame(fid, data)
        assert a == b, f"frame {i} (0x{fid:03X} {data.hex()}): Python {a}, C {b}"
        n_cmd += sum(1 for f, _ in a if f == CONTRACT.frame_id(F.CMD))
    assert py.rx_errors > 50 and py.held_ticks > (20 if joint else 50) and py.lost_frames > 20
    assert py.safe_entries >= 3 and py.safe_ticks > 30
    assert (py.joint_faults > 2) if joint else py.joint_faults == 0
    assert 2500 < n_cmd < 3000
    assert py.to_json() | {"node": native} == c.to_json()
    assert py.status_frame() == c.status_frame()


@pytest.mark.parametrize("native", ["c", "pil"])
def test_a_waiting_plant_starts_a_new_session(native):
    """A second plant run against a controller kept running: its FA_HB_PLANT
    'waiting' resets the node, so that every frame it answers in the second
    run is the frame a node fresh from power-on answers (the Python node and
    the C node alike); without the heartbeat the integrators of the first run
    carry over and the answers differ. A 'running' heartbeat resets nothing."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(fmt="q31")
    framed = FramedController(ControllerNode(CONTRACT, create("c", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad)),
                              CONTRACT)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, framed, cfg, n_steps=400)
    run = []
    for k, counts in enumerate(lr.counts):
        run += F.tick_frames(CONTRACT, k, [int(c) for c in counts], None)

    def hb(state):
        return CONTRACT.encode(F.HB_PLANT, {"state": F.HEARTBEAT_STATES[state]}, 0)

    def nodes():
        return (ControllerNode(CONTRACT, create("c", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad)),
                create_node(native, cfg, table("q31"), sc.theta1_rad, sc.theta2_rad))

    ref = nodes()[0]
    fresh = [ref.on_frame(*f) for f in run]
    for between, same in ((["waiting"], True), (["running"], False), ([], False)):
        py, c = nodes()
        for f in run[: len(run) // 2] + [hb(s) for s in between]:
            assert py.on_frame(*f) == c.on_frame(*f)
        second = [py.on_frame(*f) for f in run]
        assert second == [c.on_frame(*f) for f in run], between
        assert (second == fresh) == same, between
        assert py.to_json() | {"node": native} == c.to_json()


@pytest.mark.parametrize("native", ["c", "pil"])
def test_both_nodes_answer_a_current_sense_stream_alike(native):
    """A recorded closed loop's frames with FA_DRIVE each tick (the drivers'
    read-back: the command of two ticks before, as at a latency of one
    tick), a driver stuck at code 200 from tick 1000 to 1100 and faults
    mixed in: both nodes send the same bytes and count the same, and the
    stuck driver is a drive fault (safe state, mode fault) in both."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(fmt="q31")
    rec = ControllerNode(CONTRACT, create("c", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad))
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, FramedController(rec, CONTRACT), cfg, n_steps=1500)
    sent = []
    for k, counts in enumerate(lr.counts):
        drive = (200, int(lr.codes[k - 2][1])) if 1000 <= k < 1100 else \
            (tuple(int(c) for c in lr.codes[k - 2]) if k >= 2 else (0, 0))
        sent += F.tick_frames(CONTRACT, k, [int(c) for c in counts], None, drive)
    stream = _hostile(sent, random.Random(7))
    py = ControllerNode(CONTRACT, create("c", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad))
    c = create_node(native, cfg, table("q31"), sc.theta1_rad, sc.theta2_rad)
    modes = set()
    for i, (fid, data) in enumerate(stream):
        a, b = py.on_frame(fid, data), c.on_frame(fid, data)
        assert a == b, f"frame {i} (0x{fid:03X} {data.hex()}): Python {a}, C {b}"
        modes.add(py.mode)
    assert py.drive_faults >= 1 and F.MODES["fault"] in modes
    assert py.to_json() | {"node": native} == c.to_json()
    assert py.status_frame() == c.status_frame()


def test_node_refusals():
    cfg = FirmwareConfig(fmt="q31")
    node = ControllerNode(CONTRACT, create("python", cfg, table("q31"), 1.0, 0.5))
    frames = F.tick_frames(CONTRACT, 0, [100, 200, 300, 400])
    for fid, data in frames[:-1]:
        assert node.on_frame(fid, data) == []
    bad_sync = bytes([frames[-1][1][0] ^ 0xFF]) + frames[-1][1][1:]
    assert node.on_frame(frames[-1][0], bad_sync) == [] and node.rx_errors == 1
    out = node.on_frame(*frames[-1])
    assert [CONTRACT.name_of(f) for f, _ in out] == [F.CMD]
    cmd = CONTRACT.decode(*out[0])[1]
    assert cmd["tick"] == 0 and cmd["alive"] == 0
    # the same tick again: every frame repeats its alive counter and is refused
    for fid, data in frames:
        assert node.on_frame(fid, data) == []
    assert node.rx_errors == 1 + len(frames)
    # tick 1 without its motor encoders: their words of tick 0 are held
    f1 = F.tick_frames(CONTRACT, 1, [100, 200, 300, 400])
    node.on_frame(*f1[0])
    out = node.on_frame(*f1[-1])
    assert CONTRACT.decode(*out[0])[1]["tick"] == 1 and node.held_ticks == 1 and node.missed_ticks == 0
    # tick 2 complete: a command, and the node counts the motor frame it lost
    for fid, data in F.tick_frames(CONTRACT, 2, [100, 200, 300, 400])[:-1]:
        node.on_frame(fid, data)
    out = node.on_frame(*F.tick_frames(CONTRACT, 2, [100, 200, 300, 400])[-1])
    assert CONTRACT.decode(*out[0])[1]["tick"] == 2 and node.lost_frames == 1
    st = CONTRACT.decode(*node.status_frame())[1]
    assert st["rx_error"] == 1 and st["rx_errors"] == node.rx_errors and st["fw_tick"] == 3 and st["held"] == 1
    assert st["mode"] == F.MODES["run"]
    assert CONTRACT.decode(*node.status_frame())[1]["rx_error"] == 0  # the flags are sticky for one status only
    # a SYNC before any words: a missed tick, no command
    fresh = ControllerNode(CONTRACT, create("python", cfg, table("q31"), 1.0, 0.5))
    assert fresh.on_frame(*frames[-1]) == [] and fresh.missed_ticks == 1


@pytest.mark.parametrize("backend", ["python", "c"])
def test_safe_state_and_rearm(backend):
    """hold_ticks 3, rearm_ticks 4. Ticks 0-9 normal; the link encoders lost
    from tick 10 to 19 (and the SYNC of tick 15: a lost SYNC counts as a
    tick); fresh again from tick 20. Held for ticks 10-12 (ages 1-3), safe
    from tick 13 (age 4): zero codes, integrators frozen; re-armed at the
    4th consecutive fresh tick, 23, where the tick runs again with the
    integrator it was frozen at."""
    cfg = FirmwareConfig(fmt="q31", hold_ticks=3, rearm_ticks=4)
    k = table("q31")
    if backend == "c":
        node = CNode(cfg, k, 1.0, 0.5)
    else:
        node = ControllerNode(CONTRACT, create("python", cfg, k, 1.0, 0.5))
    twin = create("python", cfg, k, 1.0, 0.5)  # the firmware alone, on the words the node should use
    counts = lambda t: [1000 + 3 * t, 2000 - 2 * t, 1010 + 3 * t, 1990 - 2 * t]
    codes, modes = {}, {}
    for t in range(30):
        for fid, data in F.tick_frames(CONTRACT, t, counts(t)):
            if fid == CONTRACT.frame_id(F.ENC_LINK) and 10 <= t < 20:
                continue
            if fid == CONTRACT.frame_id(F.SYNC) and t == 15:
                continue
            for ofid, odata in node.on_frame(fid, data):
                name, v = CONTRACT.decode(ofid, odata)
                if name == F.CMD:
                    codes[v["tick"]] = (v["code1"], v["code2"])
                else:
                    modes[t] = F.MODE_NAMES[v["mode"]]
    assert sorted(codes) == [t for t in range(30) if t != 15]
    for t in range(10):
        assert codes[t] == twin.tick(counts(t)), t
    for t in (10, 11, 12):  # the link counts of tick 9, the motor counts of now
        c = counts(t)
        assert codes[t] == twin.tick(counts(9)[:2] + c[2:]), t
    z_frozen = list(twin.z)
    for t in (13, 14, 16, 17, 18, 19, 20, 21, 22):
        assert codes[t] == (0, 0), t
    twin.rearm()
    assert twin.z == z_frozen
    for t in range(23, 30):
        assert codes[t] == twin.tick(counts(t)), t
    assert modes == {9: "run", 20: "safe"}  # the status frames with the 10th and the 20th command
    j = node.to_json()
    assert (j["held_ticks"], j["safe_ticks"], j["safe_entries"], j["mode"]) == (3, 9, 1, "run")


def test_status_flags_report_saturation():
    """A tiny I_max: every command clips; the status frame says so."""
    from bus.board import IoSpec

    cfg = FirmwareConfig(fmt="q31", io=IoSpec(i_max_a=50.0))
    for backend in ("python", "c"):
        node = ControllerNode(CONTRACT, create(backend, cfg, G.quantize(K_AUG, "q31"), 1.0, 0.5))
        frames = []
        for k in range(F.STATUS_EVERY_TICKS):
            for fid, data in F.tick_frames(CONTRACT, k, [0, 0, 0, 0]):
                frames += node.on_frame(fid, data)
        status = [CONTRACT.decode(f, d)[1] for f, d in frames if f == CONTRACT.frame_id(F.STATUS)]
        assert len(status) == 1 and status[0]["sat_output"] == 1, backend


@pytest.mark.parametrize("backend", ["python", "c"])
def test_implausible_sensor_words_are_refused(backend):
    """An encoder that jumps by 1000 counts at tick 10 and stays off by it
    (the default 50 rad/s allows 131 counts a tick at 14 bits, 1 ms, times
    the ticks since the frame's last good words): refused at ticks 10-13 as
    the allowance grows to 524, safe at tick 13 (held past hold_ticks 3),
    taken as it is in the safe state, re-armed at the 4th fresh tick. A rate
    word at its rail is refused too, and its words held. (The counts follow
    no command: the joint check is off.)"""
    cfg = FirmwareConfig(fmt="q31", hold_ticks=3, rearm_ticks=4, joint_check_rad=0.0)
    assert cfg.max_count_steps == (131, 131, 131, 131)
    k = table("q31")
    make = (lambda c: CNode(c, k, 1.0, 0.5)) if backend == "c" else \
        (lambda c: ControllerNode(CONTRACT, create("python", c, k, 1.0, 0.5)))
    node = make(cfg)
    codes = {}
    for t in range(25):
        counts = [1000 + 3 * t + (1000 if t >= 10 else 0), 2000, 1000 + 3 * t, 2000]
        for fid, data in F.tick_frames(CONTRACT, t, counts):
            for ofid, odata in node.on_frame(fid, data):
                if ofid == CONTRACT.frame_id(F.CMD):
                    v = CONTRACT.decode(ofid, odata)[1]
                    codes[v["tick"]] = (v["code1"], v["code2"])
    j = node.to_json()
    assert (j["implausible"], j["held_ticks"], j["safe_entries"], j["safe_ticks"]) == (4, 3, 1, 4), j
    assert all(codes[t] == (0, 0) for t in range(13, 17)) and codes[17] != (0, 0)
    rates_cfg = FirmwareConfig(fmt="q31", velocity_source="sensor", joint_check_rad=0.0)
    node = make(rates_cfg)
    for t in range(3):
        rates = [10, 10, 32767 if t == 2 else 10, 10]
        for fid, data in F.tick_frames(CONTRACT, t, [100, 200, 100, 200], rates):
            node.on_frame(fid, data)
    j = node.to_json()
    assert (j["implausible"], j["held_ticks"]) == (1, 1), j
