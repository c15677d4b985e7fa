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


def _outcome(o) -> dict:
    """An Outcome as the report shows it (NaN made comparable)."""
    j = o.to_json()
    return {k: j[k] for k in ("label", "kind", "passed", "margin", "unit", "message", "window_s", "measured",
                              "signals")}


def test_stable_says_what_it_saw():
    """Every branch of stable, whole (label, verdict, margin, message, window, measured): a radius under the
    limit, a radius at a lower limit of its own, a run that diverged (margin at most 0), no radius computed with
    and without a divergence, an infinite radius."""
    x = {"link1_error_rad": [0.0, 0.0]}

    def stable(rho, diverged=None, **params):
        s = series(**x)
        s.spectral_radius, s.diverged_at_s = rho, diverged
        return _outcome(check("stable", s, **params))

    base = {"label": "stable", "kind": "stable", "unit": "", "signals": []}
    assert stable(0.5) == {**base, "passed": True, "margin": 0.5, "window_s": None,
                           "message": "did not diverge; spectral radius 0.500000 (limit 1)",
                           "measured": {"spectral_radius": 0.5, "diverged_at_s": None}}
    assert stable(0.75, max_radius=0.75) == {**base, "passed": False, "margin": 0.0, "window_s": None,
                                             "message": "did not diverge; spectral radius 0.750000 (limit 0.75)",
                                             "measured": {"spectral_radius": 0.75, "diverged_at_s": None}}
    assert stable(0.875, 1.25) == {**base, "passed": False, "margin": 0.0, "window_s": [1.25, 1.25],
                                   "message": "diverged at 1.25 s; spectral radius 0.875000 (limit 1)",
                                   "measured": {"spectral_radius": 0.875, "diverged_at_s": 1.25}}
    assert stable(1.5, 2.0)["margin"] == -0.5  # beyond the limit already: the margin is the radius's
    assert stable(None) == {**base, "passed": True, "margin": None, "window_s": None,
                            "message": "did not diverge; spectral radius not computed",
                            "measured": {"spectral_radius": None, "diverged_at_s": None}}
    assert stable(None, 0.5) == {**base, "passed": False, "margin": "-inf", "window_s": [0.5, 0.5],
                                 "message": "diverged at 0.5 s; spectral radius not computed",
                                 "measured": {"spectral_radius": None, "diverged_at_s": 0.5}}
    assert stable(math.inf)["message"] == "did not diverge; spectral radius not computed"
    assert stable(math.inf)["measured"]["spectral_radius"] == "inf"


def test_delay_margin_says_what_it_saw():
    """delay_margin, whole: a finite margin (the latency where the loop is first unstable), one stable at every
    latency tried (+inf), one unstable down to 0 (-inf), none computed; min_ms moves the margin."""
    def dm(value, from_ms=1.5, **params):
        s = series(link1_error_rad=[0.0])
        s.delay_margin_ms, s.delay_margin_from_ms = value, from_ms
        return _outcome(check("delay_margin", s, **params))

    base = {"kind": "delay_margin", "unit": "ms", "window_s": None, "signals": []}
    assert dm(2.25) == {**base, "label": "delay margin >= 0 ms", "passed": True, "margin": 2.25,
                        "message": "delay margin 2.25 ms: first unstable at 3.75 ms of latency (the case's 1.5 ms "
                                   "+ the margin)", "measured": {"delay_margin_ms": 2.25, "latency_ms": 1.5}}
    assert dm(2.25, min_ms=2.5) == {**base, "label": "delay margin >= 2.5 ms", "passed": False, "margin": -0.25,
                                    "message": "delay margin 2.25 ms: first unstable at 3.75 ms of latency (the "
                                               "case's 1.5 ms + the margin)",
                                    "measured": {"delay_margin_ms": 2.25, "latency_ms": 1.5}}
    assert dm(2.5, min_ms=2.5)["passed"]  # at exactly the limit
    assert dm(math.inf, 0.0) == {**base, "label": "delay margin >= 0 ms", "passed": True, "margin": "inf",
                                 "message": "delay margin inf ms: stable at every latency tried (the case's 0 ms "
                                            "+ the margin)", "measured": {"delay_margin_ms": "inf", "latency_ms": 0.0}}
    assert dm(-math.inf)["message"].startswith("delay margin -inf ms: unstable at every latency down to 0")
    assert not dm(-math.inf)["passed"]
    none = {**base, "label": "delay margin >= 0 ms", "passed": False, "margin": None,
            "message": "delay margin not computed (the loop's latency is beyond the linear model's reach)",
            "measured": {"delay_margin_ms": None}}
    assert dm(None) == none and dm(math.nan) == none
    s = series(link1_error_rad=[0.0])  # a series that never had one computed
    assert _outcome(check("delay_margin", s)) == none


def test_response_and_never_say_what_they_saw():
    """response and never, whole: the triggers, the slowest reaction, a trigger never answered (its window
    runs to the end), the window's start; never over a comparison (the margin in the signal's unit) and over
    a flag (minus the time it was true), negated conditions, the window of the run it checks."""
    n = 1000
    when, then = np.zeros(n), np.zeros(n)
    when[100:110] = 1
    then[104:300] = 1  # answered 4 ms later
    when[500:505] = 1  # never answered
    s = series(fault_active=when, safe=then)
    o = _outcome(check("response", s, when="fault_active", then="safe", within_ms=10))
    assert o == {"label": "whenever fault_active, safe within 10 ms", "kind": "response", "passed": False,
                 "margin": "-inf", "unit": "s", "message": "2 trigger(s); at 0.5 s safe never followed",
                 "window_s": [0.5, 0.999], "measured": {"triggers": 2, "slowest_reaction_s": "inf"},
                 "signals": ["fault_active", "safe"]}
    o = _outcome(check("response", s, when="fault_active", then="safe", within_ms=10, to_s=0.4))
    assert o["passed"] and o["margin"] == pytest.approx(0.006, abs=1e-12) and o["window_s"] is None
    assert o["message"] == "1 trigger(s); slowest reaction 4 ms (limit 10 ms)" and o["measured"]["triggers"] == 1
    assert o["measured"]["slowest_reaction_s"] == pytest.approx(0.004, abs=1e-12)
    o = _outcome(check("response", s, when="fault_active", then="safe", within_s=0.003, to_s=0.4))
    assert not o["passed"] and o["margin"] == pytest.approx(-0.001, abs=1e-12)
    assert o["window_s"] == pytest.approx([0.1, 0.104], abs=1e-12)
    # a trigger at the window's first sample counts, as does one whose answer is already true
    o = _outcome(check("response", s, when="fault_active", then="safe", within_ms=1, from_s=0.105, to_s=0.2))
    assert o["passed"] and o["measured"]["triggers"] == 1 and o["margin"] == pytest.approx(0.001, abs=1e-12)
    o = _outcome(check("response", s, when="not safe", then="fault_active", within_ms=1, from_s=0.2, to_s=0.45))
    assert o["measured"]["triggers"] == 1 and o["message"] == "1 trigger(s); at 0.3 s fault_active never followed"
    quiet = _outcome(check("response", s, when="safe > 2", then="safe", within_ms=1))
    assert quiet == {"label": "whenever safe > 2, safe within 1 ms", "kind": "response", "passed": False,
                     "margin": "-inf", "unit": "s", "window_s": None, "measured": {"triggers": 0},
                     "message": "safe > 2 never became true (require_trigger = false to allow)", "signals": ["safe"]}
    allowed = _outcome(check("response", s, when="safe > 2", then="safe", within_ms=1, require_trigger=False))
    assert allowed["passed"] and allowed["margin"] is None and allowed["message"] == "safe > 2 never became true"

    x = series(link1_error_rad=[0.0, 0.5, -1.5, 0.25, 0.0], safe=[0, 1, 1, 0, 1])
    o = _outcome(check("never", x, condition="abs(link1_error_rad) >= 1"))
    assert o == {"label": "never abs(link1_error_rad) >= 1", "kind": "never", "passed": False, "margin": -0.5,
                 "unit": "rad", "message": "true for 1 tick(s), first at 0.002 s", "window_s": [0.002, 0.002],
                 "measured": {"ticks_true": 1}, "signals": ["link1_error_rad"]}
    o = _outcome(check("never", x, condition="link1_error_rad > 0.5"))
    assert o["passed"] and o["margin"] == 0.0 and o["message"] == "never true" and o["window_s"] is None
    o = _outcome(check("never", x, condition="link1_error_rad < -1", to_s=0.0015))
    assert o["passed"] and o["margin"] == 1.0  # the window ends before the -1.5
    o = _outcome(check("never", x, condition="not link1_error_rad <= 0.25"))  # true where x > 0.25: the 0.5
    assert not o["passed"] and o["margin"] == -0.25 and o["window_s"] == [0.001, 0.001]
    o = _outcome(check("never", x, condition="safe"))
    assert o == {"label": "never safe", "kind": "never", "passed": False, "margin": -0.003, "unit": "s",
                 "message": "true for 3 tick(s), first at 0.001 s", "window_s": [0.001, 0.004],
                 "measured": {"ticks_true": 3}, "signals": ["safe"]}
    o = _outcome(check("never", x, condition="not safe", from_s=0.001, to_s=0.002))
    assert o["passed"] and o["margin"] is None and o["unit"] == "s"


def test_rmse_and_settle_say_what_they_saw():
    """rmse and settle, whole: a target, a window, the message and where it failed; settle's entry time, its
    band margin over the held part, and a signal that never enters."""
    x = series(link2_error_rad=[9.0, 1.0, 3.0, 1.0, 3.0])
    o = _outcome(check("rmse", x, signal="link2_error_rad", max=1.0, target=2.0, from_s=0.001))
    assert o == {"label": "rmse link2_error_rad <= 1", "kind": "rmse", "passed": True, "margin": 0.0,
                 "unit": "rad", "message": "rmse 1 (limit 1)", "window_s": None, "measured": {"rmse": 1.0},
                 "signals": ["link2_error_rad"]}
    o = _outcome(check("rmse", x, signal="link2_error_rad", max=0.5, target=2.0, from_s=0.001, to_s=0.002))
    assert o["passed"] is False and o["margin"] == -0.5 and o["window_s"] == [0.001, 0.004]
    assert o["message"] == "rmse 1 (limit 0.5)"
    o = _outcome(check("rmse", x, signal="link2_error_rad", max=0.5, from_s=0.0025, to_s=0.0028))
    assert o["passed"] is False and o["margin"] == "-inf" and o["measured"] == {"rmse": None}

    y = series(link1_error_rad=[1.0, 0.5, 0.1, 0.05, 0.0, 0.02, 0.3, 0.0, 0.0, 0.0])
    o = _outcome(check("settle", y, signal="link1_error_rad", band=0.1, within_s=0.003, target=0.0, hold_s=0.002))
    assert o == {"label": "settle link1_error_rad within 0.003 s to +-0.1", "kind": "settle", "passed": True,
                 "margin": 0.001, "unit": "s", "message": "in the band for 0.002 s from 0.002 s (limit 0.003 s)",
                 "window_s": None, "measured": {"settled_at_s": 0.002, "band_margin": 0.05},
                 "signals": ["link1_error_rad"]}
    o = _outcome(check("settle", y, signal="link1_error_rad", band=0.1, within_s=0.003))  # to the end
    assert not o["passed"] and o["margin"] == pytest.approx(-0.004, abs=1e-12)
    assert o["message"] == "in the band to the end from 0.007 s (limit 0.003 s)"
    assert o["window_s"] == [0.003, 0.007] and o["measured"]["band_margin"] == pytest.approx(-0.2, abs=1e-12)
    o = _outcome(check("settle", y, signal="link1_error_rad", band=0.4, within_s=0.001, target=0.1))
    assert o["passed"] and o["margin"] == 0.0 and o["measured"]["settled_at_s"] == 0.001
    o = _outcome(check("settle", y, signal="link1_error_rad", band=0.01, within_s=0.001, hold_s=0.005))
    assert o == {"label": "settle link1_error_rad within 0.001 s to +-0.01", "kind": "settle", "passed": False,
                 "margin": "-inf", "unit": "s", "message": "never in +-0.01 for 0.005 s (limit 0.001 s)",
                 "window_s": [0.001, 9 * PERIOD_S], "measured": {"settled_at_s": "inf", "band_margin": -0.49},
                 "signals": ["link1_error_rad"]}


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


def test_baseline_bound_and_frame_cycle_say_what_they_saw(tmp_path):
    """baseline, bound and frame_cycle, whole. baseline: a relative tolerance, the worst of two signals, the
    window's cover, a column the file lacks, a NaN sample; bound: min, max, limit, a NaN, an empty window;
    frame_cycle: the intervals' figures, a frame seen once, where the out-of-turn frame fell."""
    base = series(link1_rad=[1.0, 2.0, 4.0, 2.0], link2_rad=[0.0, 0.0, 0.0, 0.0])
    base.write_csv(tmp_path / "series.csv")
    run = series(link1_rad=[1.0, 2.1, 4.5, 2.0], link2_rad=[0.0, 0.05, -0.02, 0.0])
    o = _outcome(check("baseline", run, file=str(tmp_path), signals=["link1_rad", "link2_rad"], abs_tol=0.04,
                       rel_tol=0.1))
    # room: link1 0.1 - 0.1 = 0 at 1 ms, 0.4 - 0.5 = -0.1 at 2 ms; link2 0.04 - 0.05 = -0.01 at 1 ms
    assert o["passed"] is False and o["margin"] == pytest.approx(-0.1, abs=1e-12)
    assert o["message"] == "least room -0.1 in link1_rad at 0.002 s" and o["window_s"] == [0.001, 0.002]
    assert o["measured"] == {"worst_signal": "link1_rad", "worst_at_s": 0.002} and o["unit"] == "rad"
    assert o["label"] == f"baseline link1_rad, link2_rad vs {tmp_path.name}/series.csv"
    assert o["signals"] == ["link1_rad", "link2_rad"]
    o = _outcome(check("baseline", run, file=str(tmp_path / "series.csv"), signal="link2_rad", abs_tol=0.05))
    assert o["passed"] and o["margin"] == pytest.approx(0.0, abs=1e-12) and o["window_s"] is None
    assert o["measured"] == {"worst_signal": "link2_rad", "worst_at_s": 0.001}
    o = _outcome(check("baseline", run, file=str(tmp_path), signal="link1_rad", abs_tol=0.04, rel_tol=0.1,
                       from_s=0.003))
    assert o["passed"] and o["margin"] == pytest.approx(0.2, abs=1e-12)  # only the last sample: 0.2 of room
    nan = series(link1_rad=[1.0, math.nan, 4.0, 2.0])
    o = _outcome(check("baseline", nan, file=str(tmp_path), signal="link1_rad", abs_tol=1.0))
    assert o["passed"] is False and o["margin"] == "-inf" and o["window_s"] == [0.001, 0.001]
    longer = series(link1_rad=np.zeros(10))
    o = _outcome(check("baseline", longer, file=str(tmp_path), signal="link1_rad", abs_tol=1.0, from_s=0.005))
    assert o == {"label": f"baseline link1_rad vs {tmp_path.name}/series.csv", "kind": "baseline", "passed": False,
                 "margin": "-inf", "unit": "rad", "message": "the baseline does not cover the window",
                 "window_s": None, "measured": {}, "signals": ["link1_rad"]}
    o = _outcome(check("baseline", run, file=str(tmp_path), signal="motor1_rad", abs_tol=1.0))
    assert o["passed"] is False and o["margin"] == "-inf"
    assert o["message"] == f"{tmp_path / 'series.csv'}: no column motor1_rad"

    x = series(link1_error_rad=[0.5, -2.0, 1.5, math.nan, 0.0])
    o = _outcome(check("bound", x, signal="link1_error_rad", min=-2.5, max=2.0, to_s=0.0025))
    assert o == {"label": "-2.5 <= link1_error_rad <= 2", "kind": "bound", "passed": True, "margin": 0.5,
                 "unit": "rad", "message": "worst -2 at 0.001 s", "window_s": None,
                 "measured": {"worst": -2.0, "worst_at_s": 0.001}, "signals": ["link1_error_rad"]}
    o = _outcome(check("bound", x, signal="link1_error_rad", max=1.0, to_s=0.0025))
    assert o["label"] == "link1_error_rad <= 1" and o["margin"] == -0.5 and o["window_s"] == [0.002, 0.002]
    assert o["measured"] == {"worst": 1.5, "worst_at_s": 0.002} and o["message"] == "worst 1.5 at 0.002 s"
    o = _outcome(check("bound", x, signal="link1_error_rad", min=-1.0, to_s=0.0025))
    assert o["label"] == "-1 <= link1_error_rad" and o["margin"] == -1.0 and o["window_s"] == [0.001, 0.001]
    o = _outcome(check("bound", x, signal="link1_error_rad", limit=3.0))  # the NaN at 3 ms is out of bounds
    assert o["label"] == "|link1_error_rad| <= 3" and o["margin"] == "-inf" and o["window_s"] == [0.003, 0.003]
    assert o["passed"] is False and o["message"] == "worst nan at 0.003 s"
    o = _outcome(check("bound", x, signal="link1_error_rad", limit=3.0, from_s=0.0041, to_s=0.0042))
    assert o == {"label": "|link1_error_rad| <= 3", "kind": "bound", "passed": False, "margin": None, "unit": "rad",
                 "message": "no samples in the window", "window_s": None,
                 "measured": {"worst": None, "worst_at_s": None}, "signals": ["link1_error_rad"]}
    # a signal without a value before its first event (bus_latency_ms) is bounded where it has one
    lat = series(bus_latency_ms=[math.nan, math.nan, 0.5, 0.7], link1_error_rad=np.zeros(4))
    o = _outcome(check("bound", lat, signal="bus_latency_ms", max=1.0))
    assert o["passed"] and o["margin"] == pytest.approx(0.3, abs=1e-12) and o["unit"] == "ms"
    assert o["measured"] == {"worst": 0.7, "worst_at_s": 0.003}

    from bus import frames as F

    fid = F.default_contract().frame_id(F.SYNC)
    s = series(link1_error_rad=np.zeros(10))
    s.frames = [(0.001, fid), (0.002, fid), (0.0031, fid), (0.004, fid), (0.0045, 0x10)]
    o = _outcome(check("frame_cycle", s, frame="FA_SYNC", tolerance_ms=0.05))
    assert o["label"] == "FA_SYNC every 1 +- 0.05 ms" and o["unit"] == "ms" and o["passed"] is False
    assert o["margin"] == pytest.approx(0.05 - 0.1, abs=1e-9) and o["window_s"] == pytest.approx([0.002, 0.004])
    assert o["message"] == "3 intervals: median 1 ms, min 0.9, max 1.1 (worst at 0.0031 s)"
    assert o["measured"] == pytest.approx({"frames": 4, "median_ms": 1.0, "max_ms": 1.1, "min_ms": 0.9,
                                           "p99_dev_ms": 0.1}, abs=1e-9)
    o = _outcome(check("frame_cycle", s, frame="FA_SYNC", from_s=0.0035, period_ms=2, tolerance_ms=0.5))
    assert o == {"label": "FA_SYNC every 2 +- 0.5 ms", "kind": "frame_cycle", "passed": False, "margin": "-inf",
                 "unit": "ms", "message": "1 FA_SYNC frame(s) seen: no interval to check", "window_s": None,
                 "measured": {"frames": 1}, "signals": []}
    o = _outcome(check("frame_cycle", s, frame="FA_SYNC", to_s=0.002))
    assert o["passed"] and o["label"] == "FA_SYNC every 1 +- 0.1 ms" and o["margin"] == pytest.approx(0.1, abs=1e-9)


def test_labels_and_windows_as_the_report_shows_them():
    """The label each kind gets without a name (the report's row), a name of one's own, and the window's
    edges: from_s and to_s both included."""
    x = series(link1_error_rad=[0.0, 1.0, 2.0, 3.0], safe=[0, 0, 1, 1])
    labels = {
        "settle link1_error_rad within 0.5 s to +-0.25": ("settle", dict(signal="link1_error_rad", band=0.25,
                                                                           within_s=0.5)),
        "rmse link1_error_rad <= 0.5": ("rmse", dict(signal="link1_error_rad", max=0.5)),
        "whenever safe, link1_error_rad > 2 within 2.5 ms": ("response", dict(when="safe",
                                                                                then="link1_error_rad > 2",
                                                                                within_ms=2.5)),
        "never safe": ("never", dict(condition="safe")),
        "delay margin >= 1.5 ms": ("delay_margin", dict(min_ms=1.5)),
        "FA_CMD every 1 +- 0.1 ms": ("frame_cycle", dict(frame="FA_CMD")),
    }
    for label, (kind, params) in labels.items():
        assert A.parse({"kind": kind, **params}, "t", ROOT).label == label
    assert A.parse({"kind": "never", "condition": "safe", "name": "no safe state"}, "t", ROOT).label == "no safe state"
    # the window: both edges in
    assert check("bound", x, signal="link1_error_rad", max=2.0, from_s=0.001, to_s=0.002).passed
    assert not check("bound", x, signal="link1_error_rad", max=1.5, from_s=0.001, to_s=0.002).passed
    assert check("bound", x, signal="link1_error_rad", min=1.5, from_s=0.002, to_s=0.003).passed
    assert not check("bound", x, signal="link1_error_rad", min=1.5, from_s=0.001, to_s=0.003).passed
    assert check("never", x, condition="safe", to_s=0.001).passed
    assert not check("never", x, condition="safe", to_s=0.002).passed
    assert check("never", x, condition="link1_error_rad == 3", to_s=0.002).passed
    assert not check("never", x, condition="link1_error_rad != 0", from_s=0.001, to_s=0.0011).passed
    assert check("never", x, condition="link1_error_rad != 1", from_s=0.001, to_s=0.0011).passed
    with pytest.raises(A.AssertionSpecError, match="^t: key 'to_s': must be after from_s$"):
        A.parse({"kind": "never", "condition": "safe", "from_s": 0.001, "to_s": 0.001}, "t", ROOT)
    assert A.parse({"kind": "response", "when": "safe", "then": "abs(link1_error_rad) > 2", "within_ms": 1},
                   "t", ROOT).signals() == {"safe", "link1_error_rad"}


def test_the_edges_of_settle_baseline_response_and_frame_cycle(tmp_path):
    """The edges where an off-by-one would hide: a hold of exactly h ticks (ending at the run's last sample,
    or cut short one tick early), a late window (from_s) moving the entry and the band's part; a baseline
    that starts after the run, a step a lag of exactly lag_s late or early (in the tube) and one tick more
    (out); a reaction of exactly within_s (binary-exact times); two triggers as slow as each other (the first
    is reported); frame intervals at exactly the tolerance."""
    def settle(x, **params):
        return _outcome(check("settle", series(link1_error_rad=x), signal="link1_error_rad", **params))

    tail = [1, 1, 1, 1, 1, 1, 1, 0, 0, 0]  # in the band from 7 ms to the end (10 ms): 3 samples
    assert settle(tail, band=0.5, within_s=0.007, hold_s=0.002)["measured"]["settled_at_s"] == 0.007
    assert settle(tail, band=0.5, within_s=0.009, hold_s=0.003)["margin"] == "-inf"  # 3 ticks of hold need 4 samples
    gap = [1, 0, 0, 1, 0, 0, 0, 1, 1, 1]  # in at 1-2 ms, out at 3 ms, in at 4-6 ms
    assert settle(gap, band=0.5, within_s=0.009, hold_s=0.002)["measured"]["settled_at_s"] == 0.004
    assert settle(gap, band=0.5, within_s=0.009, hold_s=0.001)["measured"]["settled_at_s"] == 0.001
    end = [1, 1, 1, 1, 1, 1, 1, 1, 0, 0]  # in for the last 2 samples: too short for a hold of 2 ticks
    assert settle(end, band=0.5, within_s=0.009, hold_s=0.002)["margin"] == "-inf"
    later = [1, 1, 0.4, 0.1, 0.31, 0.0, 0.0, 0.0, 0.0, 0.0]
    late = settle(later, band=0.25, within_s=0.002, from_s=0.002, target=0.05)
    # from 2 ms on: 0.4 and 0.31 out (0.35, 0.26 from the target), in from 5 ms: 3 ms after from_s
    assert late["margin"] == pytest.approx(-0.001, abs=1e-12) and late["measured"]["settled_at_s"] == 0.005
    assert late["measured"]["band_margin"] == pytest.approx(-0.01, abs=1e-12)  # from 4 ms on: the 0.31
    held_late = settle(later, band=0.25, within_s=0.002, from_s=0.002, target=0.05, hold_s=0.002)
    assert held_late["measured"]["band_margin"] == pytest.approx(-0.01, abs=1e-12)  # 4 to 6 ms
    held = settle([1, 0, 0.2, 0.0, 0.4, 0.45], band=0.5, within_s=0.001, hold_s=0.003)
    assert held["measured"]["band_margin"] == pytest.approx(0.1, abs=1e-12)  # 1..4 ms: the 0.4 at 4 ms is in it
    assert settle(tail, band=0.5, within_s=0.05)["measured"]["band_margin"] is None  # past the run's end

    base = S.Series({"time_s": np.arange(1, 6) * PERIOD_S, "link1_rad": np.array([0.0, 0, 0, 1, 1])}, PERIOD_S)
    base.write_csv(tmp_path / "series.csv")
    run = series(link1_rad=[5.0, 0.25, 0, 0, 1, 1])  # 5 at 0 ms: before the baseline, not compared
    o = _outcome(check("baseline", run, file=str(tmp_path), signal="link1_rad", abs_tol=0.5))
    assert o["passed"] and o["margin"] == pytest.approx(0.25, abs=1e-12)
    assert o["measured"] == {"worst_signal": "link1_rad", "worst_at_s": 0.001}
    step = np.r_[np.zeros(10), np.ones(10)]
    S.Series({"time_s": np.arange(20) * PERIOD_S, "link1_rad": step}, PERIOD_S).write_csv(tmp_path / "step.csv")
    for steps in ("rising", "falling"):
        edge = step if steps == "rising" else 1 - step
        S.Series({"time_s": np.arange(20) * PERIOD_S, "link1_rad": edge}, PERIOD_S).write_csv(tmp_path / "step.csv")
        for shift, ok in ((2, True), (-2, True), (3, False), (-3, False), (1, True)):
            moved = series(link1_rad=np.r_[np.full(shift, edge[0]), edge[:-shift]] if shift > 0 else
                           np.r_[edge[-shift:], np.full(-shift, edge[-1])])
            o = check("baseline", moved, file=str(tmp_path / "step.csv"), signal="link1_rad", abs_tol=0.1, lag_s=0.002)
            assert o.passed is ok, (steps, shift, o.margin)
    # two signals as far out as each other: the first is named; a sample with no room left is not a violation
    S.Series({"time_s": np.arange(3) * PERIOD_S, "link1_rad": np.zeros(3), "link2_rad": np.zeros(3)},
             PERIOD_S).write_csv(tmp_path / "two.csv")
    both = series(link1_rad=[0.5, 0.0, 1.0], link2_rad=[0.0, 0.5, 1.0])
    o = _outcome(check("baseline", both, file=str(tmp_path / "two.csv"), signals=["link2_rad", "link1_rad"],
                       abs_tol=0.5))
    assert o == {"label": "baseline link2_rad, link1_rad vs tmp0/two.csv".replace("tmp0", tmp_path.name),
                 "kind": "baseline", "passed": False, "margin": -0.5, "unit": "rad", "window_s": [0.002, 0.002],
                 "message": "least room -0.5 in link2_rad at 0.002 s",
                 "measured": {"worst_signal": "link2_rad", "worst_at_s": 0.002}, "signals": ["link1_rad", "link2_rad"]}
    edge_room = _outcome(check("bound", series(link1_error_rad=[2.0, 1.0, 3.0]), signal="link1_error_rad", max=2.0))
    assert edge_room["window_s"] == [0.002, 0.002] and edge_room["margin"] == -1.0  # the 2.0 at 0 ms is in bounds
    missing = _outcome(check("baseline", run, file=str(tmp_path), signal="motor2_rad", abs_tol=1.0))
    assert missing == {"label": f"baseline motor2_rad vs {tmp_path.name}/series.csv", "kind": "baseline",
                       "passed": False, "margin": "-inf", "unit": "rad", "window_s": None, "measured": {},
                       "message": f"{tmp_path / 'series.csv'}: no column motor2_rad", "signals": ["motor2_rad"]}

    exact = S.Series({"time_s": np.arange(16) * 0.125, "fault_active": np.r_[0, 1, 0, 0, 1, np.zeros(11)],
                      "safe": np.r_[0, 0, 0, 1, 0, 0, 1, np.zeros(9)]}, 0.125)
    o = _outcome(check("response", exact, when="fault_active", then="safe", within_s=0.25))
    assert o["passed"] and o["margin"] == 0.0  # both answered 0.25 s later: exactly the limit
    o = _outcome(check("response", exact, when="fault_active", then="safe", within_s=0.125))
    assert not o["passed"] and o["margin"] == -0.125 and o["window_s"] == [0.125, 0.375]  # the first of the two

    from bus import frames as F

    fid = F.default_contract().frame_id(F.SYNC)
    s = series(link1_error_rad=np.zeros(4))
    s.frames = [(0.0, fid), (0.5, fid), (1.25, fid), (2.0, fid), (3.0, fid)]  # 500, 750, 750, 1000 ms
    o = _outcome(check("frame_cycle", s, frame="FA_SYNC", period_ms=500, tolerance_ms=500))
    assert o["passed"] and o["margin"] == 0.0 and o["kind"] == "frame_cycle"
    o = _outcome(check("frame_cycle", s, frame="FA_SYNC", period_ms=500, tolerance_ms=250))
    assert not o["passed"] and o["margin"] == -250.0 and o["window_s"] == [2.0, 3.0] and o["kind"] == "frame_cycle"
    assert o["measured"]["p99_dev_ms"] == pytest.approx(492.5, abs=1e-9) and o["measured"]["frames"] == 5
    assert _outcome(check("frame_cycle", s, frame="FA_SYNC", period_ms=500, from_s=0.5, to_s=2.0))[
        "measured"]["frames"] == 3  # both edges in


@pytest.mark.parametrize("table, message", [
    (3, "t: key 'assert': expected a [[case.assert]] table, got 3"),
    ({"kind": "x"}, "t: key 'kind': expected one of settle, bound, rmse, stable, delay_margin, response, never, "
                    "frame_cycle, baseline, got 'x'"),
    ({"kind": "stable", "foo": 1}, "t: key 'foo': not a key of a stable assertion (allowed: kind, name, from_s, "
                                   "to_s, max_radius)"),
    ({"kind": "rmse", "signal": "link1_rad"}, "t: key 'max': a rmse assertion needs it"),
    ({"kind": "stable", "max_radius": True}, "t: key 'max_radius': expected a finite number > 0, got True"),
    ({"kind": "stable", "max_radius": "1"}, "t: key 'max_radius': expected a finite number > 0, got '1'"),
    ({"kind": "stable", "max_radius": 0}, "t: key 'max_radius': expected a finite number > 0, got 0"),
    ({"kind": "stable", "to_s": math.inf}, "t: key 'to_s': expected a finite number >= 0, got inf"),
    ({"kind": "stable", "from_s": -0.5}, "t: key 'from_s': expected a finite number >= 0, got -0.5"),
    ({"kind": "stable", "to_s": -1}, "t: key 'to_s': expected a finite number >= 0, got -1"),
    ({"kind": "settle", "signal": "link1_rad", "band": 0, "within_s": 1},
     "t: key 'band': expected a finite number > 0, got 0"),
    ({"kind": "settle", "signal": "link1_rad", "band": 0.1, "within_s": -1},
     "t: key 'within_s': expected a finite number >= 0, got -1"),
    ({"kind": "settle", "signal": "link1_rad", "band": 0.1, "within_s": 1, "hold_s": -1},
     "t: key 'hold_s': expected a finite number >= 0, got -1"),
    ({"kind": "bound", "signal": "link1_rad", "min": "x"}, "t: key 'min': expected a finite number, got 'x'"),
    ({"kind": "bound", "signal": "link1_rad", "limit": -1}, "t: key 'limit': expected a finite number >= 0, got -1"),
    ({"kind": "bound", "signal": "link1_rad"}, "t: key 'limit': a bound needs min, max or limit"),
    ({"kind": "bound", "signal": "link1_rad", "limit": 1, "min": 0}, "t: key 'limit': give limit or min/max, not both"),
    ({"kind": "bound", "signal": "link1_rad", "limit": 1, "max": 2}, "t: key 'limit': give limit or min/max, not both"),
    ({"kind": "bound", "signal": "link1_rad", "min": 2, "max": 1}, "t: key 'max': below min"),
    ({"kind": "never", "condition": "safe > 1.2.3"}, "t: key 'condition': '1.2.3' is not a number"),
    ({"kind": "never", "condition": 4}, "t: key 'condition': expected a condition as text, got 4"),
    ({"kind": "never", "condition": "bogus > 1"}, "t: key 'condition': 'bogus' is not a signal (hil test --signals "
                                                  "lists them)"),
    ({"kind": "rmse", "signal": "link1_rad", "max": -1}, "t: key 'max': expected a finite number >= 0, got -1"),
    ({"kind": "stable", "name": 3}, "t: key 'name': expected text, got 3"),
    ({"kind": "response", "when": "a b", "then": "safe", "within_ms": 1},
     "t: key 'when': 'a b' is not a condition (SIGNAL, not SIGNAL, SIGNAL OP NUMBER, abs(SIGNAL) OP NUMBER)"),
    ({"kind": "response", "when": "safe", "then": 3, "within_ms": 1},
     "t: key 'then': expected a condition as text, got 3"),
    ({"kind": "response", "when": "bogus", "then": "safe", "within_ms": 1},
     "t: key 'when': 'bogus' is not a signal (hil test --signals lists them)"),
    ({"kind": "response", "when": "safe", "then": "not bogus", "within_ms": 1},
     "t: key 'then': 'bogus' is not a signal (hil test --signals lists them)"),
    ({"kind": "response", "when": "safe", "then": "safe", "within_ms": 1, "within_s": 0.001},
     "t: key 'within_s': give within_ms or within_s, not both"),
    ({"kind": "response", "when": "safe", "then": "safe"}, "t: key 'within_ms': a response assertion needs it"),
    ({"kind": "response", "when": "safe", "then": "safe", "within_ms": -1},
     "t: key 'within_ms': expected a finite number >= 0, got -1"),
    ({"kind": "response", "when": "safe", "then": "safe", "within_s": -1},
     "t: key 'within_s': expected a finite number >= 0, got -1"),
    ({"kind": "response", "when": "safe", "then": "safe", "within_ms": 1, "require_trigger": "yes"},
     "t: key 'require_trigger': expected true or false, got 'yes'"),
    ({"kind": "frame_cycle", "frame": "FA_NOPE"}, "t: key 'frame': 'FA_NOPE' is not a frame of the DBC "
                                                  "(bus/flexarm.dbc, or bus/flexarm_fd.dbc for CAN FD)"),
    ({"kind": "frame_cycle", "frame": 3}, "t: key 'frame': 3 is not a frame of the DBC (bus/flexarm.dbc, or "
                                          "bus/flexarm_fd.dbc for CAN FD)"),
    ({"kind": "frame_cycle", "frame": "FA_CMD", "period_ms": 0},
     "t: key 'period_ms': expected a finite number > 0, got 0"),
    ({"kind": "frame_cycle", "frame": "FA_CMD", "tolerance_ms": -1},
     "t: key 'tolerance_ms': expected a finite number >= 0, got -1"),
    ({"kind": "baseline", "file": 3, "signal": "link1_rad", "abs_tol": 1}, "t: key 'file': expected a path, got 3"),
    ({"kind": "baseline", "file": "series.csv", "signal": "link1_rad", "signals": ["link1_rad"], "abs_tol": 1},
     "t: key 'signals': give signal or signals, not both"),
    ({"kind": "baseline", "file": "series.csv", "signals": [], "abs_tol": 1},
     "t: key 'signals': expected a non-empty list of signals"),
    ({"kind": "baseline", "file": "series.csv", "signals": "link1_rad", "abs_tol": 1},
     "t: key 'signals': expected a non-empty list of signals"),
    ({"kind": "baseline", "file": "series.csv", "abs_tol": 1}, "t: key 'signals': expected a non-empty list of signals"),
    ({"kind": "baseline", "file": "series.csv", "signals": ["time_s"], "abs_tol": 1},
     "t: key 'signals': 'time_s' is not a signal (hil test --signals lists them)"),
    ({"kind": "baseline", "file": "series.csv", "signals": ["link1_rad", "bogus"], "abs_tol": 1},
     "t: key 'signals': 'bogus' is not a signal (hil test --signals lists them)"),
    ({"kind": "baseline", "file": "series.csv", "signals": [3], "abs_tol": 1},
     "t: key 'signals': 3 is not a signal (hil test --signals lists them)"),
    ({"kind": "baseline", "file": "series.csv", "signal": "link1_rad"},
     "t: key 'abs_tol': a baseline needs abs_tol or rel_tol > 0"),
    ({"kind": "baseline", "file": "series.csv", "signal": "link1_rad", "abs_tol": -1},
     "t: key 'abs_tol': expected a finite number >= 0, got -1"),
    ({"kind": "baseline", "file": "series.csv", "signal": "link1_rad", "rel_tol": -1},
     "t: key 'rel_tol': expected a finite number >= 0, got -1"),
    ({"kind": "baseline", "file": "series.csv", "signal": "link1_rad", "abs_tol": 1, "lag_s": -1},
     "t: key 'lag_s': expected a finite number >= 0, got -1"),
])
def test_assertion_refusals_name_the_key(table, message, tmp_path):
    """Each refusal of an assertion table, word for word: the place, the key, what was expected, what came
    (a baseline's file, where there is one, is a series.csv in the suite's folder)."""
    S.Series({"time_s": np.zeros(1), "link1_rad": np.zeros(1)}, PERIOD_S).write_csv(tmp_path / "series.csv")
    with pytest.raises(A.AssertionSpecError) as e:
        A.parse(table, "t", tmp_path)
    assert str(e.value) == message


def test_what_assertion_tables_may_say(tmp_path):
    """The edges of what is taken: a window from 0, a hold of 0, a bound with min equal to max, a condition
    parsed on its own (its messages then say 'condition'); and the report's numbers rounded to ten digits."""
    assert A.parse({"kind": "stable", "from_s": 0, "to_s": 0.5}, "t", ROOT).params["from_s"] == 0.0
    assert A.parse({"kind": "settle", "signal": "link1_rad", "band": 0.1, "within_s": 0, "hold_s": 0}, "t",
                   ROOT).params["hold_s"] == 0.0
    assert A.parse({"kind": "bound", "signal": "link1_rad", "min": 1, "max": 1}, "t", ROOT).label == \
        "1 <= link1_rad <= 1"
    with pytest.raises(A.AssertionSpecError, match=r"^condition: key 'when': expected a condition as text, got 3$"):
        A.Condition.parse(3, "when")
    with pytest.raises(A.AssertionSpecError, match=r"^condition: key 'then': 'a b' is not a condition"):
        A.Condition.parse("a b", "then")
    fc = A.parse({"kind": "frame_cycle", "frame": "FA_TICK"}, "t", ROOT).params  # a frame of the FD contract
    assert (fc["frame_id"], fc["period_ms"], fc["tolerance_ms"]) == (0x29, 1.0, 0.1)
    fc = A.parse({"kind": "frame_cycle", "frame": "FA_STATUS"}, "t", ROOT).params  # 10 ms: tolerance 1 ms
    assert (fc["period_ms"], fc["tolerance_ms"]) == (10.0, 1.0)
    assert A.parse({"kind": "response", "when": "safe", "then": "safe", "within_ms": 0.5}, "t",
                   ROOT).params["within_s"] == 0.0005
    with pytest.raises(A.AssertionSpecError, match=r"^t: key 'file': .*/nope\.csv: no baseline there \(a series"
                                                   r"\.csv of hil test, or the case folder holding one\)$"):
        A.parse({"kind": "baseline", "file": "nope.csv", "signal": "link1_rad", "abs_tol": 1}, "t", ROOT)
    (tmp_path / "case").mkdir()  # a relative file is the suite folder's; a folder means its series.csv
    S.Series({"time_s": np.zeros(1), "link1_rad": np.zeros(1)}, PERIOD_S).write_csv(tmp_path / "case" / "series.csv")
    here = A.parse({"kind": "baseline", "file": "case", "signal": "link1_rad", "rel_tol": 0.1}, "t", tmp_path)
    assert here.params["file"] == tmp_path / "case" / "series.csv"
    absolute = str(tmp_path / "case" / "series.csv")
    assert A.parse({"kind": "baseline", "file": absolute, "signal": "link1_rad", "abs_tol": 1}, "t",
                   ROOT).params["file"] == tmp_path / "case" / "series.csv"
    assert here.params["abs_tol"] == 0.0 and here.params["rel_tol"] == 0.1 and here.params["lag_s"] == 0.0
    assert here.params["signals"] == ["link1_rad"] and "signal" not in here.params
    o = check("bound", series(link1_error_rad=[0.312]), signal="link1_error_rad", limit=0.7)
    assert o.margin == 0.7 - 0.312 != 0.388 and o.to_json()["margin"] == 0.388
    x = series(bus_latency_ms=[math.nan, math.nan, 0.5, 0.7], link1_error_rad=np.zeros(4))
    never = _outcome(check("never", x, condition="bus_latency_ms > 1"))
    assert never["passed"] and never["margin"] == pytest.approx(0.3, abs=1e-12)  # where it has a value
    rmse = _outcome(check("rmse", x, signal="bus_latency_ms", max=1.0))
    assert rmse["measured"]["rmse"] == pytest.approx(math.sqrt((0.25 + 0.49) / 2), rel=1e-12)
    empty = _outcome(check("never", x, condition="bus_latency_ms > 1", from_s=0.0005, to_s=0.0006))
    assert empty["passed"] and empty["margin"] is None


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
