"""Faults injected in lock-step (hil/engine/faults.py) and what the nodes do under
them: the controller's hold, safe state and re-arm (both nodes), the plant's
command watchdog, the CRC catching every corrupted frame, the refusals of bad
fault specs, and a sweep over the loss rate."""

import csv
import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from bus import frames as F
from firmware_model import gains as G
from firmware_model.firmware import FirmwareConfig
from hil.engine import faults as X
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.spec import RunSpec, run_spec
from plant_fmu.fmu import PlantFMU

TABLE = G.quantize(paper.K_AUG, "q31")
C = F.Contract()


def _spec(faults, backend="c", horizon_s=2.0, **cfg):
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=horizon_s)
    return RunSpec(sc, TABLE, FirmwareConfig(**cfg), backend, framed=True, faults=X.FaultPlan(tuple(faults), 3))


@pytest.fixture(scope="module")
def plant():
    with PlantFMU(fmi_version=3) as p:
        yield p


def test_parse_describe_and_refusals():
    for text in ("drop:p=0.1", "drop:id=FA_ENC_LINK+FA_SYNC,p=0.5", "busoff:at_s=1,for_ms=50",
                 "encoder-jump:channel=2,counts=-100", "burst:id=FA_ENC_LINK,n=5,at_s=0.5",
                 "pause:node=controller,for_ms=200", "driver-stuck:motor=1,code=100,at_s=1,for_ms=10"):
        f = X.parse(text)
        assert X.parse(f.describe()) == f, text
    for bad, words in (("drop:q=1", "unknown key 'q'"), ("drop:p=2", "key 'p'"), ("nothing", "unknown fault"),
                       ("delay", "'delay_ms' is required"), ("drop:id=FOO", "no frame or payload signal 'FOO'"),
                       ("busoff", "'for_ms' is required"), ("kill:node=x", "key 'node'"),
                       ("encoder-stuck:channel=5", "key 'channel'"), ("drop:p", "expected key=value"),
                       ("drop:p=nan", "finite")):
        with pytest.raises(X.FaultError, match=words):
            X.parse(bad)
    assert X.parse("drop:id=count3+code2").frame_ids == (C.frame_id(F.ENC_MOTOR), C.frame_id(F.CMD))  # by signal
    with pytest.raises(X.FaultError, match="no frame or payload signal 'alive'"):  # in every frame: ambiguous
        X.parse("drop:id=alive")
    with pytest.raises(X.FaultError, match=r"f.toml: key 'faults.drop': unknown key 'x'"):
        X.from_table({"drop": {"x": 1}}, "f.toml")


def test_injector_is_seeded_and_drops_at_its_rate():
    """Same seed, same frames; the loss count of p = 0.2 over 6000 frames
    inside the binomial's 4.5 sigma."""
    frames = [f for k in range(1000) for f in F.tick_frames(C, k, [k, 2 * k, 3 * k, 4 * k])]
    plan = X.FaultPlan((X.parse("drop:p=0.2"),), seed=11)
    a = plan.injector().transmit(0.0, frames)
    assert a == plan.injector().transmit(0.0, frames)
    assert a != X.FaultPlan(plan.faults, seed=12).injector().transmit(0.0, frames)
    n, lost = 3000, 3000 - len(a)  # drop acts on the tick frames (and commands) only: 3 of them a tick here
    assert abs(lost - 0.2 * n) < 4.5 * math.sqrt(n * 0.2 * 0.8), lost


@pytest.mark.parametrize("backend", ["python", "c"])
def test_burst_hold_safe_state_and_rearm_in_the_loop(plant, backend):
    """30 link-encoder frames lost from 1.0 s (hold 5, re-arm 10): 5 ticks on
    held words, then the safe state from age 6 to the 10th fresh tick: 25 +
    9 ticks of zero codes, one entry; the plant sees zero codes then, and the
    loop recovers (settles, no divergence)."""
    lr, fw = run_spec(_spec([X.parse("burst:id=FA_ENC_LINK,n=30,at_s=1.0")], backend), plant)
    j = fw.node.to_json()
    assert (j["held_ticks"], j["safe_entries"], j["safe_ticks"], j["mode"]) == (5, 1, 34, "run")
    assert lr.completed and lr.injector.counts["burst:id=FA_ENC_LINK,n=30,at_s=1"] == 30
    k0 = 1000
    assert np.all(lr.codes[k0 + 5:k0 + 39] == 0) and np.any(lr.codes[k0 + 39] != 0)
    assert not np.all(lr.codes[k0:k0 + 5] == 0)
    assert abs(lr.run.x[-1, 0] - lr.run.x_d[0]) < 0.05


def test_every_corrupted_frame_is_refused(plant):
    """One bit flipped in 3 % of the plant's frames and the commands: the
    controller refuses every corrupted plant frame, the plant every
    corrupted command (CRC-8 catches all single-bit errors)."""
    plan_specs = [X.parse("corrupt:id=FA_ENC_LINK+FA_ENC_MOTOR+FA_SYNC,p=0.03"), X.parse("corrupt:id=FA_CMD,p=0.03")]
    lr, fw = run_spec(_spec(plan_specs, horizon_s=1.0), plant)
    sensor, command = (lr.injector.counts[f.describe()] for f in plan_specs)
    assert sensor > 40 and command > 10
    assert fw.node.to_json()["rx_errors"] == sensor
    assert fw.receiver.rejected == command
    assert lr.completed


def test_duplicates_and_replays_are_refused(plant):
    specs = [X.parse("duplicate:id=FA_SYNC,p=0.05"), X.parse("replay:id=FA_ENC_MOTOR,p=0.05")]
    lr, fw = run_spec(_spec(specs, horizon_s=1.0), plant)
    dup, rep = (lr.injector.counts[f.describe()] for f in specs)
    assert dup > 20 and rep > 20
    j = fw.node.to_json()
    assert j["rx_errors"] == dup + rep  # each is a repeated alive counter
    assert j["held_ticks"] == rep  # a replayed encoder frame leaves its tick on held words


def test_busoff_zeroes_the_currents_after_the_timeout(plant):
    """50 ms bus-off at 1 s: no frame either way. The plant holds the last
    command for 20 ticks (command_timeout_ticks) and then drives zero for the
    remaining 30; the controller, which gets no FA_SYNC, does not tick."""
    lr, fw = run_spec(_spec([X.parse("busoff:at_s=1.0,for_ms=50")]), plant)
    assert fw.receiver.zeroed_ticks == 30 and fw.receiver.timeouts == 1
    assert np.all(lr.run.u_a[1021:1050] == 0) and np.any(lr.run.u_a[1019] != 0)
    assert fw.node.to_json()["ticks"] == 2000 - 50 and lr.completed


def test_delayed_commands_reach_the_plant_that_many_ticks_later(plant):
    """Every command delayed by 3 ms for 100 ms from 1 s (lock-step: to the
    tick): the plant's drivers output, at each tick of the window after the
    first three, the codes the node sent three ticks before (read back from
    the node's frames with cantools, not the project's decoder)."""
    import cantools

    db = cantools.database.load_file(str(F.DBC_PATH))
    lr, fw = run_spec(_spec([X.parse("delay:id=FA_CMD,p=1,delay_ms=3,at_s=1,for_ms=100")], horizon_s=1.3), plant)
    assert lr.completed and lr.injector.counts["delay:id=FA_CMD,p=1,delay_ms=3,at_s=1,for_ms=100"] == 100
    sent = {}
    for fid, data in fw.frames:
        if fid == C.frame_id(F.CMD):
            v = db.decode_message(fid, data, scaling=False)
            sent[v["tick"]] = (v["code1"], v["code2"])
    for k in range(1003, 1100):
        assert tuple(lr.codes[k]) == sent[k - 3], k
    assert tuple(lr.codes[1200]) == sent[1200]  # after the window: the same tick's command again


def test_a_saturated_rate_word_is_refused_and_held(plant):
    """Rate sensors on, the rate word of channel 1 at its positive rail: each
    such frame is implausible and refused, its tick runs on held words; 3
    ticks of it stay within hold_ticks (5), 8 ticks go beyond and put the
    node in the safe state once, from the 6th tick on."""
    for ticks, safe in ((3, 0), (8, 1)):
        lr, fw = run_spec(_spec([X.parse(f"rate-saturated:channel=1,at_s=1,for_ms={ticks}")], horizon_s=1.2,
                                velocity_source="sensor"), plant)
        j = fw.node.to_json()
        assert lr.completed and j["implausible"] == ticks, j
        assert j["safe_entries"] == safe and j["held_ticks"] == min(ticks, 5), j


def test_sensor_and_driver_faults(plant):
    """An encoder stuck for 100 ms reads one count; a jump offsets it; a
    driver stuck at a code outputs that code's current."""
    specs = [X.parse("encoder-stuck:channel=1,at_s=0.5,for_ms=100"), X.parse("encoder-jump:channel=2,counts=500"),
             X.parse("driver-stuck:motor=2,code=100,at_s=1.0,for_ms=20")]
    lr, fw = run_spec(_spec(specs, horizon_s=1.2), plant)
    clean, _ = run_spec(_spec([], horizon_s=1.2), plant)
    assert len(set(lr.counts[500:600, 0])) == 1 and len(set(lr.counts[400:500, 0])) > 1
    from plant_fmu.sensors import Sensors

    truth = np.array([Sensors(FirmwareConfig().io).counts(x) for x in lr.run.x[:-1]])
    assert np.array_equal(lr.counts[:, 1] - truth[:, 1], np.full(len(truth), 500))
    i_code = 100 * FirmwareConfig().io.i_max_a / 2 ** 11
    # the drivers hold the code over [1.0, 1.02) s; the controller's latency is 1 tick
    assert np.allclose(lr.run.u_a[1001:1020, 1], i_code)
    assert not np.allclose(clean.run.u_a[1001:1020, 1], i_code)


def test_faults_table_in_a_scenario_file_and_refusals(tmp_path):
    base = (S.SCENARIO_DIR / "fixed-point.toml").read_text()
    good = tmp_path / "lossy.toml"
    good.write_text(base.replace('name = "fixed-point"', 'name = "lossy"') +
                    '\n[faults]\nseed = 4\ndrop = {id = "FA_ENC_LINK", p = 0.01}\n'
                    'busoff = [{at_s = 1.0, for_ms = 5}, {at_s = 2.0, for_ms = 5}]\n')
    sc = S.load(good)
    assert sc.faults.seed == 4 and [f.kind for f in sc.faults.faults] == ["drop", "busoff", "busoff"]
    bad = tmp_path / "bad.toml"
    bad.write_text(base + '\n[faults]\ndrop = {id = "FA_NOPE"}\n')
    with pytest.raises(S.ScenarioError, match=r"bad.toml: key 'faults.drop': key 'id': no frame or payload signal 'FA_NOPE'"):
        S.load(bad)


def test_sweep_over_the_loss_rate(tmp_path):
    """A sweep axis over the drop probability: the map's points report what
    was injected and what the watchdogs did; more loss, more held ticks."""
    f = tmp_path / "loss.toml"
    f.write_text('name = "loss"\nscenario = "fixed-point"\nhorizon_s = 1\n[axes]\n'
                 'drop_probability = [0, 0.02, 0.2]\n')
    r = subprocess.run([sys.executable, "-m", "hil", "sweep", str(f), "--out", str(tmp_path / "out"), "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "out" / "results.csv")))
    held = [int(r["controller_held_ticks"]) for r in rows]
    injected = [int(r["faults_injected"]) for r in rows]
    assert injected[0] == 0 and 0 < injected[1] < injected[2]
    assert held[0] == 0 and 0 < held[1] < held[2]


@pytest.mark.parametrize("backend", ["python", "c"])
def test_the_joint_check_sees_what_the_frames_do_not(plant, backend):
    """Faults whose frames are all good (a jump within the speed allowance,
    a stuck encoder, a stuck or dead driver) are caught by the joint check:
    the safe state is entered after the fault starts, never before it, and
    the two nodes count alike. Without the check, none of them is seen.

    When: a stuck link encoder makes the measured deflection wrong by the
    link's own motion since it stuck, so the check cannot trip before that
    motion passes the limit (39 counts; tick 68 of the run without the
    fault, read here from the FMU's trajectory) and, pulled toward the
    measurement with a 0.1 s time constant, trips within 5 ticks of it: 70,
    as docs/RELIABILITY.md gives; a driver stuck at zero, 84 ticks (the
    same table)."""
    base, _ = run_spec(_spec([], backend), plant)
    counts = np.floor(base.run.x[:, 0] / (2 * math.pi) * 16384)
    limit = FirmwareConfig().joint_check.limit_counts[0]
    moved = int(np.argmax(np.abs(counts[1000:] - counts[1000]) > limit))
    assert 50 < moved < 90, moved
    cases = [("encoder-jump:channel=2,counts=50,at_s=1", 0, 2),
             ("encoder-stuck:channel=1,at_s=1,for_ms=100", moved, moved + 5),
             ("driver-stuck:motor=1,code=0,at_s=1,for_ms=200", 84, 84)]
    for text, lo, hi in cases:
        lr, fw = run_spec(_spec([X.parse(text)], backend), plant)
        node = fw.node.to_json()
        assert lr.completed and node["joint_faults"] >= 1 and node["safe_entries"] >= 1, (text, node)
        zero = np.flatnonzero(np.all(lr.codes == 0, axis=1))
        first = int(zero[zero > 10][0]) - 1000  # the first safe tick after the start, from the fault's start
        assert lo <= first <= hi, (text, first)
        off, fw_off = run_spec(_spec([X.parse(text)], backend, joint_check_rad=0.0), plant)
        assert fw_off.node.to_json()["safe_entries"] == 0, text


def test_the_joint_check_stays_quiet_in_the_papers_scenarios(plant):
    """20 s of 4.1 and of 4.2 in both readings, q31, behind the timed bus
    at 1 Mbit/s (the C node in the engine), at latencies 0 to 2.5 ticks:
    no joint fault, and the codes are those of the run without the check."""
    for name, mode, latency in (("fixed-point", None, 1.0), ("vibration", None, 0.0), ("vibration", "base", 2.5)):
        sc = S.load(name)
        if mode:
            sc = dataclasses.replace(sc, disturbance=dataclasses.replace(sc.disturbance, mode=mode))
        runs = []
        for rad in (0.015, 0.0):
            cfg = FirmwareConfig(latency_ticks=latency, joint_check_rad=rad)
            lr, node = run_spec(RunSpec(sc, TABLE, cfg, "c", bitrate=1_000_000), plant)
            assert lr.completed and node.to_json()["joint_faults"] == 0, (name, mode, node.to_json())
            runs.append(lr.codes)
        assert np.array_equal(*runs)


def test_the_joint_model_is_the_joint_lag():
    """The node's integer model of a joint, driven by a constant command
    from rest, against the closed form of bs d' + kb d = kt i: within a
    count over 3 s (the lag's time constant is bs / kb = 1.3 s)."""
    from firmware_model.backends import create
    from firmware_model.node import ControllerNode

    cfg = FirmwareConfig(latency_ticks=0.5)
    node = ControllerNode(C, create("python", cfg, TABLE, 1.0, 0.5))
    node.model_seeded = True
    code = 300
    lsb = 2 * math.pi / cfg.io.counts_per_rev[0]
    gain = cfg.torque_constant_nm_a * code * cfg.io.amps_per_code / cfg.joint_stiffness_nm_rad / lsb  # counts
    tau_s = cfg.joint_damping_nm_s_rad / cfg.joint_stiffness_nm_rad
    worst = 0.0
    for k in range(3000):
        node._joint_step(False, [0, 0], code, -code)
        # the command of tick 0 reaches the drivers half a tick later
        t_s = (k + 1 - 0.5) * cfg.period_s
        want = gain * (1 - math.exp(-t_s / tau_s))
        worst = max(worst, abs(node.model[0] / 256 - want), abs(node.model[1] / 256 + want))
    assert worst < 1.0, worst


def test_the_joint_check_steps_through_lost_ticks(plant):
    """5 % of every frame lost in the first 2 s of 4.2 at no latency, where
    the deflections move fastest: the model steps through the ticks whose
    FA_SYNC was lost with the command the drivers held, so no joint fault
    (stepping over them left it 40 counts behind by tick 37), and the two
    nodes count alike."""
    sc = dataclasses.replace(S.load("vibration"), horizon_s=2.0)
    stats = []
    for backend in ("python", "c"):
        spec = RunSpec(sc, TABLE, FirmwareConfig(latency_ticks=0.0), backend, framed=True, engine="python",
                       faults=X.FaultPlan((X.parse("drop:p=0.05"),), 1))
        lr, fw = run_spec(spec, plant)
        j = fw.node.to_json()
        assert lr.completed and j["joint_faults"] == 0 and j["held_ticks"] > 100 and j["lost_frames"] > 300, j
        stats.append({k: v for k, v in j.items() if k != "node"})
    assert stats[0] == stats[1]


def test_the_joint_model_follows_the_plant_within_a_count(plant):
    """The node's first-order joint model against the FMU's nonlinear arm
    (motor inertia and damping included) in 4.1's first second, where the
    deflections move fastest: within 1.5 counts (the two encoders' own
    quantization) at latencies 0, 0.35, 1 and 2.5 ticks."""
    from firmware_model.backends import create
    from firmware_model.node import ControllerNode
    from hil.engine.lockstep import FramedController, run_firmware_loop

    class Recording(ControllerNode):
        worst = 0.0

        def _joint_ok(self, deflection):
            if self.model_seeded:
                for j in (0, 1):
                    self.worst = max(self.worst, abs(deflection[j] - self.model[j] / 256))
            return super()._joint_ok(deflection)

    sc = S.load("fixed-point")
    for latency in (0.0, 0.35, 1.0, 2.5):
        cfg = FirmwareConfig(latency_ticks=latency)
        node = Recording(C, create("python", cfg, TABLE, sc.theta1_rad, sc.theta2_rad))
        lr = run_firmware_loop(plant, sc, FramedController(node, C), cfg, n_steps=1000)
        assert lr.completed and node.joint_faults == 0
        assert 0.5 < node.worst < 1.5, (latency, node.worst)


def test_commands_the_plant_names_are_no_joint_fault(plant):
    """Every command lost for 200 ms from 1 s into 4.2 (latency 1 tick): the
    plant holds the last one 20 ticks, then its command timeout zeroes the
    drivers. Where FA_SYNC names the command the drivers output (cmd_age,
    as the rig's plant sends it), the joint check steps on zero current and
    sees no joint fault; where it does not (254), the check assumes its
    commands went out and takes the zeroed drivers for a broken joint. The
    Python node and the C node count alike either way."""
    from firmware_model.backends import create
    from firmware_model.cref import CNode
    from firmware_model.node import ControllerNode
    from hil.engine.lockstep import FramedController, run_firmware_loop

    sc = S.load("vibration")
    cfg = FirmwareConfig(latency_ticks=1.0)
    plan = X.FaultPlan((X.parse("drop:id=FA_CMD,p=1,at_s=1,for_ms=200"),), 1)
    faults = {}
    for say in (False, True):
        counted = []
        for node in (ControllerNode(C, create("python", cfg, TABLE, sc.theta1_rad, sc.theta2_rad)),
                     CNode(cfg, TABLE, sc.theta1_rad, sc.theta2_rad)):
            link = FramedController(node, C, cfg, plan.injector(), say_cmd_age=say)
            lr = run_firmware_loop(plant, sc, link, cfg, n_steps=3000)
            j = node.to_json()
            assert lr.completed and link.receiver.timeouts == 1 and link.receiver.zeroed_ticks == 180, \
                (link.receiver.timeouts, link.receiver.zeroed_ticks)
            counted.append((j["joint_faults"], j["safe_entries"]))
        assert counted[0] == counted[1], counted
        faults[say] = counted[0][0]
    assert faults[True] == 0 and faults[False] >= 1, faults
    # with every command applied as the latency says, naming them changes nothing: the same trajectory, bit for bit
    runs = []
    for say in (False, True):
        node = ControllerNode(C, create("python", cfg, TABLE, sc.theta1_rad, sc.theta2_rad))
        runs.append(run_firmware_loop(plant, sc, FramedController(node, C, cfg, say_cmd_age=say), cfg,
                                      n_steps=1000).run.x)
    assert np.array_equal(*runs)


def test_the_joint_check_with_encoders_of_two_resolutions(plant):
    """14-bit link encoders and 12-bit motor encoders: the link counts are
    divided down to the motor's (rounding down, negative counts too: a
    synthetic stream of falling counts into both nodes gives the same
    frames), the check stays quiet in 4.1 without a fault and sees a
    20-count jump of motor 1's encoder, the two nodes alike. Resolutions
    that are not whole multiples leave that joint unchecked, and say why."""
    from bus.board import IoSpec

    io = IoSpec(counts_per_rev=(16384, 16384, 4096, 4096))
    jc = FirmwareConfig(io=io).joint_check
    assert jc.divisor == (4, 4, 1, 1) and jc.limit_counts == (10, 10) and not jc.unchecked
    from firmware_model.backends import create
    from firmware_model.cref import CNode
    from firmware_model.node import ControllerNode

    cfg = FirmwareConfig(io=io)
    nodes = ControllerNode(C, create("c", cfg, TABLE, 1.0, 0.5)), CNode(cfg, TABLE, 1.0, 0.5)
    # falling counts, a joint fault and safe state on the way (the counts follow no command; the check holds the
    # model against them from its 64th tick, FA_JOINT_SETTLE)
    for t in range(120):
        counts = [-5 - 3 * t, -7 - 2 * t, -2 - t, -3 - (t if t < 90 else 40 + t)]
        for fid, data in F.tick_frames(C, t, counts):
            a, b = (n.on_frame(fid, data) for n in nodes)
            assert a == b, (t, a, b)
    assert nodes[0].to_json() | {"node": "c"} == nodes[1].to_json() and nodes[0].joint_faults >= 1
    odd = FirmwareConfig(io=IoSpec(counts_per_rev=(16384, 16384, 4096, 1000))).joint_check
    assert odd.limit_counts[1] == 0 and "joint 2" in odd.unchecked[0] and odd.limit_counts[0] == 10
    for faults, want in (([], 0), ([X.parse("encoder-jump:channel=3,counts=20,at_s=1")], 1)):
        stats = []
        for backend in ("python", "c"):
            sc = dataclasses.replace(S.load("fixed-point"), horizon_s=2.0)
            spec = RunSpec(sc, TABLE, FirmwareConfig(io=io), backend, framed=True, engine="python",
                           faults=X.FaultPlan(tuple(faults), 1))
            lr, fw = run_spec(spec, plant)
            j = fw.node.to_json()
            assert lr.completed and j["joint_faults"] == want, (faults, j)
            stats.append({k: v for k, v in j.items() if k != "node"})
        assert stats[0] == stats[1]


def test_current_sense_sees_a_short_stuck_driver(plant):
    """With current sense (FA_DRIVE each tick) the driver stuck at 200 for
    50 ms, which the joint check cannot tell from the loop's own motion, is a
    drive fault within drive_check_ticks + 1 ticks, in both nodes alike; so
    are 40 lost commands once the plant's timeout zeroes the drivers. Without
    a fault, at latencies 0 to 2.5 ticks and behind a 1 Mbit/s bus, no drive
    fault, and in lock-step the codes are those of the run without current
    sense; behind the bus FA_DRIVE takes bus time before FA_SYNC, so there
    the codes differ and every command comes later by that frame's length,
    between its unstuffed 95 and its worst-case 115 bits (6 data bytes, with
    the interframe space) on average (the other frames' stuff bits vary by a
    few with the data)."""
    from bus.board import IoSpec

    sense = IoSpec(current_sense=True)
    stats = []
    for backend in ("python", "c"):
        spec = RunSpec(dataclasses.replace(S.load("fixed-point"), horizon_s=1.5), TABLE, FirmwareConfig(io=sense),
                       backend, framed=True, engine="python",
                       faults=X.FaultPlan((X.parse("driver-stuck:motor=1,code=200,at_s=1,for_ms=50"),), 1))
        lr, fw = run_spec(spec, plant)
        j = fw.node.to_json()
        zero = np.flatnonzero(np.all(lr.codes[1000:] == 0, axis=1))
        assert j["drive_faults"] == 1 and j["joint_faults"] == 0 and 1 <= zero[0] <= 5, (j, zero[:3])
        stats.append({k: v for k, v in j.items() if k != "node"})
    assert stats[0] == stats[1]
    lr, fw = run_spec(_spec([X.parse("burst:id=FA_CMD,n=40,at_s=1")], io=sense), plant)
    assert fw.node.to_json()["drive_faults"] == 1 and fw.receiver.zeroed_ticks > 0
    for latency, bitrate in ((0.0, None), (0.35, None), (2.5, None), (0.0, 1_000_000)):
        codes, latency_s = [], []
        for io in (sense, IoSpec()):
            sc = dataclasses.replace(S.load("vibration"), horizon_s=2.0)
            spec = RunSpec(sc, TABLE, FirmwareConfig(latency_ticks=latency, io=io), "c", bitrate=bitrate,
                           framed=True, engine="python")
            lr, fw = run_spec(spec, plant)
            node = getattr(fw, "node", fw)
            assert lr.completed and node.to_json()["drive_faults"] == 0, (latency, bitrate)
            codes.append(lr.codes)
            if bitrate:
                latency_s.append(np.mean(lr.link.latency_s))
        if bitrate:
            later_bits = (latency_s[0] - latency_s[1]) * bitrate
            assert F.unstuffed_bits(6) - 3 <= later_bits <= F.worst_case_bits(6) + 3, later_bits
        else:
            assert np.array_equal(*codes), latency
