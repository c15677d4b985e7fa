"""The C reference on a target: the exported configuration and vectors,
replayed by fa_selftest.c, compiled here with gcc (and, when installed,
cross-compiled for the Cortex-M4F)."""

import pathlib
import shutil
import subprocess

import pytest

from firmware_model import gains as G
from hil.design import paper
from hil.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent
C_DIR = ROOT / "firmware_model" / "c"
K_AUG = paper.K_AUG
HOST = ["gcc", "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"]


def export(tmp_path, fmt, *options):
    table = tmp_path / f"gains_{fmt}.bin"
    G.write(G.quantize(K_AUG, fmt), table)
    out = tmp_path / "target"
    assert main(["firmware", "export", str(table), "--out-dir", str(out), "--ticks", "800", *options]) == 0
    return out


def build_and_run(out, tmp_path):
    exe = tmp_path / "selftest"
    subprocess.run(HOST + ["-DFA_SELFTEST_MAIN", "-I", str(C_DIR), "-I", str(out), str(C_DIR / "fa_selftest.c"),
                           str(C_DIR / "flexarm_fw.c"), "-o", str(exe)], check=True, capture_output=True, text=True)
    return subprocess.run([str(exe)], capture_output=True, text=True)


@pytest.mark.parametrize("fmt,velocity", [("q31", "estimate"), ("q15", "estimate"), ("float32", "sensor"),
                                          ("q31", "sensor")])
def test_selftest_replays_the_emulator_bit_for_bit(tmp_path, fmt, velocity, capsys):
    out = export(tmp_path, fmt, "--velocity", velocity, "--latency", "0.35")
    r = build_and_run(out, tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS: 800 ticks" in r.stdout
    assert f"format {fmt}" in (out / "fa_fw_config.h").read_text()


def test_selftest_catches_a_wrong_code(tmp_path, capsys):
    out = export(tmp_path, "q31")
    vec = out / "fa_vectors.h"
    text = vec.read_text()
    head, codes = text.split("FA_VEC_CODES", 1)
    first = codes.index("{", codes.index("=")) + 1
    row = codes.index("{", first) + 1  # tick 0's first code
    end = codes.index(",", row)
    codes = codes[:row] + str(int(codes[row:end]) + 1) + codes[end:]
    vec.write_text(head + "FA_VEC_CODES" + codes)
    r = build_and_run(out, tmp_path)
    assert r.returncode == 1
    assert r.stdout.startswith("FAIL: tick 0 ")


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="arm-none-eabi-gcc not installed (make firmware-arm installs gcc-arm-none-eabi)")
def test_selftest_cross_compiles_for_cortex_m4(tmp_path, capsys):
    out = export(tmp_path, "q15")
    arm = ["arm-none-eabi-gcc", "-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16",
           "-O2", "-ffreestanding", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-I", str(C_DIR), "-I", str(out)]
    from elftools.elf.elffile import ELFFile

    wants = {"fa_selftest.c": "fa_selftest", "flexarm_fw.c": "fa_fw_tick"}
    for src, symbol in wants.items():
        subprocess.run(arm + ["-c", str(C_DIR / src), "-o", str(tmp_path / (src + ".o"))], check=True,
                       capture_output=True, text=True)
        with open(tmp_path / (src + ".o"), "rb") as f:  # read by pyelftools: a Cortex-M object with the function
            elf = ELFFile(f)
            assert elf["e_machine"] == "EM_ARM" and elf["e_type"] == "ET_REL" and elf.elfclass == 32
            attrs = elf.get_section_by_name(".ARM.attributes")
            assert attrs is not None and b"7E-M\x00" in attrs.data() and b"\x07M" in attrs.data()  # v7E-M, profile M
            funcs = {s.name for s in elf.get_section_by_name(".symtab").iter_symbols()
                     if s["st_info"]["type"] == "STT_FUNC" and s["st_shndx"] != "SHN_UNDEF"}
            assert symbol in funcs, (src, sorted(funcs)[:10])


def test_firmware_run_reports_errors_beside_the_float_design(tmp_path, capsys):
    import json

    table = tmp_path / "g.json"
    G.write(G.quantize(K_AUG, "q15"), table)
    assert main(["firmware", "run", str(table), "--backend", "c", "--json", "--quiet"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["completed"] and r["backend"] == "c" and r["firmware"]["format"] == "q15"
    for el in ("link1", "link2", "motor1", "motor2"):
        assert abs(r["rmse"][el] - r["reference_rmse"][el]) < 0.05 * r["reference_rmse"][el]
    assert max(r["peak_current_a"]) > 900  # the initial command of scenario 4.1 (about 970 A)
    assert main(["firmware", "run", str(tmp_path / "missing.bin"), "--quiet"]) == 2
