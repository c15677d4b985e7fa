"""The FMU against an independent solution: scipy Radau (rtol 1e-7,
atol 1e-10; over 0.5 s of both scenarios its angles are within 4e-14 rad of
Radau's at rtol 1e-9, atol 1e-12, in 2.6 times fewer steps, and the FMU is
held to 1e-6 rad) on the numpy equations of plant_fmu/reference.py, both in closed
loop with the same 1 kHz zero-order-hold LQR-KI controller, each from its own
state (an open-loop replay of recorded currents would diverge around the
unstable operating point whatever the solver)."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_model.law import LqrKiLaw
from hil.engine import scenario as S
from plant_fmu.fmu import PlantFMU
from plant_fmu.reference import Params, derivatives

ANGLES = [0, 2, 4, 6]
RTOL, ATOL = 1e-7, 1e-10  # the reference's tolerances (the module's doc says why these)


def radau_closed_loop(params, scenario, gains):
    """The law on the (measured) state, scipy Radau over each tick; the
    scenario's disturbance as the FMU run sees it (measurement offset or base
    excitation)."""
    law = LqrKiLaw(gains.k_lqr, gains.k_i, S.desired_state(scenario.theta1_rad, scenario.theta2_rad),
                   scenario.period_s)
    x = np.asarray(scenario.x0, dtype=float)
    xs = [x]
    offset, base = scenario.disturbance_signals(scenario.n_steps)
    for k in range(scenario.n_steps):
        u = law.tick(x + offset[k] if offset is not None else x)
        sol = solve_ivp(lambda t, y: derivatives(params, y, u, base[k]), (0.0, scenario.period_s), x,
                        method="Radau", rtol=RTOL, atol=ATOL)
        assert sol.success, sol.message
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


# the plant's solver modes (docs/explanation/solver.md): the adaptive default, and 2 fixed steps a tick graded from 10 us
MODES = {"adaptive": {}, "2 graded steps": {"solver_substeps": 2.0, "solver_first_step": 1e-5}}


@pytest.mark.parametrize("scenario,horizon_s", [("fixed-point", 10.0), ("vibration", 3.0)])
def test_fmu_matches_radau_in_closed_loop(scenario, horizon_s):
    """10 s of 4.1, and 3 s of 4.2 with its vibration (bench/bench_solver.py
    runs 10 s of both), in both solver modes against one Radau loop."""
    sc = dataclasses.replace(S.load(scenario), horizon_s=horizon_s)
    params = Params(g=sc.g_mps2)
    gains = S.gains_for(sc, "lqr_ki", params)
    ref = radau_closed_loop(params, sc, gains)
    for mode, extra in MODES.items():
        with PlantFMU(fmi_version=3) as plant:
            run = S.run_closed_loop(plant, sc, "lqr_ki", dict(params.as_dict(), **extra), gains=gains)
            steps = plant.get(["solver_steps"])["solver_steps"]
        err = np.abs(run.x[:, ANGLES] - ref[:, ANGLES]).max()
        assert err <= 1e-6, f"{mode}: max angle error {err:.3g} rad"
        if extra:
            assert steps == 2 * sc.n_steps
    # and the run did go somewhere: the links reached their set points
    assert abs(run.x[-1, 0] - sc.theta1_rad) < 2e-2


def test_fmi2_and_fmi3_binaries_agree_bit_for_bit():
    sc = dataclasses.replace(S.load("vibration"), horizon_s=1.0)
    params = Params(g=sc.g_mps2)
    runs = []
    for v in (2, 3):
        with PlantFMU(fmi_version=v) as plant:
            runs.append(S.run_closed_loop(plant, sc, "lqr_ki", params))
    assert np.array_equal(runs[0].x, runs[1].x)


def test_stiff_rigid_variant_is_stable_at_1ms():
    """kb, bs x 1000 puts eigenvalues near -5e8 1/s; an explicit scheme would blow up."""
    sc = dataclasses.replace(S.load("fixed-point"), horizon_s=2.0)
    params = Params(g=sc.g_mps2, kb=4e5, bs=5.2e5)
    gains = S.gains_for(sc, "lqr_ki", Params(g=sc.g_mps2))
    with PlantFMU(fmi_version=3) as plant:
        run = S.run_closed_loop(plant, sc, "lqr_ki", params, gains=gains)
    short = dataclasses.replace(sc, horizon_s=0.2)
    ref = radau_closed_loop(params, short, gains)
    assert np.all(np.isfinite(run.x))
    assert np.abs(run.x[: len(ref), ANGLES] - ref[:, ANGLES]).max() <= 1e-6


@pytest.mark.parametrize("current_a", [0.0, 50.0])
def test_energy_outputs_follow_their_definitions(current_a):
    """torque_integral = sum |kt i| h exactly (ZOH); work = int tau omega dt
    from an independent Radau quadrature."""
    p = Params(g=9.8)
    h = 1e-3
    n = 300
    with PlantFMU(fmi_version=3, step_s=h) as plant:
        plant.reset(params=p)
        for k in range(n):
            plant.step(current_a * np.sin(10 * k * h), 0.5 * current_a)
        e = plant.get(["torque_integral1", "torque_integral2", "work1", "work2", "abs_work1"])
    us = [(current_a * np.sin(10 * k * h), 0.5 * current_a) for k in range(n)]
    assert e["torque_integral1"] == pytest.approx(sum(abs(p.kt * u[0]) * h for u in us), rel=1e-12, abs=1e-12)
    assert e["torque_integral2"] == pytest.approx(n * h * abs(p.kt * 0.5 * current_a), rel=1e-12, abs=1e-12)

    def rhs(t, y, u):
        dx = derivatives(p, y[:8], u)
        return np.concatenate([dx, [p.kt * u[0] * y[5], p.kt * u[1] * y[7], abs(p.kt * u[0] * y[5])]])

    y = np.zeros(11)
    for u in us:
        y = solve_ivp(rhs, (0, h), y, args=(u,), method="Radau", rtol=1e-10, atol=1e-13).y[:, -1]
    assert e["work1"] == pytest.approx(y[8], rel=1e-6, abs=1e-9)
    assert e["work2"] == pytest.approx(y[9], rel=1e-6, abs=1e-9)
    assert e["abs_work1"] == pytest.approx(y[10], rel=1e-3, abs=1e-9)
