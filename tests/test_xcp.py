"""XCP on CAN (docs/how-to/xcp.md): the slave in the Python node, the C node and the
Cortex-M4 image bit for bit, hostile command streams that leave the loop
alone, pyxcp (a master nobody here wrote) over python-can's virtual bus and
the rig's udp_multicast, the switch across a tick, the A2L read back by
pya2ldb, the DAQ recording read back by asammdf."""

import contextlib
import json
import math
import random
import struct
import subprocess
import sys
import threading
import time
import zlib

import can
import numpy as np
import pytest

from conftest import free_port

from bus import frames as F
from firmware_model import gains as G
from firmware_model import xcp as X
from firmware_model.backends import create
from firmware_model.board.mcu import McuNode
from firmware_model.cref import CNode
from firmware_model.firmware import FirmwareConfig
from firmware_model.node import ControllerNode
from firmware_model.pil import PilNode
from hil.design import paper
from hil.engine import scenario as S
from hil.cli import main
from hil.engine.lockstep import FramedController, run_firmware_loop
from plant_fmu.fmu import PlantFMU

C = F.Contract()
K = paper.K_AUG
FORMATS = ("q31", "q15", "float32", "float64")


def table(fmt, scale=1.0):
    return G.quantize(K * scale, "q31" if fmt == "float64" else fmt)


def cmd(*b):
    return bytes(b)


def set_mta(address):
    return cmd(0xF6, 0, 0, 0) + struct.pack("<I", address)


def flash_commands(blob, page=1):
    out = [cmd(0xFF, 0), cmd(0xEB, 0x02, 0, page), set_mta(X.CAL_ADDR)]
    out += [cmd(0xF0, len(blob[i:i + 6])) + blob[i:i + 6] for i in range(0, len(blob), 6)]
    return out + [set_mta(X.CAL_ADDR), cmd(0xF3, 0, 0, 0) + struct.pack("<I", len(blob) - 4), cmd(0xEB, 0x01, 0, page)]


DAQ = [cmd(0xD6), cmd(0xD5, 0, 1, 0), cmd(0xD4, 0, 0, 0, 2), cmd(0xD3, 0, 0, 0, 0, 2), cmd(0xD3, 0, 0, 0, 1, 2),
       cmd(0xE2, 0, 0, 0, 0, 0), cmd(0xE1, 0xFF, 4, 0) + struct.pack("<I", X.MEAS_ADDR),
       cmd(0xE1, 0xFF, 1, 0) + struct.pack("<I", X.MEAS_ADDR + 4), cmd(0xE2, 0, 0, 0, 1, 0),
       cmd(0xE1, 0xFF, 4, 0) + struct.pack("<I", X.MEAS_ADDR + 8),
       cmd(0xE1, 0xFF, 3, 0) + struct.pack("<I", X.MEAS_ADDR + 32), cmd(0xE0, 0, 0, 0, 0, 0, 3, 0), cmd(0xDE, 1, 0, 0)]


def hostile(rng, n):
    """Commands a confused or hostile master sends: every PID of the set and
    unknown ones, every length 0..8, random bytes, addresses around the map's
    edges; never a SET_CAL_PAGE of the ECU page (that is a switch, tested apart)."""
    pids = list(X.CMD.values()) + [0x00, 0x42, 0xC0, 0xF1, 0xFA, 0xD0]
    edges = [X.CAL_ADDR - 1, X.CAL_ADDR, X.CAL_ADDR + 100, X.CAL_ADDR + 104, X.MEAS_ADDR - 3, X.MEAS_ADDR + 80,
             X.MEAS_ADDR + 84, 0, 0xFFFFFFFF, 0xFFFFFFFA]
    out = []
    for _ in range(n):
        pid = rng.choice(pids)
        body = bytearray(rng.randbytes(7))
        if rng.random() < 0.5:
            struct.pack_into("<I", body, 3, rng.choice(edges))
        if rng.random() < 0.3:
            body[0] = rng.randrange(0, 9)
        frame = (bytes([pid]) + bytes(body))[:rng.randrange(0, 9)]
        if frame[:1] == b"\xEB" and len(frame) > 1 and frame[1] & 0x01:
            frame = frame[:1] + bytes([frame[1] & ~0x01 & 0xFF]) + frame[2:]
        out.append(frame)
    return out


def nodes(fmt, tab):
    cfg = FirmwareConfig(fmt=fmt)
    return [ControllerNode(C, create("python", cfg, tab, 1.0, 0.5)),
            ControllerNode(C, create("c", cfg, tab, 1.0, 0.5)), CNode(cfg, tab, 1.0, 0.5), PilNode(cfg, tab, 1.0, 0.5)]


def sensor_stream(n_ticks, xcp_at):
    """Plant frames of n_ticks ticks with counts that move, and at tick k the
    XCP frames xcp_at[k] first."""
    out = []
    for k in range(n_ticks):
        out += [(X.RX_ID, c) for c in xcp_at.get(k, [])]
        out += F.tick_frames(C, k, [1000 + 3 * k, 500 + 2 * k, 1012 + 3 * k, 507 + 2 * k])
    return out


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_slave_is_the_same_in_python_c_and_on_the_cortex_m4(fmt):
    """A flash to page 1, the switch, a DAQ list of two ODTs at prescaler 3,
    then 600 hostile commands between ticks: every frame out of the Python
    node, the Python node over the C tick, the C node and the PIL image equal."""
    rng = random.Random(fmt)
    blob = G.to_binary(table(fmt, 1.3))
    stream = sensor_stream(120, {10: flash_commands(blob), 30: DAQ,
                                 **{k: hostile(rng, 15) for k in range(60, 100)}})
    ns = nodes(fmt, table(fmt))
    answers = [[n.on_frame(fid, d) for fid, d in stream] for n in ns]
    for other in answers[1:]:
        assert other == answers[0]
    flat = [f for a in answers[0] for f in a]
    dtos = [d for fid, d in flat if fid == X.TX_ID and d[0] in (0, 1)]
    assert len(dtos) >= 18  # the DAQ list ran from tick 30 (prescaler 3, two ODTs) until the hostile master
    status = [ns[0].to_json()] + [n.to_json() for n in ns[1:]]
    assert all(s | {"node": "x"} == status[0] | {"node": "x"} for s in status)
    assert status[0]["ecu_page"] == 1 and status[0]["switch_tick"] == 11



def structured(rng, n):
    """Commands of a master that follows the protocol but errs at its edges: whole DAQ configurations
    (FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE, START_STOP)
    with their counts, indices, sizes and addresses at and one past each limit, selections started and
    stopped by START_STOP_SYNCH in every mode, uploads, checksums, downloads and page commands at the
    edges of the map, seeds and keys in and out of order. Random bytes rarely reach the deep states of a
    DAQ configuration; these do, in every order."""
    A, M = X.CAL_ADDR, X.MEAS_ADDR
    one = lambda *xs: rng.choice(xs)  # noqa: E731
    le16 = lambda v: struct.pack("<H", v)  # noqa: E731
    q_ = lambda: one(0, 0, 1, 1, 2, 3, X.MAX_DAQ - 1, X.MAX_DAQ, 0xFFFF, 0x0100)  # noqa: E731
    addr = lambda: struct.pack("<I", one(A, A + 1, A + 100, A + 101, A - 1, M, M + 8, M + 32, M + 77,  # noqa: E731
                                         M + 80, M + 81, M + 84, M - 1, 0, 0xFFFFFFFF))
    daq_config = []
    n_lists = one(1, 2, 2, 3, X.MAX_DAQ)
    daq_config += [cmd(0xD6), cmd(0xD5, 0) + le16(n_lists)]
    for q in range(n_lists):
        daq_config.append(cmd(0xD4, 0) + le16(q) + bytes((one(1, 2, 2, 3),)))
    for q in range(n_lists):
        for odt in range(one(1, 2)):
            daq_config.append(cmd(0xD3, 0) + le16(q) + bytes((odt, one(1, 2, 3))))
    for q in range(n_lists):
        daq_config.append(cmd(0xE2, 0) + le16(q) + bytes((0, 0)))
        for _ in range(one(1, 2, 3)):
            daq_config.append(cmd(0xE1, 0xFF, one(1, 2, 3, 4, 7), 0) + struct.pack("<I", M + one(0, 4, 8, 12, 32, 80)))
        if rng.random() < 0.7:  # else the list's defaults: prescaler 1, no timestamp
            daq_config.append(cmd(0xE0, one(0, 0x10)) + le16(q) + le16(0) + bytes((one(1, 1, 2, 3), 0)))
        daq_config.append(cmd(0xDE, one(1, 2, 2, 0)) + le16(q))
    templates = [
        lambda: cmd(0xFF, one(0, 0, 1, 2)), lambda: cmd(0xFE), lambda: cmd(0xFD), lambda: cmd(0xFC),
        lambda: cmd(0xFB), lambda: cmd(0xDA), lambda: cmd(0xD9),
        lambda: cmd(0xF6, 0, 0, one(0, 0, 1)) + addr(), lambda: cmd(0xF5, one(0, 1, 4, 7, 8)),
        lambda: cmd(0xF4, one(0, 1, 4, 7, 8), 0, one(0, 0, 1)) + addr(),
        lambda: cmd(0xF3, 0, 0, 0) + struct.pack("<I", one(0, 1, 4, 84, 85, 100, 104, 0xFFFFFFFF)),
        lambda: cmd(0xF0, one(0, 1, 2, 6, 7)) + bytes(rng.randrange(256) for _ in range(one(0, 1, 2, 6))),
        lambda: cmd(0xEB, one(0, 1, 2, 2, 3, 0x82, 0x83, 0x04, 0x42), one(0, 0, 1), one(0, 1, 2, 3)),
        lambda: cmd(0xEA, one(0, 1, 2, 3), one(0, 0, 1)),
        lambda: cmd(0xE4, one(0, 0, 1), one(0, 1, 2, 3), one(0, 0, 1), one(0, 1, 2, 3)),
        lambda: cmd(0xD6), lambda: cmd(0xD5, 0) + le16(one(0, 1, X.MAX_DAQ, X.MAX_DAQ + 1, 0x0100)),
        lambda: cmd(0xD4, 0) + le16(q_()) + bytes((one(0, 1, X.MAX_ODT, X.MAX_ODT + 1),)),
        lambda: cmd(0xD3, 0) + le16(q_()) + bytes((one(0, 1, 2, X.MAX_ODT), one(0, 1, X.MAX_ENTRIES,
                                                                              X.MAX_ENTRIES + 1))),
        lambda: cmd(0xE2, 0) + le16(q_()) + bytes((one(0, 1, 2), one(0, 1, 2, 3))),
        lambda: cmd(0xE1, one(0xFF, 0xFF, 0), one(0, 1, 3, 4, 7, 8), one(0, 0, 1)) + addr(),
        lambda: cmd(0xE0, one(0, 0x10, 0x02, 0x20, 0x11)) + le16(q_()) + le16(one(0, 0, 1)) +
        bytes((one(0, 1, 2, 255), 0)),
        lambda: cmd(0xDE, one(0, 1, 2, 3)) + le16(q_()), lambda: cmd(0xDD, one(0, 1, 2, 3)),
        lambda: cmd(0xF8, one(0, 0, 1, 2), one(0, 1, 4, 5, 0x10)),
        lambda: cmd(0xF7, one(1, 2, 6, 8, 9)) + bytes(rng.randrange(256) for _ in range(6)),
        lambda: cmd(one(0xFA, 0xF1, 0xF2, 0xD0, 0x00)),  # GET_ID, PROGRAM_*, ...: commands it does not have
    ]
    broken_page = lambda: [cmd(0xEB, 0x02, 0, one(1, 2)), set_mta(A + one(20, 100)),  # noqa: E731
                           cmd(0xF0, 4, 0, 0, 0, 0), cmd(0xEB, one(0x01, 0x03), 0, one(1, 2))]
    running = [cmd(0xE2, 0, 0, 0, 0, 0), cmd(0xE1, 0xFF, 1, 0) + struct.pack("<I", M),
               cmd(0xE0, 0, 0, 0, 0, 0, 1, 0)]  # into list 0, running or not
    out = []
    while len(out) < n:
        if rng.random() < 0.1:
            out += [cmd(0xFF, 0), *daq_config, cmd(0xDD, one(0, 1, 1, 2)), *running]
        elif rng.random() < 0.03:
            out += broken_page()
        else:
            c = rng.choice(templates)()
            assert len(c) <= 8, c.hex()  # a classic CAN frame
            out.append(c[:rng.randrange(1, len(c))] if len(c) > 1 and rng.random() < 0.05 else c)
    return out  # at least n: a DAQ configuration is kept whole


def _at_the_edges(locked: bool, kinds=("python", "c", "pil")):
    """The stream of :func:`structured` commands between ticks, and each slave's answers to it."""
    rng = random.Random(31 + locked)
    stream = sensor_stream(600, {k: structured(rng, 6) for k in range(600)})
    answers = []
    for kind in kinds:
        node = _slave_of(kind)()
        if locked:
            node.xcp_protect(SECRET, NONCE)
        answers.append([node.on_frame(fid, d) for fid, d in stream])
    return stream, answers


def test_a_slave_that_numbers_its_pids_wrong_differs_at_the_edges(monkeypatch):
    """The negative control of the agreement: the Python slave made to give every list FIRST_PID 0 (its
    master would file its second list's DTOs under the first's) differs from the C node in
    START_STOP_DAQ_LIST's answers, and only there."""
    monkeypatch.setattr(X.XcpSlave, "_first_pid", lambda self, q: 0)
    stream, (py, c) = _at_the_edges(False, ("python", "c"))
    differ = [k for k, (a, b) in enumerate(zip(py, c)) if a != b]
    kinds = {stream[k][1][0] if stream[k][0] == X.RX_ID else "tick" for k in differ}
    assert kinds == {X.CMD["START_STOP_DAQ_LIST"]} and len(differ) >= 3, (kinds, len(differ))


@pytest.mark.parametrize("locked", [False, True])
def test_a_master_at_the_edges_gets_the_same_answers_from_every_slave(locked):
    """3,600 commands or more of :func:`structured` between 600 ticks, on an open slave and one behind seed and
    key: every answer and every DTO of the Python node equal the C node's and the Cortex-M4 image's
    frame for frame. The standard's table says what a slave must answer to each command; this says the
    three slaves agree where the table does not reach (which list ran, what its DTOs carried, at which
    tick). Counted: positive responses, every error code an open slave sends, DTOs of more than one list."""
    stream, answers = _at_the_edges(locked)
    for other, kind in zip(answers[1:], ("c", "pil")):
        for k, (a, b) in enumerate(zip(answers[0], other)):
            assert a == b, (kind, k, stream[k][1].hex(" "), a, b)
    xcp = [d for out in answers[0] for fid, d in out if fid == X.TX_ID]
    codes = {d[1] for d in xcp if d[0] == 0xFE}
    dtos = {d[0] for d in xcp if d[0] < 0xFC}
    assert sum(d[0] == 0xFF for d in xcp) > 300, len(xcp)
    if locked:  # behind the key a master without it meets ERR_ACCESS_LOCKED, the seed's and the key's errors
        assert {X.ERR[e] for e in ("ACCESS_LOCKED", "SEQUENCE", "OUT_OF_RANGE", "CMD_SYNTAX")} <= codes, codes
    else:
        every = {v for k, v in X.ERR.items() if k not in ("ACCESS_LOCKED", "ACCESS_DENIED")}
        assert codes == every and len(dtos) >= 3, (sorted(X.ERR_NAMES[c] for c in every - codes), dtos)


@pytest.mark.parametrize("fmt", ("q31", "float32"))
def test_hostile_commands_never_disturb_the_loop(fmt):
    """The same sensor frames to a node with no XCP traffic and to one fed
    3000 hostile commands (each answered or ignored as the standard says):
    the same commands and status frames, tick for tick, in Python, C and the Cortex-M4 image."""
    rng = random.Random(7)
    quiet_stream = sensor_stream(200, {})
    loud_stream = sensor_stream(200, {k: hostile(rng, 15) for k in range(200)})
    makes = (lambda: nodes(fmt, table(fmt))[0], lambda: CNode(FirmwareConfig(fmt=fmt), table(fmt), 1.0, 0.5),
             lambda: PilNode(FirmwareConfig(fmt=fmt), table(fmt), 1.0, 0.5))
    checked = 0
    for make in makes:
        quiet, loud = make(), make()
        q = [f for fid, d in quiet_stream for f in quiet.on_frame(fid, d)]
        answers = [(fid, loud.on_frame(fid, d)) for fid, d in loud_stream]
        ctrl = [f for fid, out in answers if fid != X.RX_ID for f in out if f[0] != X.TX_ID]
        assert ctrl == q
        replies = [out for fid, out in answers if fid == X.RX_ID]
        assert sum(1 for r in replies if r) > 200  # connected part of the time (DISCONNECT is in the mix)
        for r in replies:  # one frame at most, a positive response or an error with a known code
            assert len(r) <= 1
            if r and r[0][1][0] == 0xFE:
                assert r[0][1][1] in X.ERR_NAMES, r
        checked += 1
    assert checked == 3


def test_page_rules():
    """Page 0 and the running page are write-protected, a page whose table
    fails its CRC is refused as the ECU page, BUILD_CHECKSUM is zlib's CRC-32."""
    n = ControllerNode(C, create("python", FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5))
    ref = G.to_binary(table("q31"))

    def ask(frame):
        return n.on_frame(X.RX_ID, frame)[0][1]

    assert n.on_frame(X.RX_ID, set_mta(X.CAL_ADDR)) == []  # not connected: silent
    assert ask(cmd(0xFF, 0))[0] == 0xFF
    ask(set_mta(X.CAL_ADDR))
    assert ask(cmd(0xF0, 2, 1, 2)) == bytes((0xFE, X.ERR["WRITE_PROTECTED"]))  # page 0
    ask(set_mta(X.CAL_ADDR))
    assert ask(cmd(0xF3, 0, 0, 0) + struct.pack("<I", len(ref)))[4:] == struct.pack("<I", zlib.crc32(ref))
    ask(set_mta(X.CAL_ADDR))
    assert ask(cmd(0xF3, 0, 0, 0) + struct.pack("<I", len(ref) - 4))[4:] == struct.pack("<I", table("q31").crc32)
    assert ask(cmd(0xEB, 0x02, 0, 2)) == b"\xFF"
    ask(set_mta(X.CAL_ADDR + 30))
    assert ask(cmd(0xF0, 1, 0x55)) == b"\xFF"  # page 2 changed: its CRC no longer holds
    assert ask(cmd(0xEB, 0x01, 0, 2)) == bytes((0xFE, X.ERR["VERIFY"]))
    assert ask(cmd(0xE4, 0, 0, 0, 2)) == b"\xFF"  # COPY_CAL_PAGE 0 -> 2 mends it
    assert ask(cmd(0xEB, 0x01, 0, 2)) == b"\xFF"
    ask(set_mta(X.CAL_ADDR))
    assert ask(cmd(0xF0, 1, 0)) == bytes((0xFE, X.ERR["WRITE_PROTECTED"]))  # page 2 is about to run
    assert ask(cmd(0xE4, 0, 0, 0, 0)) == bytes((0xFE, X.ERR["WRITE_PROTECTED"]))
    assert ask(cmd(0xEB, 0x01, 0, 3)) == bytes((0xFE, X.ERR["PAGE_NOT_VALID"]))
    assert ask(cmd(0x42)) == bytes((0xFE, X.ERR["CMD_UNKNOWN"]))
    assert ask(cmd(0xFC)) == bytes((0xFE, X.ERR["CMD_SYNCH"]))


@pytest.mark.parametrize("fmt", ("q31", "float32"))
def test_a_switch_asked_while_the_node_is_safe_waits_for_the_rearm(fmt):
    """A flash whose SET_CAL_PAGE comes while the node is in its safe state (link-encoder frames missing):
    the switch waits for the first tick that runs the controller again, on every slave, and that tick is
    where the commands come back (read from the FA_CMD frames, not from the slave); the negative control,
    the same flash with no safe period, switches at the next tick."""
    blob = G.to_binary(table(fmt, 1.3))
    link = C.frame_id(F.ENC_LINK)

    def stream(lost: range):
        out = []
        for k in range(60):
            out += [(X.RX_ID, c) for c in (flash_commands(blob) if k == 16 else [])]
            out += [(fid, d) for fid, d in F.tick_frames(C, k, [1000 + 3 * k, 500 + 2 * k, 1012 + 3 * k,
                                                               507 + 2 * k]) if not (k in lost and fid == link)]
        return out

    for lost, want in ((range(8, 20), None), (range(0), 17)):
        switches = []
        for n in nodes(fmt, table(fmt)):
            cmds = [(C.decode(fid, d)[1]["tick"], (C.decode(fid, d)[1]["code1"], C.decode(fid, d)[1]["code2"]))
                    for fid, d in (f for fid_d in stream(lost) for f in n.on_frame(*fid_d))
                    if fid == C.frame_id(F.CMD)]
            switches.append(n.to_json()["switch_tick"])
            assert n.to_json()["ecu_page"] == 1
            if lost:
                back = next(t for t, c in cmds if t > 16 and c != (0, 0))
                assert 16 < back and want is None
                assert [c for t, c in cmds if 13 <= t < back] and all(c == (0, 0) for t, c in cmds if 13 <= t < back)
                assert switches[-1] == back + 1, (switches[-1], back)
        assert len(set(switches)) == 1 and len(switches) == 4, switches
        if want is not None:
            assert switches[0] == want


def test_the_carried_integrators_solve_the_switch_equation():
    """carried_integrators against numpy's solver of the same 2 x 2 system (LAPACK, not Cramer's rule):
    the new gains' command with the carried z equals the old gains' command; the anti-windup clamp where z
    would pass it; rounding half up in fixed point; None where the integrator block is singular."""
    from firmware_model.firmware import carried_integrators

    rng = np.random.default_rng(3)
    solved = 0
    for _ in range(200):
        k_old, k_new = rng.normal(size=(2, 10)) * 1e6, rng.normal(size=(2, 10)) * 1e6
        s, sh_old, sh_new = rng.normal(size=10) * 100, int(rng.integers(0, 12)), int(rng.integers(0, 12))
        want = np.linalg.solve(k_new[:, 8:], 2.0 ** (sh_old - sh_new) * k_old @ s - k_new[:, :8] @ s[:8])
        z = carried_integrators(k_old.tolist(), sh_old, k_new.tolist(), sh_new, s.tolist(), 1e300, fixed=False)
        assert np.allclose(z, want, rtol=1e-9, atol=1e-6 * np.abs(want).max())
        new_cmd = k_new[:, :8] @ s[:8] + k_new[:, 8:] @ np.array(z)
        assert np.allclose(new_cmd, 2.0 ** (sh_old - sh_new) * k_old @ s, rtol=1e-9, atol=1e-3)
        lim = 0.5 * float(np.abs(want).min())
        clamped = carried_integrators(k_old.tolist(), sh_old, k_new.tolist(), sh_new, s.tolist(), lim, fixed=False)
        assert clamped == [float(np.clip(v, -lim, lim)) for v in z]
        rounded = carried_integrators(k_old.tolist(), sh_old, k_new.tolist(), sh_new, s.tolist(), 1e300, fixed=True)
        assert rounded == [math.floor(v + 0.5) for v in z]
        solved += 1
    assert solved == 200
    singular = np.ones((2, 10))  # the integrator block [[1, 1], [1, 1]]
    assert carried_integrators(singular.tolist(), 0, singular.tolist(), 0, [1.0] * 10, 1.0, fixed=True) is None


def test_the_switch_is_bumpless():
    """Scenario 4.2 closed loop to tick 3000, then the node gets a table with
    every gain 1.3 times as large: across the switch the command moves as it
    does from tick to tick, while a switch that keeps the integrators (the
    rule this replaces) jumps."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31")
    node = ControllerNode(C, create("python", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad))
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, FramedController(node, C), cfg, n_steps=3000)
    counts = [[int(c) for c in row] for row in lr.counts]
    new = table("q31", 1.3)

    def codes_from(switch):
        n = ControllerNode(C, create("python", cfg, table("q31"), sc.theta1_rad, sc.theta2_rad))
        out = []
        for k, cnt in enumerate(counts):
            if k == 2500:
                switch(n)
            for fid, d in F.tick_frames(C, k, cnt):
                for f, data in n.on_frame(fid, d):
                    if f == C.frame_id(F.CMD):
                        out.append(C.decode(f, data)[1]["code1"])
        return np.array(out)

    def by_xcp(n):
        for c in flash_commands(G.to_binary(new)):
            n.on_frame(X.RX_ID, c)

    def keeping_integrators(n):
        n.backend._k_rows, _, n.backend._shift = n.backend._gain_constants(new)
        n.backend._out_scale = n.backend._gain_constants(new)[1]

    smooth, naive, before = codes_from(by_xcp), codes_from(keeping_integrators), codes_from(lambda n: None)
    assert np.array_equal(smooth[:2500], before[:2500]) and np.array_equal(naive[:2500], before[:2500])
    # at the switch tick the new gains command what the old ones do, within the rounding of the carried integrators
    assert abs(int(smooth[2500]) - int(before[2500])) <= 1
    assert abs(int(naive[2500]) - int(before[2500])) > 20
    assert not np.array_equal(smooth[2500:], before[2500:])  # the new gains act from then on


class _Slave:
    """A node answering on a python-can virtual bus, and a plant thread
    sending its tick frames every 2 ms."""

    def __init__(self, node, channel, tick=True, period_s=0.002):
        self.node, self.stop, self.period_s = node, threading.Event(), period_s
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = can.Bus(interface="virtual", channel=channel)
        self.commands: dict[int, tuple] = {}
        self.threads = [threading.Thread(target=self._serve, daemon=True)]
        if tick:
            self.threads.append(threading.Thread(target=self._tick, daemon=True))
        for t in self.threads:
            t.start()

    def _serve(self):
        while not self.stop.is_set():
            m = self.bus.recv(0.01)
            if m is None:
                continue
            for fid, d in self.node.on_frame(m.arbitration_id, bytes(m.data)):
                if fid == C.frame_id(F.CMD):
                    v = C.decode(fid, d)[1]
                    self.commands[self.node.fw_tick] = (v["code1"], v["code2"])
                self.bus.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False))

    def _tick(self):
        k = 0
        while not self.stop.is_set():
            for fid, d in F.tick_frames(C, k, [1000 + 3 * k, 500 + k, 1010 + 3 * k, 504 + k]):
                self.plant.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False))
            k += 1
            time.sleep(self.period_s)

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join()
        self.bus.shutdown()
        self.plant.shutdown()


@pytest.mark.parametrize("kind", ["python", "c", "pil", "mcu"])
def test_pyxcp_flashes_and_records_over_the_virtual_bus(kind, tmp_path):
    from asammdf import MDF

    from hil.commands.xcp import write_recording
    from hil.calibration.xcp import XcpMasterError, session

    cfg = FirmwareConfig(fmt="q31")
    node = {"python": lambda: ControllerNode(C, create("python", cfg, table("q31"), 1.0, 0.5)),
            "c": lambda: CNode(cfg, table("q31"), 1.0, 0.5), "pil": lambda: PilNode(cfg, table("q31"), 1.0, 0.5),
            "mcu": lambda: McuNode(cfg, table("q31"), 1.0, 0.5)}[kind]()  # the board image: pyxcp through its bxCAN
    channel = f"xcp-{kind}-{id(node)}"
    # the board image answers a frame in about 0.2 ms idle and several times that on a busy host: its plant
    # ticks every 5 ms, so that the XCP commands do not queue behind tick frames it has not taken yet
    period_s = 0.005 if kind == "mcu" else 0.002
    slave = _Slave(node, channel, period_s=period_s)
    master = can.Bus(interface="virtual", channel=channel)
    # the emulated board's answers share this process's interpreter with its plant thread and pyxcp's: beside two
    # busy processes one came after the master's 0.5 s (a clean-clone run); the answers' contents are what is tested
    timeout_s = 2.0 if kind == "mcu" else 0.5
    try:
        with session(master, timeout_s=timeout_s) as s:
            info = s.info()
            assert info["segment"] == {"address": X.CAL_ADDR, "size": 104, "format": "q31", "shift": 10,
                                       "period_us": 1000, "pages": 3}
            assert info["ecu_page"] == 0 and info["ecu_page_crc32"] == table("q31").crc32
            s.set_page(0, ecu=False)  # selecting the reference page is allowed; writing into it is not
            with pytest.raises(XcpMasterError, match="ERR_WRITE_PROTECTED"):
                s.write(X.CAL_ADDR, b"\0")
            r = s.flash(table("q31", 1.2))
            assert r["switched"] and r["page"] == 1 and r["crc32"] == table("q31", 1.2).crc32
            assert r["switch_tick"] > r["fw_tick_before"]
            assert s.info()["ecu_page_crc32"] == table("q31", 1.2).crc32
            names, rows = s.record(["code1", "code2", "mode", "state8"], 0.4 * period_s / 0.002)
            again = s.flash(table("q31"))  # and back, to the other working page
            assert again["switched"] and again["page"] == 2
    finally:
        master.shutdown()
        slave.close()
    assert names == ["slave_time_us", "fw_tick", "code1", "code2", "mode", "state8"] and len(rows) > 50
    ticks = [r[1] for r in rows]
    assert ticks == sorted(set(ticks))
    # the DTO's timestamp (the slave's clock at the tick, 1 us) against the tick the measurement block names
    assert all(r[0] == r[1] * 1000 for r in rows), rows[:3]
    matched = 0
    for r in rows:  # what DAQ sampled after a tick is the command that tick sent
        if r[1] in slave.commands:
            assert (r[2], r[3]) == slave.commands[r[1]]
            matched += 1
    assert matched >= 0.9 * len(rows), (matched, len(rows))  # the check above was reached for nearly every row
    out = tmp_path / "rec.mf4"
    write_recording(out, names, rows, 0.5)  # --period is not the time axis of a slave that timestamps
    with MDF(out) as mdf:
        code1 = mdf.get("code1")
        assert code1.samples.tolist() == [r[2] for r in rows]
        assert np.allclose(code1.timestamps, [r[0] * 1e-6 for r in rows], rtol=0, atol=1e-9)
    assert (tmp_path / "rec.csv").read_text().splitlines()[0] == "t_s,slave_time_us,fw_tick,code1,code2,mode,state8"


def test_the_commands_against_a_slave(tmp_path, capsys):
    """hil xcp info, record (with the budget warning) and gains flash, as a user runs them."""
    from asammdf import MDF

    slave = _Slave(ControllerNode(C, create("python", FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5)),
                   "xcp-cli")
    bus = ["--interface", "virtual", "--channel", "xcp-cli"]
    try:
        assert main(["xcp", "info", "--json", *bus]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["ecu_page"] == 0 and info["ecu_page_crc32"] == table("q31").crc32
        out = tmp_path / "rec.mf4"
        assert main(["xcp", "record", *bus, "--duration", "0.3", "--out", str(out)]) == 0
        cap = capsys.readouterr()
        assert "above the XCP budget of 20% of 1 Mbit/s" in cap.err and "--prescaler 4" in cap.err
        with MDF(out) as mdf:
            assert len(mdf.get("state8").samples) > 30
        G.write(table("q31", 1.2), tmp_path / "g.bin")
        assert main(["gains", "flash", str(tmp_path / "g.bin"), *bus]) == 1  # 1.2 K fails validate-gains
        assert "FAILS validate-gains" in capsys.readouterr().err
        assert main(["gains", "flash", str(tmp_path / "g.bin"), "--force", *bus]) == 0
        assert "flashing it because of --force" in capsys.readouterr().out
        assert main(["xcp", "info", "--json", *bus]) == 0
        assert json.loads(capsys.readouterr().out)["ecu_page_crc32"] == table("q31", 1.2).crc32
    finally:
        slave.close()


def test_daq_rows_drop_a_sample_whose_dtos_are_lost_or_out_of_order():
    """What the master makes of the DTOs: the values packed into ODTs come out as they went in, and a
    sample with one DTO lost, two swapped, one cut short or a PID beyond the list is dropped whole, the
    next sample kept (the samples counted, not just "some rows")."""
    from hil.calibration.xcp import daq_plan, daq_rows

    names, odts = daq_plan(["code1", "code2", "mode"])
    assert len(odts) == 2  # 4 + 4 + 4 + 1 bytes: a sample spans two DTOs
    codes = {f[0]: f[1] for f in X.MEAS_FIELDS}
    record = struct.Struct("<" + "".join(codes[n] for n in names))
    sizes = [sum(k for _, k in odt) for odt in odts]
    samples = [(100 + k, -5 * k, 7 * k, k % 3) for k in range(6)]

    def dtos(sample):
        raw = record.pack(*sample)
        return [bytes([pid]) + raw[sum(sizes[:pid]):sum(sizes[:pid + 1])] for pid in range(len(odts))]

    clean = [d for smp in samples for d in dtos(smp)]
    assert daq_rows(clean, names, odts) == samples
    first, mid, last = (dtos(smp) for smp in samples[:3])
    broken = {"the second DTO lost": mid[:1], "out of order": mid[::-1], "cut short": [mid[0], mid[1][:-1]],
              "a PID beyond the list between": [mid[0], bytes([len(odts)]) + mid[1][1:], mid[1]]}
    for what, middle in broken.items():
        assert daq_rows(first + middle + last, names, odts) == [samples[0], samples[2]], what
    assert len(broken) == 4


def test_daq_in_the_lockstep_loop_gives_its_codes(tmp_path):
    """Scenario 4.2 in lock-step with a DAQ list set up on the node before the
    run (the plan of `hil xcp record`): the MF4 of its DTOs, read by
    asammdf, holds every tick's commanded codes and the integrator state."""
    from asammdf import MDF

    from hil.commands.xcp import write_recording
    from hil.calibration.xcp import daq_plan, daq_rows

    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31")
    node = CNode(cfg, table("q31"), sc.theta1_rad, sc.theta2_rad)
    names, odts = daq_plan(["code1", "code2", "mode", "state8"])
    setup = [cmd(0xFF, 0), cmd(0xD6), cmd(0xD5, 0, 1, 0), cmd(0xD4, 0, 0, 0, len(odts))]
    setup += [cmd(0xD3, 0, 0, 0, k, len(o)) for k, o in enumerate(odts)]
    for k, o in enumerate(odts):
        setup.append(cmd(0xE2, 0, 0, 0, k, 0))
        setup += [cmd(0xE1, 0xFF, size, 0) + struct.pack("<I", a) for a, size in o]
    setup += [cmd(0xE0, 0, 0, 0, 0, 0, 1, 0), cmd(0xDE, 1, 0, 0)]

    class Configured(FramedController):  # the DAQ list set up before the first tick (the loop re-initialises the node)
        def tick(self, *a, **kw):
            if self.k == 0:
                assert all(self.node.on_frame(X.RX_ID, c)[0][1][0] == 0xFF for c in setup)
            return super().tick(*a, **kw)

    framed = Configured(node, C)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, framed, cfg, n_steps=2000)
    rows = daq_rows([d for fid, d in framed.frames if fid == X.TX_ID], names, odts)
    assert [r[0] for r in rows] == list(range(1, 2001))
    out = tmp_path / "lockstep.mf4"
    write_recording(out, names, rows, cfg.period_s)
    with MDF(out) as mdf:
        assert np.array_equal(mdf.get("code1").samples, lr.codes[:, 0])
        assert np.array_equal(mdf.get("code2").samples, lr.codes[:, 1])
        assert set(mdf.get("mode").samples.tolist()) == {1}
        z1 = mdf.get("state8").samples.astype(np.uint32).view(np.int32) * 2.0 ** (cfg.state_full_scale_log2 - 31)
    # the integrator is the link-1 error's sum over the ticks, from the plant's own angles (the firmware's come from
    # the encoder counts: within their rounding, 2000 ticks of 1.9e-4 rad at most)
    e1 = np.cumsum(lr.run.x[:2000, 0] - sc.theta1_rad) * cfg.period_s
    assert np.abs(z1[1:] - e1[:-1]).max() < 2000 * 1.92e-4 * cfg.period_s, np.abs(z1[1:] - e1[:-1]).max()
    assert abs(z1[-1]) > 0.1  # and it moved: rad s


def test_the_a2l_reads_back_in_pya2ldb(tmp_path):
    import pya2l
    import pya2l.model as m

    assert main(["gains", "export", "--format", "q15", "--out", str(tmp_path / "g.bin")]) == 0
    assert main(["xcp", "a2l", str(tmp_path / "g.bin"), "--out", str(tmp_path / "f.a2l")]) == 0
    db = pya2l.import_a2l(str(tmp_path / "f.a2l"), in_memory=True, remove_existing=True)
    meas = {x.name: x.ecu_address.address for x in db.query(m.Measurement).all()}
    assert meas == {name: X.MEAS_ADDR + offset for name, _, offset, _ in X.MEAS_FIELDS}
    chars = sorted(x.address for x in db.query(m.Characteristic).all())
    assert chars == [X.CAL_ADDR + G.HEADER.size + 2 * k for k in range(20)]  # q15: 2 bytes a gain
    seg = {x.name: (x.address, x.size) for x in db.query(m.MemorySegment).all()}
    assert seg["gain_table"] == (X.CAL_ADDR, 64) and seg["measurement"] == (X.MEAS_ADDR, X.MEAS.size)
    lsb = [x for x in db.query(m.CompuMethod).all() if x.name == "CM_gain"][0]
    assert lsb.coeffs_linear.a == pytest.approx(2.0 ** (G.read(tmp_path / "g.bin").shift - 15))


#: the raw range of each A2L data type (ASAM MCD-2 MC)
A2L_RAW = {"UBYTE": (0, 255), "SBYTE": (-128, 127), "UWORD": (0, 65535), "SWORD": (-32768, 32767),
           "ULONG": (0, 2 ** 32 - 1), "SLONG": (-2 ** 31, 2 ** 31 - 1)}


@pytest.mark.parametrize("fmt", ["q31", "q15", "float32"])
def test_every_a2l_passes_pya2ls_validator_and_states_physical_limits(tmp_path, fmt):
    """The A2L of each format, read back by pya2ldb: its own validator finds
    nothing, and every MEASUREMENT's limits are physical values (the
    standard's definition): for a LINEAR conversion, inside the raw type's
    range converted, for none the raw range itself; a float's limits are
    finite. (The q31 and q15 A2Ls once gave the raw word's range as the
    limits of state0..state9, 2^23 times their physical span.)"""
    import pya2l
    import pya2l.model as m
    from pya2l.api.validate import Validator

    assert main(["gains", "export", "--format", fmt, "--out", str(tmp_path / "g.bin")]) == 0
    assert main(["xcp", "a2l", str(tmp_path / "g.bin"), "--out", str(tmp_path / "f.a2l")]) == 0
    db = pya2l.import_a2l(str(tmp_path / "f.a2l"), in_memory=True, remove_existing=True)
    assert Validator(db)() == ()
    compu = {c.name: c for c in db.query(m.CompuMethod).all()}
    checked = linear = 0
    for x in db.query(m.Measurement).all():
        lo, hi = x.lowerLimit, x.upperLimit
        assert lo < hi, x.name
        if x.datatype.startswith("FLOAT"):
            assert math.isfinite(lo) and math.isfinite(hi), x.name
        else:
            raw_lo, raw_hi = A2L_RAW[x.datatype]
            c = compu.get(x.conversion)
            if c is not None and c.conversionType == "LINEAR":
                a, b = c.coeffs_linear.a, c.coeffs_linear.b
                phys = sorted((a * raw_lo + b, a * raw_hi + b))
                assert phys[0] - 1e-9 <= lo and hi <= phys[1] + 1e-9, (x.name, lo, hi, phys)
                assert hi - lo >= 0.5 * (phys[1] - phys[0]), (x.name, lo, hi, phys)  # not a span of raw words
                linear += 1
            else:
                assert raw_lo <= lo and hi <= raw_hi, (x.name, lo, hi)
        checked += 1
    assert checked == len(X.MEAS_FIELDS) and linear == (10 if fmt != "float32" else 0)


def test_the_a2l_takes_its_addresses_from_the_cortex_m4_image(tmp_path, capsys):
    """fa_xcp_layout, found by its ELF symbol and read from the image's flash,
    is the map firmware_model/xcp.py serves, and so is the host library's; the
    A2L says where its addresses came from; an image without it is refused."""
    import ctypes

    from firmware_model.cref import LIBRARY
    from firmware_model.pil import IMAGE
    from hil.calibration.a2l import elf_addresses

    addresses, where = elf_addresses(IMAGE)
    assert addresses == {f[0]: X.MEAS_ADDR + f[2] for f in X.MEAS_FIELDS} and "fa_xcp_layout at 0x08" in where
    host = ctypes.CDLL(str(LIBRARY))
    assert list((ctypes.c_uint32 * len(X.layout_words())).in_dll(host, "fa_xcp_layout")) == X.layout_words()
    assert main(["gains", "export", "--out", str(tmp_path / "g.bin")]) == 0
    assert main(["xcp", "a2l", str(tmp_path / "g.bin"), "--out", str(tmp_path / "f.a2l"), "--elf", str(IMAGE)]) == 0
    assert f"measurement addresses from {IMAGE}: fa_xcp_layout" in (tmp_path / "f.a2l").read_text()
    capsys.readouterr()
    assert main(["xcp", "a2l", str(tmp_path / "g.bin"), "--out", str(tmp_path / "x.a2l"), "--elf",
                 str(tmp_path / "g.bin")]) == 2
    assert "not a readable ELF" in capsys.readouterr().err and not (tmp_path / "x.a2l").exists()


def test_a_slave_given_its_secret_when_built_is_one_protected_after():
    """XcpSlave(secret=, nonce=, key_function=) is XcpSlave() then protect(): the same lock at CONNECT, the
    same seed from the same nonce, the key of the function it was given; a secret of another length is
    refused by its size; a slave built without period_us stamps 1000 us a tick."""
    page = G.to_binary(table("q31"))
    meas = lambda: bytes(X.MEAS.size)  # noqa: E731
    later = X.XcpSlave(page, lambda d: None, meas)
    later.protect(SECRET, NONCE)
    built = X.XcpSlave(page, lambda d: None, meas, secret=SECRET, nonce=NONCE)
    zero_key = X.XcpSlave(page, lambda d: None, meas, secret=SECRET, nonce=NONCE, key_function=lambda *a: bytes(8))
    say = lambda s, c: s.on_command(c)[0][1]  # noqa: E731
    for s in (later, built, zero_key):
        assert say(s, cmd(0xFF, 0))[:2] == bytes((0xFF, X.RESOURCE))
        assert say(s, cmd(0xFD)) == bytes((0xFF, 0, RES_CAL_PAG | RES_DAQ, 0, 0, 0))
    seeds = [say(s, cmd(0xF8, 0, RES_CAL_PAG)) + say(s, cmd(0xF8, 1, 0)) for s in (later, built, zero_key)]
    assert seeds[0] == seeds[1] == seeds[2] and len(seeds[0]) == 2 * 2 + 12, seeds
    assert say(zero_key, cmd(0xF7, 8, *bytes(6))) == bytes((0xFF, 5))
    assert say(zero_key, cmd(0xF7, 2, 0, 0)) == bytes((0xFF, RES_DAQ))  # the zero key of its function opened it
    for size in (15, 17):
        with pytest.raises(ValueError, match=r"^an XCP secret is 16 bytes$"):
            X.XcpSlave(page, lambda d: None, meas, secret=bytes(size))
    plain = X.XcpSlave(page, lambda d: None, lambda: struct.pack("<I", 7) + bytes(X.MEAS.size - 4))
    for c in [cmd(0xFF, 0), cmd(0xD6), cmd(0xD5, 0, 1, 0), cmd(0xD4, 0, 0, 0, 1), cmd(0xD3, 0, 0, 0, 0, 1),
              cmd(0xE2, 0, 0, 0, 0, 0), cmd(0xE1, 0xFF, 1, 0) + struct.pack("<I", X.MEAS_ADDR),
              cmd(0xE0, 0x10, 0, 0, 0, 0, 1, 0), cmd(0xDE, 1, 0, 0)]:
        assert say(plain, c)[0] == 0xFF, c.hex()
    assert plain.daq_frames(7) == [(X.TX_ID, bytes((0,)) + struct.pack("<I", 7000) + bytes((7,)))]
    # the 32-bit clock past 2^31 us (35.8 min) and past its wrap (71.6 min): unsigned, modulo 2^32
    assert plain.daq_frames(3_000_000)[0][1][1:5] == struct.pack("<I", 3_000_000_000)
    assert plain.daq_frames(5_000_000)[0][1][1:5] == struct.pack("<I", 5_000_000_000 - 2 ** 32)


def test_a_slave_without_a_calibration_segment():
    """A node given bare gains (no table: no segment 0): the page commands answer ERR_SEGMENT_NOT_VALID, for
    one segment or all of them, and memory at the calibration address is outside the map."""
    s = X.XcpSlave(b"", lambda d: None, lambda: bytes(X.MEAS.size))
    say = lambda c: s.on_command(c)[0][1]  # noqa: E731
    assert say(cmd(0xFF, 0))[0] == 0xFF
    for c in (cmd(0xEB, 0x82, 0, 1), cmd(0xEB, 0x02, 0, 1), cmd(0xEA, 0x01, 0), cmd(0xE4, 0, 0, 0, 1)):
        assert say(c) == bytes((0xFE, X.ERR["SEGMENT_NOT_VALID"])), c.hex()
    assert say(cmd(0xF4, 1, 0, 0) + struct.pack("<I", X.CAL_ADDR)) == bytes((0xFE, X.ERR["OUT_OF_RANGE"]))
    assert say(cmd(0xF4, 1, 0, 0) + struct.pack("<I", X.MEAS_ADDR)) == b"\xff\x00"


@pytest.mark.parametrize("kind", ["python", "c"])
def test_a_switch_taken_back_before_its_tick_is_no_switch(kind):
    """SET_CAL_PAGE for the ECU to page 1, then to page 0 (the running one) before the next tick: no switch
    happens (switch_tick stays 0, the ECU page 0); the same to page 1 alone switches at the next tick."""
    for back, want in ((True, (0, 0)), (False, (1, 11))):
        node = _slave_of(kind)()
        xcp = [cmd(0xFF, 0), cmd(0xEB, 0x01, 0, 1)] + ([cmd(0xEB, 0x01, 0, 0)] if back else [])
        for fid, d in sensor_stream(20, {10: xcp}):
            node.on_frame(fid, d)
        status = node.to_json()
        assert (status["ecu_page"], status["switch_tick"]) == want, (back, status)


def test_a_layout_table_is_read_by_its_own_definition():
    """fa_xcp_layout: magic, calibration address, measurement base, block size, then each field's offset.
    The measurement base of an image is taken as it says (every address follows it); a table of another
    length, another magic, another calibration address or another block size is refused as what it is."""
    words = X.layout_words()
    assert X.read_layout(words) == {f[0]: X.MEAS_ADDR + f[2] for f in X.MEAS_FIELDS}
    moved = [*words[:2], 0x20001000, *words[3:]]
    assert X.read_layout(moved) == {f[0]: 0x20001000 + f[2] for f in X.MEAS_FIELDS}
    shuffled = [*words[:4], *reversed(words[4:])]
    assert list(X.read_layout(shuffled).values()) == [X.MEAS_ADDR + f[2] for f in reversed(X.MEAS_FIELDS)]
    for bad, message in ((words[:-1], "not an fa_xcp_layout table"), ([*words, 0], "not an fa_xcp_layout table"),
                         ([words[0] + 1, *words[1:]], "not an fa_xcp_layout table"),
                         ([words[0], X.CAL_ADDR + 4, *words[2:]],
                          f"a map this tool does not know (calibration at 0x{X.CAL_ADDR + 4:08X}, a 84-byte block)"),
                         ([*words[:3], X.MEAS.size + 4, *words[4:]],
                          f"a map this tool does not know (calibration at 0x{X.CAL_ADDR:08X}, a 88-byte block)")):
        with pytest.raises(ValueError) as e:
            X.read_layout(bad)
        assert str(e.value) == message


def test_the_c_measurement_block_has_the_python_layout():
    """fa_xcp_meas_t as the host compiler lays it out: the offsets MEAS_FIELDS
    gives, read back through a C node's UPLOADs of known values."""
    n = CNode(FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5)
    for k in range(3):
        for fid, d in F.tick_frames(C, k, [1000 + 3 * k, 500, 1010, 505]):
            n.on_frame(fid, d)
    n.on_frame(X.RX_ID, cmd(0xFF, 0))
    raw = b""
    for at in range(0, X.MEAS.size, 7):
        k = min(7, X.MEAS.size - at)
        raw += n.on_frame(X.RX_ID, cmd(0xF4, k, 0, 0) + struct.pack("<I", X.MEAS_ADDR + at))[0][1][1:]
    v = dict(zip([f[0] for f in X.MEAS_FIELDS], X.MEAS.unpack(raw)))
    assert v["fw_tick"] == 3 and v["count1"] == 1006 and v["count2"] == 500 and v["format"] == 2
    assert v["mode"] == 1 and v["xcp_page"] == 0 and v["switch_tick"] == 0


class _Late:
    """A node deaf to the first ``n`` CONNECTs; ``on_connect`` is called at each CONNECT it receives."""

    def __init__(self, n, on_connect=None):
        self.node, self.left = ControllerNode(C, create("python", FirmwareConfig(fmt="q31"), table("q31"),
                                                        1.0, 0.5)), n
        self.on_connect = on_connect

    def on_frame(self, fid, data):
        if fid == X.RX_ID and data[:1] == b"\xff":
            if self.on_connect is not None:
                self.on_connect()
            if self.left:
                self.left -= 1
                return []
        return self.node.on_frame(fid, data)

    @property
    def fw_tick(self):
        return self.node.fw_tick


def test_the_master_waits_for_a_slave_that_comes_late(tmp_path, capsys):
    """--wait: a controller that answers only from the master's third CONNECT on (a rig still starting: it
    ignores the first two) is reached by trying again; without --wait the same command gives up after its one
    CONNECT (the negative control). Counted in CONNECT frames on the bus and the ones the node ignored, not in
    seconds."""
    G.write(table("q31", 1.2), tmp_path / "g.bin")

    def connects(channel):
        seen, stop = [], threading.Event()
        bus = can.Bus(interface="virtual", channel=channel)

        def watch():
            while not stop.is_set():
                m = bus.recv(0.01)
                if m is not None and m.arbitration_id == X.RX_ID and m.data[0] == 0xFF:
                    seen.append(m)
        t = threading.Thread(target=watch, daemon=True)
        t.start()

        def close():
            stop.set()
            t.join()
            bus.shutdown()
        return seen, close

    flash = ["gains", "flash", str(tmp_path / "g.bin"), "--no-validate", "--interface", "virtual", "--timeout", "0.3"]
    for channel, wait, rc in (("xcp-late-0", [], 1), ("xcp-late-1", ["--wait", "60"], 0)):
        late = _Late(2)
        slave = _Slave(late, channel)
        seen, close = connects(channel)
        try:
            assert main([*flash, "--channel", channel, *wait]) == rc
            out = capsys.readouterr()
        finally:
            close()
            slave.close()
        if not wait:  # one CONNECT, unanswered, and the command gives up
            assert "no answer from the XCP slave" in out.err and len(seen) == 1 and late.left == 1
        else:  # two unanswered, then the slave's (and more where a busy host answers after --timeout)
            assert "the loop runs it from tick" in out.out and len(seen) >= 3 and late.left == 0


@pytest.mark.parametrize("stop_listener", [True, False], ids=["closed-master-stopped", "control"])
def test_a_master_tried_again_is_the_only_one_reading(stop_listener, monkeypatch):
    """Each CONNECT that --wait tries again comes from a new pyxcp master on the same bus, and the master
    closed before it must no longer read that bus: pyxcp's CAN transport, closing, only asks its listener
    thread to stop, and until that thread's last 0.1 s receive ends it takes frames from the bus, the next
    master's CONNECT answer among them (a CONNECT answered on the bus within 40 us was reported as "no
    answer" on the 2 kHz rig). Counted at every CONNECT the slave receives: how many masters' listeners
    are alive. The timeout, 0.25 s, ends a closed master's attempt in the middle of its listener's receive.
    The control leaves the closed masters' listeners running: some CONNECT then finds two. The timeout
    given is the one pyxcp waits (its dictionary configuration once dropped it: every wait was 2 s)."""
    import pyxcp.transport.base as XB

    from hil.calibration import xcp as HX

    transports = []
    start = XB.BaseTransport.start_listener

    def recorded(transport):
        start(transport)
        transports.append(transport)

    monkeypatch.setattr(XB.BaseTransport, "start_listener", recorded)
    if not stop_listener:
        monkeypatch.setattr(HX, "_stop_listener", lambda master: None)
    alive = []  # at each CONNECT the slave received: the listeners then alive
    late = _Late(3, on_connect=lambda: alive.append(sum(t.listener.is_alive() for t in transports)))
    channel = f"listeners-{stop_listener}"
    slave = _Slave(late, channel, tick=False)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        with contextlib.suppress(HX.XcpMasterError):  # the control may find no answer in its wait
            with HX.session(bus, timeout_s=0.25, wait_s=3.0 if stop_listener else 2.0) as s:
                connected = s.resources
    finally:
        bus.shutdown()
        slave.close()
    if stop_listener:
        assert alive == [1, 1, 1, 1] and late.left == 0 and connected["calpag"], alive  # the fourth answered
        assert len(transports) == 4 and not any(t.listener.is_alive() for t in transports)
        assert {t.timeout for t in transports} == {250_000_000}  # pyxcp's own reading of the timeout, in ns
    else:
        assert len(alive) >= 4 and max(alive) >= 2, alive


@pytest.mark.parametrize("kind", ["python", "c"])
def test_other_ids_a_second_session_and_a_loop_that_does_not_tick(kind, tmp_path, capsys):
    """A slave at IDs other than the default is reached with --xcp-ids and not without; the page a flash
    switched to is still the running one in the next session (hil xcp info, a new CONNECT); a controller
    whose loop does not tick takes the table but cannot switch, and hil gains flash says so with exit 1."""
    cfg, ids = FirmwareConfig(fmt="q31"), (0x6A0, 0x6A1)
    make = {"python": lambda: ControllerNode(C, create("python", cfg, table("q31"), 1.0, 0.5), xcp_ids=ids),
            "c": lambda: CNode(cfg, table("q31"), 1.0, 0.5, xcp_ids=ids)}[kind]
    G.write(table("q31", 1.2), tmp_path / "g.bin")
    bus = ["--interface", "virtual", "--timeout", "0.3"]
    slave = _Slave(make(), f"ids-{kind}")
    try:
        assert main(["xcp", "info", *bus, "--channel", f"ids-{kind}"]) == 1  # nobody at 0x7F0
        assert "no answer from the XCP slave" in capsys.readouterr().err
        other = [*bus, "--channel", f"ids-{kind}", "--xcp-ids", "0x6A0,0x6A1"]
        assert main(["gains", "flash", str(tmp_path / "g.bin"), "--no-validate", *other]) == 0
        assert "the loop runs it from tick" in capsys.readouterr().out
        assert main(["xcp", "info", "--json", *other]) == 0  # a new session
        info = json.loads(capsys.readouterr().out)
        assert info["ecu_page"] == 1 and info["ecu_page_crc32"] == table("q31", 1.2).crc32
    finally:
        slave.close()
    still = _Slave(make(), f"still-{kind}", tick=False)
    try:
        assert main(["gains", "flash", str(tmp_path / "g.bin"), "--no-validate", *bus, "--channel",
                     f"still-{kind}", "--xcp-ids", "0x6A0,0x6A1"]) == 1
        assert "it has not ticked since" in capsys.readouterr().out
    finally:
        still.close()


def test_cli_errors(tmp_path, capsys):
    assert main(["xcp", "info", "--interface", "virtual", "--channel", "nobody-here", "--timeout", "0.1"]) == 1
    assert "no answer from the XCP slave" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["xcp", "info", "--xcp-ids", "0x7F0"])
    assert e.value.code == 2
    assert main(["gains", "flash", str(tmp_path / "missing.bin"), "--interface", "virtual"]) == 2
    assert main(["xcp", "record", "--list"]) == 0
    assert "switch_tick" in capsys.readouterr().out


def test_a_command_sent_before_the_node_runs_goes_unanswered():
    """The rig's controller answers only what came once it runs: a CONNECT
    sent while it was set up and waiting for GO stays unanswered (a board in
    reset), and is counted; the control, a CONNECT once its first heartbeat
    is out, is answered. Over python-can's virtual bus, in this process."""
    from hil.rig.controller import serve
    from hil.rig.process import Stop

    channel = "xcp-before-start"
    node = ControllerNode(C, create("python", FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5))
    connect = can.Message(arbitration_id=X.RX_ID, data=bytes([0xFF, 0]), is_extended_id=False)
    stop, answers, sent_after = Stop(), [], threading.Event()
    with can.Bus(interface="virtual", channel=channel) as rig_bus, \
            can.Bus(interface="virtual", channel=channel) as master:

        def mastering():
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not stop.requested:
                msg = master.recv(0.05)
                if msg is None:
                    continue
                if msg.arbitration_id == C.frame_id(F.HB_CTRL):
                    if not sent_after.is_set():
                        master.send(connect)  # the node runs: its heartbeat is out
                        sent_after.set()
                    elif answers:  # the next heartbeat: every answer to the two is out by then
                        break
                elif msg.arbitration_id == X.TX_ID:
                    answers.append(bytes(msg.data))
            stop.requested = True

        t = threading.Thread(target=mastering)
        stats = serve(rig_bus, node, 0.001, 0.0, stop, on_ready=lambda: (master.send(connect), t.start()))
        t.join(10)
    assert sent_after.is_set() and stats["frames_before_start"] == 1, stats["frames_before_start"]
    assert len(answers) == 1 and answers[0][0] == 0xFF and len(answers[0]) == 8, answers  # the control's


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_flash_into_the_running_rig(tmp_path, capsys):
    """hil run over udp_multicast, and once it sends `hil gains flash` from
    another process: the loop switches at a tick boundary with no fault and
    no lost tick, the capture holds the XCP frames, the summary says where.
    The run is long enough for the flash tool's start on a busy host (its
    imports take seconds there); the switch tick says it came in the run."""
    g = tmp_path / "new.bin"
    G.write(table("q31", 1.1), g)
    key = tmp_path / "board.key"
    assert main(["xcp", "keygen", "--out", str(key)]) == 0
    port = free_port(udp=True)
    out = tmp_path / "run"
    rig = subprocess.Popen([sys.executable, "-m", "hil", "run", "--duration", "15", "--out", str(out), "--port",
                            str(port), "--xcp-key", str(key)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    flash_argv = [sys.executable, "-m", "hil", "gains", "flash", str(g), "--no-validate", "--json",
                  "--interface", "udp_multicast", "--port", str(port), "--timeout", "2"]
    try:
        deadline = time.monotonic() + 60
        while not (out / "capture.log").exists() or (out / "capture.log").stat().st_size < 10_000:
            assert time.monotonic() < deadline and rig.poll() is None, "the rig did not start"
            time.sleep(0.1)
        capsys.readouterr()
        refused = main(flash_argv[3:])  # no key: refused (here, where the imports are done)
        locked = capsys.readouterr().err
        flash = subprocess.run([*flash_argv, "--key-file", str(key)], capture_output=True, text=True, timeout=60)
        recorded = main(["xcp", "record", "--signals", "code1", "--duration", "1", "--prescaler", "10", "--out",
                         str(tmp_path / "rec.mf4"), "--key-file", str(key), *flash_argv[-6:]])
        report = rig.communicate(timeout=120)[0]
    finally:
        if rig.poll() is None:
            rig.kill()
    assert refused == 1 and "is locked (seed and key)" in locked, locked
    assert flash.returncode == 0, flash.stderr
    r = json.loads(flash.stdout)
    assert r["switched"] and r["validation"] == "skipped (--no-validate)"
    summary = json.loads((out / "summary.json").read_text())
    ctl = summary["controller"]
    assert ctl["switch_tick"] == r["switch_tick"] and ctl["ecu_page"] == 1
    assert ctl["safe_entries"] == 0 and ctl["joint_faults"] == 0 and ctl["missed_ticks"] == 0
    text = (out / "summary.txt").read_text()
    assert f"calibration: the loop ran page 1 from tick {r['switch_tick']} on" in text
    assert "XCP slave: calibration and DAQ locked behind seed and key" in text and ctl["xcp_protection"] != "open"
    frames = [(int(fid, 16), bytes.fromhex(d)) for fid, d in
              (line.split()[2].split("#") for line in (out / "capture.log").read_text().splitlines())]
    ids = [fid for fid, _ in frames]
    # every command of the sessions (the flash's among them) and an answer to each on the bus: none lost
    n_cmd = ids.count(X.RX_ID)
    n_res = sum(1 for fid, d in frames if fid == X.TX_ID and d[:1] in (b"\xff", b"\xfe"))
    assert n_cmd == n_res >= r["commands"] > 2 * 104 // 6, (n_cmd, n_res, r["commands"])
    # the DAQ record, timestamped by the slave's clock, lines up with the plant's ticks in the capture: each
    # sample's first DTO goes out with the FA_CMD that answered the plant's tick it sampled (fw_tick = that
    # tick + 1, no FA_SYNC lost on loopback), and after that tick's FA_SYNC; how many ticks after is the node's
    # lag behind the plant in real time, the host's timing (the summary's command age), not checked here
    assert recorded == 0
    sync_id, cmd_id = C.frame_id(F.SYNC), C.frame_id(F.CMD)
    tick = answered = None
    lined_up, stamps = 0, []
    for fid, d in frames:
        if fid == sync_id:
            tick = C.decode(fid, d)[1]["tick"]
        elif fid == cmd_id:
            answered = C.decode(fid, d)[1]["tick"]
        elif fid == X.TX_ID and d[:1] == b"\x00" and len(d) >= 5:
            stamp_us = struct.unpack_from("<I", d, 1)[0]
            stamps.append(stamp_us)
            # the DBC's tick signals have 16 bits; the FA_SYNC of the tick came before its answer
            assert stamp_us % 1000 == 0 and (stamp_us // 1000 - 1) % (1 << 16) == answered, (stamp_us, answered)
            assert (tick - answered) % (1 << 16) < 1000, (answered, tick)
            lined_up += 1
    with open(tmp_path / "rec.csv") as f:
        rows = f.read().splitlines()
    recorded_us = [int(x.split(",")[1]) for x in rows[1:]]  # the record's samples: each one the bus carried
    assert rows[0].startswith("t_s,slave_time_us,fw_tick") and lined_up >= 50
    assert set(recorded_us) <= set(stamps) and len(recorded_us) >= 0.9 * lined_up, (len(recorded_us), lined_up)
    assert summary["frames_xcp"] == {"XCP_CMD": ids.count(X.RX_ID), "XCP_RES": ids.count(X.TX_ID)}
    assert summary["frames_foreign"] == {}
    assert 0 < r["switch_tick"] < summary["ticks"] and summary["completed"], (r["switch_tick"], summary["ticks"])
    # the run's verdict: a clean pass, or (this host's timing) not a clean one; its exit code says which
    first = report.splitlines()[0]
    assert (rig.returncode, "NOT A CLEAN PASS" in first or "PASS" not in first) in ((0, False), (3, True)), \
        (rig.returncode, first)


# -- the error semantics, from the standard -------------------------------------------------------------------
def _std_codes():
    """The command PIDs and error codes by name, as pyxcp (a master nobody here wrote) defines them."""
    from pyxcp.types import Command, XcpError

    return ({c.name: int(c) for c in Command}, {str(k): v for k, v in XcpError.encmapping.items()})


LOCK = object()  # a row's set-up starts with it: the slave holds SECRET
SECRET, NONCE = bytes(range(0x40, 0x50)), bytes(range(8))


def _std_table():
    """(what, set-up commands, command, what the slave must answer) from the ASAM MCD-1 XCP standard's
    definitions of the commands and their negative responses: "ok" a positive response (0xFF first), an error
    name the ERR packet (0xFE, the code), a set of names where the standard lets the slave choose, None no
    answer at all. Byte order Intel, address extension 0, as the slave's CONNECT says."""
    pid, _ = _std_codes()
    p = lambda name, *rest: bytes([pid[name], *rest])  # noqa: E731
    addr = lambda a: struct.pack("<I", a)  # noqa: E731
    connect = p("CONNECT", 0)
    mta = lambda a: p("SET_MTA", 0, 0, 0) + addr(a)  # noqa: E731
    free, alloc1 = p("FREE_DAQ"), p("ALLOC_DAQ", 0, 1, 0)
    running = [connect, free, alloc1, p("ALLOC_ODT", 0, 0, 0, 1), p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 1),
               p("SET_DAQ_PTR", 0, 0, 0, 0, 0), p("WRITE_DAQ", 0xFF, 4, 0) + addr(X.MEAS_ADDR),
               p("SET_DAQ_LIST_MODE", 0, 0, 0, 0, 0, 1, 0), p("START_STOP_DAQ_LIST", 1, 0, 0)]
    return [
        ("a command before CONNECT is not answered", [], p("SHORT_UPLOAD", 1, 0, 0) + addr(X.MEAS_ADDR), None),
        ("CONNECT in normal mode", [], connect, "ok"),
        ("an optional command the slave does not have (GET_ID)", [connect], p("GET_ID", 0), "ERR_CMD_UNKNOWN"),
        ("a command shorter than its parameters (SET_MTA)", [connect], p("SET_MTA", 0, 0), "ERR_CMD_SYNTAX"),
        ("SYNCH is answered with ERR_CMD_SYNCH by definition", [connect], p("SYNCH"), "ERR_CMD_SYNCH"),
        ("SHORT_UPLOAD of more than MAX_CTO - 1 bytes", [connect], p("SHORT_UPLOAD", 8, 0, 0) + addr(X.MEAS_ADDR),
         "ERR_OUT_OF_RANGE"),
        ("SHORT_UPLOAD outside the memory map", [connect], p("SHORT_UPLOAD", 1, 0, 0) + addr(0),
         {"ERR_OUT_OF_RANGE", "ERR_ACCESS_DENIED"}),
        ("SHORT_UPLOAD of the measurement block", [connect], p("SHORT_UPLOAD", 4, 0, 0) + addr(X.MEAS_ADDR), "ok"),
        ("DOWNLOAD into the reference page", [connect, p("SET_CAL_PAGE", 0x02, 0, 0), mta(X.CAL_ADDR + 20)],
         p("DOWNLOAD", 1, 0), "ERR_WRITE_PROTECTED"),
        ("DOWNLOAD into the measurement block", [connect, mta(X.MEAS_ADDR)], p("DOWNLOAD", 1, 0),
         "ERR_WRITE_PROTECTED"),
        ("DOWNLOAD into a working page", [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20)],
         p("DOWNLOAD", 1, 0), "ok"),
        ("SET_CAL_PAGE for neither the ECU nor the XCP", [connect], p("SET_CAL_PAGE", 0x00, 0, 1),
         "ERR_MODE_NOT_VALID"),
        ("SET_CAL_PAGE of a segment that does not exist", [connect], p("SET_CAL_PAGE", 0x02, 1, 1),
         "ERR_SEGMENT_NOT_VALID"),
        ("SET_CAL_PAGE of a page that does not exist", [connect], p("SET_CAL_PAGE", 0x02, 0, X.N_PAGES),
         "ERR_PAGE_NOT_VALID"),
        ("GET_CAL_PAGE for the ECU and the XCP at once", [connect], p("GET_CAL_PAGE", 0x03, 0),
         "ERR_MODE_NOT_VALID"),
        ("COPY_CAL_PAGE onto the reference page", [connect], p("COPY_CAL_PAGE", 0, 1, 0, 0), "ERR_WRITE_PROTECTED"),
        ("SET_CAL_PAGE for the ECU of a page that is no table to run (its CRC-32 zeroed)",
         [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 100), p("DOWNLOAD", 4, 0, 0, 0, 0)],
         p("SET_CAL_PAGE", 0x01, 0, 1), "ERR_VERIFY"),
        ("ALLOC_ODT after FREE_DAQ with no ALLOC_DAQ", [connect, free], p("ALLOC_ODT", 0, 0, 0, 1), "ERR_SEQUENCE"),
        ("ALLOC_DAQ of more lists than the slave has", [connect, free], p("ALLOC_DAQ", 0, X.MAX_DAQ + 1, 0),
         "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_ODT of more ODTs than the slave has", [connect, free, alloc1],
         p("ALLOC_ODT", 0, 0, 0, X.MAX_ODT + 1), "ERR_MEMORY_OVERFLOW"),
        ("START_STOP_DAQ_LIST of a list whose entries were never written",
         [connect, free, alloc1, p("ALLOC_ODT", 0, 0, 0, 1), p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 1)],
         p("START_STOP_DAQ_LIST", 1, 0, 0), "ERR_DAQ_CONFIG"),
        ("SET_DAQ_PTR into a running list", running, p("SET_DAQ_PTR", 0, 0, 0, 0, 0), "ERR_DAQ_ACTIVE"),
        ("SET_DAQ_LIST_MODE of a running list", running, p("SET_DAQ_LIST_MODE", 0, 0, 0, 0, 0, 1, 0),
         "ERR_DAQ_ACTIVE"),
        ("a command after DISCONNECT is not answered", [connect, p("DISCONNECT")],
         p("SHORT_UPLOAD", 1, 0, 0) + addr(X.MEAS_ADDR), None),
        # resource protection: LOCK first, a slave holding a secret (every resource it has locked at CONNECT)
        ("GET_SEED of a resource the slave does not protect, on an open slave: a seed of length 0",
         [connect], p("GET_SEED", 0, 0x01), "ok"),
        ("DOWNLOAD while CAL/PAG is locked", [LOCK, connect, mta(X.CAL_ADDR + 20)], p("DOWNLOAD", 1, 0),
         "ERR_ACCESS_LOCKED"),
        ("SET_CAL_PAGE while CAL/PAG is locked", [LOCK, connect], p("SET_CAL_PAGE", 0x02, 0, 1),
         "ERR_ACCESS_LOCKED"),
        ("GET_CAL_PAGE while CAL/PAG is locked", [LOCK, connect], p("GET_CAL_PAGE", 0x01, 0), "ERR_ACCESS_LOCKED"),
        ("COPY_CAL_PAGE while CAL/PAG is locked", [LOCK, connect], p("COPY_CAL_PAGE", 0, 0, 0, 1),
         "ERR_ACCESS_LOCKED"),
        ("FREE_DAQ while DAQ is locked", [LOCK, connect], free, "ERR_ACCESS_LOCKED"),
        ("GET_DAQ_PROCESSOR_INFO while DAQ is locked", [LOCK, connect], p("GET_DAQ_PROCESSOR_INFO"),
         "ERR_ACCESS_LOCKED"),
        ("START_STOP_SYNCH while DAQ is locked", [LOCK, connect], p("START_STOP_SYNCH", 0), "ERR_ACCESS_LOCKED"),
        ("SHORT_UPLOAD is not a protected command", [LOCK, connect], p("SHORT_UPLOAD", 4, 0, 0) + addr(X.MEAS_ADDR),
         "ok"),
        ("GET_SEED of the DAQ resource", [LOCK, connect], p("GET_SEED", 0, 0x04), "ok"),
        ("GET_SEED of a resource the slave does not have (PGM)", [LOCK, connect], p("GET_SEED", 0, 0x10),
         "ERR_OUT_OF_RANGE"),
        ("GET_SEED of two resources at once", [LOCK, connect], p("GET_SEED", 0, 0x05), "ERR_OUT_OF_RANGE"),
        ("GET_SEED of the remaining part with no first part", [LOCK, connect], p("GET_SEED", 1, 0),
         "ERR_SEQUENCE"),
        ("UNLOCK with no GET_SEED before", [LOCK, connect], p("UNLOCK", 8, 1, 2, 3, 4, 5, 6), "ERR_SEQUENCE"),
        ("UNLOCK before the whole seed was fetched", [LOCK, connect, p("GET_SEED", 0, 0x01)],
         p("UNLOCK", 8, 1, 2, 3, 4, 5, 6), "ERR_SEQUENCE"),
        ("UNLOCK with a key of the wrong length: a wrong key",
         [LOCK, connect, p("GET_SEED", 0, 0x01), p("GET_SEED", 1, 0)], p("UNLOCK", 4, 1, 2, 3, 4),
         "ERR_ACCESS_LOCKED"),
        ("GET_STATUS of a locked slave: the resource protection status", [LOCK, connect], p("GET_STATUS"),
         bytes((0xFF, 0, RES_CAL_PAG | RES_DAQ, 0, 0, 0))),
        *_edge_rows(p, addr, connect, mta, free, alloc1, running),
        *_key_rows(p, connect, mta),
    ]


def _key_rows(p, connect, mta):
    """Seed and key whole: the slave's first seed is KEY.seed(SECRET, NONCE, 0) (its nonce and its count of
    seeds given), so the table can hold the right key; a master that pads its frames to 8 bytes (as many do)
    sends the key's last two bytes with padding after them."""
    from firmware_model import xcp_key as KEY

    key = KEY.key(SECRET, RES_CAL_PAG, KEY.seed(SECRET, NONCE, 0))
    seeded = [LOCK, connect, p("GET_SEED", 0, RES_CAL_PAG), p("GET_SEED", 1, 0)]
    first = p("UNLOCK", 8, *key[:6])
    last = p("UNLOCK", 2, *key[6:]) + b"\x55" * 4  # padded
    unlocked = [*seeded, first, last]
    return [
        ("GET_SEED of the remaining part after a seed of length 0 (an open slave)",
         [connect, p("GET_SEED", 0, RES_CAL_PAG)], p("GET_SEED", 1, 0), "ERR_SEQUENCE"),
        ("UNLOCK of the key's first six bytes: still locked", seeded, first, bytes((0xFF, RES_CAL_PAG | RES_DAQ))),
        ("UNLOCK of the key's last two bytes, padded: CAL/PAG open, DAQ still locked", [*seeded, first], last,
         bytes((0xFF, RES_DAQ))),
        ("UNLOCK of the key's rest with another length than what is left", [*seeded, first],
         p("UNLOCK", 3, *key[6:], 0), "ERR_SEQUENCE"),
        ("UNLOCK with fewer key bytes than its length says", seeded, p("UNLOCK", 8, *key[:3]), "ERR_CMD_SYNTAX"),
        ("UNLOCK again after an UNLOCK that opened CAL/PAG, with no GET_SEED", unlocked, first, "ERR_SEQUENCE"),
        ("DOWNLOAD into a working page once CAL/PAG is open",
         [*unlocked, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20)], p("DOWNLOAD", 1, 0), "ok"),
        ("GET_STATUS once CAL/PAG is open", unlocked, p("GET_STATUS"), bytes((0xFF, 0, RES_DAQ, 0, 0, 0))),
        ("FREE_DAQ once CAL/PAG is open: DAQ is still locked", unlocked, p("FREE_DAQ"), "ERR_ACCESS_LOCKED"),
        # the ECU page: a page about to run is protected; a switch taken back is no switch
        ("SET_CAL_PAGE for the ECU of a segment that does not exist", [connect], p("SET_CAL_PAGE", 0x01, 1, 1),
         "ERR_SEGMENT_NOT_VALID"),
        ("SET_CAL_PAGE for all segments (bit 7) of page 1", [connect], p("SET_CAL_PAGE", 0x82, 5, 1), "ok"),
        ("DOWNLOAD into the page about to be the ECU page",
         [connect, p("SET_CAL_PAGE", 0x01, 0, 1), p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20)],
         p("DOWNLOAD", 1, 0), "ERR_WRITE_PROTECTED"),
        ("DOWNLOAD into a page whose switch was taken back before the tick",
         [connect, p("SET_CAL_PAGE", 0x01, 0, 1), p("SET_CAL_PAGE", 0x01, 0, 0), p("SET_CAL_PAGE", 0x02, 0, 1),
          mta(X.CAL_ADDR + 20)], p("DOWNLOAD", 1, 0), "ok"),
        ("COPY_CAL_PAGE onto the page about to be the ECU page", [connect, p("SET_CAL_PAGE", 0x01, 0, 1)],
         p("COPY_CAL_PAGE", 0, 0, 0, 1), "ERR_WRITE_PROTECTED"),
        ("a second switch, to page 2, replaces the first", [connect, p("SET_CAL_PAGE", 0x01, 0, 1),
                                                           p("SET_CAL_PAGE", 0x01, 0, 2), p("SET_CAL_PAGE", 0x02, 0, 1),
                                                           mta(X.CAL_ADDR + 20)], p("DOWNLOAD", 1, 0), "ok"),
    ]


RES_CAL_PAG, RES_DAQ = 0x01, 0x04  # the standard's resource bits


def _edge_rows(p, addr, connect, mta, free, alloc1, running):
    """The rows at each limit the slave declares (MAX_DAQ, its ODTs and entries, MAX_ODT_ENTRY_SIZE_DAQ, the
    pages, the map) and one past it, and the positive responses whose bytes the standard lays out."""
    page = G.to_binary(table("q31"))  # the reference page of _slave_of's slaves
    crc = zlib.crc32(page[:100]).to_bytes(4, "little")
    w = lambda v: struct.pack("<H", v)  # noqa: E731
    odt1 = [connect, free, alloc1, p("ALLOC_ODT", 0, 0, 0, 1)]
    entry1 = [*odt1, p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 1), p("SET_DAQ_PTR", 0, 0, 0, 0, 0)]
    two = [connect, free, p("ALLOC_DAQ", 0, 2, 0), p("ALLOC_ODT", 0, 0, 0, 2), p("ALLOC_ODT", 0, 1, 0, 1)]
    meas = lambda off: struct.pack("<I", X.MEAS_ADDR + off)  # noqa: E731
    return [
        # DAQ allocation: the order FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, and the slave's limits
        ("ALLOC_DAQ of as many lists as the slave has", [connect, free], p("ALLOC_DAQ", 0) + w(X.MAX_DAQ), "ok"),
        ("ALLOC_DAQ of 256 lists (the count is a WORD)", [connect, free], p("ALLOC_DAQ", 0) + w(0x100),
         "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_DAQ again without FREE_DAQ", [connect, free, alloc1], alloc1, "ERR_SEQUENCE"),
        ("ALLOC_DAQ after ALLOC_ODT", odt1, alloc1, "ERR_SEQUENCE"),
        ("ALLOC_ODT of as many ODTs as the slave has", [connect, free, alloc1],
         p("ALLOC_ODT", 0, 0, 0, X.MAX_ODT), "ok"),
        ("ALLOC_ODT of a list that was not allocated", [connect, free, alloc1], p("ALLOC_ODT", 0, 1, 0, 1),
         "ERR_OUT_OF_RANGE"),
        ("ALLOC_ODT after ALLOC_ODT_ENTRY", entry1[:-1], p("ALLOC_ODT", 0, 0, 0, 1), "ERR_SEQUENCE"),
        ("ALLOC_ODT_ENTRY before any ALLOC_ODT", [connect, free, alloc1], p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 1),
         "ERR_SEQUENCE"),
        ("ALLOC_ODT_ENTRY of an ODT that was not allocated", odt1, p("ALLOC_ODT_ENTRY", 0, 0, 0, 1, 1),
         "ERR_OUT_OF_RANGE"),
        ("ALLOC_ODT_ENTRY of list 0xFFFF (the list number is an unsigned WORD)", odt1,
         p("ALLOC_ODT_ENTRY", 0) + w(0xFFFF) + bytes((0, 1)), "ERR_OUT_OF_RANGE"),
        ("ALLOC_ODT_ENTRY of a list that was not allocated", odt1, p("ALLOC_ODT_ENTRY", 0, 1, 0, 0, 1),
         "ERR_OUT_OF_RANGE"),
        ("ALLOC_ODT_ENTRY of as many entries as the slave has", odt1,
         p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, X.MAX_ENTRIES), "ok"),
        ("ALLOC_ODT_ENTRY of one entry more than the slave has", odt1,
         p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, X.MAX_ENTRIES + 1), "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_ODT_ENTRY past the slave's entries over two ODTs",
         [*two[:4], p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, X.MAX_ENTRIES - 1)], p("ALLOC_ODT_ENTRY", 0, 0, 0, 1, 2),
         "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_ODT_ENTRY past the slave's entries over three ODTs",
         [connect, free, alloc1, p("ALLOC_ODT", 0, 0, 0, 3), p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 20),
          p("ALLOC_ODT_ENTRY", 0, 0, 0, 1, 10)], p("ALLOC_ODT_ENTRY", 0, 0, 0, 2, 5), "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_ODT of a list a second time (this slave: a list's ODTs are one block)", odt1,
         p("ALLOC_ODT", 0, 0, 0, 1), "ERR_SEQUENCE"),
        ("ALLOC_DAQ of 0x8000 lists (an unsigned WORD)", [connect, free], p("ALLOC_DAQ", 0) + w(0x8000),
         "ERR_MEMORY_OVERFLOW"),
        ("ALLOC_ODT of list 0x8000 (an unsigned WORD)", [connect, free, alloc1],
         p("ALLOC_ODT", 0) + w(0x8000) + bytes((1,)), "ERR_OUT_OF_RANGE"),
        ("ALLOC_ODT past the slave's ODTs over two lists", [*two[:3], p("ALLOC_ODT", 0, 0, 0, X.MAX_ODT - 1)],
         p("ALLOC_ODT", 0, 1, 0, 2), "ERR_MEMORY_OVERFLOW"),
        # DAQ pointer and entries
        ("SET_DAQ_PTR to an entry that was not allocated", entry1[:-1], p("SET_DAQ_PTR", 0, 0, 0, 0, 1),
         "ERR_OUT_OF_RANGE"),
        ("SET_DAQ_PTR to an ODT that was not allocated", entry1[:-1], p("SET_DAQ_PTR", 0, 0, 0, 1, 0),
         "ERR_OUT_OF_RANGE"),
        ("SET_DAQ_PTR to a list that was not allocated", entry1[:-1], p("SET_DAQ_PTR", 0, 1, 0, 0, 0),
         "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ with no SET_DAQ_PTR", entry1[:-1], p("WRITE_DAQ", 0xFF, 1, 0) + meas(0),
         {"ERR_SEQUENCE", "ERR_DAQ_CONFIG"}),
        ("WRITE_DAQ of MAX_ODT_ENTRY_SIZE_DAQ bytes", entry1, p("WRITE_DAQ", 0xFF, X.ODT_BYTES, 0) + meas(0), "ok"),
        ("WRITE_DAQ of one byte more than MAX_ODT_ENTRY_SIZE_DAQ", entry1,
         p("WRITE_DAQ", 0xFF, X.ODT_BYTES + 1, 0) + meas(0), "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ of 0 bytes", entry1, p("WRITE_DAQ", 0xFF, 0, 0) + meas(0), "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ of a bit (the slave has no bitwise DAQ)", entry1, p("WRITE_DAQ", 0, 1, 0) + meas(0),
         "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ with address extension 1", entry1, p("WRITE_DAQ", 0xFF, 1, 1) + meas(0), "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ of the measurement block's last byte", entry1,
         p("WRITE_DAQ", 0xFF, 1, 0) + meas(X.MEAS.size - 1), "ok"),
        ("WRITE_DAQ past the measurement block's end", entry1, p("WRITE_DAQ", 0xFF, 2, 0) + meas(X.MEAS.size - 1),
         "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ before the measurement block", entry1,
         p("WRITE_DAQ", 0xFF, 1, 0) + struct.pack("<I", X.MEAS_ADDR - 1), "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ past the ODT's last entry (the pointer moved on)",
         [*entry1, p("WRITE_DAQ", 0xFF, 1, 0) + meas(0)], p("WRITE_DAQ", 0xFF, 1, 0) + meas(1), "ERR_OUT_OF_RANGE"),
        ("WRITE_DAQ filling an ODT's DTO exactly (two entries of 4 and 3 bytes)",
         [*odt1, p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 2), p("SET_DAQ_PTR", 0, 0, 0, 0, 0),
          p("WRITE_DAQ", 0xFF, 4, 0) + meas(0)], p("WRITE_DAQ", 0xFF, 3, 0) + meas(8), "ok"),
        ("WRITE_DAQ of entries over a DTO's 7 bytes",
         [*odt1, p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 2), p("SET_DAQ_PTR", 0, 0, 0, 0, 0),
          p("WRITE_DAQ", 0xFF, 4, 0) + meas(0)], p("WRITE_DAQ", 0xFF, 4, 0) + meas(8), "ERR_DAQ_CONFIG"),
        ("WRITE_DAQ into a running list (the pointer set back before the start)",
         [*running[:-1], p("SET_DAQ_PTR", 0, 0, 0, 0, 0), running[-1]], p("WRITE_DAQ", 0xFF, 1, 0) + meas(0),
         "ERR_DAQ_ACTIVE"),
        # list mode, start and stop
        ("SET_DAQ_LIST_MODE with prescaler 0", entry1, p("SET_DAQ_LIST_MODE", 0, 0, 0, 0, 0, 0, 0),
         "ERR_OUT_OF_RANGE"),
        ("SET_DAQ_LIST_MODE on an event channel the slave does not have", entry1,
         p("SET_DAQ_LIST_MODE", 0, 0, 0, 1, 0, 1, 0), "ERR_OUT_OF_RANGE"),
        ("SET_DAQ_LIST_MODE of a list that was not allocated", entry1, p("SET_DAQ_LIST_MODE", 0, 1, 0, 0, 0, 1, 0),
         "ERR_OUT_OF_RANGE"),
        ("SET_DAQ_LIST_MODE direction STIM (the slave has DAQ only)", entry1,
         p("SET_DAQ_LIST_MODE", 0x02, 0, 0, 0, 0, 1, 0), "ERR_MODE_NOT_VALID"),
        ("SET_DAQ_LIST_MODE with a timestamp", entry1, p("SET_DAQ_LIST_MODE", 0x10, 0, 0, 0, 0, 1, 0), "ok"),
        ("START_STOP_DAQ_LIST in mode 3", running[:-1], p("START_STOP_DAQ_LIST", 3, 0, 0), "ERR_MODE_NOT_VALID"),
        ("START_STOP_DAQ_LIST of a list that was not allocated", running[:-1], p("START_STOP_DAQ_LIST", 1, 1, 0),
         "ERR_OUT_OF_RANGE"),
        ("START_STOP_DAQ_LIST of the second list: FIRST_PID, the ODTs before it",
         [*two, p("ALLOC_ODT_ENTRY", 0, 0, 0, 0, 1), p("ALLOC_ODT_ENTRY", 0, 0, 0, 1, 1),
          p("ALLOC_ODT_ENTRY", 0, 1, 0, 0, 1), p("SET_DAQ_PTR", 0, 1, 0, 0, 0), p("WRITE_DAQ", 0xFF, 4, 0) + meas(0)],
         p("START_STOP_DAQ_LIST", 2, 1, 0), bytes((0xFF, 2))),
        ("START_STOP_DAQ_LIST stop of the first list: FIRST_PID 0", running, p("START_STOP_DAQ_LIST", 0, 0, 0),
         bytes((0xFF, 0))),
        ("START_STOP_SYNCH in mode 3", [connect], p("START_STOP_SYNCH", 3), "ERR_MODE_NOT_VALID"),
        ("GET_STATUS while a list runs: DAQ_RUNNING", running, p("GET_STATUS"), bytes((0xFF, 0x40, 0, 0, 0, 0))),
        ("GET_STATUS after START_STOP_SYNCH stopped every list", [*running, p("START_STOP_SYNCH", 0)],
         p("GET_STATUS"), bytes((0xFF, 0, 0, 0, 0, 0))),
        ("GET_STATUS of a list selected and started by START_STOP_SYNCH",
         [*running[:-1], p("START_STOP_DAQ_LIST", 2, 0, 0), p("START_STOP_SYNCH", 1)], p("GET_STATUS"),
         bytes((0xFF, 0x40, 0, 0, 0, 0))),
        ("GET_STATUS of a list only selected", [*running[:-1], p("START_STOP_DAQ_LIST", 2, 0, 0)], p("GET_STATUS"),
         bytes((0xFF, 0, 0, 0, 0, 0))),
        ("GET_STATUS of a list selected and stopped by START_STOP_SYNCH",
         [*running, p("START_STOP_DAQ_LIST", 2, 0, 0), p("START_STOP_SYNCH", 2)], p("GET_STATUS"),
         bytes((0xFF, 0, 0, 0, 0, 0))),
        ("GET_STATUS of a running list whose selection START_STOP_SYNCH 1 left alone",
         [*running, p("START_STOP_SYNCH", 1)], p("GET_STATUS"), bytes((0xFF, 0x40, 0, 0, 0, 0))),
        ("GET_DAQ_RESOLUTION_INFO: granularity 1, MAX_ODT_ENTRY_SIZE_DAQ 7, a 4-byte timestamp of 1 us, 1 tick",
         [connect], p("GET_DAQ_RESOLUTION_INFO"), bytes((0xFF, 1, 7, 1, 0, 0x34, 1, 0))),
        ("GET_DAQ_PROCESSOR_INFO: dynamic, prescaler, timestamps; MAX_DAQ, one event", [connect],
         p("GET_DAQ_PROCESSOR_INFO"), bytes((0xFF, 0x13)) + w(X.MAX_DAQ) + w(1) + bytes((0, 0))),
        # memory: the MTA, its extension, sizes at and past their limits, the bytes themselves
        ("SET_MTA with address extension 1", [connect], p("SET_MTA", 0, 0, 1) + addr(X.CAL_ADDR), "ERR_OUT_OF_RANGE"),
        ("UPLOAD of 0 bytes", [connect, mta(X.CAL_ADDR)], p("UPLOAD", 0), "ERR_OUT_OF_RANGE"),
        ("UPLOAD of 8 bytes (more than MAX_CTO - 1)", [connect, mta(X.CAL_ADDR)], p("UPLOAD", 8), "ERR_OUT_OF_RANGE"),
        ("UPLOAD of 7 bytes at the MTA", [connect, mta(X.CAL_ADDR)], p("UPLOAD", 7), b"\xff" + page[:7]),
        ("UPLOAD after an UPLOAD: the MTA moved on", [connect, mta(X.CAL_ADDR), p("UPLOAD", 3)], p("UPLOAD", 5),
         b"\xff" + page[3:8]),
        ("SHORT_UPLOAD of 7 bytes", [connect], p("SHORT_UPLOAD", 7, 0, 0) + addr(X.CAL_ADDR + 8),
         b"\xff" + page[8:15]),
        ("SHORT_UPLOAD of 0 bytes", [connect], p("SHORT_UPLOAD", 0, 0, 0) + addr(X.CAL_ADDR), "ERR_OUT_OF_RANGE"),
        ("SHORT_UPLOAD with address extension 1", [connect], p("SHORT_UPLOAD", 1, 0, 1) + addr(X.CAL_ADDR),
         "ERR_OUT_OF_RANGE"),
        ("UPLOAD after SHORT_UPLOAD: the MTA after its bytes",
         [connect, p("SHORT_UPLOAD", 2, 0, 0) + addr(X.CAL_ADDR + 1)], p("UPLOAD", 2), b"\xff" + page[3:5]),
        ("UPLOAD of the page's last byte", [connect, mta(X.CAL_ADDR + len(page) - 1)], p("UPLOAD", 1),
         b"\xff" + page[-1:]),
        ("UPLOAD past the page's end", [connect, mta(X.CAL_ADDR + len(page) - 1)], p("UPLOAD", 2),
         "ERR_OUT_OF_RANGE"),
        ("BUILD_CHECKSUM of 100 bytes of the page: XCP_CRC_32 and its value",
         [connect, mta(X.CAL_ADDR)], p("BUILD_CHECKSUM", 0, 0, 0) + struct.pack("<I", 100),
         bytes((0xFF, 0x09, 0, 0)) + crc),
        ("BUILD_CHECKSUM of 0 bytes", [connect, mta(X.CAL_ADDR)], p("BUILD_CHECKSUM", 0, 0, 0) + struct.pack("<I", 0),
         "ERR_OUT_OF_RANGE"),
        ("BUILD_CHECKSUM past the page's end", [connect, mta(X.CAL_ADDR + 1)],
         p("BUILD_CHECKSUM", 0, 0, 0) + struct.pack("<I", len(page)), "ERR_OUT_OF_RANGE"),
        ("BUILD_CHECKSUM of the whole page", [connect, mta(X.CAL_ADDR)],
         p("BUILD_CHECKSUM", 0, 0, 0) + struct.pack("<I", len(page)),
         bytes((0xFF, 0x09, 0, 0)) + zlib.crc32(page).to_bytes(4, "little")),
        ("UPLOAD after BUILD_CHECKSUM: the MTA after the block",
         [connect, mta(X.CAL_ADDR), p("BUILD_CHECKSUM", 0, 0, 0) + struct.pack("<I", 100)], p("UPLOAD", 4),
         b"\xff" + page[100:104]),
        ("DOWNLOAD of 0 bytes", [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR)], p("DOWNLOAD", 0),
         "ERR_OUT_OF_RANGE"),
        ("DOWNLOAD of 7 bytes (more than MAX_CTO - 2)", [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR)],
         p("DOWNLOAD", 7, 1, 2, 3, 4, 5, 6), "ERR_OUT_OF_RANGE"),
        ("DOWNLOAD with fewer bytes than it says", [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR)],
         p("DOWNLOAD", 4, 1, 2), "ERR_CMD_SYNTAX"),
        ("UPLOAD of what a DOWNLOAD wrote into the working page",
         [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20), p("DOWNLOAD", 3, 7, 8, 9),
          mta(X.CAL_ADDR + 19)], p("UPLOAD", 5), b"\xff" + page[19:20] + bytes((7, 8, 9)) + page[23:24]),
        ("DOWNLOAD in a frame padded to 8 bytes writes its own bytes only",
         [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20), p("DOWNLOAD", 3, 7, 8, 9, 0x55, 0x55, 0x55),
          mta(X.CAL_ADDR + 19)], p("UPLOAD", 5), b"\xff" + page[19:20] + bytes((7, 8, 9)) + page[23:24]),
        # calibration pages
        ("SET_CAL_PAGE for the ECU alone leaves the XCP's page", [connect, p("SET_CAL_PAGE", 0x01, 0, 1)],
         p("GET_CAL_PAGE", 0x02, 0), bytes((0xFF, 0, 0, 0))),
        ("COPY_CAL_PAGE from a page that does not exist", [connect], p("COPY_CAL_PAGE", 0, X.N_PAGES, 0, 1),
         "ERR_PAGE_NOT_VALID"),
        ("COPY_CAL_PAGE to a page that does not exist", [connect], p("COPY_CAL_PAGE", 0, 0, 0, X.N_PAGES),
         "ERR_PAGE_NOT_VALID"),
        ("COPY_CAL_PAGE from a segment that does not exist", [connect], p("COPY_CAL_PAGE", 1, 0, 0, 1),
         "ERR_SEGMENT_NOT_VALID"),
        ("COPY_CAL_PAGE to a segment that does not exist", [connect], p("COPY_CAL_PAGE", 0, 0, 1, 1),
         "ERR_SEGMENT_NOT_VALID"),
        ("COPY_CAL_PAGE of the last page onto another working page", [connect], p("COPY_CAL_PAGE", 0, 2, 0, 1),
         "ok"),
        ("UPLOAD of a page COPY_CAL_PAGE copied over a download",
         [connect, p("SET_CAL_PAGE", 0x02, 0, 1), mta(X.CAL_ADDR + 20), p("DOWNLOAD", 1, 0xAB),
          p("COPY_CAL_PAGE", 0, 1, 0, 2), p("SET_CAL_PAGE", 0x02, 0, 2), mta(X.CAL_ADDR + 20)], p("UPLOAD", 1),
         bytes((0xFF, 0xAB))),
        ("GET_CAL_PAGE for the XCP after SET_CAL_PAGE", [connect, p("SET_CAL_PAGE", 0x02, 0, 2)],
         p("GET_CAL_PAGE", 0x02, 0), bytes((0xFF, 0, 0, 2))),
        ("GET_CAL_PAGE for the ECU after a switch to page 1", [connect, p("SET_CAL_PAGE", 0x01, 0, 1)],
         p("GET_CAL_PAGE", 0x01, 0), bytes((0xFF, 0, 0, 0))),  # the switch waits for the next tick
    ]


def _answer(node, command: bytes):
    frames = [d for fid, d in node.on_frame(X.RX_ID, command) if fid == X.TX_ID]
    assert len(frames) <= 1, frames
    return frames[0] if frames else None


@pytest.mark.parametrize("kind", ["python", "c", "pil"])
def test_each_slave_answers_as_the_standard_says(kind):
    """Every row of a table written from the standard's command and error
    definitions (not from what the slaves do), on each slave alone: the
    Python node, the C node, the Cortex-M4 image. Each error code the slave
    may send is provoked at least once; the codes are pyxcp's."""
    _, err = _std_codes()
    wrong, provoked = _against_the_standard(_slave_of(kind))
    assert wrong == [], "\n".join(wrong)
    # every error code the slave sends was provoked by the table (the standard's names, pyxcp's numbers); it
    # answers memory outside its map with ERR_OUT_OF_RANGE, which the standard allows, so never ERR_ACCESS_DENIED
    known = {n for n, v in err.items() if v in set(X.ERR.values())}
    assert known - provoked == {"ERR_ACCESS_DENIED"} and len(provoked) == len(X.ERR) - 1, (known - provoked)


def test_a_slave_that_misreads_the_standard_fails_the_table(monkeypatch):
    """The negative control: the Python slave made to answer a short command
    with ERR_CMD_UNKNOWN instead of ERR_CMD_SYNTAX (a misreading all three
    slaves could share) fails the table's rows for it (a command shorter than
    its parameters, a DOWNLOAD or an UNLOCK shorter than its count), and only
    those."""
    monkeypatch.setitem(X.ERR, "CMD_SYNTAX", X.ERR["CMD_UNKNOWN"])
    wrong, _ = _against_the_standard(_slave_of("python"))
    syntax = [what for what, _, _, want in _std_table() if want == "ERR_CMD_SYNTAX"]
    assert len(wrong) == len(syntax) == 3 and all(w.startswith(tuple(syntax)) for w in wrong), wrong


def _slave_of(kind: str):
    cfg = FirmwareConfig(fmt="q31")
    return {"python": lambda: ControllerNode(C, create("python", cfg, table("q31"), 1.0, 0.5)),
            "c": lambda: CNode(cfg, table("q31"), 1.0, 0.5), "pil": lambda: PilNode(cfg, table("q31"), 1.0, 0.5)}[kind]


def _against_the_standard(make) -> tuple[list[str], set[str]]:
    """The rows of the table a new slave from ``make()`` answers otherwise than the standard says, and the
    error names it sent as it should."""
    _, err = _std_codes()
    wrong, provoked = [], set()
    for what, setup, command, want in _std_table():
        node = make()
        if setup[:1] == [LOCK]:
            node.xcp_protect(SECRET, NONCE)
            setup = setup[1:]
        for c in setup:
            got = _answer(node, c)
            assert got is not None and got[0] == 0xFF, (what, c.hex(), got)
        got = _answer(node, command)
        if want is None:
            ok = got is None
        elif want == "ok":
            ok = got is not None and got[0] == 0xFF
        elif isinstance(want, bytes):  # a positive response whose bytes the standard lays out
            ok = got == want
        else:
            names = {want} if isinstance(want, str) else want
            ok = got is not None and len(got) >= 2 and got[0] == 0xFE and got[1] in {err[n] for n in names}
            if ok:
                provoked.add(next(n for n in names if err[n] == got[1]))
        if not ok:
            wrong.append(f"{what}: {command.hex(' ')} -> {got.hex(' ') if got else 'nothing'} (wants {want})")
    return wrong, provoked


# -- resource protection: seed and key ----------------------------------------------------------------------
SIPHASH_VECTORS = {  # SipHash-2-4, key 00..0f, message 00..n-1: the reference's vectors.h and the paper's appendix
    0: "310e0edd47db6f72", 1: "fd67dc93c539f874", 7: "37d1018bf50002ab", 8: "6224939a79f5f593",
    15: "e545be4961ca29a1"}


def test_siphash_is_the_papers_in_python_c_and_on_the_cortex_m4():
    """The key algorithm against the published vectors, in each implementation; the Cortex-M4's cost of a
    seed and of a key on the PIL cycle model, within 2 % of the 168,000 cycles of a 1 kHz tick at 168 MHz."""
    import ctypes

    from firmware_model import xcp_key as KEY
    from firmware_model.cref import load_library
    from firmware_model.pil import EmulatedCore, load_image

    key = bytes(range(16))
    lib = load_library()
    core = EmulatedCore(load_image(), measure=True)
    at_key, at_msg, at_out = core.alloc(16, 4), core.alloc(64, 4), core.alloc(16, 4)
    core.write(at_key, key)
    checked = 0
    for n, want in SIPHASH_VECTORS.items():
        msg = bytes(range(n))
        assert KEY.siphash24(key, msg).hex() == want, n
        out = ctypes.create_string_buffer(8)
        lib.fa_siphash24(key, msg, n, out)
        assert out.raw.hex() == want, n
        core.write(at_msg, msg.ljust(1, b"\0"))
        core.call("fa_siphash24", at_key, at_msg, n, at_out)
        assert core.read(at_out, 8).hex() == want, n
        checked += 1
    assert checked == len(SIPHASH_VECTORS)
    secret, nonce = SECRET, NONCE
    at_nonce, at_seed = core.alloc(8, 4), core.alloc(12, 4)
    core.write(at_key, secret)
    core.write(at_nonce, nonce)
    core.call("fa_xcp_compute_seed", at_key, at_nonce, 41, at_seed)
    seed_cycles = core.last.cycles
    assert core.read(at_seed, 12) == KEY.seed(secret, nonce, 41)
    core.call("fa_xcp_compute_key", at_key, KEY.DAQ, at_seed, at_out)
    key_cycles = core.last.cycles
    assert core.read(at_out, 8) == KEY.key(secret, KEY.DAQ, KEY.seed(secret, nonce, 41))
    assert seed_cycles + key_cycles <= 0.02 * 168_000, (seed_cycles, key_cycles)


def _unlock(node, resource, secret=SECRET, key=None):
    """GET_SEED (both parts) and UNLOCK (two frames) of one resource; (the seed, the answers to the UNLOCKs)."""
    from firmware_model import xcp_key as KEY

    first, rest = _answer(node, cmd(0xF8, 0, resource)), _answer(node, cmd(0xF8, 1, resource))
    assert first[:2] == bytes((0xFF, 12)) and len(first) == 8 and rest[:2] == bytes((0xFF, 6)) and len(rest) == 8
    seed = first[2:] + rest[2:]
    k = KEY.key(secret, resource, seed) if key is None else key
    return seed, [_answer(node, cmd(0xF7, 8) + k[:6]), _answer(node, cmd(0xF7, 2) + k[6:])]


@pytest.mark.parametrize("kind", ["python", "c", "pil"])
def test_seed_and_key_unlock_one_resource_and_a_wrong_key_ends_the_session(kind):
    """The standard's resource protection on each slave: CAL/PAG and DAQ locked at every CONNECT (GET_STATUS
    byte 2), the seed's 12 bytes in two GET_SEED answers (the remaining length first), the key's 8 bytes in
    two UNLOCKs, each answered with the protection status; the right key unlocks that resource alone; a wrong
    one is ERR_ACCESS_LOCKED and ends the session (the next command unanswered); at the next CONNECT all is
    locked again. The seeds come from the documented algorithm and never repeat: 300 in one power-on, across
    sessions, all different, and a slave with another nonce gives others."""
    from firmware_model import xcp_key as KEY

    node = _slave_of(kind)()
    node.xcp_protect(SECRET, NONCE)
    status = cmd(0xFD)
    assert _answer(node, cmd(0xFF, 0))[1] == 0x05  # CONNECT: the resources it has
    assert _answer(node, status)[2] == 0x05  # both locked
    seed, acks = _unlock(node, KEY.CAL_PAG)
    assert seed == KEY.seed(SECRET, NONCE, 0) and acks == [bytes((0xFF, 0x05)), bytes((0xFF, 0x04))]
    assert _answer(node, status)[2] == 0x04 and _answer(node, cmd(0xEA, 0x01, 0)) == bytes((0xFF, 0, 0, 0))
    assert _answer(node, cmd(0xD6)) == bytes((0xFE, X.ERR["ACCESS_LOCKED"]))  # DAQ still locked
    assert _answer(node, cmd(0xF8, 0, KEY.CAL_PAG)) == bytes((0xFF, 0))  # unlocked: a seed of length 0
    seed, acks = _unlock(node, KEY.DAQ, key=bytes(8))
    assert seed == KEY.seed(SECRET, NONCE, 1)
    assert acks == [bytes((0xFF, 0x04)), bytes((0xFE, X.ERR["ACCESS_LOCKED"]))]
    assert _answer(node, status) is None  # the session is over
    assert _answer(node, cmd(0xFF, 0)) is not None and _answer(node, status)[2] == 0x05  # locked again
    _, acks = _unlock(node, KEY.DAQ)
    assert acks[-1] == bytes((0xFF, 0x01)) and _answer(node, cmd(0xD6)) == bytes((0xFF,))
    seeds = {KEY.seed(SECRET, NONCE, n) for n in range(3)}
    for n in range(3, 300):
        if n % 50 == 0:
            _answer(node, cmd(0xFE))
            _answer(node, cmd(0xFF, 0))
        first, rest = _answer(node, cmd(0xF8, 0, KEY.CAL_PAG)), _answer(node, cmd(0xF8, 1, 0))
        seeds.add(first[2:] + rest[2:])
        assert first[2:] + rest[2:] == KEY.seed(SECRET, NONCE, n), n
    assert len(seeds) == 300
    other = _slave_of(kind)()
    other.xcp_protect(SECRET, bytes(7) + b"\x01")
    _answer(other, cmd(0xFF, 0))
    first, rest = _answer(other, cmd(0xF8, 0, KEY.CAL_PAG)), _answer(other, cmd(0xF8, 1, 0))
    assert first[2:] + rest[2:] not in seeds


@pytest.mark.parametrize("kind", ["python", "c", "pil"])
def test_ten_thousand_random_unlocks_never_unlock_or_disturb_the_loop(kind):
    """The hostile-command differential with seed and key: the same sensor frames to a locked node with no
    XCP traffic and to one fed 10,000 UNLOCK attempts with random keys (each after CONNECT and both GET_SEEDs,
    and 500 more UNLOCKs of random lengths and bytes out of sequence): the same commands and status frames,
    tick for tick, every attempt refused with ERR_ACCESS_LOCKED, and both resources still locked at the end."""
    rng = random.Random(35)
    attempts = 10_000
    n_ticks = 200
    xcp_at: dict[int, list] = {}
    for a in range(attempts):
        res = rng.choice((0x01, 0x04))
        frames = [cmd(0xFF, 0), cmd(0xF8, 0, res), cmd(0xF8, 1, res), cmd(0xF7, 8) + rng.randbytes(6),
                  cmd(0xF7, 2) + rng.randbytes(2)]
        if a % 20 == 0:
            frames.append(cmd(0xF7, rng.randrange(256)) + rng.randbytes(rng.randrange(7)))
        xcp_at.setdefault(a * n_ticks // attempts, []).extend(frames)
    make = _slave_of(kind)
    quiet, loud = make(), make()
    for n in (quiet, loud):
        n.xcp_protect(SECRET, NONCE)
    q = [f for fid, d in sensor_stream(n_ticks, {}) for f in quiet.on_frame(fid, d)]
    answers = [(fid, d, loud.on_frame(fid, d)) for fid, d in sensor_stream(n_ticks, xcp_at)]
    assert [f for fid, _, out in answers if fid != X.RX_ID for f in out if f[0] != X.TX_ID] == q
    unlock_answers = [out[0][1] if out else None for fid, d, out in answers if fid == X.RX_ID and d[0] == 0xF7]
    # each attempt's second UNLOCK: refused, the session ended (the out-of-sequence ones: refused or unanswered)
    refused = sum(1 for a in unlock_answers if a == bytes((0xFE, X.ERR["ACCESS_LOCKED"])))
    assert refused >= attempts and not any(a and a[0] == 0xFF and a[1] != 0x05 for a in unlock_answers)
    _answer(loud, cmd(0xFF, 0))
    assert _answer(loud, cmd(0xFD))[2] == 0x05


@pytest.mark.parametrize("with_key", [True, False])
def test_pyxcp_by_its_own_configuration_file_unlocks_and_flashes(with_key, tmp_path):
    """pyxcp as its users set it up: a pyxcp_conf.py read by pyxcp's own loader, its transport opened by
    pyxcp, the key function in ``c.General.seed_n_key_function``. With it, cond_unlock and a flash of a
    working page that the C node switches to; without it, pyxcp says it cannot unlock and the slave refuses
    the page switch with ERR_ACCESS_LOCKED, the loop left on page 0."""
    from pyxcp.config import PyXCP
    from pyxcp.master import Master

    from firmware_model import xcp_key as KEY

    KEY.write_key_file(tmp_path / "board.key", KEY.new_secret())
    node = CNode(FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5)
    node.xcp_protect(KEY.read_key_file(tmp_path / "board.key"))
    channel = f"pyxcp-conf-{with_key}"
    conf = tmp_path / "pyxcp_conf.py"
    conf.write_text("\n".join([
        "from firmware_model.xcp_key import key, read_key_file",
        f"SECRET = read_key_file({str(tmp_path / 'board.key')!r})",
        "def flexarm_key(resource, seed):",
        "    return key(SECRET, resource, seed)",
        "c = get_config()",
        "c.Transport.layer = 'CAN'",
        "c.Transport.timeout = 1.0",
        "c.Transport.Can.interface = 'virtual'",
        f"c.Transport.Can.channel = {channel!r}",
        "c.Transport.Can.can_id_master = 0x7F0",
        "c.Transport.Can.can_id_slave = 0x7F1",
        "c.Transport.Can.max_dlc_required = False",
        "c.General.disable_error_handling = True",
        *(["c.General.seed_n_key_function = flexarm_key"] if with_key else []), ""]))
    app = PyXCP()
    app._read_configuration(str(conf))
    blob = G.to_binary(table("q31", 1.1))
    slave = _Slave(node, channel)
    try:
        with Master("can", config=app) as m:
            m.connect()
            locked = m.getStatus().resourceProtectionStatus
            assert locked.calpag and locked.daq
            if with_key:
                m.cond_unlock()
                m.setCalPage(0x02, 0, 1)
                for at in range(0, len(blob), 6):
                    m.setMta(X.CAL_ADDR + at)
                    m.download(blob[at:at + 6])
                m.setMta(X.CAL_ADDR)
                assert int(m.buildChecksum(len(blob) - 4).checksum) == table("q31", 1.1).crc32
                m.setCalPage(0x01, 0, 1)
                deadline = time.monotonic() + 10
                while node.xcp_state()["ecu_page"] != 1 and time.monotonic() < deadline:
                    time.sleep(0.01)
            else:
                with pytest.raises(RuntimeError, match="Neither seed-and-key"):
                    m.cond_unlock()
                with pytest.raises(Exception) as e:
                    m.setCalPage(0x02, 0, 1)
                assert "ERR_ACCESS_LOCKED" in str(e.value)
            m.disconnect()
    finally:
        slave.close()
    assert node.xcp_state()["ecu_page"] == (1 if with_key else 0)


def test_the_key_file_commands(tmp_path, capsys):
    """hil xcp keygen, and the master's --key-file as a user meets it: a locked slave's info says what is
    locked, a flash without the key exits 1 saying the slave is locked (the loop on page 0), with the key it
    flashes, with another board's key the slave ends the session; key files that are missing, a folder, not
    JSON or of the wrong length are exit 2 naming the option and the file; keygen keeps an existing file."""
    from firmware_model import xcp_key as KEY

    key = tmp_path / "board.key"
    assert main(["xcp", "keygen", "--out", str(key)]) == 0
    assert (key.stat().st_mode & 0o777) == 0o600 and len(KEY.read_key_file(key)) == 16
    capsys.readouterr()
    assert main(["xcp", "keygen", "--out", str(key)]) == 2
    assert "exists" in capsys.readouterr().err
    node = ControllerNode(C, create("python", FirmwareConfig(fmt="q31"), table("q31"), 1.0, 0.5))
    node.xcp_protect(KEY.read_key_file(key))
    bus = ["--interface", "virtual", "--channel", "xcp-keys"]
    G.write(table("q31", 1.05), tmp_path / "g.bin")
    flash = ["gains", "flash", str(tmp_path / "g.bin"), "--force", *bus]
    slave = _Slave(node, "xcp-keys")
    try:
        assert main(["xcp", "info", *bus]) == 0
        out = capsys.readouterr().out
        assert "locked: CAL/PAG" in out and "locked: DAQ" in out
        assert main(flash) == 1
        assert "the slave's CAL/PAG (calibration: the pages, DOWNLOAD) is locked" in capsys.readouterr().err
        assert node.xcp.ecu_page == 0
        assert main(["xcp", "info", "--json", "--key-file", str(key), *bus]) == 0
        assert json.loads(capsys.readouterr().out)["locked"] == []
        assert main([*flash, "--key-file", str(key)]) == 0
        assert "the loop runs it from tick" in capsys.readouterr().out and node.xcp.ecu_page == 1
        KEY.write_key_file(tmp_path / "other.key", KEY.new_secret())
        assert main([*flash, "--key-file", str(tmp_path / "other.key")]) == 1
        assert "refused the key" in capsys.readouterr().err
    finally:
        slave.close()
    (tmp_path / "notjson.key").write_text("secret\n")
    (tmp_path / "short.key").write_text('{"flexarm_xcp_key": 1, "algorithm": "siphash-2-4", "secret": "abcd"}')
    bad = {"missing.key": "no such file", "": "cannot read", "notjson.key": "not JSON",
           "short.key": "32 hex digits"}
    for name, says in bad.items():
        assert main(["xcp", "info", "--key-file", str(tmp_path / name), *bus]) == 2
        err = capsys.readouterr().err
        assert "--key-file" in err and str(tmp_path / name) in err and says in err and "Traceback" not in err, err
    assert main(["controller", "--xcp-key", str(tmp_path / "short.key"), "--duration", "0.1", *bus]) == 2
    assert "--xcp-key" in capsys.readouterr().err


def test_a_production_image_without_the_slave_ignores_xcp_and_runs_the_same_loop():
    """make firmware-arm-noxcp (-DFA_XCP=0): the image has no slave (no key code, no layout table for the
    A2L), is smaller, answers no XCP frame, and sends the same commands and status frames as the full image
    does with no XCP traffic, tick for tick, while 300 XCP commands (a whole flash among them) arrive."""
    from firmware_model.pil import ArmImage, IMAGE

    full, bare = ArmImage.load(IMAGE), ArmImage.load(IMAGE.with_name("flexarm_fw_noxcp.elf"), check_fresh=False)
    assert bare.path.stat().st_mtime >= IMAGE.stat().st_mtime, "older than the full image: make firmware-arm-noxcp"
    for name in ("fa_siphash24", "fa_xcp_compute_key", "fa_xcp_layout"):
        assert name in full.symbols and name not in bare.symbols, name
    assert bare.sizes()["flash"] < full.sizes()["flash"] - 4000, (bare.sizes(), full.sizes())
    rng = random.Random(3)
    xcp = {k: (flash_commands(G.to_binary(table("q31", 1.1))) if k == 20 else hostile(rng, 2)) for k in range(200)}
    cfg = FirmwareConfig(fmt="q31")
    quiet = PilNode(cfg, table("q31"), 1.0, 0.5, image=full)
    loud = PilNode(cfg, table("q31"), 1.0, 0.5, image=bare)
    q = [f for fid, d in sensor_stream(200, {}) for f in quiet.on_frame(fid, d)]
    out = [f for fid, d in sensor_stream(200, xcp) for f in loud.on_frame(fid, d)]
    assert sum(len(v) for v in xcp.values()) >= 300 and len(q) > 200
    assert out == q and not any(fid == X.TX_ID for fid, _ in out)


def test_firmware_export_writes_the_boards_xcp_configuration(tmp_path, capsys):
    """hil firmware export --xcp: open (the default) and off say so in fa_xcp_config.h; locked holds the key
    file's secret (the header compiles, its bytes are the file's, mode 0600) and the A2L of the same table
    does not; locked without --xcp-key, or a key with open, is exit 2."""
    import re

    from firmware_model import xcp_key as KEY

    key = tmp_path / "board.key"
    KEY.write_key_file(key, KEY.new_secret())
    secret = KEY.read_key_file(key)
    G.write(table("q31"), tmp_path / "g.bin")
    base = ["firmware", "export", str(tmp_path / "g.bin"), "--ticks", "20"]
    headers = {}
    for mode, extra in (("open", []), ("off", ["--xcp", "off"]), ("locked", ["--xcp", "locked", "--xcp-key", str(key)])):
        assert main([*base, "--out-dir", str(tmp_path / mode), *extra]) == 0
        assert f"XCP slave: {'left out' if mode == 'off' else mode}" in capsys.readouterr().out
        h = tmp_path / mode / "fa_xcp_config.h"
        headers[mode] = h.read_text()
        subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-fsyntax-only", "-x", "c", "-"], check=True,
                       input=f'#include "{h}"\nint main(void) {{ return FA_XCP + FA_XCP_LOCKED; }}\n', text=True)
    assert "#define FA_XCP 1" in headers["open"] and "#define FA_XCP_LOCKED 0" in headers["open"]
    assert "#define FA_XCP 0" in headers["off"] and "FA_XCP_SECRET" not in headers["off"] + headers["open"]
    got = re.search(r"FA_XCP_SECRET\[16\] = \{([^}]*)\}", headers["locked"]).group(1)
    assert bytes(int(x, 16) for x in got.split(",")) == secret
    assert ((tmp_path / "locked" / "fa_xcp_config.h").stat().st_mode & 0o777) == 0o600
    assert main(["xcp", "a2l", str(tmp_path / "g.bin"), "--out", str(tmp_path / "g.a2l")]) == 0
    a2l = (tmp_path / "g.a2l").read_text().lower()
    assert secret.hex() not in a2l and ", ".join(f"0x{b:02x}" for b in secret[:4]) not in a2l
    capsys.readouterr()
    assert main([*base, "--out-dir", str(tmp_path / "x"), "--xcp", "locked"]) == 2
    assert main([*base, "--out-dir", str(tmp_path / "y"), "--xcp-key", str(key)]) == 2
    assert capsys.readouterr().err.count("--xcp-key") == 2


@pytest.mark.parametrize("kind", ["python", "c", "pil"])
def test_dtos_carry_the_slaves_clock_as_its_resolution_info_says(kind):
    """DAQ timestamps on each slave, read by pyxcp's own parsers: GET_DAQ_PROCESSOR_INFO says timestamps
    are supported, GET_DAQ_RESOLUTION_INFO a 4-byte timestamp in 1 us units, 1 unit a tick of it, not fixed;
    a list in timestamp mode sends its clock after the first DTO's PID: the tick's time, fw_tick x the
    period (the measurement block's fw_tick in the same DTO), 1000 us apart tick to tick; without the mode
    the same DTO has no timestamp; a first ODT over the 3 bytes a timestamped DTO leaves is ERR_DAQ_CONFIG."""
    from pyxcp import types as T

    node = _slave_of(kind)()
    assert _answer(node, cmd(0xFF, 0))[0] == 0xFF
    info = T.GetDaqProcessorInfoResponse.parse(_answer(node, cmd(0xDA))[1:], byteOrder=T.ByteOrder.INTEL)
    res = T.GetDaqResolutionInfoResponse.parse(_answer(node, cmd(0xD9))[1:], byteOrder=T.ByteOrder.INTEL)
    assert info.daqProperties.timestampSupported and info.daqProperties.prescalerSupported
    assert (str(res.timestampMode.unit), str(res.timestampMode.size), res.timestampMode.fixed,
            res.timestampTicks) == ("DAQ_TIMESTAMP_UNIT_1US", "S4", False, 1)
    fw_tick = struct.pack("<I", X.MEAS_ADDR)
    setup = [cmd(0xD6), cmd(0xD5, 0, 1, 0), cmd(0xD4, 0, 0, 0, 1), cmd(0xD3, 0, 0, 0, 0, 1),
             cmd(0xE2, 0, 0, 0, 0, 0), cmd(0xE1, 0xFF, 3, 0) + fw_tick]  # fw_tick's low 3 bytes
    for mode in (0x10, 0x00):
        for c in [*setup, cmd(0xE0, mode, 0, 0, 0, 0, 1, 0), cmd(0xDE, 1, 0, 0)]:
            assert _answer(node, c)[0] == 0xFF, c.hex()
        dtos = [d for fid, d in sensor_stream(5, {}) for f, d in node.on_frame(fid, d) if f == X.TX_ID]
        assert len(dtos) == 5
        for d in dtos:
            tick = int.from_bytes(d[-3:], "little")
            if mode:
                assert len(d) == 8 and struct.unpack_from("<I", d, 1)[0] == tick * 1000, d.hex()
            else:
                assert len(d) == 4, d.hex()
        assert _answer(node, cmd(0xDE, 0, 0, 0))[0] == 0xFF
    big = [cmd(0xD6), cmd(0xD5, 0, 1, 0), cmd(0xD4, 0, 0, 0, 1), cmd(0xD3, 0, 0, 0, 0, 1),
           cmd(0xE2, 0, 0, 0, 0, 0), cmd(0xE1, 0xFF, 4, 0) + fw_tick, cmd(0xE0, 0x10, 0, 0, 0, 0, 1, 0)]
    for c in big:
        assert _answer(node, c)[0] == 0xFF, c.hex()
    assert _answer(node, cmd(0xDE, 1, 0, 0)) == bytes((0xFE, X.ERR["DAQ_CONFIG"]))


def test_stamped_daq_rows_unwrap_the_slaves_32_bit_clock():
    """The DTO timestamp is 32 bits of us (71.6 min): the rows continue across its wrap, and each sample's
    values are the ones its DTOs carried after the timestamp."""
    from hil.calibration.xcp import daq_plan, daq_rows

    names, odts = daq_plan(["code1"], stamped=True)
    assert [sum(k for _, k in o) for o in odts] == [3, 5]  # fw_tick's first 3 bytes after the timestamp
    frames, want = [], []
    for k, stamp in enumerate((2 ** 32 - 1500, 2 ** 32 - 500, 500, 1500)):
        body = struct.pack("<Ii", 100 + k, -7 * k)
        frames += [bytes([0]) + struct.pack("<I", stamp) + body[:3], bytes([1]) + body[3:]]
        want.append((stamp + (2 ** 32 if k >= 2 else 0), 100 + k, -7 * k))
    assert daq_rows(frames, names, odts, stamped=True) == want


@pytest.mark.parametrize("held", [True, False])
def test_a_signal_while_a_connect_attempt_runs_is_not_lost(monkeypatch, held):
    """--wait: SIGINT while a CONNECT attempt is inside the XCP master ends the wait at that attempt's end,
    even where the master catches the KeyboardInterrupt raised inside it (as a broad except in pyxcp would:
    one CI run's hil xcp info --wait ran on to its end after Ctrl-C). The negative control lets the signal
    act inside the attempt: the interrupt is lost and the wait runs to its end."""
    import signal

    import pyxcp.master

    from hil import signals as HS
    from hil.calibration import xcp as HX

    attempts = []

    class SwallowingMaster:  # no slave answers; an exception raised inside CONNECT is caught here
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def connect(self):
            attempts.append(time.monotonic())
            try:
                if len(attempts) == 1:
                    signal.raise_signal(signal.SIGINT)  # Ctrl-C inside the first attempt
                time.sleep(0.05)
            except BaseException:  # noqa: BLE001 - what a broad except in a library does
                pass
            raise TimeoutError("timeout")

    monkeypatch.setattr(pyxcp.master, "Master", SwallowingMaster)
    if not held:  # the control: the signal acts where it lands
        import contextlib

        monkeypatch.setattr(HS, "held_signals", contextlib.nullcontext)
    bus = can.Bus(interface="virtual", channel="swallow", receive_own_messages=False)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C as the CLI has it
    try:
        if held:
            with pytest.raises(KeyboardInterrupt):
                with HX.session(bus, wait_s=1.0):
                    pass
            assert len(attempts) == 1  # the wait ended at the first attempt's end
        else:
            with pytest.raises(HX.XcpMasterError, match="no answer"):
                with HX.session(bus, wait_s=1.0):
                    pass
            assert len(attempts) > 3  # the interrupt was lost: the wait ran to its end
    finally:
        signal.signal(signal.SIGINT, before)
        bus.shutdown()
