"""The native lock-step engine (hil/engine/native.py, hil/engine/c/fa_engine.c) against
the Python loop (hil/engine/lockstep.py), the reference: the same DAC codes, words,
currents and plant states bit for bit, the same tick where a run diverges,
the same errors; and the plant's fixed-step solver mode against scipy Radau."""

import dataclasses

import numpy as np
import pytest

from bus.board import IoSpec, IoSpecError
from firmware_model import gains as G
from firmware_model.backends import Backend, create
from firmware_model.firmware import FirmwareConfig
from hil.design import paper
from hil.engine import scenario as S
from hil.engine.lockstep import run_firmware_loop
from hil.engine.native import run_native
from hil.engine.spec import RunSpec, plant_params, run_spec
from plant_fmu.fmu import PlantFMU

K_AUG = paper.K_AUG
FORMATS = ["q31", "q15", "float32", "float64"]
# latency (integer and fractional) and velocity source, cycled over the formats of each scenario
SETTINGS = [(1.0, "estimate"), (0.35, "sensor"), (2.6, "estimate"), (0.0, "sensor")]


def table_for(fmt, k=K_AUG):
    return k if fmt == "float64" else G.quantize(k, fmt)


def assert_same(a, b):
    assert a.diverged_at_s == b.diverged_at_s
    assert np.array_equal(a.codes, b.codes), "codes differ"
    assert np.array_equal(a.counts, b.counts), "counts differ"
    assert (a.rates is None) == (b.rates is None) and (a.rates is None or np.array_equal(a.rates, b.rates))
    assert np.array_equal(a.run.u_a, b.run.u_a), "currents differ"
    assert np.array_equal(a.run.x, b.run.x), "plant states differ"
    assert np.array_equal(a.run.t_s, b.run.t_s)
    ea, eb = a.run.energy, b.run.energy
    assert ea.keys() == eb.keys() and all(ea[k] == eb[k] or (np.isnan(ea[k]) and np.isnan(eb[k])) for k in ea)


@pytest.mark.parametrize("fmi", [3, 2])
@pytest.mark.parametrize("scenario", ["fixed-point", "vibration", "energy"])
def test_native_equals_the_python_loop_bit_for_bit(scenario, fmi):
    """Every format, each with another latency and velocity source: 2,000
    ticks of codes, words, currents, states and energy outputs equal."""
    sc = S.load(scenario)
    with PlantFMU(fmi_version=fmi) as plant:
        for i, fmt in enumerate(FORMATS):
            latency, velocity = SETTINGS[(i + len(scenario)) % len(SETTINGS)]
            cfg = FirmwareConfig(fmt=fmt, latency_ticks=latency, velocity_source=velocity)
            ref = run_firmware_loop(plant, sc, create("c", cfg, table_for(fmt)), cfg, n_steps=2000)
            got = run_native(plant, sc, create("c", cfg, table_for(fmt)), cfg, n_steps=2000)
            assert ref.completed and len(np.unique(ref.codes[:, 0])) > 20
            assert_same(ref, got)
            assert plant.n_steps == 2000


@pytest.mark.parametrize("fmt", ["q31", "q15", "float32"])
def test_native_equals_python_with_a_16_bit_dac_and_mixed_encoders(fmt):
    io = IoSpec(counts_per_rev=(16384, 10000, 4096, 2000), dac_bits=16, i_max_a=800.0)
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=1.5, io=io, velocity_source="sensor")
    sc = S.load("vibration")
    with PlantFMU(fmi_version=3) as plant:
        ref = run_firmware_loop(plant, sc, create("c", cfg, table_for(fmt)), cfg, n_steps=3000)
        got = run_native(plant, sc, create("c", cfg, table_for(fmt)), cfg, n_steps=3000)
    assert ref.codes[:, 0].max() == 2 ** 15 - 1  # saturated at 800 A: the full code range was used
    assert_same(ref, got)


@pytest.mark.parametrize("latency", [60.0, 79.5])
def test_a_diverging_run_stops_at_the_same_tick(latency):
    """So much latency that the loop goes unstable: both loops stop at the
    same tick with the same states up to it."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=latency)
    with PlantFMU(fmi_version=3) as plant:
        ref = run_firmware_loop(plant, sc, create("c", cfg, table_for("q31")), cfg)
        got = run_native(plant, sc, create("c", cfg, table_for("q31")), cfg)
    assert ref.diverged_at_s is not None and ref.diverged_at_s < sc.horizon_s / 2
    assert_same(ref, got)
    assert np.isnan(got.run.energy["torque_integral1"])


def test_a_table_that_diverges_stops_at_the_same_tick():
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="float32", latency_ticks=1.0)
    table = G.quantize(-3.0 * K_AUG, "float32")  # the wrong sign: unstable at once
    with PlantFMU(fmi_version=3) as plant:
        ref = run_firmware_loop(plant, sc, create("c", cfg, table), cfg)
        got = run_native(plant, sc, create("c", cfg, table), cfg)
    assert ref.diverged_at_s is not None
    assert_same(ref, got)


@pytest.mark.parametrize("backend", ["python", "pil"])
def test_other_back_ends_run_through_the_engine(backend):
    """The Python emulator (with its statistics) and the emulated Cortex-M4 are
    called back once a tick: the same run as the Python loop's."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q15", latency_ticks=0.35, velocity_source="sensor")
    with PlantFMU(fmi_version=3) as plant:
        a, b = create(backend, cfg, table_for("q15")), create(backend, cfg, table_for("q15"))
        ref = run_firmware_loop(plant, sc, a, cfg, n_steps=1500)
        got = run_native(plant, sc, b, cfg, n_steps=1500)
    assert_same(ref, got)
    if backend == "python":
        assert a.stats.to_json() == b.stats.to_json()


class _Faulty(Backend):
    """A back-end that answers out of the DAC's range, or raises, at one tick."""

    name = "faulty"

    def __init__(self, mode, at):
        self.mode, self.at, self.k = mode, at, 0

    def set_reference(self, theta1_rad, theta2_rad):
        pass

    def reset(self):
        self.k = 0

    def tick(self, counts, rates=None):
        self.k += 1
        if self.k == self.at:
            if self.mode == "range":
                return 4096, 0
            raise ZeroDivisionError("the tick failed")
        return 0, 0


@pytest.mark.parametrize("mode,error", [("range", IoSpecError), ("raise", ZeroDivisionError)])
def test_errors_are_the_python_loops(mode, error):
    sc = S.load("fixed-point")
    cfg = FirmwareConfig(fmt="q31")
    messages = []
    with PlantFMU(fmi_version=3) as plant:
        for run in (run_firmware_loop, run_native):
            with pytest.raises(error) as info:
                run(plant, sc, _Faulty(mode, 37), cfg, n_steps=100)
            messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_run_spec_takes_the_engine_where_it_can():
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=0.5)
    cfg = FirmwareConfig(fmt="q31")
    table = table_for("q31")
    from hil.engine import faults as X

    with PlantFMU(fmi_version=3) as plant:
        native, _ = run_spec(RunSpec(sc, table, cfg, framed=True), plant)
        python, _ = run_spec(RunSpec(sc, table, cfg, framed=True, engine="python"), plant)
        bus, _ = run_spec(RunSpec(sc, table, cfg, bitrate=1_000_000), plant)
        bus_python, _ = run_spec(RunSpec(sc, table, cfg, bitrate=1_000_000, engine="python"), plant)
        faulty, _ = run_spec(RunSpec(sc, table, cfg, faults=X.FaultPlan((X.parse("drop:p=0.01"),))), plant)
    assert (native.engine, python.engine, bus.engine, bus_python.engine, faulty.engine) == (
        "native", "python", "native", "python", "python")
    assert_same(native, python)  # a framed point without faults: the direct loop's numbers
    assert_same(bus, bus_python)


def _node(backend, cfg, table, sc):
    from bus.frames import Contract
    from firmware_model.node import ControllerNode
    from firmware_model.backends import create_node

    gains = G.convert(table, cfg.fmt) if cfg.fmt != "float64" else table
    if backend in ("c", "pil"):
        return create_node(backend, cfg, gains, sc.theta1_rad, sc.theta2_rad)
    return ControllerNode(Contract(), create(backend, cfg, gains, sc.theta1_rad, sc.theta2_rad))


# (scenario, back-end, format, latency, velocity source, bitrate, FMI): the node acts on each frame as it ends
BUS_CASES = [
    ("fixed-point", "c", "q31", 0.0, "estimate", 1_000_000, 3),
    ("vibration", "c", "q31", 0.7, "sensor", 1_000_000, 2),
    ("vibration", "c", "q15", 1.3, "estimate", 500_000, 3),
    ("energy", "c", "float32", 0.35, "estimate", 500_000, 2),
    ("vibration", "c", "q31", 0.0, "sensor", 500_000, 3),  # rate frames at 500 kbit/s: 149 %, falls behind
    ("fixed-point", "c", "q31", 0.0, "estimate", 250_000, 3),  # too slow: commands time out, currents to zero
    ("vibration", "python", "q15", 0.35, "estimate", 1_000_000, 3),  # a Python node, called back a frame
    ("vibration", "pil", "q31", 1.0, "estimate", 1_000_000, 2),  # fa_node_rx on the emulated Cortex-M4
]


@pytest.mark.parametrize("case", BUS_CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}-L{c[3]}-{c[4]}-{c[5] // 1000}k-fmi{c[6]}")
def test_native_timed_bus_equals_the_python_bus_bit_for_bit(case):
    """The timed bus of hil/engine/bustime.py in the engine: codes, words, currents
    and states bit for bit, and what the bus and both ends kept (latency per
    command, arrivals, load, the node's and the plant end's counters), over
    bitrates that fit, one that is overloaded and one that starves the plant
    into its command timeout."""
    scenario, backend, fmt, latency, velocity, bitrate, fmi = case
    sc = S.load(scenario)
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=latency, velocity_source=velocity)
    table = table_for(fmt)
    n = 600 if backend == "pil" else 1500
    runs, nodes = [], []
    with PlantFMU(fmi_version=fmi) as plant:
        for run in (run_firmware_loop, run_native):
            node = _node(backend, cfg, table, sc)
            runs.append(run(plant, sc, node, cfg, n_steps=n, bitrate=bitrate))
            nodes.append(node.to_json())
    ref, got = runs
    assert_same(ref, got)
    a, b = ref.link, got.link
    assert a.commands[:n] == b.commands and a.latency_s == b.latency_s and a.arrivals == b.arrivals
    assert a.load_percent == b.load_percent
    assert a.receiver.to_json() == b.receiver.to_json() and nodes[0] == nodes[1]
    if bitrate == 250_000:
        assert b.receiver.timeouts >= 1 and b.receiver.zeroed_ticks > 50 and len(b.latency_s) < n // 10
    elif bitrate == 500_000 and velocity == "sensor":
        assert b.load_percent > 99.0 and b.latency_s[-1] > 0.1  # ever further behind
    else:
        assert len(np.unique(ref.codes[:, 0])) > 20
        assert max(b.latency_s) < (latency + 2.0) * cfg.period_s  # the modelled latency and the bus: bounded


def test_a_switch_a_rounding_error_after_another_makes_no_empty_plant_step():
    """4.2 behind 500 kbit/s, modelled latency 0: at tick 4190 a command
    ended 1e-12 periods after the one before it, and both loops asked the FMU
    for a step of 0 s (refused: a run that "diverged"). Switches that close
    are one (hil/engine/bustime.py SWITCH_EPS): both loops run on, equal."""
    sc = S.load("vibration")
    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    runs = []
    with PlantFMU(fmi_version=3) as plant:
        for run in (run_firmware_loop, run_native):
            runs.append(run(plant, sc, _node("c", cfg, table_for("q31"), sc), cfg, n_steps=4300, bitrate=500_000))
    assert runs[0].completed and len(runs[0].codes) == 4300
    assert_same(*runs)


def test_frame_bits_in_c_equal_the_python_count():
    """The engine's bit count of a frame (stuff bits from the CRC-15 on)
    against bus/frames.py's, over random IDs, lengths and payloads, and the
    runs of equal bits that stuff the most."""
    from bus import frames as F
    from hil.engine.native import load_library

    lib = load_library()
    rng = np.random.default_rng(7)
    cases = [(0x000, bytes(8)), (0x7FF, b"\xff" * 8), (0x010, bytes(0)), (0x555, b"\x55" * 8)]
    cases += [(int(rng.integers(0, 2048)), rng.integers(0, 256, int(rng.integers(0, 9))).astype(np.uint8).tobytes())
              for _ in range(2000)]
    for fid, data in cases:
        assert lib.fa_engine_frame_bits(fid, data, len(data)) == F.frame_bits(fid, data), (hex(fid), data.hex())
    assert lib.fa_engine_frame_bits(0x10, bytes(9), 9) == -1 and lib.fa_engine_frame_bits(0x800, bytes(8), 8) == -1


def _one_tick_errors(params, sc, run, ticks):
    """Radau (rtol 1e-10) over tick k from the run's own state with the currents
    it held (latency 1 tick) against the run's next state: angle errors."""
    from scipy.integrate import solve_ivp

    from plant_fmu.reference import derivatives

    _, base = sc.disturbance_signals(len(run.u_a), sc.period_s)
    out = []
    for k in ticks:
        u = run.u_a[k - 1]
        sol = solve_ivp(lambda t, y: derivatives(params, y, u, base[k]), (0.0, sc.period_s), run.x[k],
                        method="Radau", rtol=1e-10, atol=1e-13)
        out.append(np.abs(sol.y[[0, 2, 4, 6], -1] - run.x[k + 1, [0, 2, 4, 6]]).max())
    return np.array(out)


def test_graded_solver_steps_are_the_same_in_both_loops_cheaper_and_accurate_over_a_tick():
    """solver_substeps 2 from a 10 us first step: both loops bit for bit, 2
    solver steps a tick where an input changed at its start and 1 where none
    did (counted from the run's own currents and base inputs), where the
    adaptive mode takes over 10 under the q31 codes; and each tick within 1e-9
    rad of Radau from the same state with the same currents, every one-step
    tick among them (the closed loops themselves part at the first encoder
    count that a 1e-12 rad difference moves: docs/explanation/solver.md)."""
    from plant_fmu.reference import Params

    sc = dataclasses.replace(S.load("vibration"), horizon_s=1.0)
    cfg = FirmwareConfig(fmt="q31")
    spec = RunSpec(sc, table_for("q31"), cfg, solver_substeps=2, solver_first_step_s=1e-5)
    with PlantFMU(fmi_version=3) as plant:
        ref = run_firmware_loop(plant, sc, create("c", cfg, table_for("q31")), cfg, plant_params(spec))
        steps = plant.get(["solver_steps"])["solver_steps"]
        got = run_native(plant, sc, create("c", cfg, table_for("q31")), cfg, plant_params(spec))
        adaptive = run_native(plant, sc, create("c", cfg, table_for("q31")), cfg)
        assert plant.get(["solver_steps"])["solver_steps"] > 10 * 1000
    assert_same(ref, got)
    held = np.vstack([np.zeros((1, 2)), got.run.u_a[:-1]])  # latency 1: tick k holds the command of tick k - 1
    _, base = sc.disturbance_signals(len(held), sc.period_s)
    inputs = np.hstack([held, base])
    repeats = np.flatnonzero(np.all(inputs[1:] == inputs[:-1], axis=1)) + 1
    assert 0 < len(repeats) < 1000 and steps == 2 * 1000 - len(repeats), (steps, len(repeats))
    params = Params(g=sc.g_mps2)
    ticks = sorted(set(range(5, 1000, 50)) | set(repeats[repeats < 999].tolist()))
    fast, accurate = _one_tick_errors(params, sc, got.run, ticks), _one_tick_errors(params, sc, adaptive.run, ticks)
    assert accurate.max() < 1e-11 and fast.max() < 1e-9, (accurate.max(), fast.max())


def test_solver_substeps_is_checked():
    sc = S.load("fixed-point")
    with pytest.raises(ValueError, match="solver_substeps"):
        RunSpec(sc, None, FirmwareConfig(fmt="float64"), solver_substeps=-1)
    from plant_fmu.fmu import PlantError

    with PlantFMU(fmi_version=3) as plant:
        with pytest.raises(PlantError, match="refused its parameters"):
            plant.reset(params={"solver_substeps": 2.5})
        plant.reset(params={"solver_substeps": 3})  # and the instance is usable again
        plant.step(1.0, 1.0)
        assert plant.get(["solver_steps"])["solver_steps"] == 3


def test_a_node_that_fails_behind_the_bus_fails_the_native_run_alike():
    """A node called back a frame (a Python node) that raises: the engine
    stops and raises the node's own exception, as the Python loop does."""
    sc = S.load("fixed-point")
    cfg = FirmwareConfig()

    class Failing:
        def __init__(self):
            self.node, self.frames = _node("c", cfg, table_for("q31"), sc), 0

        def set_reference(self, t1, t2):
            self.node.set_reference(t1, t2)

        def reset(self):
            self.node.reset()

        def on_frame(self, frame_id, data):
            self.frames += 1
            if self.frames == 300:
                raise ZeroDivisionError("the node failed at frame 300")
            return self.node.on_frame(frame_id, data)

    messages = []
    with PlantFMU(fmi_version=3) as plant:
        for run in (run_firmware_loop, run_native):
            with pytest.raises(ZeroDivisionError) as info:
                run(plant, sc, Failing(), cfg, n_steps=500, bitrate=1_000_000)
            messages.append(str(info.value))
    assert messages == ["the node failed at frame 300"] * 2


@pytest.mark.parametrize("fmi", [3, 2])
def test_the_float_reference_in_the_engine_equals_the_python_loop_bit_for_bit(fmi):
    """hil.engine.scenario.run_closed_loop's float law on the true state, in the engine: every scenario of the
    paper (the vibration one with its measurement offsets and base excitation), the LQR-KI, the plain LQR and
    the rigid variant give the Python loop's states, currents and energy outputs bit for bit. The negative
    control: summed in plain order, K_I z is not numpy's for many z; in the engine's fused order it always is."""
    from plant_fmu.reference import Params

    ran = 0
    with PlantFMU(fmi_version=fmi) as plant:
        for name in ("fixed-point", "vibration", "energy"):
            sc = dataclasses.replace(S.load(name), horizon_s=3.0)
            base = Params(g=sc.g_mps2)
            jobs = [(c, "flexible", base) for c in sc.controllers]
            if sc.rigid_stiffness_factor:
                f = sc.rigid_stiffness_factor
                jobs.append(("lqr_ki", "rigid", base.replace(kb=base.kb * f, bs=base.bs * f)))
            for controller, variant, params in jobs:
                a = S.run_closed_loop(plant, sc, controller, params, variant, engine="python")
                b = S.run_closed_loop(plant, sc, controller, params, variant, engine="native")
                assert (a.label, a.controller, a.variant) == (b.label, b.controller, b.variant)
                assert np.array_equal(a.x, b.x) and np.array_equal(a.u_a, b.u_a), (name, controller, variant)
                assert np.array_equal(a.t_s, b.t_s) and a.energy == b.energy
                ran += 1
    assert ran >= 6
    # the negative control: numpy's grouping matters (the plain sum of K_I z differs from numpy's for about a
    # quarter of random z), so the bit-for-bit check above can fail; the fused form the engine uses (exact
    # rational arithmetic for the fused multiply-add) is numpy's every time
    from fractions import Fraction

    g = S.gains_for(S.load("fixed-point"), "lqr_ki", Params(g=9.8))
    rng = np.random.default_rng(0)
    plain_differs = 0
    for z in rng.normal(size=(200, 2)) * 0.03:
        ref = g.k_i @ z
        for j in range(2):
            plain_differs += (g.k_i[j, 0] * z[0] + g.k_i[j, 1] * z[1]) != ref[j]
            assert float(Fraction(g.k_i[j, 0]) * Fraction(z[0]) + Fraction(g.k_i[j, 1] * z[1])) == ref[j]
    assert plain_differs > 20


def test_a_streamed_run_keeps_the_metrics_in_constant_memory():
    """Without keep_rows the engine's rows go through rings: the final errors, the energy, the peak currents,
    the ticks and the tick a run diverges at are the stored run's; the RMSE within 1e-12 relative (summed a
    chunk at a time). The memory numpy allocates (tracemalloc's peak) is the same for 4 s and for 40 s,
    while the stored run's grows tenfold: the negative control."""
    import tracemalloc

    from firmware_model.firmware import FirmwareConfig

    table = G.quantize(K_AUG, "q31")
    with PlantFMU(fmi_version=3) as plant:
        for name, latency, diverges in (("vibration", 2.6, False), ("fixed-point", 31.0, False),
                                        ("fixed-point", 55.0, True)):
            sc = dataclasses.replace(S.load(name), horizon_s=6.0)
            spec = RunSpec(sc, table, FirmwareConfig(fmt="q31", latency_ticks=latency), "c")
            kept, _ = run_spec(spec, plant)
            streamed, _ = run_spec(spec, plant, keep_rows=False)
            assert (kept.diverged_at_s is not None) == diverges and kept.diverged_at_s == streamed.diverged_at_s
            assert streamed.codes is None and streamed.run.ticks == len(kept.codes)
            ma, mb = kept.run.metrics(), streamed.run.metrics()
            assert ma["final_abs_error"] == mb["final_abs_error"]
            assert all(abs(ma["rmse"][k] - mb["rmse"][k]) <= 1e-12 * ma["rmse"][k] for k in ma["rmse"])
            assert np.array_equal(np.max(np.abs(kept.run.u_a), axis=0), streamed.run.peak_current_a)
            ea, eb = kept.run.energy, streamed.run.energy
            assert all(ea[k] == eb[k] or (np.isnan(ea[k]) and np.isnan(eb[k])) for k in ea)
            ref = S.run_closed_loop(plant, sc, "lqr_ki", plant_params(spec, None), engine="native")
            ref_s = S.run_closed_loop(plant, sc, "lqr_ki", plant_params(spec, None), engine="native", keep_rows=False)
            assert ref.metrics()["final_abs_error"] == ref_s.metrics()["final_abs_error"] and ref.energy == ref_s.energy

        def peak(horizon_s, keep):
            sc = dataclasses.replace(S.load("fixed-point"), horizon_s=horizon_s)
            spec = RunSpec(sc, table, FirmwareConfig(fmt="q31"), "c")
            tracemalloc.start()
            run_spec(spec, plant, keep_rows=keep)
            S.run_closed_loop(plant, sc, "lqr_ki", plant_params(spec, None), engine="native", keep_rows=keep)
            _, top = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            return top

        short, long = peak(4.0, False), peak(40.0, False)
        assert long < 1.1 * short + 100_000, (short, long)
        kept_short, kept_long = peak(4.0, True), peak(40.0, True)
        assert kept_long > 5 * kept_short and kept_long > 5 * long, (kept_short, kept_long, long)
