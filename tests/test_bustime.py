"""The CAN bus in virtual time (hil/engine/bustime.py): arbitration with a known
answer, each tick's latency from its own frames' bits, the closed loop
against Radau switching at the commands' arrival instants, and a bus too slow
for its load."""

import dataclasses

import numpy as np
from scipy.integrate import solve_ivp

from bus import frames as F
from firmware_model import gains as G
from firmware_model.backends import create
from firmware_model.firmware import FirmwareConfig
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.bustime import BusTimeline
from hil.engine.lockstep import run_firmware_loop
from plant_fmu.fmu import PlantFMU
from plant_fmu.reference import Params, derivatives

CONTRACT = F.Contract()
TABLE = G.quantize(paper.K_AUG, "q31")


def test_arbitration_lowest_id_wins_and_nothing_is_interrupted():
    bus = BusTimeline(1_000_000)
    zero8 = bytes(8)
    for fid in (0x21, 0x10, 0x20):
        bus.queue(0.0, fid, zero8, fid)
    bits = {fid: F.frame_bits(fid, zero8) for fid in (0x05, 0x10, 0x20, 0x21)}
    tag, start, end = bus.transmit_next()
    assert (tag, start, end) == (0x10, 0.0, bits[0x10] * 1e-6)
    bus.queue(50e-6, 0x05, zero8, 0x05)  # arrives while 0x10 is on the bus: waits, then beats 0x20
    order = [bus.transmit_next() for _ in range(3)]
    assert [o[0] for o in order] == [0x05, 0x20, 0x21]
    assert order[0][1] == end and order[1][1] == order[0][2] and order[2][1] == order[1][2]
    assert np.isclose(order[2][2], sum(bits.values()) * 1e-6)
    assert bus.next_start_s() is None


def test_latency_of_a_tick_is_its_frames_on_the_bus():
    """Modelled latency 0: each command ends (ENC_LINK + ENC_MOTOR + FA_SYNC +
    FA_CMD bits) / bitrate after its tick, where no heartbeat or status is in
    the way."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(latency_ticks=0.0)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, create("c", cfg, TABLE), cfg, n_steps=300, bitrate=1_000_000)
    link = lr.link
    checked = 0
    for k in range(1, 300):
        if k % 10 in (0, 1) or k % 100 == 0:  # a status (every 10 ticks) or a heartbeat can be in the way
            continue
        frames = F.tick_frames(CONTRACT, k, [int(c) for c in lr.counts[k]])
        cmd = CONTRACT.encode(F.CMD, dict(code1=int(lr.codes[k, 0]), code2=int(lr.codes[k, 1]), tick=k), k & 0xF)
        bits = sum(F.frame_bits(f, d) for f, d in frames) + F.frame_bits(*cmd)
        assert np.isclose(link.latency_s[k], bits / 1_000_000, rtol=0, atol=1e-12), k
        checked += 1
    assert checked > 200


def _radau(params, x, segments):
    for duration, u in segments:
        sol = solve_ivp(lambda t, y: derivatives(params, y, np.asarray(u)), (0.0, duration), x, method="Radau",
                        rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    return x


def test_closed_loop_through_the_timed_bus_against_radau():
    """Modelled latency 0.7 ticks plus the bus at 500 kbit/s (the node acts on
    each frame when its last bit is on the bus): commands land inside the
    periods, not on the ticks. Replayed with Radau switching exactly at the
    recorded arrival instants, the states match."""
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=0.04)
    cfg = FirmwareConfig(latency_ticks=0.7)
    params = Params(g=sc.g_mps2)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, create("c", cfg, TABLE), cfg, bitrate=500_000)
    arrivals = lr.link.arrivals
    T = sc.period_s
    per_period = np.bincount([int(end / T) for end, _ in arrivals if end < sc.horizon_s], minlength=40)
    assert per_period.max() >= 2 or np.count_nonzero(per_period) < 40  # switches do not line up with ticks
    x = np.asarray(sc.x0, dtype=float)
    states, current, i = [x], np.zeros(2), 0
    for k in range(sc.n_steps):
        t, segs = k * T, []
        while i < len(arrivals) and arrivals[i][0] < (k + 1) * T:
            end, cur = arrivals[i]
            if end > t:
                segs.append((end - t, current))
                t = end
            current = np.asarray(cur)
            i += 1
        segs.append(((k + 1) * T - t, current))
        x = _radau(params, x, [s for s in segs if s[0] > 0])
        states.append(x)
    err = np.abs(np.array(states)[:, [0, 2, 4, 6]] - lr.run.x[:, [0, 2, 4, 6]]).max()
    assert np.abs(lr.run.u_a).max() > 100
    assert err < 1e-8, f"max angle difference {err:.3g} rad"


def test_a_bus_too_slow_for_its_load_falls_behind():
    """1 kHz at 250 kbit/s needs about twice the bus. Arbitration decides who
    waits: each new tick's encoder frames (0x020, 0x021) beat the older
    FA_SYNC (0x028), so ticks complete ever later and most never reach the
    controller; the latency grows without bound (at 500 kbit/s the real
    frames, with fewer stuff bits than the worst case's 103 %, still fit)."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(latency_ticks=0.0)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, create("c", cfg, TABLE), cfg, n_steps=2000, bitrate=250_000)
    lat = np.array(lr.link.latency_s)
    assert len(lat) < 200  # of 2000 ticks
    assert np.all(np.diff(lat) > 0.005) and lat[-1] > 0.2  # each later than the last, 0.2 s behind at the end
    assert lr.link.load_percent > 99.0
