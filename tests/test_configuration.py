"""Configuration is data: one builder from settings to a firmware
configuration (the defaults written once and equal to the firmware model's
own, the derived ones derived there), the rig's run written once and read
by each node, back-ends from one registry that a package outside this one
can join, and help that states the defaults the commands really use."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from bus.board import IoSpec
from firmware_model import backends
from firmware_model import gains as G
from firmware_model.firmware import FirmwareConfig
from hil.design import paper
from hil.settings import builder
from hil.settings.defaults import DEFAULTS


def test_the_defaults_are_the_firmware_models_own():
    """The one table of defaults (importable without numpy, for the parser) against the dataclasses."""
    cfg, io = FirmwareConfig(), IoSpec()
    checked = 0
    for name, value in DEFAULTS.items():
        if hasattr(cfg, name) and value is not None:
            assert getattr(cfg, name) == value, name
            checked += 1
        elif hasattr(io, name) and value is not None:
            assert getattr(io, name) == value, name
            checked += 1
    assert checked == 14  # every default that has a field of its own
    assert io.counts_per_rev == (1 << DEFAULTS["encoder_bits"],) * 4
    assert builder.CUTOFF_DEFAULT_HZ == FirmwareConfig().velocity_cutoff_hz
    from hil.engine import spec
    from hil.settings import defaults

    assert (defaults.DEFAULT_FORMAT, defaults.DEFAULT_PERIOD_S) == (spec.DEFAULT_FORMAT, spec.DEFAULT_PERIOD_S) \
        == (FirmwareConfig().fmt, FirmwareConfig().period_s)


def test_the_builder_applies_defaults_and_derives_format_period_and_cutoff():
    assert builder.firmware_config({}) == FirmwareConfig(fmt="q31", period_s=0.001, velocity_cutoff_hz=200.0)
    t = G.quantize(paper.K_AUG, "q15", 0.002)
    cfg = builder.firmware_config({}, t)
    assert (cfg.fmt, cfg.period_s) == ("q15", 0.002)
    # the cut-off follows the period: 200 Hz up to 1 ms, then a fifth of the sample rate, always below Nyquist
    for period_s, want_hz in ((0.0005, 200.0), (0.001, 200.0), (0.002, 100.0), (0.02, 10.0)):
        cfg = builder.firmware_config({"period_s": period_s})
        assert cfg.velocity_cutoff_hz == pytest.approx(want_hz) and cfg.velocity_cutoff_hz < 0.5 / period_s
    # a cut-off given is kept, and one above Nyquist is refused by the firmware's own check, naming its field
    assert builder.firmware_config({"period_s": 0.02, "velocity_cutoff_hz": 20.0}).velocity_cutoff_hz == 20.0
    with pytest.raises(ValueError, match="velocity_cutoff_hz"):
        builder.firmware_config({"period_s": 0.02, "velocity_cutoff_hz": 30.0})
    with pytest.raises(ValueError, match="not a firmware setting"):
        builder.firmware_config({"latency_ms": 1.0})


def test_the_cli_and_a_sweep_point_build_the_same_config(tmp_path):
    """Settings from the command line and from a sweep file meet in the one builder."""
    from hil.campaigns import sweep as W
    from hil.cli import build_parser
    from hil.commands import _firmware_options

    args = build_parser().parse_args(["validate-gains", "x.bin", "--latency", "2.5", "--dac-bits", "14",
                                      "--period", "0.002"])
    from_cli = _firmware_options.config(args)
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\n[fixed]\nlatency_ticks = 2.5\ndac_bits = 14\nperiod_ms = 2\n'
                 '[axes]\nformat = ["q31"]\n')
    spec = W.load(f).spec({"format": "q31"})
    assert spec.config == from_cli
    assert from_cli.velocity_cutoff_hz == 100.0  # derived from the 2 ms period, in both


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_hil_run_with_a_long_period_runs_on_the_derived_cutoff():
    """`hil run --period 0.02` stopped with "option --cutoff: must be in (0, Nyquist = 25 Hz), got 200.0"."""
    from hil.cli import build_parser
    from hil.commands import _firmware_options

    args = build_parser().parse_args(["run", "--period", "0.02"])
    cfg = _firmware_options.config(args)
    assert cfg.velocity_cutoff_hz == pytest.approx(10.0) and cfg.latency_ticks == 0.0 and cfg.fmt == "q31"


def test_the_run_file_round_trips_exactly(tmp_path):
    """What hil run writes for its nodes is what they read: config, gains (CRC checked), bus, faults."""
    from bus.transports import BusSpec
    from hil.engine import faults as X
    from hil.rig import runfile

    cfg = builder.firmware_config({"latency_ticks": 0.35, "counts_per_rev": (16384, 16384, 4096, 4096),
                                   "current_sense": True})
    plan = X.FaultPlan((X.parse("drop:id=FA_ENC_LINK,p=0.0512345678"), X.parse("pause:node=controller,at_s=1.23456789,"
                                                                                "for_ms=150")), seed=7)
    for gains in (G.quantize(paper.K_AUG, "q31"), paper.K_AUG):
        run = runfile.RigRun("vibration", cfg, gains, BusSpec("udp_multicast", None, 500_000, 0, 43999), plan,
                             "pil", "timer", 2, 3.5)
        back = runfile.read(runfile.write(tmp_path / runfile.FILE, run))
        assert back.config == cfg and back.bus == run.bus and back.plan == plan
        assert (back.backend, back.trigger, back.fmi_version, back.duration_s) == ("pil", "timer", 2, 3.5)
        if isinstance(gains, np.ndarray):
            np.testing.assert_array_equal(back.gains, gains)
        else:
            assert G.to_json(back.gains) == G.to_json(gains)
    d = json.loads((tmp_path / runfile.FILE).read_text())
    d["gains"] = {"table": {**G.to_json(G.quantize(paper.K_AUG, "q31")), "crc32": "0x00000000"}}
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(runfile.RunFileError, match="bad.json"):  # a table whose CRC fails is refused, named
        runfile.read(tmp_path / "bad.json")


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_a_rig_run_parses_its_options_once_and_reads_the_table_once(tmp_path):
    """`hil run --latency 0.5 --gains T`: the nodes are started with the run file and no firmware option,
    and only the supervisor opens the table (an audit hook counts the opens in every process)."""
    table = tmp_path / "t.bin"
    G.write(G.quantize(paper.K_AUG, "q31"), table)
    hook = tmp_path / "sitecustomize.py"
    hook.write_text(textwrap.dedent(f"""
        import os, sys
        def audit(event, args):
            if event == "open" and isinstance(args[0], str) and args[0] == {str(table)!r}:
                with open({str(tmp_path / 'opens.log')!r}, "a") as f:
                    f.write(" ".join(sys.argv[:2]) + "\\n")
        sys.addaudithook(audit)
    """))
    from tests.conftest import hil_run_argv

    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "1", "--latency", "0.5", "--gains", str(table), "--out",
                        str(out), "--quiet", "--no-lockstep"], capture_output=True, text=True, timeout=180, env=env)
    assert r.returncode in (0, 3), r.stderr[-2000:]
    opens = (tmp_path / "opens.log").read_text().splitlines()
    assert len(opens) == 1, opens  # the supervisor's one read; the controller takes the table from rig.json
    run = json.loads((out / "rig.json").read_text())
    assert run["firmware"]["latency_ticks"] == 0.5 and run["gains"]["table"]["numeric_format"] == "q31"
    ctrl = json.loads((out / "controller.json").read_text())
    assert ctrl["latency_ticks"] == 0.5


class _Halving(backends.Backend):
    """A back-end from outside the package: the emulator's codes, halved (always inside the DAC's range)."""

    name = "halving"

    def __init__(self, config, gains, theta1_rad=0.0, theta2_rad=0.0):
        from firmware_model.firmware import Firmware

        self.config = config
        self._fw = Firmware(config, gains, theta1_rad, theta2_rad)

    def set_reference(self, theta1_rad, theta2_rad):
        self._fw.set_reference(theta1_rad, theta2_rad)

    def reset(self):
        self._fw.reset()

    def tick(self, counts, rates=None):
        c1, c2 = self._fw.tick(counts, rates)
        return int(c1) // 2, int(c2) // 2


def _installed_package(tmp_path, name: str, code: str, entry_points: str) -> dict:
    """A package ``name`` (its ``__init__`` is ``code``) with its distribution's metadata and entry points,
    as pip installs one, in a folder of its own; returns the environment that puts it on the path."""
    pkg = tmp_path / "site"
    (pkg / name).mkdir(parents=True)
    (pkg / name / "__init__.py").write_text(code)
    dist = pkg / f"{name}-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(entry_points)
    return {**__import__("os").environ, "PYTHONPATH": str(pkg)}


def test_a_back_end_registered_from_outside_runs_and_is_offered(tmp_path):
    """Registered in code, it runs through the same loop as the built-in ones; registered through the
    entry-point group in a package of its own, `hil run --help` and `hil controller --help` list it."""
    from hil.engine import scenario as S
    from hil.engine.spec import RunSpec, run_spec
    from plant_fmu.fmu import PlantFMU

    backends.register("halving-test", _Halving, help="the emulator's codes, halved")
    try:
        assert "halving-test" in backends.names(in_process=True)
        sc = dataclasses.replace(S.load("fixed-point"), horizon_s=0.05)
        cfg = FirmwareConfig(fmt="float64")
        with PlantFMU() as plant:
            lr_mine, _ = run_spec(RunSpec(sc, None, cfg, "halving-test", engine="python", framed=True), plant)
            plant.reset()
            lr_ref, _ = run_spec(RunSpec(sc, None, cfg, "python", engine="python", framed=True), plant)
        mine, ref = lr_mine.run.u_a, lr_ref.run.u_a
        assert len(mine) == len(ref) == 50
        # it ran, and it is not the emulator: the first tick's currents are halved (the plant has not moved yet)
        lsb = cfg.io.amps_per_code
        np.testing.assert_allclose(mine[0], ref[0] / 2, atol=lsb)
        assert np.all(np.abs(ref[0]) > 4 * lsb)
        assert not np.array_equal(mine, ref)
        with pytest.raises(ValueError, match="registered already"):
            backends.register("halving-test", _Halving)
    finally:
        backends.REGISTRY.pop("halving-test")
    # a package of its own, found through its entry point
    env = _installed_package(tmp_path, "myboard", "from firmware_model.backends import Backend\n"
                             "class MyBoard(Backend):\n    '''the team's own board adapter'''\n    in_process = False\n",
                             "[flexarm_hil.backends]\nmyboard = myboard:MyBoard\n")
    run_help = subprocess.run([sys.executable, "-m", "hil", "run", "--help"], capture_output=True, text=True,
                              env=env, timeout=60).stdout
    ctrl_help = subprocess.run([sys.executable, "-m", "hil", "controller", "--help"], capture_output=True, text=True,
                               env=env, timeout=60).stdout
    assert "myboard" in run_help and "the team's own board adapter" in " ".join(run_help.split())
    assert "myboard" not in ctrl_help  # not a back-end this process runs: the rig's external kind
    plain = subprocess.run([sys.executable, "-m", "hil", "run", "--help"], capture_output=True, text=True,
                           timeout=60).stdout
    assert "myboard" not in plain  # the negative control: without the package, no such back-end


def test_a_transport_registered_from_outside_opens_and_is_offered(tmp_path):
    """A package's opener in the entry-point group ``flexarm_hil.transports``:
    a bus spec of its name opens through it on its default channel, the rig's
    commands offer it with its help; without the package the name is refused."""
    env = _installed_package(tmp_path, "mygw", "import can\n"
                             "def open_gw(spec, channel, **kwargs):\n    '''the bench's own gateway'''\n"
                             "    return can.Bus(interface='virtual', channel=channel)\n"
                             "open_gw.default_channel = 'gw0'\n",
                             "[flexarm_hil.transports]\nbench-gw = mygw:open_gw\n")
    probe = ("from bus.transports import BusSpec, TransportError, open_bus\n"
             "try:\n    b = open_bus(BusSpec('bench-gw'))\nexcept TransportError as e:\n    print('refused:', e)\n"
             "else:\n    print(type(b).__name__, b.channel_info)\n    b.shutdown()\n")
    opened = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=60)
    assert opened.stdout.split() == ["VirtualBus", "Virtual", "bus", "channel", "gw0"], opened
    cap_help = subprocess.run([sys.executable, "-m", "hil", "capture", "--help"], capture_output=True, text=True,
                              env=env, timeout=60).stdout
    assert "bench-gw: the bench's own gateway" in " ".join(cap_help.split()) and "gw0 for bench-gw" in cap_help
    plain = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert plain.stdout.startswith("refused: --interface: expected one of") and "bench-gw" in plain.stdout, plain


@pytest.mark.parametrize("command, latency, fmt", [("run", "0", "q31"), ("controller", "0", "q31"),
                                                   ("validate-gains", "1", None)])
def test_the_help_states_the_defaults_the_command_uses(command, latency, fmt):
    """The help's defaults are the parser's values (`hil run --help` said latency 1 where it used 0)."""
    from hil.cli import build_parser

    ap = build_parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction").choices[command]
    args = sub.parse_args([] if command != "validate-gains" else ["t.bin"])
    text = " ".join(sub.format_help().split())
    assert args.latency == float(latency) and args.format == fmt
    assert "--latency TICKS sample-to-actuation latency in ticks" in text
    assert f"(docs/explanation/pil.md) (default: {latency})" in text
    if fmt:
        assert f"(default: {fmt})" in text and "the gain table's format" not in text
    else:
        assert "(default: the gain table's, else q31)" in text
    assert "(default 1)" not in text and text.count("(default: 1)") == (command == "validate-gains")


def test_no_help_types_its_default_by_hand():
    """Every option with a value for its default has it shown from the value: no help string names it again."""
    import argparse
    import re

    from hil.cli import build_parser

    seen, bad = 0, []

    def walk(p, words):
        nonlocal seen
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for n, s in a.choices.items():
                    walk(s, [*words, n])
            elif a.option_strings and a.default not in (None, False, [], argparse.SUPPRESS) and a.help:
                seen += 1
                if re.search(r"\(default\b|\bdefault[: ]", a.help):
                    bad.append(f"{' '.join(words)} {a.option_strings[-1]}: {a.help}")

    walk(build_parser(), ["hil"])
    assert seen > 100 and bad == []
