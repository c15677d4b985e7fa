"""hil validate-gains: the paper's tables pass; broken ones fail naming the
check; the sampled-loop model against an independent simulation and
python-control."""

import dataclasses
import json

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_model import gains as G
from hil.design import lqr as design_mod
from hil.design import discrete
from hil.design import paper
from hil.cli import main
from plant_fmu.reference import Params

K_AUG = paper.K_AUG


def run_cli(capsys, *argv):
    code = main(["validate-gains", *map(str, argv), "--json", "--quiet"])
    out = capsys.readouterr().out
    return code, json.loads(out)


def statuses(report):
    return {c["name"]: c["status"] for c in report["checks"]}


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    d = tmp_path_factory.mktemp("tables")
    t = G.quantize(K_AUG, "q31")
    out = {}

    def put(name, table):
        out[name] = d / name
        G.write(table, out[name])

    put("q31.bin", t)
    put("q15.h", G.quantize(K_AUG, "q15"))
    put("f32.json", G.quantize(K_AUG, "float32"))
    raw = t.raw.copy()
    raw[0, 0] = -raw[0, 0]
    put("flipped.bin", dataclasses.replace(t, raw=raw))
    put("shift_up.bin", dataclasses.replace(t, shift=t.shift + 3))
    put("shift_down.bin", dataclasses.replace(t, shift=t.shift - 3))
    put("huge.bin", G.quantize(K_AUG * 100, "q31"))
    return out


def _continuous_delay_margin_s() -> float:
    """The smallest delay in both inputs of the continuous LQR-KI loop (the
    paper's gains) that makes it unstable: a 6th-order Pade delay per
    channel, bisected on the closed loop's eigenvalues. Independent of the
    sampled loop hil.design.discrete builds."""
    d = design_mod.paper_design()
    a, b = design_mod.augment(d.a, d.b)
    k = d.k_aug
    n = a.shape[0]

    def unstable(tau):
        p = control.ss(control.tf(*control.pade(tau, 6)))
        m = p.A.shape[0]
        big = np.zeros((n + 2 * m, n + 2 * m))
        big[:n, :n] = a
        for j in range(2):
            s = slice(n + j * m, n + (j + 1) * m)
            big[s, :n] = p.B @ -k[j:j + 1]
            big[s, s] = p.A
            big[:n, :n] += b[:, [j]] @ (p.D @ -k[j:j + 1])
            big[:n, s] = b[:, [j]] @ p.C
        return np.linalg.eigvals(big).real.max() > 0

    lo, hi = 0.0, 0.2
    for _ in range(30):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return lo


def test_paper_q31_table_passes_all_five_checks(tables, capsys, tmp_path):
    code, rep = run_cli(capsys, tables["q31.bin"], "--out", tmp_path / "r.json", "--plot", tmp_path / "r.png")
    assert code == 0, rep["failed_checks"]
    assert statuses(rep) == {"table": "PASS", "quantization": "PASS", "headroom": "PASS", "stability": "PASS",
                             "scenarios": "PASS"}
    c = {x["name"]: x["details"] for x in rep["checks"]}
    assert c["quantization"]["max_error_lsb"] <= 0.5 + 1e-9
    # the slowest closed-loop pole of Table 5, -0.76922, sampled at 1 ms: exp(-0.76922e-3) = 0.999231
    assert c["stability"]["spectral_radius"] == pytest.approx(np.exp(-0.76922e-3), abs=2e-6)
    # the delay margin of the continuous loop (both channels delayed, Pade 6), less the sampler's half tick
    margin_ticks = _continuous_delay_margin_s() / 1e-3 - 0.5
    assert abs(c["stability"]["unstable_from_latency_ticks"] - margin_ticks) <= 1.5, margin_ticks
    assert c["headroom"]["observed_product_overflows"] == 0
    for name in ("fixed-point", "vibration"):
        assert max(c["scenarios"]["scenarios"][name]["ratio"].values()) < 0.05
    assert json.loads((tmp_path / "r.json").read_text())["verdict"] == "PASS"
    import matplotlib.image
    assert matplotlib.image.imread(tmp_path / "r.png").shape[2] in (3, 4)


@pytest.mark.parametrize("name", ["q15.h", "f32.json"])
def test_other_formats_and_encodings_pass(tables, capsys, name):
    code, rep = run_cli(capsys, tables[name], "--scenarios", "fixed-point")
    assert code == 0, rep["failed_checks"]
    if name == "q15.h":  # two motor-velocity gains of row 2 are below one q15 LSB (1024 / 32768)
        q = next(c for c in rep["checks"] if c["name"] == "quantization")
        assert q["details"]["gains_below_one_lsb"] == ["K_LQR(2,5)", "K_LQR(2,6)"]


@pytest.mark.parametrize("name,expect_failed", [
    ("flipped.bin", {"quantization", "stability", "scenarios"}),
    ("shift_up.bin", {"quantization", "scenarios"}),
    ("shift_down.bin", {"quantization", "headroom", "stability", "scenarios"}),
    ("huge.bin", {"quantization", "stability", "scenarios"}),
])
def test_broken_tables_fail_naming_the_check(tables, capsys, name, expect_failed):
    code, rep = run_cli(capsys, tables[name], "--scenarios", "fixed-point")
    assert code == 1
    assert set(rep["failed_checks"]) == expect_failed
    summary = {c["name"]: c["summary"] for c in rep["checks"]}
    assert "K_" in summary["quantization"]  # names the gain
    if "stability" in expect_failed:
        assert "spectral radius" in summary["stability"]


def test_too_much_latency_fails_stability_and_scenarios(tables, capsys):
    code, rep = run_cli(capsys, tables["q31.bin"], "--latency", "50", "--scenarios", "fixed-point")
    assert code == 1
    assert set(rep["failed_checks"]) == {"stability", "scenarios"}
    assert "50 ticks of latency" in next(c["summary"] for c in rep["checks"] if c["name"] == "stability")


def test_unreadable_and_mismatched_tables(tables, capsys, tmp_path):
    bad = tmp_path / "bad.bin"
    data = bytearray(tables["q31.bin"].read_bytes())
    data[30] ^= 0xFF
    bad.write_bytes(bytes(data))
    code, rep = run_cli(capsys, bad)
    assert code == 2 and rep["unreadable"]
    assert "crc32" in rep["checks"][0]["summary"]
    code, rep = run_cli(capsys, tables["q31.bin"], "--period", "0.002", "--scenarios", "fixed-point")
    assert code == 1 and rep["failed_checks"] == ["table"]
    assert "1000 us" in rep["checks"][0]["summary"]
    assert main(["validate-gains", str(tables["q31.bin"]), "--cutoff", "900", "--quiet"]) == 2


# -- the sampled-loop model ---------------------------------------------------------------------------
def test_zero_latency_eigenvalues_match_python_control():
    a, b = design_mod.linear_model(Params(g=9.8))
    T = 0.001
    sysd = control.c2d(control.ss(a, b, np.eye(8), np.zeros((8, 2))), T, method="zoh")
    # x+ = Ad x + Bd u, z+ = z + T C x, u = -Kx x - Kz z
    cq = design_mod.CQ
    ad, bd = np.asarray(sysd.A), np.asarray(sysd.B)
    cl = np.block([[ad - bd @ K_AUG[:, :8], -bd @ K_AUG[:, 8:]], [T * cq, np.eye(2)]])
    ours = np.sort_complex(np.linalg.eigvals(discrete.closed_loop(a, b, K_AUG, T, 0.0)))
    np.testing.assert_allclose(ours, np.sort_complex(np.linalg.eigvals(cl)), atol=1e-9)


@pytest.mark.parametrize("latency,estimate", [(1.35, False), (2.0, True), (0.5, True)])
def test_closed_loop_matrix_against_a_simulation(latency, estimate):
    """Iterate the matrix, and simulate the continuous linear plant with solve_ivp
    under the same delayed, held commands and the same firmware arithmetic."""
    a, b = design_mod.linear_model(Params(g=9.8))
    T, alpha = 0.001, 0.3
    cl = discrete.closed_loop(a, b, K_AUG, T, latency, estimate, alpha)
    x = np.array([0.01, 0, -0.02, 0.1, 0.012, 0, -0.018, 0.0])
    xi = np.zeros(cl.shape[0])
    xi[:8] = x
    if estimate:
        xi[14:18] = x[[0, 2, 4, 6]]  # previous angles: primed, as the firmware does
    m, f = int(latency), latency - int(latency)
    z, vf, prev = np.zeros(2), np.zeros(4), x[[0, 2, 4, 6]].copy()
    us = []
    for k in range(40):
        xh = x.copy()
        if estimate:
            vf = vf + alpha * ((x[[0, 2, 4, 6]] - prev) / T - vf)
            prev = x[[0, 2, 4, 6]].copy()
            xh[[1, 3, 5, 7]] = vf
        us.append(-K_AUG[:, :8] @ xh - K_AUG[:, 8:] @ z)
        z = z + T * x[[0, 2]]
        before = us[k - m - 1] if k - m - 1 >= 0 else np.zeros(2)
        after = us[k - m] if k - m >= 0 else np.zeros(2)
        for dt, u in ([(f * T, before)] if f > 0 else []) + [((1 - f) * T, after)]:
            sol = solve_ivp(lambda t, y: a @ y + b @ u, (0, dt), x, method="Radau", rtol=1e-11, atol=1e-14)
            x = sol.y[:, -1]
        xi = cl @ xi
        np.testing.assert_allclose(xi[:8], x, rtol=1e-6, atol=1e-9, err_msg=f"tick {k}")


def test_a_table_from_a_design_file_is_checked_against_that_design(capsys, tmp_path):
    """The designed gains differ from the printed ones; in q15 only K_I(1,2)
    (-224.28 designed, -225.28 printed) is more than one LSB off."""
    assert main(["design", "--out", str(tmp_path / "d.json")]) == 0
    assert main(["gains", "export", "--from", str(tmp_path / "d.json"), "--format", "q15",
                 "--out", str(tmp_path / "g.h")]) == 0
    capsys.readouterr()
    code, rep = run_cli(capsys, tmp_path / "g.h", "--scenarios", "fixed-point")
    assert code == 1 and rep["failed_checks"] == ["quantization"]
    q = next(c for c in rep["checks"] if c["name"] == "quantization")
    assert q["details"]["worst_gain"] == "K_I(1,2)"
    code, rep = run_cli(capsys, tmp_path / "g.h", "--scenarios", "fixed-point", "--design", tmp_path / "d.json")
    assert code == 0, rep["failed_checks"]
