"""The paper's scenarios: Table 2 reproduced, files written, bad input named."""

import json

import pytest

from hil.design import paper
from hil.engine import scenario as S


@pytest.fixture(scope="module")
def fixed_point():
    return S.run(S.load("fixed-point"))


def test_table2_reproduced_to_the_printed_digits(fixed_point):
    """The paper's Table 2 'RMSE' is the final absolute error at 20 s (g = 9.8):
    every printed value to 1.5e-6 (its last digit)."""
    m = fixed_point.rmse_table()
    for ctrl, row in paper.TABLE2.items():
        for el, want in row.items():
            assert m[ctrl]["final_abs_error"][el] == pytest.approx(want, abs=1.5e-6), (ctrl, el)


def test_rmse_is_that_of_the_stiff_solver_s_trajectory(fixed_point):
    """The RMSE the scenario reports is sqrt(mean(e^2)) of its own trajectory,
    and over the first 2 s (where the error is made: the links start at rest,
    pi/2 and 0 from their set points) that trajectory is scipy Radau's of
    the same equations under the same sampled law, within 1e-6 rad, so the
    RMSE over that window agrees with Radau's to 1e-6."""
    import dataclasses

    import numpy as np

    from plant_fmu.reference import Params
    from test_plant_accuracy import radau_closed_loop

    run = fixed_point.runs["lqr_ki"]
    e = run.errors()
    assert fixed_point.rmse_table()["lqr_ki"]["rmse"]["link1"] == pytest.approx(np.sqrt(np.mean(e[:, 0] ** 2)))
    sc = dataclasses.replace(fixed_point.scenario, horizon_s=2.0)
    params = Params(g=sc.g_mps2)
    ref = radau_closed_loop(params, sc, S.gains_for(sc, "lqr_ki", params))
    desired = np.asarray(sc.desired_state)
    n = ref.shape[0]
    for i in (0, 2):
        rmse_ref = np.sqrt(np.mean((ref[:, i] - desired[i]) ** 2))
        rmse_run = np.sqrt(np.mean((run.x[:n, i] - desired[i]) ** 2))
        assert rmse_run == pytest.approx(rmse_ref, abs=1e-6)
    assert np.sqrt(np.mean((ref[:, 0] - desired[0]) ** 2)) > 0.3  # the window holds the transient from pi/2 off


def test_vibration_and_energy_run_and_report(tmp_path):
    from hil import outputs
    from hil.engine import report

    res = S.run(S.load("energy"))
    e = res.energy_table()
    assert set(e) >= {"flexible", "rigid", "saving_percent"}
    assert e["flexible"]["total"] == pytest.approx(e["flexible"]["motor1"] + e["flexible"]["motor2"])
    files = report.write_csv(res, tmp_path) + report.write_plots(res, tmp_path)
    assert (tmp_path / "lqr_ki_rigid.csv").exists() and (tmp_path / "energy.png").exists()
    assert all(p.stat().st_size > 0 for p in files)
    import csv
    rows = list(csv.DictReader(open(tmp_path / "lqr_ki.csv")))
    assert len(rows) == 20001 and float(rows[-1]["t_s"]) == pytest.approx(20.0)
    assert "Table 4" in report.format_tables(res)
    json.dumps(outputs.json_safe(res.to_json()))


@pytest.mark.parametrize("text,field", [
    ('name = "x"\ntitle = "t"\nhorizon_s = -1\n[desired]\ntheta1_rad = 0\ntheta2_rad = 0\n', "horizon_s"),
    ('name = "x"\ntitle = "t"\nhorizon_s = 1\n[desired]\ntheta1_rad = "pi/x"\ntheta2_rad = 0\n',
     "desired.theta1_rad"),
    ('name = "x"\ntitle = "t"\nhorizon_s = 1\ncontrollers = ["pid"]\n[desired]\ntheta1_rad = 0\ntheta2_rad = 0\n',
     "controllers"),
    ('name = "x"\ntitle = "t"\nhorizon_s = 1\n[desired]\ntheta1_rad = 0\ntheta2_rad = 0\n[disturbance]\n'
     'mode = "shake"\n', "disturbance.mode"),
    ('name = "x"\ntitle = "t"\nhorizon_s = 1\nhorizn = 2\n[desired]\ntheta1_rad = 0\ntheta2_rad = 0\n', "horizn"),
])
def test_bad_scenario_names_file_and_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(S.ScenarioError) as e:
        S.load(p)
    assert str(p) in str(e.value) and f"'{field}'" in str(e.value)


def test_angles_parse():
    assert S.parse_angle("pi/2", "x") == pytest.approx(1.5707963267948966)
    assert S.parse_angle("-3*pi/4", "x") == pytest.approx(-2.356194490192345)
    assert S.parse_angle(0.5, "x") == 0.5
