"""What the rig says about the host and about itself: stolen time read from
a /proc/stat of known content, stalls matched to the windows where time was
stolen, the verdict rule (pass, not clean, failed) on summaries built by
hand, and the figures of a real short run against its own ticks.csv."""

import csv
import json
import subprocess

import pytest

from conftest import hil_run_argv
from hil.rig import host
from hil.rig import summary as R


def test_steal_is_the_eighth_value_of_the_cpu_line(tmp_path):
    """proc(5): user nice system idle iowait irq softirq steal; the kernel's time is system + irq + softirq."""
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 2 30 4000 5 7 6 450 0 0\ncpu0 50 1 15 2000 2 0 3 225 0 0\n")
    tick = host._clock_ticks_s()
    assert host.read_cpu_s(str(stat)) == pytest.approx((450 * tick, (30 + 7 + 6) * tick))
    stat.write_text("cpu  100 2 30 4000\n")  # a kernel without the field
    assert host.read_cpu_s(str(stat)) is None
    assert host.read_cpu_s(str(tmp_path / "missing")) is None


def test_stalls_are_matched_to_the_windows_with_stolen_time():
    m = host.StealMonitor()
    # windows of 100 ms: 0.3 s stolen in [10.2, 10.3], none elsewhere
    m.samples = [(10.0, 5.0, 1.0), (10.1, 5.0, 1.01), (10.2, 5.0, 1.02), (10.3, 5.3, 1.03), (10.4, 5.3, 1.5)]
    assert m.stolen_during(10.25, 10.26) == pytest.approx(0.3)
    assert m.stolen_during(10.05, 10.15) == 0
    r = m.report(cpus=2, own_kernel_s=0.02)
    assert r["steal_s"] == pytest.approx(0.3) and r["wall_s"] == pytest.approx(0.4)
    assert r["kernel_s"] == pytest.approx(0.5) and r["others_kernel_s"] == pytest.approx(0.48)
    assert r["steal_percent"] == pytest.approx(100 * 0.3 / 0.4 / 2) and r["worst_window_percent"] == 150.0
    v = host.verdict(r, [{"tick": 3, "t_s": 10.25, "late_us": 3000, "in_steal": True}],
                     {"plant": {"major_page_faults": 0}})
    assert v["interfered"] and "0.30 s of CPU" in v["why"][0] and v["stalls_in_steal_windows"] == 1
    assert "the kernel ran 0.48 s for other processes" in v["why"][1]  # over 0.2 s and 10 % of 2 CPUs x 0.4 s
    # under every mark: 20 ms and 1 % of 2 CPUs over 0.4 s = 8 ms of steal; 0.2 s of kernel time for others
    quiet = {**r, "steal_s": 0.004, "others_kernel_s": 0.05}
    assert not host.verdict(quiet, [], {})["interfered"]
    faults = host.verdict(quiet, [], {"controller": {"major_page_faults": 3}})
    assert faults["interfered"] and "controller (3)" in faults["why"][0]


class _Config:
    period_s = 0.001
    latency_ticks = 1.0
    command_timeout_ticks = 20


def _summary(**changes):
    s = {"completed": True, "reason": None, "lockstep": {"link_within_10_percent": True,
                                                         "difference_percent": {"link1": 1.0, "link2": 2.0}},
         "watchdogs": {"controller_safe_entries": 0, "command_timeouts": 0}, "faults": {"plant": [], "controller": [],
                                                                                         "nodes": []},
         "command_age_ticks": {"median": 1.0}, "host": {"interfered": False, "why": []}}
    s.update(changes)
    return s


def _proc_stat() -> list[int]:
    with open("/proc/stat") as f:
        return [int(x) for x in f.readline().split()[1:9]]


def test_the_verdict_rule():
    assert R.verdict(_summary(), _Config) == {"status": "pass", "findings": [], "exit_code": 0}
    v = R.verdict(_summary(completed=False, reason="plant died"), _Config)
    assert v == {"status": "failed", "findings": ["plant died"], "exit_code": 1}
    off = {"link_within_10_percent": False, "difference_percent": {"link1": 24.0, "link2": 22.0}}
    v = R.verdict(_summary(lockstep=off), _Config)
    assert v["exit_code"] == 3 and "24.0 % away from lock-step" in v["findings"][0]
    safe = {"controller_safe_entries": 4, "controller_joint_faults": 4, "command_timeouts": 0}
    v = R.verdict(_summary(watchdogs=safe), _Config)
    assert v["exit_code"] == 3 and "safe state 4 times with no fault injected (4 by the joint check" in v["findings"][0]
    injected = {"plant": [{"fault": "drop:p=0.1", "injected": 12}], "controller": [], "nodes": []}
    assert R.verdict(_summary(watchdogs=safe, faults=injected), _Config)["exit_code"] == 0
    slow = R.verdict(_summary(watchdogs=safe, command_age_ticks={"median": 7.0}), _Config)
    assert slow["findings"][0].startswith("the transport is too slow for 1000 Hz: commands came back 7 ticks")
    assert len(slow["findings"]) == 2  # the transport first, then the safe state it caused
    assert R.verdict(_summary(command_age_ticks={"median": 4.0}), _Config)["exit_code"] == 0  # 1 + 1 + 2 allowed
    held_up = R.verdict(_summary(watchdogs={"command_timeouts": 1}, controller={"worst_answer_lag_ms": 31.0}),
                        _Config)
    assert held_up["findings"] == ["the plant's command timeout zeroed the drivers 1 times with no fault injected "
                                   "(the controller answered a tick frame as late as 31.0 ms after it arrived: its "
                                   "process was held up)"]
    on_time = R.verdict(_summary(watchdogs={"command_timeouts": 1}, controller={"worst_answer_lag_ms": 3.0}), _Config)
    assert "held up" not in on_time["findings"][0]  # under the 20 ticks of the timeout: not the controller's doing
    hosted = R.verdict(_summary(watchdogs=safe, host={"interfered": True, "why": ["the hypervisor took 4.5 s"]}),
                       _Config)
    assert hosted["findings"][-1].startswith("the host took the time: the hypervisor took 4.5 s")


def test_a_short_run_reports_its_host_and_its_stalls(tmp_path):
    """2 s on the rig: the summary's stalls are exactly the ticks of ticks.csv
    that started 1 ms or more late, its first line is the verdict, and the
    exit code is the verdict's."""
    out = tmp_path / "rig"
    before = _proc_stat()
    r = subprocess.run([*hil_run_argv(), "--duration", "2", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=120)
    after = _proc_stat()
    s = json.loads((out / "summary.json").read_text())
    assert r.returncode == s["verdict"]["exit_code"] in (0, 3), r.stderr[-2000:]
    with open(out / "ticks.csv") as f:
        late = [int(row["tick"]) for row in csv.DictReader(f) if float(row["lateness_us"]) >= 1000.0]
    assert [st["tick"] for st in s["host"]["stalls"]] == late
    steal = s["host"]["steal"]
    assert steal["available"] and steal["steal_s"] >= 0 and 1.5 < steal["wall_s"] < 60
    for node in ("plant", "controller"):
        assert set(s["host"]["nodes"][node]) == {"major_page_faults", "involuntary_switches", "voluntary_switches",
                                                 "system_s"}
    # the monitor's windows lie inside the test's own reading of /proc/stat around the run (one jiffy of slack a side)
    tick = host._clock_ticks_s()
    assert 0 <= steal["steal_s"] <= (after[7] - before[7]) * tick + 2 * tick
    assert 0 < steal["kernel_s"] <= sum(after[i] - before[i] for i in (2, 5, 6)) * tick + 2 * tick
    assert steal["others_kernel_s"] >= 0
    first = (out / "summary.txt").read_text().splitlines()[0]
    assert first.startswith({"pass": "PASS", "not clean": "NOT A CLEAN PASS"}[s["verdict"]["status"]])
