"""Processor in the loop: the Cortex-M4 image (make firmware-arm) on the
emulated core against the C reference and the Python emulator, bit for bit;
a wrong target build caught; the stack against the compiler's own report;
the cycle model against the manual's table; the budget and --latency auto
through the command line."""

import dataclasses
import json
import pathlib
import re
import shutil
import subprocess

import numpy as np
import pytest

from firmware_model import cortex_m4 as M
from firmware_model import gains as G
from firmware_model import pil
from firmware_model.backends import create
from firmware_model.firmware import Firmware, FirmwareConfig
from hil.design import paper
from hil.engine import scenario as S
from hil.cli import main
from hil.engine.lockstep import run_firmware_loop
from plant_fmu.fmu import PlantFMU

ROOT = pathlib.Path(__file__).resolve().parent.parent
K_AUG = paper.K_AUG
FORMATS = ["q31", "q15", "float32", "float64"]


def table_for(fmt, k=K_AUG):
    return k if fmt == "float64" else G.quantize(k, fmt)


@pytest.mark.parametrize("fmt", FORMATS)
def test_pil_codes_equal_the_c_reference_and_the_emulator_over_10000_ticks(fmt):
    """Scenario 4.2 (vibration), 10,000 closed-loop ticks, latency 0.35: the
    codes of the Cortex-M4 machine code equal the host C build's and the
    Python emulator's, and so do the plant states."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=0.35)
    runs = {}
    with PlantFMU(fmi_version=3) as plant:
        for backend in ("python", "c", "pil"):
            runs[backend] = run_firmware_loop(plant, sc, create(backend, cfg, table_for(fmt)), cfg, n_steps=10_000)
    assert runs["pil"].completed and runs["pil"].backend == "pil"
    assert len(np.unique(runs["pil"].codes[:, 0])) > 50  # the loop did move
    for other in ("python", "c"):
        diff = np.flatnonzero(np.any(runs[other].codes != runs["pil"].codes, axis=1))
        assert diff.size == 0, f"{other} vs pil: first mismatch at tick {diff[0]}"
        assert np.array_equal(runs[other].run.x, runs["pil"].run.x)


@pytest.mark.parametrize("velocity", ["estimate", "sensor"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_pil_equals_the_c_reference_on_hostile_words(fmt, velocity):
    """The hostile-word test of the C reference (words over the whole int32
    range, gains that wrap the q31 accumulator), through the emulated core."""
    rng = np.random.default_rng(7)
    k = (rng.normal(0.0, 1.0, (2, 10)) * 10.0 ** rng.uniform(-3, 3, (2, 10))).clip(-400, 400)
    k[1] = rng.choice([-1.0, 1.0], 10) * rng.uniform(0.6, 1.0, 10) * 500.0
    cfg = FirmwareConfig(fmt=fmt, velocity_source=velocity)
    py = Firmware(cfg, table_for(fmt, k), 0.3, -1.2)
    c, p = create("c", cfg, table_for(fmt, k), 0.3, -1.2), create("pil", cfg, table_for(fmt, k), 0.3, -1.2)
    for t in range(2000):
        scale = 2 ** int(rng.integers(1, 32))
        counts = [int(v) for v in rng.integers(-scale, scale, 4).clip(-2 ** 31, 2 ** 31 - 1)]
        if t % 7 == 0:
            counts = [int(v) for v in np.sign(k[1, [0, 2, 4, 6]]) * (2 ** 31 - 1)]
        rates = [int(v) for v in rng.integers(-2 ** 15, 2 ** 15, 4)]
        want = c.tick(counts, rates)
        assert p.tick(counts, rates) == want == py.tick(counts, rates), f"tick {t}: counts {counts} rates {rates}"
    assert p.events()[:2] == c.events()[:2]
    if fmt == "q31":
        assert py.stats.product_overflows > 0


def _link(out: pathlib.Path, *flags: str) -> pathlib.Path:
    """The image as the Makefile links it, with extra compiler flags."""
    cflags = re.search(r"^ARM_CFLAGS := (.*?)(?<!\\)$", (ROOT / "Makefile").read_text().replace("\\\n", " "),
                       re.M | re.S).group(1).split()
    srcs = [ROOT / "firmware_model/arm/startup.c", ROOT / "firmware_model/c/flexarm_fw.c",
            ROOT / "firmware_model/c/fa_node.c", ROOT / "firmware_model/c/fa_xcp.c",
            ROOT / "firmware_model/c/fa_xcp_key.c", ROOT / "build/bus_c/flexarm.c", ROOT / "build/bus_c/fa_frames.c"]
    elf = out / "fw.elf"
    subprocess.run(["arm-none-eabi-gcc", *cflags, *flags, "-I", str(ROOT / "build/bus_c"),
                    "-I", str(ROOT / "firmware_model/c"), "-nostartfiles", "-specs=nano.specs",
                    "-T", str(ROOT / "firmware_model/arm/stm32f4.ld"), "-o", str(elf), *map(str, srcs),
                    "-lgcc", "-lc_nano"], check=True, capture_output=True)
    return elf


def _fused(image: pil.ArmImage) -> int:
    md = M.disassembler()
    pieces = [p for addr, size in image.functions.values()
              for p in M.code_pieces(addr, addr + size, image.data_ranges)]
    return sum(1 for lo, hi in pieces for i in md.disasm(image.code_at(lo, hi - lo), lo)
               if i.mnemonic.startswith(("vfma", "vfms", "vfnma", "vfnms")))


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_a_build_with_fused_multiply_add_is_caught_in_float32(tmp_path):
    """-ffp-contract=fast lets the compiler fuse a*b+c into VFMA (one
    rounding instead of two): the float32 codes then differ from the C
    reference's within a short closed loop. The project's build has no VFMA."""
    wrong = pil.ArmImage.load(_link(tmp_path, "-ffp-contract=fast"), check_fresh=False)
    right = pil.load_image()
    assert _fused(wrong) > 0 and _fused(right) == 0
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="float32", latency_ticks=1.0)
    with PlantFMU(fmi_version=3) as plant:
        want = run_firmware_loop(plant, sc, create("c", cfg, table_for("float32")), cfg, n_steps=3000).codes
        good = run_firmware_loop(plant, sc, pil.PilFirmware(cfg, table_for("float32"), image=right), cfg,
                                 n_steps=3000).codes
        bad = run_firmware_loop(plant, sc, pil.PilFirmware(cfg, table_for("float32"), image=wrong), cfg,
                                n_steps=3000).codes
    assert np.array_equal(good, want)
    assert np.any(bad != want), "the fused build gave the same codes: the test would not catch it"


def test_layout_is_checked_against_the_target():
    image = pil.load_image()
    core = pil.EmulatedCore(image)
    from firmware_model.cref import FwConfig
    import ctypes

    pil._check_layout(core, "fa_fw_config_size", ctypes.sizeof(FwConfig))  # the real one passes
    with pytest.raises(pil.PilError, match="fa_fw_config_size.*bytes on the target"):
        pil._check_layout(core, "fa_fw_config_size", ctypes.sizeof(FwConfig) + 8)


def _gcc_frames() -> dict:
    """Each project function's frame from the compiler (-fstack-usage, .su files)."""
    out = {}
    for su in (ROOT / "build" / "arm").glob("flexarm_fw.elf-*.su"):
        for line in su.read_text().splitlines():
            where, size, kind = line.split("\t")
            out[where.rsplit(":", 1)[-1]] = (int(size), kind)
    return out


def test_stack_frames_match_the_compilers_report_and_bound_the_measured_depth():
    image = pil.load_image()
    info = M.analyse_functions(image.code_at, image.functions, image.data_ranges)
    gcc = _gcc_frames()
    assert len(gcc) > 20
    for name, (size, kind) in gcc.items():
        assert kind == "static", f"{name}: {kind} frame"
        assert info[name].frame_bytes == size, f"{name}: {info[name].frame_bytes} bytes, gcc says {size}"
    report = image.stack_report()
    tick = report["fa_fw_tick"]
    assert tick.bytes is not None and tick.path[0] == "fa_fw_tick"
    assert report["fa_node_rx"].bytes > tick.bytes  # the node calls the tick
    sc = S.load("vibration")
    measured = {}
    with PlantFMU(fmi_version=3) as plant:
        for fmt in FORMATS:
            cfg = FirmwareConfig(fmt=fmt)
            fw = pil.PilFirmware(cfg, table_for(fmt), measure=True)
            run_firmware_loop(plant, sc, fw, cfg, n_steps=200)
            measured[fmt] = max(t.stack_bytes for t in fw.budget.ticks)
    assert all(gcc["fa_fw_tick"][0] <= m <= tick.bytes for m in measured.values()), (measured, tick)
    assert measured["float64"] > measured["q31"]  # the soft-float calls go deeper


def _asm(md, hex_words: str):
    code = bytes.fromhex(hex_words)
    return list(md.disasm(code, 0x08000000))


def test_cycle_model_follows_the_manuals_table():
    """Cortex-M4 TRM table 3-1 (zero wait states), instruction by instruction."""
    md = M.disassembler()
    cases = {  # Thumb encodings (little-endian halfwords) -> the manual's cycles
        "0120": 1,          # movs r0, #1
        "48 43": 1,         # muls r0, r1, r0
        "91 fb f2 f0": 12,  # sdiv r0, r1, r2: 2 to 12, the worst
        "08 68": 2,         # ldr r0, [r1]
        "2d e9 f0 41": 7,   # push.w {r4-r8, lr}: 1 + 6
        "30 ee 01 0a": 1,   # vadd.f32 s0, s0, s2
        "00 ee 01 0a": 3,   # vmla.f32 s0, s0, s2
        "80 ee 01 0a": 14,  # vdiv.f32 s0, s0, s2
        "81 fb 02 01": 1,   # smull r0, r1, r1, r2
    }
    for hexcode, cycles in cases.items():
        (ins,) = _asm(md, hexcode.replace(" ", ""))
        assert M.classify(ins).cycles == cycles, f"{ins.mnemonic} {ins.op_str}: {M.classify(ins).cycles}"
    # two loads in a row pipeline: 2 + 1; a taken branch adds the refill
    block = M.decode_block(md, bytes.fromhex("0868 4a68 7047".replace(" ", "")), 0x08000000)  # ldr, ldr, bx lr
    assert block.n_insn == 3 and block.cycles == 2 + 1 + 1 and block.branch_last
    counter = M.CycleCounter(M.CycleModel(wait_states=0, refill_cycles=3), (0x08000000, 0x08100000))
    assert counter.count([block]) == (3, 4 + 3)


def _it_slots(ins) -> int:
    """How many instructions an IT instruction makes conditional (it: 1, itte: 3, ...)."""
    return len(ins.mnemonic) - 1


@pytest.mark.parametrize("fmt", ["q15", "float64"])
def test_instruction_count_equals_a_per_instruction_hook(fmt):
    """The block-level count against unicorn calling back on every
    instruction. The emulator skips the instructions of an IT block whose
    condition fails without a callback, where the core spends their cycle
    (the manual: a failed conditional instruction still issues), so those
    are added from a static decode of each executed IT."""
    from unicorn import UC_HOOK_CODE

    cfg = FirmwareConfig(fmt=fmt)
    fw = pil.PilFirmware(cfg, table_for(fmt), measure=True)
    hooked = []
    fw.core.uc.hook_add(UC_HOOK_CODE, lambda uc, addr, size, _: hooked.append(addr))
    md = M.disassembler()
    rng = np.random.default_rng(3)
    skipped_total = 0
    for _ in range(20):
        hooked.clear()
        fw.tick([int(v) for v in rng.integers(-5000, 5000, 4)])
        skipped = 0
        for i, addr in enumerate(hooked):
            (ins,) = md.disasm(fw.core.read(addr, 2) + fw.core.read(addr + 2, 2), addr, count=1)
            if ins.mnemonic.startswith("it"):
                slots = list(md.disasm(fw.core.read(addr + 2, 16), addr + 2, count=_it_slots(ins)))
                ran = set(hooked[i + 1: i + 1 + len(slots)])
                skipped += sum(1 for s in slots if s.address not in ran)
        skipped_total += skipped
        assert fw.core.last.instructions == len(hooked) + skipped
    assert skipped_total > 0  # the case did occur


def test_wait_states_and_art_cost_cycles():
    """More wait states cost more; without ART, more again; the first tick
    (cold caches) costs the most."""
    cfg = FirmwareConfig(fmt="q31")
    words = [[i, 2 * i, 3 * i, -i] for i in range(50)]
    cycles = {}
    for key, model in {"0ws": M.CycleModel(wait_states=0), "5ws": M.CycleModel(wait_states=5),
                       "5ws-noart": M.CycleModel(wait_states=5, art=False)}.items():
        fw = pil.PilFirmware(cfg, table_for("q31"), measure=True, cycle_model=model)
        for w in words:
            fw.tick(w)
        cycles[key] = [t.cycles for t in fw.budget.ticks]
    assert max(cycles["0ws"]) < max(cycles["5ws"]) < max(cycles["5ws-noart"])
    cold = {k: v[0] - np.median(v) for k, v in cycles.items()}
    assert cycles["5ws"][0] == max(cycles["5ws"]) and cold["5ws"] > cold["0ws"] + 20  # the caches warm up
    assert M.stm32f4_wait_states(168e6) == 5 and M.stm32f4_wait_states(30e6) == 0


def test_firmware_pil_prints_the_budget_and_latency_auto_uses_it(tmp_path, capsys):
    gains = tmp_path / "g.json"
    assert main(["gains", "export", "--format", "q31", "--out", str(gains)]) == 0
    capsys.readouterr()
    code = main(["firmware", "pil", str(gains), "--ticks", "300", "--json", "--clock-mhz", "16"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [b["format"] for b in out["budgets"]] == FORMATS
    assert out["model"]["wait_states"] == 0  # 16 MHz: no wait states
    q31 = out["budgets"][0]
    assert q31["ticks"] == 300 and q31["cycles"]["min"] <= q31["cycles"]["median"] <= q31["cycles"]["max"]
    assert q31["execution_time_s"]["max"] == pytest.approx(q31["cycles"]["max"] / 16e6)
    assert main(["firmware", "run", str(gains), "--backend", "pil", "--latency", "auto", "--clock-mhz", "16",
                 "--scenario", "vibration", "--json", "--quiet"]) == 0
    run = json.loads(capsys.readouterr().out)
    auto = run["firmware"]["latency_ticks"]
    # the budget over 500 ticks of the same scenario (auto's window) is the 300-tick one or a little more
    assert q31["execution_time_s"]["max"] / 1e-3 <= auto < 1.2 * q31["execution_time_s"]["max"] / 1e-3
    # the float64 path of a 16 MHz part takes half a tick: too slow for 1 kHz at 8 MHz
    assert main(["firmware", "pil", str(gains), "--ticks", "100", "--formats", "float64", "--clock-mhz", "8",
                 "--quiet"]) == 1
    assert "NO" in capsys.readouterr().out


def test_a_missing_or_broken_image_is_a_clear_error(tmp_path, monkeypatch, capsys):
    with pytest.raises(pil.PilError, match="make firmware-arm"):
        pil.ArmImage.load(tmp_path / "none.elf")
    broken = tmp_path / "broken.elf"
    broken.write_bytes(b"\x7fELF" + b"\0" * 60)
    with pytest.raises(pil.PilError, match="broken.elf"):
        pil.ArmImage.load(broken)
    monkeypatch.setattr(pil, "IMAGE", tmp_path / "none.elf")
    monkeypatch.setattr(pil, "_image_cache", {})
    gains = tmp_path / "g.json"
    assert main(["gains", "export", "--format", "q31", "--out", str(gains)]) == 0
    load = pil.load_image
    monkeypatch.setattr(pil, "load_image", lambda path=tmp_path / "none.elf": load(path))
    assert main(["firmware", "run", str(gains), "--backend", "pil", "--quiet"]) == 1
    assert "make firmware-arm" in capsys.readouterr().err


def test_framed_pil_node_in_lockstep_equals_the_c_node():
    """The rig's frames through fa_node_rx on the emulated core: the codes
    of the host C node, tick for tick."""
    from hil.engine.spec import RunSpec, run_spec

    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=3.0)
    cfg = FirmwareConfig(fmt="q31", latency_ticks=1.0)
    codes = {}
    with PlantFMU(fmi_version=3) as plant:
        for backend in ("c", "pil"):
            lr, node = run_spec(RunSpec(sc, G.quantize(K_AUG, "q31"), cfg, backend, framed=True), plant)
            codes[backend] = lr.codes
            assert lr.completed
    assert np.array_equal(codes["c"], codes["pil"])


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
@pytest.mark.parametrize("backend", ["pil", "mcu"])
def test_hil_run_with_the_cortex_m4_build_as_the_controller(tmp_path, backend):
    """2 s of 4.2 on the rig at 1 kHz with the controller process running
    the flashed machine code on the emulated Cortex-M4: the node's functions
    called (--backend pil), or the whole board image from its reset vector
    with its bxCAN on the rig's bus (--backend mcu). It completes, the
    controller says what it ran, and its link RMSE is within 10 % of a
    lock-step run of the C reference built for this host at the rig's median
    command age (another build of the same source, another instruction set,
    run here in process)."""
    from conftest import hil_run_argv
    from hil.engine.native import run_native

    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--backend", backend, "--duration", "2", "--out", str(out),
                        "--no-lockstep", "--json"],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode in (0, 3), r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["ticks"] == 2000 and s["controller"]["backend"] == backend, s["controller"]
    age = s["command_age_ticks"]["median"]
    sc = dataclasses.replace(S.load("vibration"), horizon_s=2.0)
    cfg = FirmwareConfig().replace(latency_ticks=float(age))
    table = table_for("q31")
    with PlantFMU(fmi_version=3) as plant:
        ref = run_native(plant, sc, create("c", cfg, table, sc.theta1_rad, sc.theta2_rad), cfg,
                         n_steps=2000).run.metrics()["rmse"]
    for el in ("link1", "link2"):
        assert abs(s["rmse"][el] - ref[el]) <= 0.10 * ref[el], (el, s["rmse"][el], ref[el])


def test_the_cycle_count_is_bounded_by_the_instructions_unicorn_executes():
    """300 ticks of 4.2's closed loop on the emulated core, q31: unicorn's
    own per-instruction hook counts what ran (not the cycle model's
    capstone-decoded blocks). The hook does not fire for an IT instruction
    nor for the instructions of an IT block whose condition fails, which
    the core still issues (a cycle each): so the model counts at least what
    the hook sees and at most 10 % more (in q31, with its saturating
    compares, 759 against 712 a tick; in float32 within one), and its
    cycles lie between one and 14 a counted instruction (the Cortex-M4's
    slowest, VDIV and VSQRT; SDIV takes at most 12, a branch 1 + 3 to
    refill): so `--latency auto`, the worst tick's cycles over the clock,
    is never below the instructions' own time."""
    from unicorn import UC_HOOK_CODE

    from bench._common import vibration_states
    from plant_fmu.sensors import Sensors

    cfg = FirmwareConfig(fmt="q31")
    table = table_for("q31")
    sc, states = vibration_states(300)
    fw = pil.PilFirmware(cfg, table, sc.theta1_rad, sc.theta2_rad, measure=True)
    executed = [0]

    def count(uc, address, size, _):
        executed[0] += 1

    fw.core.uc.hook_add(UC_HOOK_CODE, count)
    sensors = Sensors(cfg.io)
    worst_instructions = 0
    for x in states:
        before = executed[0]
        fw.tick(sensors.counts(x))
        n = executed[0] - before
        stats = fw.core.last
        assert n <= stats.instructions <= 1.1 * n, (stats.instructions, n)
        assert stats.instructions <= stats.cycles <= 14 * stats.instructions, (stats.instructions, stats.cycles)
        worst_instructions = max(worst_instructions, n)
    budget = fw.budget.summary(cfg.period_s)
    assert budget["cycles"]["max"] >= worst_instructions > 100
