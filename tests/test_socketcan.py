"""SocketCAN for real: `hil vcan up`, the rig over vcan0 with can-utils beside
it as an independent peer, a capture joining a bus it did not start, and
foreign classic and CAN FD traffic on the same bus. These need a kernel with
CAN and root: they skip on the host here (no CAN) and run in the guest of
tests/test_guest.py (`make test-socketcan`), where Python is about 10x
slower, so the rig runs at 50 Hz and the checks are of frames, not of
real-time figures."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import can
import pytest

from bus import frames as F
from bus import transports as T

SOCKETCAN, WHY = T.socketcan_available()
pytestmark = [
    pytest.mark.skipif(not SOCKETCAN, reason=f"SocketCAN: {WHY} (tests/test_guest.py runs these in a guest)"),
    pytest.mark.skipif(os.geteuid() != 0, reason="SocketCAN tests create vcan0: root"),
    pytest.mark.skipif(shutil.which("candump") is None, reason="can-utils missing (make can-utils)"),
]
HIL = [sys.executable, "-m", "hil"]
CONTRACT = F.Contract()
FOREIGN_ID, FD_ID = 0x555, 0x556  # not in the DBC


def test_hil_vcan_up_creates_an_fd_capable_vcan0():
    r = subprocess.run([*HIL, "vcan", "up"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "vcan0" in r.stdout, r.stdout + r.stderr
    again = subprocess.run([*HIL, "vcan", "up"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "exists" in again.stdout
    link = subprocess.run(["ip", "-d", "link", "show", "vcan0"], capture_output=True, text=True).stdout
    assert "vcan" in link and "mtu 72" in link and "UP" in link, link  # 72: CAN FD frames fit
    status = subprocess.run([*HIL, "vcan", "status"], capture_output=True, text=True, timeout=300)
    assert status.returncode == 0 and "SocketCAN available" in status.stdout


def test_socketcan_vcan_round_trip():
    T.vcan_up("vcan0")
    a = T.open_bus(T.BusSpec(interface="socketcan", channel="vcan0"))
    b = T.open_bus(T.BusSpec(interface="socketcan", channel="vcan0"))
    try:
        fid, data = CONTRACT.encode(F.CMD, dict(code1=-7, code2=9, tick=1), 3)
        a.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        m = b.recv(1.0)
        assert CONTRACT.decode(m.arbitration_id, bytes(m.data))[1]["code1"] == -7
    finally:
        a.shutdown()
        b.shutdown()


def _frames(path):
    """(kernel timestamp in us, id, data) of every frame python-can's candump reader finds, in file order."""
    return [(round(m.timestamp * 1e6), m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(str(path))]


def _wait_for_syncs(path, n: int, timeout_s: float, proc=None) -> None:
    """Until ``path`` holds n frames; an error as soon as ``proc`` (the rig) has ended without them, naming
    what its nodes said."""
    end = time.time() + timeout_s
    while time.time() < end:
        if path.exists() and path.read_text(errors="replace").count("#") >= n:
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.2)
    said = {f.name: f.read_text(errors="replace")[-800:] for f in sorted(path.parent.glob("*.stderr"))}
    with contextlib.suppress(OSError, ValueError):
        said["reason"] = json.loads((path.parent / "summary.json").read_text())["reason"]
    raise AssertionError(f"{path}: not {n} frames within {timeout_s:g} s (the rig "
                         f"{'ended, exit ' + str(proc.returncode) if proc is not None and proc.poll() is not None else 'still running'}); "
                         f"files {sorted(f.name for f in path.parent.glob('*'))}; {said}")


def test_rig_over_vcan_beside_candump_a_joining_capture_and_foreign_traffic(tmp_path):
    """The rig at 50 Hz over vcan0. Beside it: candump -L (can-utils) from
    before the start to after the end, a `hil capture` of its own, and
    cangen sending classic frames and CAN FD frames with IDs outside the DBC
    all along. The rig's capture.log holds the frames candump logged,
    in the same order; the foreign frames are counted and the nodes run on;
    the joining capture sees rig and foreign frames alike; the run completes
    or its summary says why."""
    subprocess.run([*HIL, "vcan", "up"], capture_output=True, timeout=300, check=True)
    cd_log = tmp_path / "candump.log"
    candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=open(cd_log, "w"), stderr=subprocess.DEVNULL)
    out = tmp_path / "rig"
    joined = tmp_path / "joined"
    # a capture of its own on the same bus, not one hil run starts (started first: in the guest its imports take
    # longer than the rig's set-up), stopped by SIGTERM after the rig; its candump-format log is what is compared
    joiner = subprocess.Popen([*HIL, "capture", "--interface", "socketcan", "--channel", "vcan0", "--out",
                               str(joined), "--formats", "log"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # foreign traffic from the start, for as long as the rig runs (no count: stopped after it, however long the
    # rig takes to start under emulation; a count of 120 s ran out before a rig that took longer on a busy host)
    others = [subprocess.Popen(["cangen", "vcan0", "-I", f"{FOREIGN_ID:X}", "-L", "8", "-g", "40"]),
              subprocess.Popen(["cangen", "vcan0", "-f", "-I", f"{FD_ID:X}", "-L", "16", "-g", "80"])]
    rig = subprocess.Popen([*HIL, "run", "--interface", "socketcan", "--channel", "vcan0", "--duration", "10",
                            "--period", "0.02", "--cutoff", "10", "--scenario", "fixed-point", "--no-lockstep",
                            "--no-plot", "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_syncs(out / "capture.log", 20, 400, rig)
        stdout, stderr = rig.communicate(timeout=900)
        joiner.send_signal(signal.SIGTERM)
        joiner.wait(timeout=120)
    finally:
        for p in [rig, joiner, *others]:
            if p.poll() is None:
                p.kill()
                p.wait()
        time.sleep(0.5)
        candump.send_signal(signal.SIGINT)
        candump.wait(timeout=30)
    assert rig.returncode in (0, 1, 3), stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    # the exit code is the summary's verdict; a run that did not complete says why, one that did has no reason
    assert rig.returncode == s["verdict"]["exit_code"], (rig.returncode, s["verdict"])
    assert s["completed"] == (rig.returncode in (0, 3)) and bool(s["reason"]) != s["completed"], s
    # frames flowed (with two busy processes beside the guest the loop, that late, diverged after 1.3 s once: the
    # summary says so, and the frames are checked all the same)
    assert s["frames"][F.SYNC]["captured"] >= 20, (s["reason"], s["frames"])
    # the same frames: each with the kernel's receive timestamp, the same in both logs (to the microsecond the two
    # writers round it to). In the same order per sender; between senders on two CPUs the kernel may hand two
    # frames to two sockets in either order, so the order compared across senders is the timestamps'
    ref, got = _frames(cd_log), _frames(out / "capture.log")
    assert got, "the rig's capture is empty"
    during = [f for f in ref if got[0][0] - 2 <= f[0] <= got[-1][0] + 2]
    assert len(during) == len(got), (len(during), len(got))
    for fid in {f[1] for f in got}:
        mine, theirs = [f for f in got if f[1] == fid], [f for f in during if f[1] == fid]
        assert [f[2] for f in mine] == [f[2] for f in theirs], f"0x{fid:03X}: other frames or another order"
        assert max(abs(a[0] - b[0]) for a, b in zip(mine, theirs)) <= 2, f"0x{fid:03X}: other timestamps"
    import collections

    ours = {spec.frame_id for spec in CONTRACT.specs.values()}
    before = collections.Counter(f[1] for f in ref if f[0] < got[0][0] - 2 and f[1] in ours)
    after = collections.Counter(f[1] for f in ref if f[0] > got[-1][0] + 2 and f[1] in ours)
    assert sum(before.values()) + sum(after.values()) < 20, (before, after)  # the nodes' first and last heartbeats
    seen = [f[1] for f in during]  # the rig's capture counts the foreign frames of its span apart, by ID and kind
    assert s["frames_foreign"] == {"0x555": seen.count(FOREIGN_ID), "0x556 (FD)": seen.count(FD_ID)}, s["frames_foreign"]
    assert seen.count(FOREIGN_ID) >= 5 and seen.count(FD_ID) >= 2  # and the nodes ran on through them
    assert joiner.returncode == 0
    joined_ids = [f[1] for f in _frames(joined / "capture.log")]
    assert joined_ids.count(CONTRACT.frame_id(F.SYNC)) >= 20 and FOREIGN_ID in joined_ids and FD_ID in joined_ids
    fd = [m for m in can.CanutilsLogReader(str(cd_log)) if m.arbitration_id == FD_ID]
    assert all(m.is_fd and len(m.data) == 16 for m in fd)
