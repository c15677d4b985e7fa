"""Sweeps: files refused with file, line and key; the same results.csv on 1
and 2 workers and on a Dask LocalCluster on 127.0.0.1; --resume runs only the
missing points; the boundary agrees with validate-gains check 4; the maps and
SUMMARY.md are written."""

import subprocess
import sys

import pytest

from hil.campaigns import sweep as W

TINY = """
name = "tiny"
scenario = "fixed-point"
horizon_s = 0.5
backend = "c"

[fixed]
format = "q31"

[axes]
latency_ticks = [0, 1.5, 60]
dac_bits = [10, 12]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,where", [
    ('name = "x"\n[axes]\nlatency_tiks = [1]\n', r":3: key 'axes.latency_tiks': unknown setting"),
    ('name = "x"\nhorizon = 3\n[axes]\ndac_bits = [8]\n', r":2: key 'horizon': unknown key"),
    ('name = "x"\n[axes]\ndac_bits = [8, 40]\n', r":3: key 'axes.dac_bits': the point .* dac_bits"),
    ('name = "x"\n[axes]\nperiod_ms = [1, 0]\n', r":3: key 'axes.period_ms'"),
    ('name = "x"\n[axes]\nlatency_ms = {start = 0, stop = 5}\n', r":3: key 'axes.latency_ms': a range is"),
    ('name = "x"\n[axes]\nformat = ["q31", "q7"]\n', r":3: key 'axes.format'"),
    ('name = "x"\n[axes]\ndac_bits = [8.5]\n', r"whole number"),
    ('name = "x"\n[axes]\nlatency_ms = [1]\nlatency_ticks = [1]\n', r"not both"),
    ('name = "x"\n[fixed]\ndac_bits = 12\n[axes]\ndac_bits = [8]\n', r"both \[fixed\] and \[axes\]"),
    ('name = "x"\n[axes]\ngains = ["nope.bin"]\n', r"key 'axes.gains': .*nope.bin"),
    ('name = "../x"\n[axes]\ndac_bits = [8]\n', r"key 'name': expected a plain name"),
    ('name = "x"\n', r"no axes"),
    ('name = "x"\n[axes]\ndac_bits = {start = 1, stop = 1e9, step = 1}\n', r"at most 100000|range of"),
])
def test_bad_sweep_files_are_refused_with_file_line_and_key(tmp_path, text, where):
    path = write(tmp_path, text)
    with pytest.raises(W.SweepError, match=where) as e:
        W.load(path)
    assert str(path) in str(e.value)


def test_latency_reaches_50_ms_at_any_period(tmp_path):
    s = W.load(write(tmp_path, 'name = "x"\n[axes]\nlatency_ms = [50]\nperiod_ms = [0.25, 1, 10]\n'
                                '[fixed]\nvelocity_cutoff_hz = 40\n'))
    ticks = [s.spec(p).config.latency_ticks for p in s.points()]
    assert ticks == pytest.approx([200.0, 50.0, 5.0])


def _run(args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hil", "sweep", *args, "--quiet"], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def test_one_and_two_workers_and_resume_give_the_same_results(tmp_path):
    path = write(tmp_path, TINY)
    a, b = tmp_path / "a", tmp_path / "b"
    r = _run([str(path), "--out", str(a), "--workers", "1"])
    assert r.returncode == 0, r.stderr
    r = _run([str(path), "--out", str(b), "--workers", "2"])
    assert r.returncode == 0, r.stderr
    assert (a / "results.csv").read_text() == (b / "results.csv").read_text()
    rows = W.read_results(a / "results.csv")
    assert [int(r["point"]) for r in rows] == list(range(9))  # 6 points, then a float reference per latency
    refs = [r for r in rows if r["reference"] == "1"]
    assert [(r["latency_ticks"], r["format"], r["dac_bits"], r["counts_per_rev"]) for r in refs] == \
        [(lat, "float64", "16", str(1 << 24)) for lat in ("0.0", "1.5", "60.0")]
    # 60 ticks of latency is past the paper's gains' margin (unstable from 47): check 4's verdict
    by_lat = {(float(r["latency_ticks"]), r["dac_bits"]): r for r in rows}
    assert float(by_lat[(60.0, "12")]["spectral_radius"]) > 1.0
    assert float(by_lat[(1.5, "12")]["spectral_radius"]) < 1.0
    # resume: drop two rows, run again, only those two run, the file is the same
    lines = (a / "results.csv").read_text().splitlines()
    (a / "results.csv").write_text("\n".join(lines[:1] + lines[1:3] + lines[5:]) + "\n")
    r = _run(["--resume", str(a)])
    assert r.returncode == 0, r.stderr
    assert (a / "results.csv").read_text() == (b / "results.csv").read_text()
    for name in ("SUMMARY.md", "map_latency_ticks_dac_bits_rmse_link1.png",
                 "map_latency_ticks_dac_bits_spectral_radius.png", "sweep.toml"):
        assert (a / name).stat().st_size > 0
    summary = (a / "SUMMARY.md").read_text()
    assert "stable up to 1.5, unstable from 60" in summary
    assert "Coarsest dac_bits with the link RMSE within 5% of float" in summary
    # recomputed from the rows: the fewest DAC bits at latency 0 within 5 % of its float reference
    def link(r):
        return max(float(r["rmse_link1"]), float(r["rmse_link2"]))
    ref0 = link(next(r for r in refs if r["latency_ticks"] == "0.0"))
    ok0 = [int(r["dac_bits"]) for r in rows if r["reference"] == "0" and r["latency_ticks"] == "0.0"
           and r["diverged"] == "0" and float(r["spectral_radius"]) < 1 and link(r) <= 1.05 * ref0]
    assert ok0 and f"- latency_ticks = 0: {min(ok0)} (link RMSE" in summary
    # a map redrawn without running
    r = _run(["--plot", str(a), "--x", "dac_bits", "--y", "latency_ticks", "--metric", "rmse_link2"])
    assert r.returncode == 0 and (a / "map_dac_bits_latency_ticks_rmse_link2.png").exists()
    # an existing results.csv is not overwritten by a new run
    r = _run([str(path), "--out", str(a)])
    assert r.returncode == 2 and "--resume" in r.stderr


def test_dask_local_cluster_gives_the_local_results(tmp_path):
    """A LocalCluster on 127.0.0.1 (two worker processes), the points sent as
    specs: results.csv equal to the local run, point for point."""
    distributed = pytest.importorskip("distributed")
    path = write(tmp_path, TINY)
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert _run([str(path), "--out", str(local), "--workers", "1"]).returncode == 0
    import dask

    # dask's scratch space in the test's folder, not $TMPDIR/dask-scratch-space (it was left behind)
    with dask.config.set({"temporary-directory": str(tmp_path / "dask-scratch")}), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        r = _run([str(path), "--out", str(remote), "--dask", cluster.scheduler_address])
    assert r.returncode == 0, r.stderr
    assert (local / "results.csv").read_text() == (remote / "results.csv").read_text()


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_keeps_the_finished_points(tmp_path, workers):
    """SIGINT while a sweep runs: the finished points stay in results.csv,
    SUMMARY.md says the sweep was interrupted, exit 130, and the FMU it had
    extracted is gone from $TMPDIR; --resume finishes it."""
    import os
    import signal
    import time

    # the accurate solver: points slow enough (about 0.5 s each) that the interrupt lands half way
    path = write(tmp_path, TINY.replace("horizon_s = 0.5", 'horizon_s = 8\nsolver = "accurate"').replace("[0, 1.5, 60]",
                 "[0, 0.5, 1, 1.5, 2, 2.5]").replace("dac_bits = [10, 12]", "dac_bits = [10, 12, 14, 16]"))
    out = tmp_path / "int"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.Popen([sys.executable, "-m", "hil", "sweep", str(path), "--out", str(out), "--workers",
                          str(workers), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "TMPDIR": str(tmp)})
    end = time.time() + 60
    while time.time() < end and len(W.read_results(out / "results.csv")) < 2:
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr[-1500:]
    done = W.read_results(out / "results.csv")
    assert 2 <= len(done) < 30  # 24 points and 6 float references
    assert "Interrupted" in (out / "SUMMARY.md").read_text() and "Traceback" not in stderr
    assert list(tmp.iterdir()) == []  # 1 worker: the parent's FMU, closed at exit although os._exit ends it
    r = _run(["--resume", str(out)])
    assert r.returncode == 0 and len(W.read_results(out / "results.csv")) == 30
    assert "Interrupted" not in (out / "SUMMARY.md").read_text()


def test_gain_tables_beside_the_sweep_file(tmp_path):
    """docs/reference/sweep-file.md: gain-table paths are relative to the sweep file. A table
    beside it and one in a folder beside its folder (../outside/g.bin) are
    found by the run, by --resume and by --plot, which read the copy in the
    run folder; the manifest records the mode of the plant's solver (fast,
    with its error) and results.csv names it per point. (The run used to
    resolve them against the copy and fail, leaving a folder whose manifest
    said failed.)"""
    import json


    from firmware_model import gains as G
    from hil.design import paper

    (tmp_path / "sweeps").mkdir()
    (tmp_path / "outside").mkdir()
    k = paper.K_AUG
    G.write(G.quantize(k, "q31"), tmp_path / "sweeps" / "g.bin")
    G.write(G.quantize(k, "q15"), tmp_path / "outside" / "g.bin")
    path = write(tmp_path / "sweeps", TINY.replace("[axes]", '[axes]\ngains = ["g.bin", "../outside/g.bin"]')
                 .replace("[fixed]\nformat = \"q31\"\n", "").replace("dac_bits = [10, 12]", "dac_bits = [12]"))
    out = tmp_path / "runs" / "rel"
    r = _run([str(path), "--out", str(out), "--workers", "1"])
    assert r.returncode == 0, r.stderr
    rows = W.read_results(out / "results.csv")
    points = [row for row in rows if row["reference"] == "0"]  # and the float references of the dac_bits axis
    assert sorted({row["format"] for row in points}) == ["q15", "q31"] and {row["solver"] for row in rows} == {"fast"}
    solver = json.loads((out / "manifest.json").read_text())["settings"]["solver"]
    assert solver["mode"] == "fast" and solver["within_contract"] and \
        solver["error_against_radau"]["float_law_closed_loop_10s_rad"] < solver["contract_rad"]
    r = _run(["--resume", str(out)])
    assert r.returncode == 0, r.stderr
    r = _run(["--plot", str(out), "--x", "latency_ticks", "--y", "gains"])
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("workers", [1, 2])
def test_a_sweep_leaves_no_extracted_fmu_behind(tmp_path, workers):
    """Each process that runs points extracts the FMU once into $TMPDIR; it is
    removed when the process ends (pool workers and the parent alike)."""
    import os

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    path = write(tmp_path, TINY)
    r = subprocess.run([sys.executable, "-m", "hil", "sweep", str(path), "--out", str(tmp_path / "o"), "--workers",
                        str(workers), "--quiet"], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stderr
    assert list(tmp.iterdir()) == []
