"""The serial path of a CANable-class USB adapter, without hardware: `hil
controller --interface slcan` on the pty of an emulated slcan adapter that
bridges to the rig's bus (udp_multicast on this host). The test runs the
lock-step loop with a BusBackend on the rig's bus: every tick's frames go
through the adapter to the controller process and its command comes back;
every code and the plant's whole run equal the C reference's."""

import json
import subprocess
import sys
import time

import numpy as np

from bus import frames as F
from bus.slcan_adapter import SlcanAdapter
from bus.transports import BusSpec, open_bus
from firmware_model import gains as G
from firmware_model.backends import create
from conftest import free_port
from firmware_model.firmware import FirmwareConfig
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.lockstep import run_firmware_loop
from hil.rig.external import BusBackend
from plant_fmu.fmu import PlantFMU

CONTRACT = F.Contract()
PORT = free_port(udp=True)


def test_adapter_answers_the_slcan_commands():
    bus = open_bus(BusSpec(interface="virtual", channel="slcan-unit"))
    a = SlcanAdapter(bus)
    assert a.command("S8") == b"\r" and a.bitrate == 1_000_000
    assert a.command("t0102AABB") == b"\a"  # not open yet
    assert a.command("O") == b"\r"
    assert a.command("t0102AABB") == b"\r" and a.to_bus == 1
    assert a.command("t01029") == b"\a" and a.command("X") == b"\a"
    assert a.command("V").startswith(b"V") and a.command("C") == b"\r"
    a.close()
    bus.shutdown()


def test_controller_over_slcan_through_an_emulated_adapter(tmp_path):
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31")
    table = G.quantize(paper.K_AUG, "q31", cfg.period_s)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, create("c", cfg, table), cfg, n_steps=300)
    expect = create("c", cfg, table, sc.theta1_rad, sc.theta2_rad)
    want = [expect.tick([int(c) for c in counts]) for counts in lr.counts]

    adapter_bus = open_bus(BusSpec(port=PORT))
    plant_bus = open_bus(BusSpec(port=PORT))
    adapter = SlcanAdapter(adapter_bus).start()
    proc = subprocess.Popen([sys.executable, "-m", "hil", "controller", "--interface", "slcan", "--channel",
                             adapter.port, "--bitrate", "1000000", "--ready", "--out", str(tmp_path / "ctrl.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY", proc.stderr.read()
        deadline = time.time() + 10
        while time.time() < deadline:  # the controller's heartbeat comes through the adapter
            m = plant_bus.recv(0.2)
            if m is not None and m.arbitration_id == CONTRACT.frame_id(F.HB_CTRL):
                break
        else:
            raise AssertionError("no FA_HB_CTRL through the adapter")
        backend = BusBackend(plant_bus, CONTRACT, timeout_s=2.0)
        with PlantFMU(fmi_version=3) as plant:  # lock-step, the controller process behind the adapter
            framed = run_firmware_loop(plant, sc, backend, cfg, n_steps=300)
        got = [tuple(int(c) for c in codes) for codes in framed.codes]
        assert got == want
        assert np.array_equal(framed.run.x, lr.run.x)  # the same plant run, through the adapter
    finally:
        proc.terminate()
        proc.wait(10)
        adapter.close()
        adapter_bus.shutdown()
        plant_bus.shutdown()
    stats = json.loads((tmp_path / "ctrl.json").read_text())
    assert stats["ticks"] == 300 and stats["rx_errors"] == 0 and adapter.errors == 0
