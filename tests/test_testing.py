"""hil test (docs/reference/suite-file.md): the assertion kernels against signals whose
answers are known in closed form, the suite file's errors, the lock-step
verdicts against two independent views of the same loop (the run in the FMU
and the sampled loop's eigenvalues), the JUnit read by junitparser and
written a second time by pytest's own JUnit through the plugin, the HTML
report, determinism across workers, --replay and --compare, and a case on
the rig checked against its capture read by python-can."""

from __future__ import annotations

import html.parser
import json
import math
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import capture_frames, free_port, netns_argv
from hil.campaigns.testing import asserts as A
from hil.campaigns.testing import signals as S
from hil.campaigns.testing import suite as T

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "firmware-ci"
PERIOD_S = 1e-3


def series(**signals) -> S.Series:
    n = len(next(iter(signals.values())))
    return S.Series({"time_s": np.arange(n) * PERIOD_S, **{k: np.asarray(v, float) for k, v in signals.items()}},
                    PERIOD_S)


def check(kind, s, **params):
    return A.evaluate(A.parse({"kind": kind, **params}, "test", ROOT), s)


# -- the kernels, against closed forms ------------------------------------------------------------------
def test_a_margin_of_exactly_zero_passes_and_a_radius_of_exactly_one_does_not():
    """The boundary as docs/reference/suite-file.md states it, with values that are exact in binary: each
    kind at margin 0 passes, one LSB past it fails; stable at a radius of exactly 1 fails with margin 0."""
    x = series(link1_error_rad=[3.0, -4.0, 0.0, 0.0])  # |x| <= 4, RMSE exactly 2.5
    at_zero = {"bound": {"signal": "link1_error_rad", "limit": 4.0}, "rmse": {"signal": "link1_error_rad", "max": 2.5},
               "never": {"condition": "link1_error_rad > 3"}}
    past = {"bound": {"signal": "link1_error_rad", "limit": 4.0 - 2 ** -50}, "rmse": {"signal": "link1_error_rad", "max": 2.5 - 2 ** -50},
            "never": {"condition": "link1_error_rad > 2.9999999999999996"}}
    for kind, params in at_zero.items():
        o = check(kind, x, **params)
        assert o.passed and o.margin == 0.0, (kind, o.margin)
        o = check(kind, x, **past[kind])
        assert not o.passed and o.margin < 0, (kind, o.margin)
    decay = series(link2_error_rad=[0.5, 0.25, 0.125, 0.0625, 0.0625, 0.0625])  # inside 0.0625 from t = 3 ms on
    o = check("settle", decay, signal="link2_error_rad", band=0.0625, within_s=0.003)
    assert o.passed and o.margin == 0.0, o.margin
    assert not check("settle", decay, signal="link2_error_rad", band=0.0625, within_s=0.002).passed
    for rho, ok in ((1.0, False), (1.0 - 2 ** -52, True)):
        s = S.Series(dict(x.data), PERIOD_S, spectral_radius=rho)
        o = check("stable", s)
        assert o.passed is ok and o.margin == 1.0 - rho, (rho, o.passed, o.margin)


def test_settle_of_a_first_order_decay():
    """e^(-t/tau) enters a band b at tau ln(1/b): the margin is within_s minus
    that, to one tick; a 5 ms excursion out of the band later, with hold_s
    shorter than the time after it, moves the entry to after the excursion."""
    tau, band = 0.5, 0.02
    t = np.arange(5000) * PERIOD_S
    x = np.exp(-t / tau)
    o = check("settle", series(link1_error_rad=x), signal="link1_error_rad", band=band, within_s=2.5)
    enter = tau * math.log(1 / band)
    assert o.passed and abs(o.margin - (2.5 - enter)) <= PERIOD_S
    bumped = x.copy()
    bumped[2500:2505] = 0.05  # out of the band from 2.5 s to 2.505 s
    o = check("settle", series(link1_error_rad=bumped), signal="link1_error_rad", band=band, within_s=2.5,
              hold_s=1.0)
    assert not o.passed and abs(o.margin - (2.5 - 2.505)) <= PERIOD_S and o.window[0] == pytest.approx(2.5)
    o = check("settle", series(link1_error_rad=bumped), signal="link1_error_rad", band=band, within_s=2.5,
              hold_s=0.5)
    assert o.passed and abs(o.margin - (2.5 - enter)) <= PERIOD_S  # 1.956 s + 0.5 s of hold ends before 2.5 s
    never = check("settle", series(link1_error_rad=np.ones(100)), signal="link1_error_rad", band=band, within_s=0.05)
    assert not never.passed and never.margin == -math.inf


def test_bound_rmse_and_never_of_a_sine():
    """A sin(w t) sampled over whole periods: max |x| = A, RMS A / sqrt 2;
    the margins are the limit's distance to those."""
    amp = 0.3
    t = np.arange(4000) * PERIOD_S  # 4 periods of 1 Hz
    x = amp * np.sin(2 * np.pi * t)
    s = series(link1_error_rad=x)
    assert check("bound", s, signal="link1_error_rad", limit=0.5).margin == pytest.approx(0.5 - amp, abs=1e-6)
    lo = check("bound", s, signal="link1_error_rad", min=-0.25, max=1.0)
    assert not lo.passed and lo.margin == pytest.approx(-0.05, abs=1e-6)
    assert lo.window[0] == pytest.approx(0.5 + math.asin(0.25 / amp) / (2 * np.pi), abs=2 * PERIOD_S)
    r = check("rmse", s, signal="link1_error_rad", max=0.25)
    assert r.measured["rmse"] == pytest.approx(amp / math.sqrt(2), rel=1e-6) and r.margin == pytest.approx(
        0.25 - amp / math.sqrt(2), rel=1e-6)
    n = check("never", s, condition="abs(link1_error_rad) > 0.35")
    assert n.passed and n.margin == pytest.approx(0.05, abs=1e-6)
    n = check("never", s, condition="link1_error_rad > 0.29", from_s=0.5)
    assert not n.passed and n.margin < 0


def test_response_measures_each_trigger():
    """Two triggers, answered 7 and 3 ms later: the margin is the worst, 10 - 7 ms;
    no trigger fails unless require_trigger = false."""
    n = 3000
    when, then = np.zeros(n), np.zeros(n)
    when[1000:1100] = 1
    then[1007:1200] = 1
    when[2000:2010] = 1
    then[2003:2500] = 1
    s = series(fault_active=when, safe=then)
    o = check("response", s, when="fault_active", then="safe", within_ms=10)
    assert o.passed and o.margin == pytest.approx(0.003, abs=1e-9) and o.measured["triggers"] == 2
    late = check("response", s, when="fault_active", then="safe", within_ms=5)
    assert not late.passed and late.margin == pytest.approx(-0.002, abs=1e-9) and late.window == pytest.approx(
        (1.0, 1.007))
    quiet = series(fault_active=np.zeros(n), safe=np.zeros(n))
    assert not check("response", quiet, when="fault_active", then="safe", within_ms=5).passed
    assert check("response", quiet, when="fault_active", then="safe", within_ms=5, require_trigger=False).passed


def test_frame_cycle_of_jittered_frames():
    """Frames every 1 ms with known jitter: the margin is the tolerance less the worst deviation."""
    rng = np.random.default_rng(3)
    ends = np.arange(2000) * 1e-3 + rng.uniform(-20e-6, 20e-6, 2000)
    from bus import frames as F

    fid = F.default_contract().frame_id(F.SYNC)
    s = series(link1_error_rad=np.zeros(2000))
    s.frames = [(e, fid) for e in ends] + [(0.5, 0x7F0)]  # a foreign frame is not counted
    o = check("frame_cycle", s, frame="FA_SYNC", tolerance_ms=0.1)
    worst = np.max(np.abs(np.diff(ends) * 1e3 - 1.0))
    assert o.passed and o.margin == pytest.approx(0.1 - worst, abs=1e-9)
    s.frames.append((1.2345, fid))  # one out of turn: two short intervals
    assert not check("frame_cycle", s, frame="FA_SYNC", tolerance_ms=0.1).passed


def test_baseline_tube_with_lag(tmp_path):
    """A sine 5 ms late fails a 1 mrad tube without lag (its worst deviation is
    A w 5 ms) and passes with lag_s = 6 ms."""
    t = np.arange(3000) * PERIOD_S
    base = series(link1_rad=np.sin(2 * np.pi * t))
    base.write_csv(tmp_path / "series.csv")
    late = series(link1_rad=np.sin(2 * np.pi * (t - 0.005)))
    o = check("baseline", late, file=str(tmp_path), signals=["link1_rad"], abs_tol=1e-3, from_s=0.01)
    assert not o.passed and o.margin == pytest.approx(1e-3 - 2 * math.sin(np.pi * 0.005), rel=1e-3)
    o = check("baseline", late, file=str(tmp_path), signals=["link1_rad"], abs_tol=1e-3, lag_s=0.006, from_s=0.01)
    assert o.passed and 0 < o.margin <= 1e-3


# -- the suite file ----------------------------------------------------------------------------------------
GOOD = """[suite]
name = "s"
horizon_s = 1
[[case]]
id = "A"
[[case.assert]]
kind = "stable"
"""


@pytest.mark.parametrize("text, where", [
    ("[suite]\nname = 'a b'\n[[case]]\nid='A'\n[[case.assert]]\nkind='stable'\n", ":2: key 'suite.name'"),
    ("[suite]\nhorizon = 1\n", ":2: key 'suite.horizon'"),
    ("[[case]]\nid = 'A'\n", ":1: key 'case.assert'"),
    ("[[case]]\nid = 'A'\nlatency_ms = 'x'\n[[case.assert]]\nkind = 'stable'\n", ":3: key 'latency_ms'"),
    ("[[case]]\nid = 'A'\n[[case.assert]]\nkind = 'settle'\nsignal = 'link1_error_rad'\nband = 0.1\n",
     "key 'within_s'"),
    ("[[case]]\nid = 'A'\n[[case.assert]]\nkind = 'bound'\nsignal = 'nope'\nlimit = 1\n", ":5: key 'signal'"),
    ("[[case]]\nid = 'A'\n[[case.assert]]\nkind = 'never'\ncondition = 'safe >>> 2'\n", ":5: key 'condition'"),
    ("[[case]]\nid = 'A'\ntargets = ['lockstep']\n[[case.assert]]\nkind = 'frame_cycle'\nframe = 'FA_SYNC'\n",
     "needs a timed bus"),
    ("[[case]]\nid = 'A'\nfaults = ['nope:x=1']\n[[case.assert]]\nkind = 'stable'\n", ":3: key 'faults'"),
    ("[[case]]\nid = 'A'\n[case.matrix]\nlatency_ms = []\n[[case.assert]]\nkind = 'stable'\n", "latency_ms"),
    ("[[case]]\nid = 'A'\n[[case.assert]]\nkind = 'stable'\n[[case]]\nid = 'A'\n[[case.assert]]\nkind='stable'\n",
     ":6: key 'case.id': 'A' appears twice"),
    ("[[case]]\nid = 'A'\ngains = 'missing.bin'\n[[case.assert]]\nkind = 'stable'\n", ":3: key 'gains'"),
    ("[[case]]\nid = 'A'\ntargets = ['rig']\n[[case.assert]]\nkind = 'response'\nwhen = 'fault_active'\n"
     "then = 'safe'\nwithin_ms = 5\n", "not a signal of the rig target"),
    ("x = [[[[", "not valid TOML"),
])
def test_bad_suite_files_name_file_line_and_key(tmp_path, text, where):
    p = tmp_path / "bad.hil.toml"
    p.write_text(text)
    with pytest.raises(T.SuiteError) as e:
        T.load(p)
    assert str(e.value).startswith(str(p)) and where in str(e.value), str(e.value)


def test_matrix_and_k_selection(tmp_path):
    p = tmp_path / "m.hil.toml"
    p.write_text(GOOD.replace("id = \"A\"\n", "id = \"A\"\nrequirements = ['REQ-7']\n") + "[[case]]\nid = 'LAT'\n[case.matrix]\nlatency_ms = [0, 20]\n"
                        "format = ['q31', 'q15']\n[[case.assert]]\nkind = 'stable'\n")
    s = T.load(p)
    assert [c.id for c in s.cases] == ["A", "LAT[latency_ms=0,format=q31]", "LAT[latency_ms=0,format=q15]",
                                       "LAT[latency_ms=20,format=q31]", "LAT[latency_ms=20,format=q15]"]
    assert [c.id for c in s.select("LAT and q15 and not latency_ms=0")] == ["LAT[latency_ms=20,format=q15]"]
    assert [c.id for c in s.select("req-7")] == ["A"]
    assert len(s.select("LAT*")) == 4 and s.cases[2].spec().config.fmt == "q15"
    with pytest.raises(T.SuiteError, match="-k"):
        s.select("LAT and (")


# -- the command, in lock-step --------------------------------------------------------------------------
def hil(*args, cwd=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


@pytest.fixture(scope="module")
def gate(tmp_path_factory):
    """The example gate (examples/firmware-ci) run once: its folder, JUnit and HTML."""
    d = tmp_path_factory.mktemp("gate")
    for name in ("gains.hil.toml", "gains.bin", "requirements.toml"):
        shutil.copy(EXAMPLE / name, d / name)
    r = hil("test", str(d / "gains.hil.toml"), "--out", str(d / "out"), "--junit", str(d / "junit.xml"),
            "--html", str(d / "report.html"), "--workers", "2")
    return d, r


def test_example_table_is_the_exported_paper_table(tmp_path):
    r = hil("gains", "export", "--format", "q31", "--out", str(tmp_path / "g.bin"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "g.bin").read_bytes() == (EXAMPLE / "gains.bin").read_bytes()


def test_gate_verdicts_agree_with_the_run_and_the_eigenvalues(gate):
    """The suite's exit code is 1 (one case fails); the stability verdicts of
    the latency matrix agree two ways: the nonlinear run in the FMU diverged
    exactly where the sampled loop's spectral radius passes 1 (between 45 and
    55 ms: the Pade delay margin of tests/test_validate.py)."""
    d, r = gate
    assert r.returncode == 1, r.stdout + r.stderr
    res = {c["id"]: c for c in json.loads((d / "out" / "results.json").read_text())["cases"]}
    assert [i for i, c in res.items() if not c["passed"]] == ["LAT-MAP[latency_ms=55]"]
    for lat in (0, 20, 45, 55):
        a = res[f"LAT-MAP[latency_ms={lat}]"]["assertions"][0]
        rho, diverged = a["measured"]["spectral_radius"], a["measured"]["diverged_at_s"]
        assert (rho < 1) == (diverged is None) == (lat <= 45), a
    assert next(ln for ln in r.stdout.splitlines() if ln.startswith("gains-v3:")).startswith("gains-v3: 7 passed, "
                                                                                           "1 failed")


def test_settle_margin_matches_the_sweeps_settling_time(gate):
    """The settle assertion with hold to the end and the set point's 2 % band
    is the sweep's settling time, by another implementation (hil.engine.spec)."""
    from hil.engine.spec import run_point
    from hil.campaigns.testing import runner

    d, _ = gate
    case = T.make_case({"scenario": "fixed-point", "horizon_s": 10, "latency_ms": 2, "gains": "gains.bin"},
                       [{"kind": "settle", "signal": "link1_error_rad", "band": 0.02 * math.pi / 2,
                         "within_s": 5}], base_dir=d)
    _, s, _ = runner.run_lockstep(case)
    o = A.evaluate(case.asserts[0], s)
    m = run_point(case.spec(), __import__("hil.campaigns.pool", fromlist=["x"]).worker_plant(3))
    assert o.measured["settled_at_s"] == pytest.approx(m["settling_time_link1_s"], abs=1e-12)


def test_junit_read_by_junitparser(gate):
    from junitparser import JUnitXml, Properties

    d, _ = gate
    xml = JUnitXml.fromfile(str(d / "junit.xml"))
    suites = list(xml)
    assert len(suites) == 1 and suites[0].tests == 8 and suites[0].failures == 1 and suites[0].errors == 0
    cases = {c.name: c for c in suites[0]}
    assert not cases["LAT-MAP[latency_ms=55]"].is_passed and cases["POS-001"].is_passed
    assert "stable" in cases["LAT-MAP[latency_ms=55]"].result[0].message
    props = {}
    for name, c in cases.items():
        p = c.child(Properties)
        props[name] = [(x.name, x.value) for x in p]
    assert ("requirement", "REQ-31") in props["FAULT-ENC"] and ("requirement", "SAFE-4") in props["FAULT-ENC"]
    margins = [float(v.split()[0]) for k, v in props["LAT-MAP[latency_ms=55]"] if k.startswith("margin[1]")]
    assert margins and margins[0] < 0
    assert all(float(v.split()[0]) > 0 for k, v in props["POS-001"] if k.startswith("margin"))


class _Html(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.images, self.tags = [], [], set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        for k, v in attrs:
            if k in ("src", "href") and v:
                (self.images if tag == "img" else self.links).append(v)


def test_html_report_is_self_contained(gate):
    """One file: every plot inlined (a PNG that decodes), no external link,
    no script; a plot per assertion that ran."""
    import base64
    import io

    from PIL import Image

    d, _ = gate
    text = (d / "report.html").read_text()
    p = _Html()
    p.feed(text)
    assert "script" not in p.tags and all(v.startswith("#") for v in p.links), p.links
    n_asserts = sum(len(c["assertions"]) for c in json.loads((d / "out" / "results.json").read_text())["cases"])
    assert len(p.images) == n_asserts and all(v.startswith("data:image/png;base64,") for v in p.images)
    for v in p.images:
        assert Image.open(io.BytesIO(base64.b64decode(v.split(",", 1)[1]))).size == (512, 208)
    assert "LAT-MAP[latency_ms=55]" in text and "FAIL" in text


def test_html_report_in_a_real_browser(gate, tmp_path):
    """Debian's chromium (through playwright) opens the report from disk with
    every request outside the file refused: it asks for nothing else, shows
    every plot (decoded, 512 x 208), logs no error, and opens the failed case."""
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("chromium is not installed (make test installs it as root: make chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    # in a network namespace of its own, with no device but loopback: whatever chromium would send (it sent 25
    # packets on eth0 with background networking off) cannot leave the machine
    netns = netns_argv()
    if subprocess.run([*netns, "true"], capture_output=True).returncode != 0:
        pytest.skip("cannot give the browser a network namespace of its own (unshare --net)")
    wrapper = tmp_path / "chromium"
    wrapper.write_text(f"#!/bin/sh\nexec {' '.join(netns)} -- {chromium} \"$@\"\n")
    wrapper.chmod(0o755)
    d, _ = gate
    asked, errors = [], []

    def route(r):
        url = r.request.url
        if url.startswith("data:"):
            return r.continue_()
        asked.append(url)
        return r.continue_() if url.startswith("file:") else r.abort()

    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(wrapper), args=[
            "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--no-first-run",
            "--disable-sync", "--metrics-recording-only", "--disable-default-apps"])
        try:
            ctx = browser.new_context()
            ctx.route("**/*", route)
            page = ctx.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto((d / "report.html").as_uri())
            images = page.eval_on_selector_all("img", "els => els.map(e => [e.complete, e.naturalWidth, "
                                                      "e.naturalHeight])")
            opened = page.eval_on_selector_all("details[open]", "els => els.map(e => e.id)")
            first_row = page.inner_text("table tr:nth-child(2)")
        finally:
            browser.close()
    assert asked == [(d / "report.html").as_uri()] and errors == []
    assert len(images) == 13 and all(i == [True, 512, 208] for i in images), images
    assert opened == ["LAT-MAP[latency_ms=55]"] and first_row.startswith("PASS\tPOS-001")


def test_deterministic_across_workers_and_replayable(gate, tmp_path):
    """One worker or two: the same margins; --replay reruns a case folder to the same signals bit for bit."""
    d, _ = gate
    r = hil("test", str(d / "gains.hil.toml"), "--out", str(tmp_path / "one"), "--workers", "1", "-k", "FAULT or POS",
            "--no-plots")
    assert r.returncode == 0, r.stdout + r.stderr
    one = {c["id"]: c["assertions"] for c in json.loads((tmp_path / "one" / "results.json").read_text())["cases"]}
    two = {c["id"]: c["assertions"] for c in json.loads((d / "out" / "results.json").read_text())["cases"]}
    assert set(one) == {"POS-001", "FAULT-ENC"} and all(one[k] == two[k] for k in one)
    case_dir = d / "out" / "cases" / "FAULT-ENC"
    bundle = json.loads((case_dir / "replay.json").read_text())
    assert bundle["spec"]["fault_seed"] is not None and bundle["spec"]["gains_crc32"] == "0x8149D60B"
    assert len(bundle["firmware_sha256"]) == 64
    r = hil("test", "--replay", str(case_dir), "--out", str(tmp_path / "again"))
    assert r.returncode == 0 and "signals identical to the recorded run" in r.stdout, r.stdout + r.stderr
    # what the tool says, checked here: the replay's series.csv is the recorded one, value for value
    again = sorted((tmp_path / "again").rglob("series.csv"))
    assert len(again) == 1, again
    recorded, replayed = ((f.read_text().splitlines()) for f in (case_dir / "series.csv", again[0]))
    assert len(recorded) > 1000 and recorded == replayed


def test_dask_cluster_gives_the_local_margins(gate, tmp_path):
    """The cases sent to a LocalCluster on 127.0.0.1: the same margins, case for case."""
    distributed = pytest.importorskip("distributed")
    d, _ = gate
    import dask

    # dask's scratch space in the test's folder, not $TMPDIR/dask-scratch-space (it was left behind)
    with dask.config.set({"temporary-directory": str(tmp_path / "dask-scratch")}), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True) as cluster:
        r = hil("test", str(d / "gains.hil.toml"), "--out", str(tmp_path / "dask"), "--dask",
                cluster.scheduler_address, "-k", "LAT or BUS", "--no-plots")
    assert r.returncode == 1, r.stdout + r.stderr
    remote = {c["id"]: c["assertions"] for c in json.loads((tmp_path / "dask" / "results.json").read_text())["cases"]}
    local = {c["id"]: c["assertions"] for c in json.loads((d / "out" / "results.json").read_text())["cases"]}
    assert len(remote) == 6 and all(remote[k] == local[k] for k in remote)  # LAT-MAP, BUS-CYCLE and DELAY-MARGIN


def test_compare_names_the_margins_that_shrank(gate, tmp_path):
    d, _ = gate
    text = (d / "gains.hil.toml").read_text().replace("latency_ms = 2\n", "latency_ms = 12\n")
    for name in ("gains.bin", "requirements.toml"):
        (tmp_path / name).write_bytes((d / name).read_bytes())
    (tmp_path / "later.hil.toml").write_text(text)
    r = hil("test", str(tmp_path / "later.hil.toml"), "--out", str(tmp_path / "o"), "-k", "POS", "--no-plots",
            "--compare", str(d / "out"))
    assert r.returncode == 0, r.stdout + r.stderr
    shrunk = json.loads((tmp_path / "o" / "results.json").read_text())["shrunk"]
    assert shrunk and all(s["case"] == "POS-001" and s["now"] < s["before"] for s in shrunk)
    assert "--compare:" in r.stdout and "shrank" in r.stdout


def test_cli_errors_and_listings(tmp_path):
    bad = tmp_path / "bad.hil.toml"
    bad.write_text("[[case]]\nid = 'A'\n[[case.assert]]\nkind = 'bound'\nsignal = 'nope'\nlimit = 1\n")
    r = hil("test", str(bad))
    assert r.returncode == 2 and f"{bad}:5: key 'signal'" in r.stderr and "Traceback" not in r.stderr
    good = tmp_path / "good.hil.toml"
    good.write_text(GOOD)
    r = hil("test", str(good), "-k", "nothing")
    assert r.returncode == 2 and "selects none" in r.stderr
    r = hil("test", str(good), "--list")
    assert r.returncode == 0 and r.stdout.startswith("A  (stable)")
    r = hil("test", "--signals", "--json")
    sig = json.loads(r.stdout)
    assert sig["safe"]["unit"] == "flag" and sig["lateness_us"]["targets"] == ["rig"]
    r = hil("test", str(good), "--compare", str(tmp_path))
    assert r.returncode == 2 and "no results.json" in r.stderr
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("x")
    r = hil("test", str(good), "--out", str(tmp_path / "other"))
    assert r.returncode == 2 and "something other than hil test" in r.stderr
    assert (tmp_path / "other" / "keep.txt").exists()


# -- pytest ------------------------------------------------------------------------------------------------
@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_pytest_plugin_collects_cases_and_fixtures(tmp_path):
    """A firmware repository's suite: pytest collects *.hil.toml (one item a
    case) beside tests using the fixtures; -k, -x, xdist and pytest's own
    --junitxml (a second writer: the same verdicts as hil test's) work."""
    for name in ("gains.hil.toml", "gains.bin", "test_gains.py", "requirements.toml"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    base = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--hil-out", str(tmp_path / "o"),
            "--rootdir", str(tmp_path), "--hil-no-plots"]
    r = subprocess.run([*base, "--co", "-q", str(tmp_path)], capture_output=True, text=True, cwd=tmp_path)
    items = [ln for ln in r.stdout.splitlines() if "::" in ln]
    assert len(items) == 10 and "gains.hil.toml::LAT-MAP[latency_ms=55]" in r.stdout, r.stdout
    r = subprocess.run([*base, "-q", "-n", "2", "--junitxml", str(tmp_path / "pj.xml"), str(tmp_path)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 1 and "1 failed, 9 passed" in r.stdout, r.stdout[-3000:]
    from junitparser import JUnitXml, Properties

    cases = {c.name: c for s in JUnitXml.fromfile(str(tmp_path / "pj.xml")) for c in s}
    assert not cases["LAT-MAP[latency_ms=55]"].is_passed and cases["test_a_lost_encoder_burst_is_caught"].is_passed
    props = [(p.name, p.value) for p in cases["FAULT-ENC"].child(Properties)]
    assert ("requirement", "REQ-31") in props and any(k.startswith("margin[1] whenever") for k, _ in props)
    r = subprocess.run([*base, "-q", "-x", "-k", "LAT", str(tmp_path)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=600)
    assert r.returncode == 1 and "1 failed, 3 passed" in r.stdout, r.stdout[-3000:]
    # the fixtures of docs/how-to/gate-ci.md, as written there
    doc = (ROOT / "docs" / "how-to" / "gate-ci.md").read_text()
    code = doc[doc.index("```python\n") + 10:]
    code = code[:code.index("```")]
    assert '"tolerance_ms": 0.5' in code  # the rig's timing on a shared host is not what this checks: 50 ms
    (tmp_path / "test_doc.py").write_text(code.replace('"tolerance_ms": 0.5', '"tolerance_ms": 50'))
    inner = tmp_path / "inner"
    r = subprocess.run([*base, "-q", "--basetemp", str(inner), "--hil-rig-args", f"--port {free_port(udp=True)}",
                        str(tmp_path / "test_doc.py")], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0 and "3 passed" in r.stdout, r.stdout[-3000:] + _rig_folders_said(inner)


def _rig_folders_said(root: pathlib.Path) -> str:
    """What the rig runs under ``root`` say of themselves (a failure's evidence: the summary's first lines and
    the FA_SYNC intervals of the capture, by python-can's reader)."""
    import can

    said = []
    for summary in sorted(root.rglob("summary.txt")):
        said.append(f"\n{summary.parent}:\n" + "\n".join(summary.read_text().splitlines()[:12]))
        log = summary.parent / "capture.log"
        if log.exists():
            ends = [m.timestamp for m in can.CanutilsLogReader(str(log)) if m.arbitration_id == 0x28]
            gaps = sorted(((b - a, i) for i, (a, b) in enumerate(zip(ends, ends[1:]))), reverse=True)[:3]
            said.append(f"FA_SYNC: {len(ends)} frames, the widest gaps (s, after frame #): {gaps}")
    return "\n".join(said)


# -- the rig ---------------------------------------------------------------------------------------------------
@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_a_case_on_the_rig_against_its_capture(tmp_path):
    """The same kind of case on the rig: the series come from the plant's tick
    log and the capture; the frame-cycle margin equals what python-can's
    own reader gives from capture.log; the rig's timing figures stand beside
    the verdict. (The verdicts themselves depend on this host's timing.)"""
    import can

    p = tmp_path / "rig.hil.toml"
    p.write_text('[suite]\nname = "rig"\nhorizon_s = 2\n[[case]]\nid = "RIG"\n'
                 '[[case.assert]]\nkind = "frame_cycle"\nframe = "FA_SYNC"\ntolerance_ms = 0.5\n'
                 '[[case.assert]]\nkind = "never"\ncondition = "safe"\n'
                 '[[case.assert]]\nkind = "bound"\nsignal = "lateness_us"\nmax = 100000\n')
    port = free_port(udp=True)
    r = hil("test", str(p), "--target", "rig", "--out", str(tmp_path / "o"), "--rig-args", f"--port {port}")
    assert r.returncode in (0, 1), r.stdout + r.stderr
    res = json.loads((tmp_path / "o" / "results.json").read_text())["cases"][0]
    assert res["target"] == "rig" and not res["error"], res
    assert res["run"]["rig_status"] in ("pass", "not clean") and "on_time_percent" in res["run"]["timing"]
    log = tmp_path / "o" / "cases" / "RIG" / "rig" / "capture.log"
    ends = [m.timestamp for m in can.CanutilsLogReader(str(log)) if m.arbitration_id == 0x28]
    worst_ms = max(abs((b - a) * 1e3 - 1.0) for a, b in zip(ends, ends[1:]))
    fc, never_safe, late = res["assertions"]
    assert fc["margin"] == pytest.approx(0.5 - worst_ms, abs=1e-6) and fc["measured"]["frames"] == len(ends)
    # the other two against the run's own files, read here: FA_STATUS's mode by cantools (safe or fault while the
    # run ticks, from the first FA_SYNC on), the plant's lateness from ticks.csv
    modes = [sig["mode"] for t, sig in capture_frames(log, "FA_STATUS")["FA_STATUS"] if t >= ends[0]]
    assert modes and never_safe["passed"] == (not any(x in (2, 3) for x in modes)), (never_safe, set(modes))
    ticks_csv = (tmp_path / "o" / "cases" / "RIG" / "rig" / "ticks.csv").read_text().splitlines()
    lateness = [float(row.split(",")[2]) for row in ticks_csv[1:]]
    assert late["kind"] == "bound" and late["margin"] == pytest.approx(100000 - max(lateness), abs=0.05), late
    ticks = json.loads((tmp_path / "o" / "cases" / "RIG" / "rig" / "summary.json").read_text())["ticks"]
    assert (tmp_path / "o" / "cases" / "RIG" / "series.csv").read_text().count("\n") == ticks + 1
    assert "rig pass" in r.stdout or "rig not clean" in r.stdout


# -- what a run reports: pass, fail, skip, error; an interrupted run ----------------------------------------------
_REPORTED = """
[suite]
name = "rep"
scenario = "fixed-point"
horizon_s = 1
format = "q31"

[[case]]
id = "OK"
requirements = ["REQ-1"]
[[case.assert]]
kind = "bound"
signal = "current1_a"
limit = 1500

[[case]]
id = "BAD"
[[case.assert]]
kind = "bound"
signal = "current1_a"
limit = 1

[[case]]
id = "SKIP"
skip = "no such bench here"
[[case.assert]]
kind = "stable"

[[case]]
id = "ERR"
[[case.assert]]
kind = "stable"
"""


def test_junit_says_passed_failed_skipped_and_could_not_run(tmp_path, monkeypatch, capsys):
    """Four cases, one of each outcome, read back by junitparser: the element each outcome must be
    (none, <failure>, <skipped>, <error>), classname SUITE.ID, a time, system-out naming the folder, the
    target and requirement properties; the exit code 1 (a failure and an error), and 0 for a selection of
    the passing and the skipped case only (skipped cases do not count)."""
    from junitparser import Error, Failure, JUnitXml, Properties, Skipped

    from hil.campaigns.testing import runner
    from hil.cli import main

    real = runner.run_lockstep

    def run_lockstep(case):
        if case.id == "ERR":
            raise RuntimeError("the bench caught fire")
        return real(case)

    monkeypatch.setattr(runner, "run_lockstep", run_lockstep)
    suite = tmp_path / "rep.hil.toml"
    suite.write_text(_REPORTED)
    junit = tmp_path / "junit.xml"
    assert main(["test", str(suite), "--workers", "1", "--no-plots", "--junit", str(junit),
                 "--out", str(tmp_path / "out")]) == 1
    capsys.readouterr()
    xml = JUnitXml.fromfile(str(junit))
    (ts,) = list(xml)
    assert (ts.tests, ts.failures, ts.errors, ts.skipped) == (4, 1, 1, 1)
    assert {p.name: p.value for p in ts.properties()} == {"target": "lockstep"}
    cases = {c.name: c for c in ts}
    kinds = {name: [type(r) for r in c.result] for name, c in cases.items()}
    assert kinds == {"OK": [], "BAD": [Failure], "SKIP": [Skipped], "ERR": [Error]}, kinds
    assert cases["SKIP"].result[0].message == "no such bench here"
    assert "the bench caught fire" in cases["ERR"].result[0].message
    assert "current1_a" in cases["BAD"].result[0].message
    for name, c in cases.items():
        assert c.classname == f"rep.{name}" and "folder:" in (c.system_out or ""), name
    assert cases["OK"].time > 0 and cases["BAD"].time > 0
    props = {p.name: p.value for p in cases["OK"].child(Properties)}
    assert props["requirement"] == "REQ-1" and props["target"] == "lockstep"
    assert any(k.startswith("margin[1]") and v.endswith(" A") for k, v in props.items()), props
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["complete"] is True and len(results["cases"]) == 4
    # skipped cases do not count: the passing one and the skipped one alone exit 0
    assert main(["test", str(suite), "--workers", "1", "--no-plots", "-k", "OK or SKIP",
                 "--out", str(tmp_path / "out2")]) == 0


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_an_interrupted_run_keeps_its_finished_cases(tmp_path, sig, code):
    """hil test stopped once its first case has finished (seen by its result.json, not by a clock): the
    documented exit code, results.json says "complete": false and holds the finished cases, each with its
    folder, and not the ones that never ran."""
    import signal
    import time

    suite = tmp_path / "many.hil.toml"
    suite.write_text("""
[suite]
name = "many"
scenario = "fixed-point"
horizon_s = 10
format = "q31"

[[case]]
id = "LAT"
[case.matrix]
latency_ms = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
[[case.assert]]
kind = "stable"
""")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil", "test", str(suite), "--workers", "1", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300  # a guard against a hang, not a verdict
        while not list((out / "cases").glob("*/result.json")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.01)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err[-2000:]
    assert "Traceback" not in err
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] is False
    done = results["cases"]
    assert 1 <= len(done) < 20, len(done)
    for r in done:
        assert (pathlib.Path(r["folder"]) / "result.json").exists(), r["id"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["completed"] is False


def test_compare_lists_new_failures_first():
    """--compare's order: a margin that now fails comes before one that shrank further but still passes (sorted
    by the change alone, the passing one would lead); a margin that grew is not listed."""
    from hil.campaigns.testing import runner

    def res(cid, label, margin, passed):
        return {"id": cid, "assertions": [{"label": label, "margin": margin, "passed": passed, "unit": "s"}]}

    before = [res("A", "x", 1.0, True), res("B", "y", 0.5, True), res("C", "z", 2.0, True)]
    now = [res("A", "x", 0.1, True), res("B", "y", -0.01, False), res("C", "z", 3.0, True)]
    out = runner.compare(now, before)
    assert [d["case"] for d in out] == ["B", "A"]
    assert out[0]["passed_before"] and not out[0]["passed"] and out[1]["change"] == pytest.approx(-0.9)
    assert out[1]["change"] < out[0]["change"]  # the order is not the change's


def test_the_suite_seed_reaches_a_probabilistic_fault():
    """[suite] seed is the seed of a case's random faults: a 5 % drop of FA_ENC_LINK acts at exactly the ticks
    where Python's own random.Random(seed) draws below 0.05, one draw a frame; a case's seed overrides it."""
    import random

    text = ('[suite]\nseed = 11\nscenario = "fixed-point"\nhorizon_s = 2\nlatency_ms = 2\n'
            '[[case]]\nid = "S11"\nfaults = ["drop:id=FA_ENC_LINK,p=0.05"]\n'
            '[[case.assert]]\nkind = "never"\ncondition = "fault_count > 1e9"\n'
            '[[case]]\nid = "S12"\nseed = 12\nfaults = ["drop:id=FA_ENC_LINK,p=0.05"]\n'
            '[[case.assert]]\nkind = "never"\ncondition = "fault_count > 1e9"\n')
    from hil.campaigns.testing import runner

    suite = T.loads(text, ROOT / "seed.hil.toml")
    got = {}
    for case in suite.cases:
        _, s, _ = runner.run_lockstep(case)
        got[case.id] = list(np.flatnonzero(np.asarray(s["fault_active"]) > 0))
        rng = random.Random(case.spec().plan.seed)
        assert got[case.id] == [i for i in range(len(s)) if rng.random() < 0.05], case.id
    assert suite.cases[0].spec().plan.seed == 11 and suite.cases[1].spec().plan.seed == 12
    assert 40 < len(got["S11"]) < 160 and got["S11"] != got["S12"]


def test_hil_rig_refuses_a_case_that_changes_a_controller_setting(tmp_path):
    """The module's controller is started once: a case that changes one of its settings is refused before
    anything runs; a case that changes only the run's own settings gets past that check (to the controller's
    liveness check, here a controller that has exited)."""
    from hil.campaigns.testing import plugin

    class Exited:
        returncode = 1

        def poll(self):
            return 1

    rig = plugin.HilRig.__new__(plugin.HilRig)
    rig.folder, rig.rig_args, rig.base_dir, rig.n = tmp_path, [], tmp_path, 0
    rig.settings = {"latency_ms": 2, "format": "q31"}
    rig.proc = Exited()
    for key, value in (("latency_ms", 5), ("format", "q15"), ("gains", "other.bin"), ("backend", "python")):
        with pytest.raises(ValueError, match=f"hil_rig: {key} configure"):
            rig.run([{"kind": "stable"}], **{key: value})
    with pytest.raises(RuntimeError, match="the controller exited"):
        rig.run([{"kind": "stable"}], horizon_s=2, faults=["burst:id=FA_ENC_LINK,n=3,at_s=1"], latency_ms=2)
    assert rig.n == 0
