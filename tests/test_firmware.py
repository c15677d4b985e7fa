"""The firmware emulator: the C reference against it bit for bit, the fixed
point against float64, the sensors, the velocity estimator, anti-windup,
saturation, and the fractional latency against an independent solver."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_model import gains as G
from firmware_model.backends import create
from firmware_model.firmware import Firmware, FirmwareConfig, FirmwareConfigError
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.lockstep import run_firmware_loop
from plant_fmu.fmu import PlantFMU
from plant_fmu.reference import Params, derivatives
from bus.board import IoSpec, IoSpecError
from plant_fmu.sensors import CurrentDriver, Sensors

K_AUG = paper.K_AUG
FORMATS = ["q31", "q15", "float32", "float64"]


def table_for(fmt, k=K_AUG):
    return k if fmt == "float64" else G.quantize(k, fmt)


@pytest.mark.parametrize("velocity", ["estimate", "sensor"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_c_reference_equals_emulator_over_10000_closed_loop_ticks(fmt, velocity):
    """Scenario 4.2 (vibration), latency 0.35 ticks: every DAC code equal. The
    issue allows float32 1 ULP per operation; both round every operation the
    same way (no FMA), so they are equal there too."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=0.35, velocity_source=velocity)
    codes, stats = {}, {}
    with PlantFMU(fmi_version=2) as plant:
        for backend in ("python", "c"):
            fw = create(backend, cfg, table_for(fmt))
            lr = run_firmware_loop(plant, sc, fw, cfg, n_steps=10_000)
            assert lr.completed and lr.backend == backend
            codes[backend] = lr.codes
            stats[backend] = fw.stats.to_json()
    assert stats["c"] == stats["python"]  # peaks, overflows, saturations, clamps: the same numbers
    assert stats["c"]["ticks"] == 10_000 and (fmt not in ("q31", "q15") or stats["c"]["peak_state_frac"] > 0.1)
    assert codes["c"].shape == (10_000, 2)
    assert len(np.unique(codes["c"][:, 0])) > 50  # the loop did move
    mismatch = np.flatnonzero(np.any(codes["python"] != codes["c"], axis=1))
    assert mismatch.size == 0, f"first mismatch at tick {mismatch[:1]}: " \
                               f"{codes['python'][mismatch[0]]} vs {codes['c'][mismatch[0]]}"


@pytest.mark.parametrize("velocity", ["estimate", "sensor"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_c_reference_equals_emulator_on_hostile_words(fmt, velocity):
    """Random words over the whole int32 range and gains of every size: the
    saturations, the wrapping q31 accumulator and the clamps agree too."""
    rng = np.random.default_rng(7)
    k = (rng.normal(0.0, 1.0, (2, 10)) * 10.0 ** rng.uniform(-3, 3, (2, 10))).clip(-400, 400)
    k[1] = rng.choice([-1.0, 1.0], 10) * rng.uniform(0.6, 1.0, 10) * 500.0  # sum |K| / 2^shift > 1: can wrap
    cfg = FirmwareConfig(fmt=fmt, velocity_source=velocity)
    py, c = Firmware(cfg, table_for(fmt, k), 0.3, -1.2), create("c", cfg, table_for(fmt, k), 0.3, -1.2)
    for t in range(3000):
        scale = 2 ** int(rng.integers(1, 32))
        counts = [int(v) for v in rng.integers(-scale, scale, 4).clip(-2 ** 31, 2 ** 31 - 1)]
        if t % 7 == 0:  # full-scale errors lined up with row 2's gains: its accumulator passes 2^62
            counts = [int(v) for v in np.sign(k[1, [0, 2, 4, 6]]) * (2 ** 31 - 1)]
        rates = [int(v) for v in rng.integers(-2 ** 15, 2 ** 15, 4)]
        assert py.tick(counts, rates) == c.tick(counts, rates), f"tick {t}: counts {counts} rates {rates}"
        if t % 500 == 0:
            assert c.stats == py.stats, f"tick {t}"
    assert c.stats == py.stats and c.events()[:2] == py.events()[:2]  # the status flags' counts: what an MCU keeps
    if fmt == "q31":
        assert py.stats.product_overflows > 0  # the hostile case did reach the wrap
        assert py.stats.peak_acc_frac > 4.0  # past the 64 bits of a wrapping accumulator: the C sum is exact
    if fmt in ("q31", "q15"):
        assert py.stats.state_saturations > 0 and py.stats.peak_state_frac == 1.0


@pytest.mark.parametrize("fmt,tol_codes", [("q31", 1), ("q15", 2), ("float32", 1)])
def test_fixed_point_tick_against_float64(fmt, tol_codes):
    """Same applied gains (the table's), in-range words: the formats differ from
    double only by their state and output rounding."""
    table = G.quantize(K_AUG, fmt)
    cfg = FirmwareConfig(fmt=fmt, velocity_source="sensor")
    fw = Firmware(cfg, table, math.pi / 2, math.pi / 4)
    ref = Firmware(cfg.replace(fmt="float64"), table.gains, math.pi / 2, math.pi / 4)
    rng = np.random.default_rng(3)
    spec = cfg.io
    worst = 0
    for _ in range(3000):
        x = np.array([math.pi / 2, 0, math.pi / 4, 0, math.pi / 2, 0, math.pi / 4, 0]) + \
            rng.normal(0, [0.02, 0.3, 0.02, 0.3, 0.02, 0.5, 0.02, 0.5])
        counts, rates = Sensors(spec).read(x)
        a, b = fw.tick(counts, rates), ref.tick(counts, rates)
        worst = max(worst, abs(a[0] - b[0]), abs(a[1] - b[1]))
    assert worst <= tol_codes


def test_sensors_and_drivers():
    spec = IoSpec()
    s = Sensors(spec)
    lsb = 2 * math.pi / 16384
    counts, rates = s.read(np.array([math.pi / 2, 1.0, -lsb * 0.5, -40.0, 10 * lsb + 1e-12, 0.0005, 0, 1e-4]))
    assert counts == [4096, -1, 10, 0]  # floor: -half an LSB is count -1
    assert rates == [1000, -32768, 0, 0]  # 1 rad/s; -40 rad/s saturates a 16-bit word at 1 mrad/s; round half even
    d = CurrentDriver(spec)
    assert d.currents((2047, -2048)) == pytest.approx((2047 * 1500 / 2048, -1500.0))
    with pytest.raises(IoSpecError, match="outside"):
        d.currents((2048, 0))
    with pytest.raises(IoSpecError, match="dac_bits"):
        IoSpec(dac_bits=40)


def test_velocity_estimator_is_a_first_order_filter():
    """Counts of a constant velocity from rest: the estimate follows
    w (1 - (1 - alpha)^k) with alpha = 1 - exp(-2 pi f_c T), the ZOH-exact
    first-order step response."""
    cfg = FirmwareConfig(fmt="float64", velocity_cutoff_hz=50.0, velocity_source="estimate")
    fw = Firmware(cfg, np.zeros((2, 10)))
    k_unit = np.zeros((2, 10))
    k_unit[0, 5] = -1.0  # u1 = motor 1 velocity estimate (rad/s -> A)
    fw = Firmware(cfg.replace(io=IoSpec(i_max_a=100.0, dac_bits=16)), k_unit)
    w = 3.0  # rad/s
    lsb = 2 * math.pi / 16384
    amps_per_code = 100.0 / 2 ** 15
    alpha = 1 - math.exp(-2 * math.pi * 50.0 * 0.001)
    est = []
    for k in range(60):
        counts = [0, 0, math.floor(w * k * 0.001 / lsb), 0]
        est.append(fw.tick(counts)[0] * amps_per_code)
    expected = [w * (1 - (1 - alpha) ** k) for k in range(60)]
    # the backward difference of floored counts jitters by one count per tick: lsb / T = 0.38 rad/s, filtered
    assert np.max(np.abs(np.array(est[20:]) - np.array(expected[20:]))) < 0.2
    assert abs(np.mean(est[30:]) - w) < 0.02
    assert est[0] == pytest.approx(0.0, abs=amps_per_code)  # primed on the first tick: no spike


@pytest.mark.parametrize("fmt", FORMATS)
def test_anti_windup_and_current_saturation(fmt):
    """A held error: the integrator stops at its limit and the currents at +/- I_max."""
    cfg = FirmwareConfig(fmt=fmt, velocity_source="sensor", integrator_limit_rad_s=0.5)
    fw = Firmware(cfg, table_for(fmt), 2.0, 0.0)
    codes = None
    for _ in range(3000):  # 3 s of a 2 rad error on link 1 and motor 1: 1237 A + 974 A/(rad s) * 0.5 rad s
        codes = fw.tick([0, 0, 0, 0], [0, 0, 0, 0])
    z = fw.z[0] if fmt in ("float32", "float64") else fw.z[0] * 8 / 2 ** 31
    assert float(z) == pytest.approx(-0.5, rel=1e-6)
    assert fw.stats.integrator_clamps > 0
    assert codes[0] == 2047  # +I_max: theta1 below its set point pushes positive current
    assert fw.stats.output_saturations > 0


def test_config_errors_name_the_field():
    with pytest.raises(FirmwareConfigError, match="format"):
        FirmwareConfig(fmt="q7")
    with pytest.raises(FirmwareConfigError, match="velocity_cutoff_hz"):
        FirmwareConfig(velocity_cutoff_hz=900.0)
    with pytest.raises(FirmwareConfigError, match="latency_ticks"):
        FirmwareConfig(latency_ticks=-1)
    with pytest.raises(FirmwareConfigError, match="format"):
        Firmware(FirmwareConfig(fmt="q15"), G.quantize(K_AUG, "q31"))


def _radau_replay(params, x0, segments):
    """Integrate through [(duration_s, (i1, i2)), ...] with Radau."""
    x = np.asarray(x0, dtype=float)
    out = []
    for duration, u in segments:
        if duration > 0:
            sol = solve_ivp(lambda t, y: derivatives(params, y, np.asarray(u)), (0.0, duration), x,
                            method="Radau", rtol=1e-10, atol=1e-12)
            assert sol.success
            x = sol.y[:, -1]
        out.append(x)
    return out


@pytest.mark.parametrize("latency", [0.35, 1.0, 2.6])
def test_fractional_latency_against_radau(latency):
    """The currents reach the plant latency_ticks after the sample: replayed
    with Radau, switching at t_k + f T, the states match the lock-step run."""
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=0.05)
    cfg = FirmwareConfig(fmt="q31", latency_ticks=latency)
    params = Params(g=sc.g_mps2)
    with PlantFMU(fmi_version=3) as plant:
        lr = run_firmware_loop(plant, sc, create("c", cfg, table_for("q31")), cfg)
    amps = lr.run.u_a
    m, f = int(latency), latency - int(latency)
    T = sc.period_s
    x = np.asarray(sc.x0, dtype=float)
    states = [x]
    for k in range(sc.n_steps):
        before = amps[k - m - 1] if k - m - 1 >= 0 else np.zeros(2)
        after = amps[k - m] if k - m >= 0 else np.zeros(2)
        segs = [(f * T, before), ((1 - f) * T, after)] if f > 1e-12 else [(T, after)]
        x = _radau_replay(params, x, segs)[-1]
        states.append(x)
    states = np.array(states)
    assert np.abs(amps).max() > 100  # real commands went through
    err = np.abs(states[:, [0, 2, 4, 6]] - lr.run.x[:, [0, 2, 4, 6]]).max()
    assert err < 1e-8, f"max angle difference {err:.3g} rad"
    # and the latency is really there: the first command arrives after m (+f) ticks
    assert np.all(lr.run.x[: m + 1, 4] == 0.0)


@pytest.mark.parametrize("fmt", ["q31", "q15", "float32"])
def test_c_reference_equals_emulator_with_mixed_encoders(fmt):
    """Encoders of different resolutions, not powers of two, and a 16-bit DAC."""
    io = IoSpec(counts_per_rev=(16384, 10000, 4096, 2000), dac_bits=16, i_max_a=800.0)
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=1.5, io=io)
    sc = S.load("fixed-point")
    codes = {}
    with PlantFMU(fmi_version=3) as plant:
        for backend in ("python", "c"):
            lr = run_firmware_loop(plant, sc, create(backend, cfg, table_for(fmt)), cfg, n_steps=3000)
            assert lr.completed
            codes[backend] = lr.codes
    assert np.array_equal(codes["python"], codes["c"])
    assert codes["c"][:, 0].max() == 2 ** 15 - 1  # the first commands (about 970 A) saturate at 800 A
