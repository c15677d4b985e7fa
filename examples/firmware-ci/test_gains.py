"""The same gate in a firmware repository's own pytest suite: pytest collects
gains.hil.toml (one test a case), and these tests use the fixtures; the
requirement markers feed the same trace matrix as the cases' requirements
(pytest --hil-requirements requirements.toml)."""

import pytest



@pytest.mark.requirement("REQ-12")
def test_settles_at_the_firmware_latency(hil_lockstep):
    run = hil_lockstep(scenario="fixed-point", gains="gains.bin", horizon_s=5, latency_ms=2)
    run.settle("link1_error_rad", band=0.02, within_s=3, hold_s=1)
    assert run.margin("bound", signal="current1_a", limit=1500) > 100  # A of headroom to the driver's full scale


@pytest.mark.requirement("REQ-31")
def test_a_lost_encoder_burst_is_caught(hil_lockstep):
    run = hil_lockstep(gains="gains.bin", horizon_s=3, faults=["burst:id=FA_ENC_LINK,n=30,at_s=1"])
    run.response("fault_active", "safe", within_ms=10)
