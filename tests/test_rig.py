"""The rig: a short real-time run of the three processes over the default
transport, checked against the same scenario in lock-step (the capture's
own files and their readers: tests/test_capture.py). Wall-clock runs are few and short; their timing is reported, not
asserted (docs/PERFORMANCE.md has the figures)."""

import json
import os
import pathlib
import subprocess
import sys

import can
import pytest
from conftest import capture_frames, free_port, hil_run_argv, off_host_bytes, uplinked

from bus import capture as C
from bus import frames as F

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONTRACT = F.Contract()


def _completed(code: int, s: dict, stderr: str) -> None:
    """A rig run completed, and its exit code is its verdict's: 0 a clean pass, or 3, completed but not a clean
    pass (this host's timing on a busy machine; the verdict's findings say why)."""
    assert s["completed"] and code == s["verdict"]["exit_code"] in (0, 3), (code, s["verdict"], stderr[-2000:])


def _command_gap_and_zero_syncs(log: pathlib.Path) -> tuple[float, int]:
    """From a capture, by python-can's reader and cantools: the longest silence between two FA_CMD frames (ms)
    and the FA_SYNC frames that say the drivers output zero (cmd_age 255) once one said they output a command."""
    f = capture_frames(log, "FA_SYNC", "FA_CMD")
    cmd_t = [t for t, _ in f["FA_CMD"]]
    zero, commanded = 0, False
    for _, sig in f["FA_SYNC"]:
        at_zero = sig["cmd_age"] == 255
        zero += at_zero and commanded
        commanded = commanded or not at_zero
    assert len(cmd_t) > 100, f"{log}: {len(cmd_t)} FA_CMD frames"
    return max(b - a for a, b in zip(cmd_t, cmd_t[1:])) * 1e3, zero


def _children_with(marker: str) -> list[int]:
    pids = []
    for d in pathlib.Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker in (d / "cmdline").read_bytes().decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def test_hil_run_three_processes_agree_with_lockstep(tmp_path):
    """3 s of scenario 4.2 on the rig (plant, controller, capture as separate
    processes over udp_multicast on this host): it completes, its summary has
    the keys scripts rely on, the capture saw every tick, the link RMSE is
    within 10 % of the lock-step run at the rig's median latency, no frame
    left the host and no process outlived the run. The folder held symbolic
    links under the names the run writes: the files they point to are left
    as they were."""
    out = tmp_path / "rig"
    out.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    names = ("capture.log", "capture.asc", "capture.blf", "capture.csv", "plant.stderr", "ticks.csv", "summary.txt",
             "summary.json", ".lock")
    for name in names:
        (outside / name).write_text("keep me\n")
        (out / name).symlink_to(outside / name)
    # in a network namespace with an uplink of its own: what the run sends off the host is counted there
    r = subprocess.run(uplinked([*hil_run_argv(), "--duration", "3", "--out", str(out), "--json"]),
                       capture_output=True, text=True, timeout=120)
    s = json.loads((out / "summary.json").read_text())
    _completed(r.returncode, s, r.stderr)
    assert s == json.loads(r.stdout)
    assert s["completed"] and s["ticks"] == 3000
    for key in ("tick_lateness_us", "latency_us"):
        assert {"p50", "p99", "max"} <= set(s[key]) and s[key]["p50"] is not None
    assert isinstance(s["overruns"], int) and 0 < s["bus_load_percent"] < s["bus_load_worst_case_percent"]
    assert s["frames"][F.SYNC]["captured"] == 3000 and s["frames"][F.SYNC]["lost"] == 0
    assert s["frames"][F.CMD]["captured"] >= 2900 and s["frames"][F.CMD]["bad_crc"] == 0
    ls = s["lockstep"]
    assert ls["link_within_10_percent"], ls
    for el in ("link1", "link2"):
        assert abs(s["rmse"][el] - ls["rmse"][el]) <= 0.10 * ls["rmse"][el]
    for name in ("capture.log", "capture.asc", "capture.blf", "capture.csv", "ticks.csv", "rig.png", "summary.txt"):
        assert (out / name).stat().st_size > 0, name
    # a bench rig's XCP slave is open, and its summary says so
    assert s["controller"]["xcp_protection"] == "open" and "XCP slave: open" in (out / "summary.txt").read_text()
    assert len(C.read(out / "capture.blf")) == s["frames_total"]
    assert _mf4_matches_the_csv(out) == s["frames_total"] == _mf4_matches_the_blf_in_a_second_reader(out)
    # the default --cpu-layout shared: both nodes on one CPU (the controller a priority above the plant), the
    # rest of the run on the others, no keepers
    sched, cpus = s["scheduling"], sorted(os.sched_getaffinity(0))
    assert sched["idle"] == {"mode": "halt", "keepers": []}
    layout, reached = sched["layout"], 0
    assert layout["mode"] == ("shared" if len(cpus) >= 2 else "none"), layout
    if len(cpus) >= 2:
        rig = int(layout["plant"][layout["plant"].index("--cpu") + 1])
        assert layout["others"] == [c for c in cpus if c != rig]
        assert sched["plant"].startswith(f"CPU {rig}, SCHED_FIFO 20") and \
            sched["controller"].startswith(f"CPU {rig}, SCHED_FIFO 21"), sched
        assert f"the rest on CPU {', '.join(map(str, layout['others']))}" in (out / "summary.txt").read_text()
        reached += 1
    assert reached == (len(cpus) >= 2)
    assert _children_with(str(out)) == []
    assert off_host_bytes(r.stderr) == 0
    assert not any(p.name.startswith(".") for p in out.iterdir())  # no temporary files left
    for name in names:
        assert (outside / name).read_text() == "keep me\n", name
        assert name == ".lock" or not (out / name).is_symlink(), name


def test_hil_run_refuses_bad_options(tmp_path):
    for args, what in ((["--duration", "0"], "--duration"), (["--bitrate", "5"], "--bitrate"),
                       (["--gains", str(tmp_path / "none.bin")], "none.bin"),
                       (["--out", __file__], "not a folder")):
        r = subprocess.run([*hil_run_argv(), *args], capture_output=True, text=True, timeout=60,
                           env=dict(os.environ))
        assert r.returncode == 2 and what in r.stderr, (args, r.stderr)


def _tcp_listeners(port: int) -> list[str]:
    """Local addresses listening on ``port`` (IPv4 and IPv6), from /proc/net/tcp*."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            local, state = ln.split()[1], ln.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:  # LISTEN
                out.append(addr)
    return out


def test_remote_server_listens_on_loopback_only():
    import threading

    from bus import remote

    stop, ready = threading.Event(), threading.Event()
    port = free_port()
    t = threading.Thread(target=remote.serve, args=("127.0.0.1", port, ready.set, stop), daemon=True)
    t.start()
    try:
        assert ready.wait(5)
        assert _tcp_listeners(port) == ["0100007F"]  # 127.0.0.1, nothing on 0.0.0.0
        bus_a = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        bus_b = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        fid, data = CONTRACT.encode(F.SYNC, {"rates": 0, "drive": 0, "tick": 9, "cmd_age": F.CMD_AGE_UNKNOWN}, 9)
        bus_a.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        m = bus_b.recv(2.0)
        assert m is not None and CONTRACT.decode(m.arbitration_id, bytes(m.data))[1]["tick"] == 9
        bus_a.shutdown()
        bus_b.shutdown()
    finally:
        stop.set()
        t.join(5)
    assert remote.address(None) == ("127.0.0.1", 54701)
    with pytest.raises(ValueError, match="ws://"):
        remote.address("tcp://x")


def test_hil_run_over_python_can_remote(tmp_path):
    """hil run starts the python-can-remote server, the nodes meet there, and
    it is stopped with them. Timing over websockets is looser: the run
    completes and the capture sees the ticks; where the commands come back
    later than the firmware allows (a busy host: a median of 7 ticks and
    safe-state entries by the joint check were seen with two busy processes
    beside it), the verdict says the transport is too slow before anything
    else, and the exit code is 3, not a pass. With a file being written
    beside it as well, commands came back a median of 34 ticks late and the
    loop, that late, diverged (twice in 20 runs): then the run fails (exit 1)
    and the verdict names the divergence and the slow transport as its cause."""
    out = tmp_path / "remote"
    port = free_port()
    r = subprocess.run([*hil_run_argv(), "--interface", "remote", "--channel",
                        f"ws://127.0.0.1:{port}/", "--duration", "2", "--out", str(out), "--no-lockstep"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 1, 3), r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    v = s["verdict"]
    assert v["exit_code"] == r.returncode and (v["status"] == "pass") == (r.returncode == 0)
    assert s["bus"]["interface"] == "remote"
    median = s["command_age_ticks"]["median"]
    if r.returncode == 1:  # only as the slow transport's consequence: the loop diverged
        assert not s["completed"] and v["findings"][0].startswith("the arm diverged"), (v, r.stdout[:2000])
        assert median > 3 and v["findings"][1].startswith("the transport is too slow for 1000 Hz"), v
        assert r.stdout.splitlines()[0].startswith("FAILED")
    else:
        assert s["completed"]
        assert s["frames"][F.SYNC]["captured"] == 2000 and s["frames"][F.CMD]["captured"] > 1000
        if r.returncode == 0:
            assert v["findings"] == []
        if median > 3:  # latency 0 (the bus's own) + the tick it waits for + 2 of slack
            assert v["findings"][0].startswith("the transport is too slow for 1000 Hz"), v
        elif r.returncode == 3:
            assert s["watchdogs"]["controller_safe_entries"] or s["watchdogs"]["command_timeouts"], v
        assert r.stdout.splitlines()[0].startswith("PASS" if r.returncode == 0 else "NOT A CLEAN PASS")
    assert _children_with(str(out)) == [] and _tcp_listeners(port) == []


def _wait_for(path: pathlib.Path, timeout_s: float = 30.0) -> None:
    import time

    end = time.time() + timeout_s
    while time.time() < end and not path.exists():
        time.sleep(0.05)
    assert path.exists(), f"{path} did not appear"


def _wait_for_ticks(out: pathlib.Path, n: int = 500, timeout_s: float = 60.0) -> None:
    """Until the capture (flushed every 100 ms) holds n plant ticks: the rig is running."""
    import time

    end = time.time() + timeout_s
    while time.time() < end:
        try:
            if (out / "capture.csv").read_text().count(",FA_SYNC,") >= n:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"the rig in {out} did not tick {n} times within {timeout_s:g} s")


def test_sigterm_stops_the_rig_cleanly(tmp_path):
    """SIGTERM 2 s into a 30 s run: every node stops, the capture is complete
    and readable, the summary says the run did not complete and why, exit
    143 (128 + SIGTERM, as every command)."""
    import signal

    out = tmp_path / "stopped"
    p = subprocess.Popen([*hil_run_argv(), "--duration", "30", "--out", str(out), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "plant.stderr")
    _wait_for_ticks(out)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 143, stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "interrupted" in s["reason"]
    assert 0 < s["ticks"] < 30000 and s["frames"][F.SYNC]["captured"] == s["ticks"]
    assert len(C.read(out / "capture.blf")) == s["frames_total"] > 0  # the BLF writer was closed properly
    assert _children_with(str(out)) == []


def test_a_write_the_kernel_holds_up_never_holds_up_a_tick(tmp_path):
    """The plant's tick log into a pipe nobody reads yet (a write that blocks,
    as one throttled on a busy disk does for seconds): 2000 ticks of rows,
    more than the pipe holds, are logged and flushed without the tick loop
    waiting; once read, the pipe holds every row in order."""
    import threading
    import types

    import numpy as np

    from hil.rig.plant import RealTimeClock, TickLog

    clock = RealTimeClock(0.001, 2000)
    link = types.SimpleNamespace(command_age=np.zeros(2000, dtype=int))
    log = TickLog(tmp_path / "ticks.csv", clock, link, 100)
    r, w = os.pipe()
    log.file.close()
    log.file = os.fdopen(w, "w")
    ticked = threading.Event()

    def loop():
        for k in range(2000):
            log(k, np.zeros(8), (0.0, 0.0))  # with the write in the loop, this blocked at the 64 kB the pipe holds
        ticked.set()

    threading.Thread(target=loop, daemon=True).start()
    done = ticked.wait(60)  # a guard against a deadlock, not a time limit: the loop finishes or blocks for ever
    got = []
    reader = threading.Thread(target=lambda: got.append(os.fdopen(r).read()))
    reader.start()  # only now is the pipe read
    assert done, "the tick loop waited for the write"
    log.close()
    reader.join(30)
    rows = got[0].splitlines()
    assert len(got[0]) > 65536 and [int(x.split(",")[0]) for x in rows] == list(range(2000))


def test_ctrl_c_after_the_summary_leaves_nothing_behind(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) the
    moment the summary is written, while capture.mf4 is still being made
    from the BLF: exit 130, the summary kept, no capture.mf4 (it was not
    finished) and nothing in $TMPDIR (the MF4 writer's temporary files once
    stayed there)."""
    import signal
    import time

    out = tmp_path / "run"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # 6 s of frames: their MF4 takes longer to write (about 1.5 s) than the summary beside it, here or on a busy host
    p = subprocess.Popen([*hil_run_argv(), "--duration", "6", "--out", str(out), "--no-lockstep"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "TMPDIR": str(tmp)}, start_new_session=True)
    end = time.time() + 120
    while not (out / "summary.txt").exists():
        assert time.time() < end and p.poll() is None, "no summary"
        time.sleep(0.002)
    os.killpg(p.pid, signal.SIGINT)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in stderr, (p.returncode, stderr[-2000:])
    assert json.loads((out / "summary.json").read_text())["ticks"] == 6000
    assert not (out / "capture.mf4").exists()  # the interrupt came while it was made: what this test is about
    assert not any(n.startswith(".") for n in os.listdir(out))
    assert list(tmp.iterdir()) == []


def test_no_node_outlives_a_killed_supervisor(tmp_path):
    """SIGKILL to `hil run` 1 s into its ticks, which no handler can see: each
    node's stdin (hil/rig/process.py) ends with it, and the capture, the
    controller and the plant stop by themselves (the test waits for them up to
    60 s, a guard against a hang, not a figure: on a quiet host they are gone
    in well under a second), the capture closing its files (the BLF reads
    back whole). Nothing is left in the temporary folder either: the last node
    to stop removes the run's scratch folder, which the supervisor could not."""
    import signal
    import time

    out = tmp_path / "killed"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.Popen([*hil_run_argv(), "--duration", "30", "--out", str(out), "--quiet"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "TMPDIR": str(tmp)})
    _wait_for(out / "plant.stderr")
    _wait_for_ticks(out)
    assert len(_children_with(str(out))) >= 3
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    end = time.time() + 60
    while time.time() < end and _children_with(str(out)):
        time.sleep(0.05)
    assert _children_with(str(out)) == []
    assert len(C.read(out / "capture.blf")) > 500  # closed properly: every frame flushed
    assert list(tmp.iterdir()) == []
    # what a supervisor that could not finish leaves (docs/RELIABILITY.md): no MF4 and no summary, the BLF the
    # record, and a manifest that never says complete
    assert not (out / "capture.mf4").exists() and not (out / "summary.json").exists()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["completed"] is False and manifest["reason"] == "running" and manifest["finished"] is None


def test_a_dead_controller_is_named(tmp_path):
    """The controller killed 2 s into a run: the supervisor says so, stops the
    plant, keeps what was captured, exit 1."""
    import signal

    out = tmp_path / "dead"
    p = subprocess.Popen([*hil_run_argv(), "--duration", "30", "--out", str(out), "--idle", "halt"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "plant.stderr")
    _wait_for_ticks(out)
    ctrl = [pid for pid in _children_with(str(out / "controller.json"))]
    assert len(ctrl) == 1
    os.kill(ctrl[0], signal.SIGKILL)
    p.communicate(timeout=60)
    assert p.returncode == 1
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "controller died" in s["reason"]
    assert s["ticks"] > 0 and s["frames"][F.SYNC]["captured"] == s["ticks"]  # every tick up to the stop was kept
    assert s["scheduling"]["idle"] == {"mode": "halt", "keepers": []}
    assert _children_with(str(out)) == []


def _keeper(cpu: int):
    cmd = [sys.executable, "-m", "hil.rig.idle", "--cpu", str(cpu), "--ready", "--rig", "keeper-test"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "READY"
    return p


def _cpu_s(pid: int) -> float:
    """The CPU time (user + system) the kernel has charged to ``pid``, s."""
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _count_for(seconds: float, cpu: int, keeper: int, q) -> None:
    """Spin on ``cpu`` for ``seconds``; put (this process's CPU time, the keeper's over the same span)."""
    import time

    os.sched_setaffinity(0, {cpu})
    time.sleep(0.05)  # on the CPU now
    mine, theirs = time.process_time(), _cpu_s(keeper)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass
    q.put((time.process_time() - mine, _cpu_s(keeper) - theirs))


def _share_beside(cpu: int, keeper: int) -> tuple[float, float]:
    """(CPU s of a busy process on ``cpu``, CPU s the keeper took meanwhile), as the kernel charged them."""
    import multiprocessing as mp

    q = mp.get_context("spawn").Queue()
    w = mp.get_context("spawn").Process(target=_count_for, args=(1.0, cpu, keeper, q))
    w.start()
    got = q.get(timeout=60)
    w.join()
    return got


def test_an_idle_keeper_yields_its_cpu_and_never_outlives_its_parent():
    """``hil.rig.idle`` (``hil run --idle poll``): pinned to its CPU at
    SCHED_IDLE, as the kernel reports; beside a busy process on that CPU it
    takes next to none of it (the CPU time the kernel charged each, not a
    wall-clock rate: other load on the host changes both alike), where the
    same keeper at normal priority takes its share (the negative control);
    SIGTERM ends it with status 0 (3 for a CPU it could not keep, which it
    names), and orphaned it exits by itself."""
    import signal
    import time

    cpu = max(os.sched_getaffinity(0))
    p = _keeper(cpu)
    try:
        assert os.sched_getscheduler(p.pid) == os.SCHED_IDLE and os.sched_getaffinity(p.pid) == {cpu}
        busy_s, keeper_s = _share_beside(cpu, p.pid)
        assert busy_s >= 0.1, busy_s  # the busy process ran: the comparison below is not empty
        assert keeper_s <= 0.05 * busy_s + 0.02, (busy_s, keeper_s)  # 0.02: one clock tick of the kernel's count
        os.sched_setscheduler(p.pid, os.SCHED_OTHER, os.sched_param(0))
        busy_s, keeper_s = _share_beside(cpu, p.pid)
        assert keeper_s >= 0.25 * busy_s, (busy_s, keeper_s)  # at normal priority it would take about half
    finally:
        p.send_signal(signal.SIGCONT)
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
    bad = max(os.sched_getaffinity(0)) + 1000  # a CPU the OS refuses: it says so, waits, and ends with status 3
    p = _keeper(bad)
    p.send_signal(signal.SIGTERM)
    assert p.wait(10) == 3 and f"CPU {bad} not kept awake" in p.stderr.read()
    # its parent, a shell, lives 2 s: the keeper spins meanwhile, then must exit by itself
    cmd = [sys.executable, "-m", "hil.rig.idle", "--cpu", str(cpu), "--rig", "keeper-test"]
    sh = subprocess.Popen(["sh", "-c", " ".join(cmd) + " --parent $$ >/dev/null 2>&1 & echo $!; sleep 2"],
                          stdout=subprocess.PIPE, text=True)
    pid = int(sh.stdout.readline())
    end = time.time() + 10
    while time.time() < end and os.sched_getscheduler(pid) != os.SCHED_IDLE:
        time.sleep(0.02)
    assert os.sched_getscheduler(pid) == os.SCHED_IDLE and sh.poll() is None  # spinning, its parent alive
    sh.wait(10)
    end = time.time() + 10
    while time.time() < end and os.path.exists(f"/proc/{pid}") and "zombie" not in _state(pid):
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{pid}") or "zombie" in _state(pid), "an orphaned keeper kept spinning"


def _state(pid: int) -> str:
    try:
        return next(ln for ln in open(f"/proc/{pid}/status") if ln.startswith("State:")).lower()
    except (OSError, StopIteration):
        return "gone"


def test_a_lost_idle_keeper_is_reported_and_the_run_goes_on(tmp_path):
    """One keeper killed 1 s into a 3 s run: the run completes; the summary
    names the CPU that was no longer kept awake."""
    import signal

    out = tmp_path / "rig"
    # 6 s of frames: their MF4 takes longer to write (about 1.5 s) than the summary beside it, here or on a busy host
    p = subprocess.Popen([*hil_run_argv(), "--duration", "6", "--out", str(out), "--no-lockstep",
                          "--cpu-layout", "none", "--idle", "poll"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "plant.stderr")
    _wait_for_ticks(out)
    cpu = min(os.sched_getaffinity(0))
    keeper = [pid for pid in _children_with(str(out)) if "hil.rig.idle" in open(f"/proc/{pid}/cmdline").read()
              and f"--cpu\0{cpu}\0" in open(f"/proc/{pid}/cmdline").read()]
    assert len(keeper) == 1
    os.kill(keeper[0], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    s = json.loads((out / "summary.json").read_text())
    _completed(p.returncode, s, stderr)
    assert s["completed"]
    codes = {k["cpu"]: k["exit_code"] for k in s["scheduling"]["idle"]["keepers"]}
    assert sorted(codes) == sorted(os.sched_getaffinity(0))  # --idle poll: a keeper on every CPU
    assert codes[cpu] == -signal.SIGKILL and all(c == 0 for k, c in codes.items() if k != cpu)
    assert f"not kept awake: CPU {cpu}" in stdout
    assert _children_with(str(out)) == []


def test_faults_on_the_rig_are_survived_and_reported(tmp_path):
    """3 s on the rig with the controller process paused (SIGSTOP) for
    150 ms at 1 s and 2 % of the link-encoder frames dropped: the plant
    drives zero current once 20 ticks pass without a command, the
    controller runs lost ticks on held words, both recover and the run
    completes; the summary lists what was injected and what each watchdog did.
    Back from the pause the controller answers the ticks queued for it; the
    plant says in each FA_SYNC which command its drivers output (zero, then
    the late ones), and the joint check steps on those: the lateness is no
    joint fault. (It was 3 in 3 of 3 runs when the check assumed the
    latency, then 1 in 3 of 4 where the answers came back more than 126
    ticks late, beyond the check's history, and the model, started again in
    the recovery transient, was held against the words at once; held only
    after 64 ticks of tracking, 0 in 5 of 5 with answers 135-147 ticks late.)"""
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--json",
                        "--no-lockstep", "--fault", "pause:node=controller,at_s=1,for_ms=150",
                        "--fault", "drop:id=FA_ENC_LINK,p=0.02"], capture_output=True, text=True, timeout=120)
    s = json.loads((out / "summary.json").read_text())
    _completed(r.returncode, s, r.stderr)
    assert s["completed"]
    pause = s["faults"]["nodes"][0]
    assert pause["result"].startswith("SIGSTOP to controller") and 1.0 <= pause["done_at_s"]
    assert (pause["resumed_at_s"] - pause["done_at_s"]) * 1e3 >= 150, pause
    # the pause as the bus saw it, and what the plant said it did, from the capture (python-can's reader, cantools)
    gap_ms, zero_syncs = _command_gap_and_zero_syncs(out / "capture.log")
    dropped = {f["fault"]: f["injected"] for f in s["faults"]["plant"]}["drop:id=FA_ENC_LINK,p=0.02"]
    assert 20 < dropped < 110
    w = s["watchdogs"]
    # zero current from 20 ticks into the silence to the first command after it (the answers to the queued ticks):
    # the plant's count is its FA_SYNCs' (cmd_age 255), and the silence less the 20 ticks of the timeout
    assert w["command_timeouts"] == 1 and w["ticks_at_zero_current"] == zero_syncs, (w, zero_syncs)
    assert 150 <= gap_ms and abs(zero_syncs - (gap_ms - 20)) <= 3, (zero_syncs, gap_ms)
    assert w["controller_held_ticks"] >= dropped * 0.8
    assert w["controller_safe_entries"] == w["controller_joint_faults"] == 0
    # the pause, seen from the frames' arrival: the longest an answer waited is about the silence on the bus
    assert gap_ms - 5 <= s["controller"]["worst_answer_lag_ms"] <= gap_ms + 5, (s["controller"], gap_ms)
    assert s["frames"]["FA_ENC_LINK"]["captured"] == s["ticks"] - dropped  # the capture sees the bus as it was
    assert s["final_abs_error"]["link1"] < 0.05


def test_a_sensor_fault_on_the_rig_is_seen_by_the_joint_check(tmp_path):
    """3 s on the rig, link 2's encoder jumping by 50 counts at 1 s (within
    the speed allowance, so every frame is good): the controller process's
    joint check puts it in the safe state and it re-arms; the run completes
    and the summary counts it."""
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--json",
                        "--no-lockstep", "--fault", "encoder-jump:channel=2,counts=50,at_s=1"],
                       capture_output=True, text=True, timeout=120)
    s = json.loads((out / "summary.json").read_text())
    _completed(r.returncode, s, r.stderr)
    w = s["watchdogs"]
    assert s["completed"] and w["controller_joint_faults"] >= 1 and w["controller_safe_entries"] >= 1, w
    assert s["controller"]["mode"] == "run"


def test_current_sense_on_the_rig(tmp_path):
    """3 s on the rig with current sense: FA_DRIVE every tick in the capture,
    the worst-case load says so (FA_DRIVE's 115 bits a tick more than 51.5 %
    at 1 kHz, 1 Mbit/s), and a driver stuck for 50 ms is a drive fault of the
    controller process; the run completes."""
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--json",
                        "--no-lockstep", "--current-sense", "--fault", "driver-stuck:motor=1,code=200,at_s=1,for_ms=50"],
                       capture_output=True, text=True, timeout=120)
    s = json.loads((out / "summary.json").read_text())
    _completed(r.returncode, s, r.stderr)
    assert s["completed"] and s["frames"]["FA_DRIVE"]["captured"] == s["ticks"] == 3000
    assert s["bus_load_worst_case_percent"] == pytest.approx(52.5 + 11.5, abs=0.1)
    assert s["watchdogs"]["controller_drive_faults"] >= 1 and s["controller"]["mode"] == "run", s["watchdogs"]


def test_controller_heartbeat_loss_stops_the_rig(tmp_path):
    """The controller stops its heartbeat at 1 s but keeps commanding: the
    plant notices within 350 ms (plus a heartbeat period), stops, and `hil
    run` exits 1 naming it; the run folder keeps the capture and the
    per-tick log up to that point."""
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--json",
                        "--no-lockstep", "--fault", "heartbeat-stop:at_s=1"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "controller heartbeat lost" in s["reason"]
    lost = s["watchdogs"]["controller_heartbeat_lost"]
    assert 0.9 <= lost["last_heartbeat_s"] <= 1.01 and lost["detected_s"] - lost["last_heartbeat_s"] <= 0.36
    n = s["ticks"]
    assert 1250 <= n <= 1500
    rows = (out / "ticks.csv").read_text().splitlines()
    assert len(rows) == n + 1
    assert s["frames"]["FA_SYNC"]["captured"] >= n - 1


def test_a_restarted_transport_server_is_survived(tmp_path):
    """The python-can-remote server is stopped and started again 1 s into the
    run. No node crashes: each reconnects (its transport counts the outage
    and the frames it could not send). The outage outlasts the heartbeat
    timeout, so the plant stops the run and says why; the run folder is
    complete up to there and says it did not complete. The rig runs at
    200 Hz, a rate websockets carry here (commands 1 tick old): at 1 kHz
    they came back up to 180 ticks late and the arm, so late, diverged
    before the restart in 1 of 6 runs, which is test_hil_run_over_python_can_remote's
    case, not this one's."""
    out = tmp_path / "remote"
    port = free_port()
    r = subprocess.run([*hil_run_argv(), "--interface", "remote", "--channel",
                        f"ws://127.0.0.1:{port}/", "--duration", "3", "--period", "0.005", "--out", str(out),
                        "--no-lockstep", "--no-plot", "--fault", "restart-transport:at_s=1"],
                       capture_output=True, text=True, timeout=120)
    s = json.loads((out / "summary.json").read_text())
    assert s["faults"]["nodes"][0]["result"] == "restarted", s["faults"]
    plant, ctrl = (json.loads((out / f"{n}.json").read_text()) for n in ("plant", "controller"))
    # the controller saw the outage (its heartbeats did not get through); the plant did too, unless it stopped the
    # run for the lost heartbeat first: its sends went into the socket's buffer until then (with two busy processes
    # beside it, 3 of 3 runs: the plant stopped 0.37 s after the restart having seen no failed send)
    assert ctrl["transport"]["outages"] >= 1 and ctrl["transport"]["frames_dropped"] >= 1, ctrl["transport"]
    said = {k: plant.get(k) for k in ("ticks", "stopped", "diverged_at_s", "transport", "command_timeouts")}
    said["stderr"] = (out / "plant.stderr").read_text()[-1500:]
    assert plant["diverged_at_s"] is None, said  # the outage stops the run, not the arm
    if plant["transport"]["outages"] == 0:
        assert "heartbeat lost" in s["reason"] and plant["ticks"] < 600, (said, s["reason"])
    else:
        assert plant["transport"]["frames_dropped"] >= 1, plant["transport"]
    assert s["exit_codes"]["controller"] == 0 and s["exit_codes"]["capture"] == 0, s["exit_codes"]
    for name in ("plant", "controller", "capture"):
        assert "Traceback" not in (out / f"{name}.stderr").read_text(), name
    if r.returncode == 1:  # the usual case here: the server needs longer than 350 ms to come back
        assert "heartbeat lost" in s["reason"]
    else:
        assert r.returncode == 0 and s["completed"]
    m = json.loads((out / "manifest.json").read_text())
    assert m["completed"] is (r.returncode == 0) and "capture.log" in m["files"]
    # --no-plot: the summary is whole, without rig.png
    assert (out / "summary.txt").exists() and not (out / "rig.png").exists() and "rig.png" not in s["files"]
    assert _children_with(str(out)) == [] and _tcp_listeners(port) == []


def _mf4_matches_the_blf_in_a_second_reader(out: pathlib.Path) -> int:
    """capture.mf4 read by mdfreader (an MDF 4 implementation other than
    asammdf, which wrote it): frame for frame the BLF as python-can reads it,
    the same IDs, lengths and bytes, the times to the microsecond; returns
    the frames."""
    import mdfreader
    import numpy as np

    m = mdfreader.Mdf(str(out / "capture.mf4"))
    ids = np.asarray(m.get_channel_data("CAN_DataFrame.ID"))
    dlc = np.asarray(m.get_channel_data("CAN_DataFrame.DLC"))
    data = m.get_channel_data("CAN_DataFrame.DataBytes")
    t = np.asarray(m.get_channel_data("time"), dtype=float)
    blf = [f for f in can.BLFReader(str(out / "capture.blf")) if not f.is_error_frame]
    assert len(ids) == len(blf) > 0, (len(ids), len(blf))
    assert ids.tolist() == [f.arbitration_id for f in blf] and dlc.tolist() == [f.dlc for f in blf]
    assert [bytes(d)[:n] for d, n in zip(data, dlc)] == [bytes(f.data) for f in blf]
    blf_t = np.array([f.timestamp for f in blf])
    assert np.abs((t - t[0]) - (blf_t - blf_t[0])).max() < 2e-6
    return len(ids)


def _mf4_matches_the_csv(out: pathlib.Path, killed: bool = False) -> int:
    """capture.mf4 read by asammdf, decoded by its bus-logging extraction with
    the DBC: the FA_CMD codes and the FA_ENC_LINK counts, with their times,
    are capture.csv's (decoded here), all of them, or where the capture was
    ``killed`` all those up to the BLF's last flush; returns the frames in
    the MF4."""
    import csv

    from asammdf import MDF

    mdf = MDF(str(out / "capture.mf4"))
    try:
        frames = sum(len(mdf.get_master(i)) for i in range(len(mdf.groups)))
        dec = mdf.extract_bus_logging({"CAN": [(str(ROOT / "bus" / "flexarm.dbc"), 0)]})
        start = mdf.header.start_time.timestamp()
        rows = list(csv.DictReader((out / "capture.csv").open()))
        for frame, sig in (("FA_CMD", "code1"), ("FA_CMD", "code2"), ("FA_ENC_LINK", "count1")):
            want = [(float(r["timestamp_s"]), int(r[f"{frame}.{sig}"])) for r in rows
                    if r["frame"] == frame and r["crc_ok"] == "1" and (r.get(f"{frame}.{sig}") or "").lstrip("-").isdigit()]
            got = dec.get(sig)
            # the CSV of a killed capture may hold up to 100 ms of frames (one flush) more than its BLF, or a cut row
            slack = 150 if killed else 0
            assert len(want) - slack <= len(got.samples) <= len(want), (frame, sig, len(got.samples), len(want))
            want = want[:len(got.samples)]
            assert [int(v) for v in got.samples] == [v for _, v in want], (frame, sig)
            assert max(abs(t + start - w) for t, (w, _) in zip(got.timestamps, want)) < 2e-6, (frame, sig)
    finally:
        mdf.close()
    return frames


def test_a_killed_capture_leaves_a_readable_mf4(tmp_path):
    """SIGKILL to the capture 1.5 s into a 3 s run: named, the run fails
    (exit 1), and capture.mf4 is still there, written by hil run from the
    BLF the capture flushed every 100 ms: asammdf reads it, with the frames
    of the BLF and the values of capture.csv."""
    out = tmp_path / "rig"
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--no-lockstep",
                        "--fault", "kill:node=capture,at_s=1.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "capture" in s["reason"], s["reason"]
    blf = sum(1 for _ in C.iter_frames(out / "capture.blf"))
    # what the capture held when it was killed, from what the run recorded: FA_SYNC's tick numbers against the
    # kill's time after the first tick (a capture behind a busy host holds less: with two busy processes beside
    # it, 0.7 s of frames), at least one 100 ms flush of them, and none after the kill
    ticks = [sig["tick"] for _, sig in capture_frames(out / "capture.blf", F.SYNC)[F.SYNC]]
    killed_at_s = s["faults"]["nodes"][0]["done_at_s"]
    assert 1.4 <= killed_at_s <= 2.0, s["faults"]
    assert len(ticks) >= 100 and max(ticks) <= killed_at_s / s["period_s"] + 20, (len(ticks), max(ticks), killed_at_s)
    assert blf < 12000
    assert _mf4_matches_the_csv(out, killed=True) == blf == _mf4_matches_the_blf_in_a_second_reader(out)
    assert not any(p.name.startswith(".") for p in out.iterdir() if p.name != ".lock")
    assert _children_with(str(out)) == []


def test_a_killed_plant_leaves_its_log_and_capture(tmp_path):
    """SIGKILL to the plant 1.5 s into a 3 s run: `hil run` names it, stops
    the others cleanly and exits 1; the plant's ticks.csv (streamed, flushed
    every 100 ms) and the capture hold the run up to the kill, and the
    manifest says the run did not complete; the FMU the plant had extracted
    is gone from the temporary folder all the same."""
    out = tmp_path / "rig"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run([*hil_run_argv(), "--duration", "3", "--out", str(out), "--no-lockstep",
                        "--fault", "kill:node=plant,at_s=1.5"], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 1, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "plant" in s["reason"] and "-9" in s["reason"], s["reason"]
    rows = (out / "ticks.csv").read_text().splitlines()
    assert rows[0].startswith("tick,") and 1200 <= len(rows) - 1 <= 1700
    assert int(rows[-1].split(",")[0]) == len(rows) - 2  # whole rows only, in order
    syncs = s["frames"]["FA_SYNC"]["captured"]
    assert len(rows) - 1 <= syncs <= len(rows) - 1 + 200
    assert s["exit_codes"]["controller"] == 0 and s["exit_codes"]["capture"] == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["completed"] is False and "plant" in m["reason"]
    assert _children_with(str(out)) == []
    assert list(tmp.iterdir()) == []
