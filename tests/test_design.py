"""Linearisation and design against the paper's appendix and Tables 1 and 5."""

import math

import numpy as np
import pytest

from hil.design import lqr as design

from hil.design import paper


def test_linearisation_reproduces_appendix_a_and_b_within_0_1_percent():
    a, b = design.linear_model()
    big = np.abs(paper.A_APPENDIX) > 1
    rel = np.abs(a[big] - paper.A_APPENDIX[big]) / np.abs(paper.A_APPENDIX[big])
    assert rel.max() <= 1e-3, rel.max()
    # small entries: exactly the structural zeros and ones
    assert np.allclose(a[~big], paper.A_APPENDIX[~big], atol=1e-6)
    assert np.allclose(b, paper.B_APPENDIX, rtol=1e-3)


def _match_poles(got, want):
    got = list(got)
    pairs = []
    for w in want:
        i = int(np.argmin([abs(g - w) for g in got]))
        pairs.append((got.pop(i), w))
    return pairs


def test_appendix_gains_give_table5_poles_within_0_5_percent():
    d = design.paper_design()
    for g, w in _match_poles(d.poles(), paper.TABLE5_POLES):
        assert abs(g - w) <= 5e-3 * abs(w), (g, w)


def test_default_q_design_reproduces_appendix_gains():
    d = design.design_lqr_ki()
    k_paper = paper.K_AUG
    rel = np.abs(d.k_aug - k_paper) / np.abs(k_paper)
    rel[0, 8 + paper.K_I_TYPO_INDEX[1]] = 0.0  # the printed typo, checked below
    assert rel.max() <= 5e-3, rel.max()
    assert d.k_i[paper.K_I_TYPO_INDEX] == pytest.approx(-224.28, abs=0.01)


def test_printed_q_does_not_give_printed_gains():
    """MODEL.md: the printed Q is not the Q behind the printed K (kept honest)."""
    d = design.design_lqr_ki(q=paper.Q_PRINTED)
    assert np.abs(d.k_lqr - paper.K_LQR).max() > 1.0


def test_design_agrees_with_scipy_riccati():
    from scipy.linalg import solve_continuous_are

    a, b = design.augment(*design.linear_model())
    p = solve_continuous_are(a, b, paper.Q_MODEL, paper.R)
    k = np.linalg.solve(paper.R, b.T @ p)
    assert np.allclose(design.design_lqr_ki().k_aug, k, rtol=1e-6, atol=1e-9)


def test_lqr_only_design_is_stable():
    d = design.design_lqr_ki(integral=False)
    assert d.k_i is None and d.k_lqr.shape == (2, 8)
    assert np.all(d.poles().real < 0)


@pytest.mark.parametrize("row", range(5))
def test_table1_open_loop_margins(row):
    """Table 1 under the loop stated in docs/explanation/reproduction.md: 0.05 dB / 0.05 deg,
    except link 2 at [pi/2, 0], which no crossover of that loop gives."""
    pt, p1, p2, _ = paper.TABLE1[row]
    m = design.open_loop_margins(*pt)
    for link, (gm, pm) in (("link1", p1), ("link2", p2)):
        if row == 3 and link == "link2":
            assert m[link]["gain_margin_db"] == pytest.approx(131.08, abs=0.05)  # not -17.48
            assert m[link]["phase_margin_deg"] == pytest.approx(pm, abs=0.05)
            continue
        assert m[link]["gain_margin_db"] == pytest.approx(gm, abs=0.05)
        if math.isinf(pm):
            assert math.isinf(m[link]["phase_margin_deg"])
        else:
            assert m[link]["phase_margin_deg"] == pytest.approx(pm, abs=0.05)


def test_bad_weights_are_rejected():
    with pytest.raises(ValueError, match="Q must be 10x10"):
        design.design_lqr_ki(q=np.eye(8))
    with pytest.raises(ValueError, match="R must be positive definite"):
        design.design_lqr_ki(r=np.zeros((2, 2)))
