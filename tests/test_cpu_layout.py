"""Where ``hil run --cpu-layout`` puts the rig's processes, and the helpers
it rests on, checked against what the kernel reports (/proc, the
scheduler's own calls), not against the code's own bookkeeping."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from hil.commands.run import cpu_layout
from hil.rig.plant import _off_the_tick
from hil.rig.process import device_interrupts, pin, quiet_cpu

#: /proc/interrupts as a 2-CPU guest shows it (the format of the kernel's show_interrupts: a header of CPU
#: columns, then one line per interrupt, numbered for devices and named for the CPUs' own)
INTERRUPTS = """\
            CPU0       CPU1
  24:          1          0  IO-APIC    5-edge      ACPI:Ged
  36:          0    2353310  PCI-MSIX-0000:00:02.0    1-edge      virtio1-req.0
  39:      96668          0  PCI-MSIX-0000:00:03.0    2-edge      virtio2-output.0
 NMI:          0          0  Non-maskable interrupts
 LOC:   17402447   18007895  Local timer interrupts
 RES:    7536450    7659628  Rescheduling interrupts
 ERR:          0
"""


def test_device_interrupts_counts_the_devices_lines_only(tmp_path):
    f = tmp_path / "interrupts"
    f.write_text(INTERRUPTS)
    assert device_interrupts(str(f)) == {0: 1 + 96668, 1: 2353310}  # the timer and the IPIs left out
    assert device_interrupts(str(tmp_path / "none")) == {}
    counts = device_interrupts()  # this host's: a count for every CPU it has online
    assert set(counts) >= set(os.sched_getaffinity(0)) and all(v >= 0 for v in counts.values())


def test_quiet_cpu_is_the_one_with_the_fewest_device_interrupts():
    assert quiet_cpu({0, 1}, {0: 97_000, 1: 2_353_000}) == 0
    assert quiet_cpu({0, 1}, {0: 2_353_000, 1: 97_000}) == 1  # the negative control: the counts decide
    assert quiet_cpu({2, 1, 3}, {1: 5, 2: 5, 3: 5}) == 1  # a tie: the lowest-numbered
    assert quiet_cpu({4, 5}, {}) == 4  # nothing known: the lowest-numbered


def test_the_shared_layout_puts_both_nodes_on_the_quiet_cpu():
    layout = cpu_layout("shared", 20, cpus={0, 1}, interrupts={0: 10, 1: 1000})
    assert layout.plant == ["--rt-priority", "20", "--cpu", "0"]
    assert layout.controller == ["--rt-priority", "21", "--cpu", "0"]  # a frame wakes it ahead of the plant's spin
    assert layout.capture == [] and layout.others == [1]  # the supervisor moves the capture and itself there
    moved = cpu_layout("shared", 20, cpus={0, 1}, interrupts={0: 1000, 1: 10})
    assert moved.plant[-1] == moved.controller[-1] == "1" and moved.others == [0]
    top = cpu_layout("shared", 99, cpus={0, 1})  # no priority past the top, and the controller still above
    assert (top.plant[1], top.controller[1]) == ("98", "99")
    assert cpu_layout("shared", 0, cpus={0, 1}).controller[1] == "0"  # normal scheduling stays normal
    assert cpu_layout("shared", 20, cpus={3}).others is None  # one CPU: nothing to share out
    pinned = cpu_layout("pinned", 20, cpus={0, 1})
    assert pinned.plant[-1] == "1" and pinned.controller[-1] == "0" and pinned.capture == ["--cpu", "0", "--nice", "10"]
    assert cpu_layout("none", 20, cpus={0, 1}).to_json() == {
        "mode": "none", "plant": ["--rt-priority", "20"], "controller": ["--rt-priority", "20"], "capture": [],
        "others": None}


def test_idle_poll_is_refused_with_the_shared_layout(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil", "run", "--idle", "poll", "--out", str(tmp_path / "rig")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--idle poll with --cpu-layout shared" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "rig").exists()


def _cpus_allowed(pid: int) -> dict[int, str]:
    """Per thread of ``pid``, the CPUs the kernel lets it run on (its status's Cpus_allowed_list)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        for line in open(f"/proc/{pid}/task/{tid}/status"):
            if line.startswith("Cpus_allowed_list:"):
                out[int(tid)] = line.split(":", 1)[1].strip()
    return out


def test_pin_moves_every_thread_of_a_process():
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: nothing to move a process to")
    code = ("import threading, time, sys; t = threading.Thread(target=time.sleep, args=(30,), daemon=True); "
            "t.start(); print('go', flush=True); sys.stdin.read()")
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "go"
        os.sched_setaffinity(p.pid, {cpus[0]})  # the negative control: the call moves one thread, not its thread
        before = _cpus_allowed(p.pid)
        assert len(before) == 2 and before[p.pid] == str(cpus[0])
        assert sorted(before.values()) != [str(cpus[0])] * 2
        assert pin(p.pid, {cpus[-1]})
        assert sorted(_cpus_allowed(p.pid).values()) == [str(cpus[-1])] * 2
    finally:
        p.stdin.close()
        p.wait(10)
    assert not pin(p.pid, {cpus[0]})  # gone: said, not raised


def _in_thread(setup):
    """Run ``setup`` then :func:`_off_the_tick` in a new thread; its policy and CPUs after (or "refused")."""
    got = {}

    def body():
        try:
            setup()
        except PermissionError:
            got["refused"] = True
            return
        _off_the_tick()
        got["policy"], got["cpus"] = os.sched_getscheduler(0), os.sched_getaffinity(0)

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    return got


def test_the_tick_logs_writer_leaves_the_plants_priority_and_cpu(monkeypatch):
    from hil.rig import process

    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: the writer has nowhere else to go")

    def as_the_plant():  # what set_realtime gives the plant's main thread, which the writer inherits
        os.sched_setaffinity(0, {cpus[0]})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))

    monkeypatch.setattr(process, "_CPUS_BEFORE_PINNING", set(cpus))
    got = _in_thread(as_the_plant)
    if got.get("refused"):
        pytest.skip("SCHED_FIFO refused here")
    assert got == {"policy": os.SCHED_OTHER, "cpus": set(cpus) - {cpus[0]}}  # never past the CPUs it was given
    # the negative control: a plant neither pinned nor real-time leaves its writer as it is
    monkeypatch.setattr(process, "_CPUS_BEFORE_PINNING", None)
    assert _in_thread(lambda: None) == {"policy": os.SCHED_OTHER, "cpus": set(cpus)}
