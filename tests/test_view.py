"""The live view (docs/how-to/watch-a-run.md): loopback only unless asked, every
recording format giving the same view, and the page in a real
browser (Debian's chromium through playwright, in a network namespace of its
own with the server: nothing it does can leave the machine) on a live rig
and on a recording, read from the DOM. The model behind the page, frame by
frame: tests/test_view_model.py."""

import csv
import json
import math
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest

from bus import frames as F
from conftest import capture_frames, free_port, hil_run_argv, netns_argv
from hil.cli import main

C = F.Contract()
ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_every_recording_format_gives_the_same_view(tmp_path):
    """The same frames written as .log, .asc and .blf by python-can's writers, and .mf4 made from the BLF
    as hil run makes it: each recording read into the view (through its index) gives the .log's frames,
    counters and latest values."""
    import can

    from bus.capture import write_mf4

    frames = []
    for k in range(600):
        frames += F.tick_frames(C, k, [7 * k, 40 + k, 7 * k + 3, 41 + k])
        frames.append(C.encode(F.CMD, {"code1": k % 50, "code2": -k % 30, "tick": k}, k))
    frames.append((0x123, b"\x00"))
    for suffix in (".log", ".asc", ".blf"):
        with can.Logger(str(tmp_path / f"rec{suffix}")) as w:
            for i, (fid, d) in enumerate(frames):
                w(can.Message(timestamp=1000.0 + i * 2.5e-4, arbitration_id=fid, data=d, is_extended_id=False,
                              channel="vcan0"))
    write_mf4(tmp_path / "rec.blf", tmp_path / "rec.mf4")
    views = {}
    for suffix in (".log", ".asc", ".blf", ".mf4"):
        s = _indexed(tmp_path / f"rec{suffix}").snapshot()
        views[suffix] = (s["frames"], s["foreign"], s["lost"], s["bad_crc"], s["latest"]["code1"],
                         s["latest"]["code2"], round(s["latest"]["theta1"], 9), round(s["t_last"], 4))
    assert views[".log"][:2] == (len(frames), 1), views[".log"]
    assert all(v == views[".log"] for v in views.values()), views


RECORDING = {"period_s": 0.001, "set_points_rad": (0.0, 0.0), "window_s": 10.0, "bitrate": 1_000_000}


def _indexed(path, settings=RECORDING):
    """A recording's index, built here (as hil view's first open of it builds it, in a thread)."""
    from bus.capture import iter_frames
    from hil.view.index import Recording

    rec = Recording(path, settings)
    rec.build(iter_frames(path))
    return rec


def test_the_server_binds_loopback_unless_asked(capsys, tmp_path):
    for host in ("0.0.0.0", "10.1.2.3", "::"):
        assert main(["view", "--host", host, "--duration", "0.1"]) == 2
        assert "not a loopback address" in capsys.readouterr().err
    assert main(["view", "--host", "nonsense", "--duration", "0.1"]) == 2
    assert "not an IP address" in capsys.readouterr().err
    (tmp_path / "empty.toml").write_text("")
    assert main(["view", "--layout", str(tmp_path / "empty.toml"), "--duration", "0.1"]) == 2
    assert "needs [[plot]]" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text('[[plot]]\ntitle = "x"\nsignals = ["theta9"]\n')
    assert main(["view", "--layout", str(tmp_path / "bad.toml"), "--duration", "0.1"]) == 2
    assert "no signal 'theta9'" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.log")]) == 2
    assert main(["view", "--signals"]) == 0
    assert "lateness_ms" in capsys.readouterr().out


# -- in a real browser ------------------------------------------------------------------------------------
def _netns():
    netns = netns_argv()
    if shutil.which("chromium") is None:
        pytest.skip("chromium is not installed (make test installs it as root: make chromium)")
    if subprocess.run([*netns, "true"], capture_output=True).returncode != 0:
        pytest.skip("cannot make a network namespace (unshare --net)")
    return netns


def _in_netns(netns, argv, **kw):
    """argv in a network namespace of its own with loopback up (its PID is the command's)."""
    ip = shutil.which("ip") or "/usr/sbin/ip"
    return subprocess.Popen([*netns, "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh", *argv], **kw)


def _browser(sync_api, p, pid, tmp_path):
    """chromium in the network namespace of process pid: it reaches that
    namespace's loopback and nothing else."""
    nsenter = shutil.which("nsenter")
    wrapper = tmp_path / "chromium-in-ns"
    wrapper.write_text(f"#!/bin/sh\nexec {nsenter} --net=/proc/{pid}/ns/net -- {shutil.which('chromium')} \"$@\"\n")
    wrapper.chmod(0o755)
    return p.chromium.launch(executable_path=str(wrapper), args=[
        "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--no-first-run",
        "--disable-sync", "--metrics-recording-only", "--disable-default-apps"])


def _wait_url(proc, port, timeout_s=90):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()[0]
        # the server is in the namespace: ask from inside it
        r = subprocess.run([shutil.which("nsenter"), f"--net=/proc/{proc.pid}/ns/net", "--", sys.executable, "-c",
                            f"import urllib.request; urllib.request.urlopen('http://127.0.0.1:{port}/state', "
                            f"timeout=1)"], capture_output=True)
        if r.returncode == 0:
            return
        time.sleep(0.3)
    raise AssertionError("the view did not come up")


def _namespace_holder(netns, tmp_path):
    """A process that holds a network namespace of its own with loopback up, so that the browser can start in it
    before the process under test does; returned once the namespace is ready (before that, the PID's namespace is
    still the host's)."""
    ready = tmp_path / "netns-ready"
    ip = shutil.which("ip") or "/usr/sbin/ip"
    holder = subprocess.Popen([*netns, "sh", "-c", f'{ip} link set lo up && touch "$0" && exec sleep 600', str(ready)])
    end = time.monotonic() + 30
    while not ready.exists():
        assert holder.poll() is None and time.monotonic() < end, "the network namespace did not come up"
        time.sleep(0.05)
    return holder


def test_a_live_rig_in_the_browser(tmp_path):
    """hil run --view with a 150 ms controller pause at 2 s: the page's frame
    counter rises while it runs, the fault is on the timeline within half a
    second of its time, the page gets about its rate, and after the run it
    keeps its final state. The browser starts before the rig (a clean-clone
    run on a busy host took longer to start chromium than the 6 s run lasts)."""
    netns = _netns()
    sync_api = pytest.importorskip("playwright.sync_api")
    out = tmp_path / "run"
    holder = _namespace_holder(netns, tmp_path)
    errors, asked, rig = [], [], None
    try:
        with sync_api.sync_playwright() as p:
            browser = _browser(sync_api, p, holder.pid, tmp_path)
            try:
                page = browser.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("request", lambda r: asked.append(r.url))
                rig = subprocess.Popen([shutil.which("nsenter"), f"--net=/proc/{holder.pid}/ns/net", "--",
                                        sys.executable, "-m", "hil", "run", "--view", "--view-port", "8770",
                                        "--duration", "6", "--out", str(out), "--fault",
                                        "pause:node=controller,at_s=2,for_ms=150", "--quiet"],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                _wait_url(rig, 8770)
                page.goto("http://127.0.0.1:8770/")
                page.wait_for_function("Number(document.body.dataset.frames) > 0", timeout=30_000)
                first = int(page.get_attribute("body", "data-frames"))
                ended_at_first = page.get_attribute("body", "data-ended")
                page.wait_for_timeout(1000)
                second = int(page.get_attribute("body", "data-frames"))
                rate = int(page.get_attribute("body", "data-rate") or 0)
                page.wait_for_selector("#timeline .event[data-first-fault]", state="attached", timeout=30_000)
                fault_t = float(page.get_attribute("#timeline .event[data-first-fault]", "data-t"))
                fault_text = page.get_attribute("#timeline .event[data-first-fault]", "data-text")
                t_tick0 = float(page.get_attribute("body", "data-first-tick-s"))  # kept after the run ends
                if os.environ.get("FLEXARM_DOC_PICTURES"):  # make pictures: the page as this test sees it
                    page.screenshot(path=str(pathlib.Path(os.environ["FLEXARM_DOC_PICTURES"]) / "view.png"),
                                    full_page=True)
                page.wait_for_function("document.body.dataset.ended === '1'", timeout=60_000)
                final = int(page.get_attribute("body", "data-frames"))
                plots = page.eval_on_selector_all("canvas", "els => els.length")
            finally:
                browser.close()
        report = rig.communicate(timeout=120)[0]
    finally:
        for proc in (rig, holder):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
    assert ended_at_first != "1", "the run had ended before the page's first count: nothing to see rise"
    assert "live view at http://127.0.0.1:8770/" in report
    assert second > first > 0 and final >= second
    assert rate >= 10, rate  # about the 30 a second it serves, on a busy 2-core machine
    # the oracle: the capture as python-can's reader gives it, decoded by cantools; the run's own record of when
    # the supervisor paused the controller (from the plant's first tick)
    ts0, ts_zero = _first_sync_and_first_zero_output(out / "capture.log")
    paused = json.loads((out / "summary.json").read_text())["faults"]["nodes"]
    assert len(paused) == 1 and paused[0]["result"].startswith("SIGSTOP"), paused
    done_s = paused[0]["done_at_s"]
    assert 2.0 <= done_s <= 2.2, paused  # the supervisor polls every 10 ms, a busy host may hold it a little
    # the plant's command timeout after the pause began and before it ended (150 ms, 5 ms of timeout); on a
    # busy host the drivers may also have gone to zero earlier, a controller late at the start
    _, ts_pause = _first_sync_and_first_zero_output(out / "capture.log", after_s=done_s)
    assert done_s <= ts_pause - ts0 <= done_s + 0.15 + 0.05, (ts_pause - ts0, done_s)
    # the page's first fault is the capture's first zero output, on the view's own socket (a few ms apart)
    assert fault_t - t_tick0 == pytest.approx(ts_zero - ts0, abs=0.005) and "zero" in fault_text, \
        (fault_t, t_tick0, ts_zero, ts0, fault_text)
    assert plots == 6 and errors == []
    assert all(u.startswith("http://127.0.0.1:8770/") for u in asked), asked


def _first_sync_and_first_zero_output(log, after_s: float = 0.0):
    """The first FA_SYNC's time and that of the first FA_SYNC that says the
    drivers output zero (cmd_age 255) after a command arrived, ``after_s``
    or more after the first, from a capture, by python-can's reader and
    cantools."""
    syncs = capture_frames(log, "FA_SYNC")["FA_SYNC"]
    commanded = False
    for t, sig in syncs:
        if sig["cmd_age"] != 255:
            commanded = True
        elif commanded and t - syncs[0][0] >= after_s:
            return syncs[0][0], t
    raise AssertionError(f"{log}: no FA_SYNC with the drivers at zero after a command")


def test_a_recording_in_the_browser(tmp_path):
    """hil view of a rig's capture.log: at a chosen time the page's values are
    the capture.csv's (written by the capture, read here with csv)."""
    netns = _netns()
    sync_api = pytest.importorskip("playwright.sync_api")
    out = tmp_path / "run"
    assert subprocess.run([*hil_run_argv(), "--duration", "2", "--out", str(out), "--quiet", "--no-lockstep"],
                          capture_output=True, timeout=120).returncode in (0, 3)
    rows = list(csv.DictReader(open(out / "capture.csv")))
    t_first = float(rows[0]["timestamp_s"])
    at = 1.2345
    cmd = [r for r in rows if r["frame"] == "FA_CMD" and float(r["timestamp_s"]) - t_first <= at][-1]
    enc = [r for r in rows if r["frame"] == "FA_ENC_LINK" and float(r["timestamp_s"]) - t_first <= at][-1]
    view = _in_netns(netns, [sys.executable, "-m", "hil", "view", str(out / "capture.log"), "--http-port", "8771"],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_url(view, 8771)
        with sync_api.sync_playwright() as p:
            browser = _browser(sync_api, p, view.pid, tmp_path)
            try:
                page = browser.new_page()
                page.goto("http://127.0.0.1:8771/")
                page.wait_for_function("typeof window.showAt === 'function' && document.body.dataset.t !== ''")
                page.evaluate(f"window.showAt({at})")
                page.wait_for_function(f"Math.abs(Number(document.body.dataset.t) - {at}) < 1e-6")
                values = {name: page.get_attribute(f"td[data-signal={name}]", "data-value")
                          for name in ("code1", "code2", "theta1", "mode")}
                slider_max = float(page.get_attribute("#slider", "max"))
            finally:
                browser.close()
    finally:
        view.terminate()
        view.wait(10)
    assert float(values["code1"]) == int(cmd["FA_CMD.code1"]) and float(values["code2"]) == int(cmd["FA_CMD.code2"])
    assert float(values["theta1"]) == pytest.approx(int(enc["FA_ENC_LINK.count1"]) * 2 * math.pi / 16384)
    assert float(values["mode"]) == 1.0
    assert slider_max == pytest.approx(float(rows[-1]["timestamp_s"]) - t_first, abs=1e-6)


def test_killing_the_view_never_disturbs_the_run(tmp_path):
    """hil run --view, and the view process SIGKILLed 2 s in: the run goes on
    to its end and passes; the view's end is not a node's death."""
    import signal

    out = tmp_path / "run"
    rig = subprocess.Popen([*hil_run_argv(), "--view", "--view-port", str(free_port()), "--duration", "5", "--out",
                            str(out), "--quiet", "--no-lockstep"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        deadline, pid = time.monotonic() + 90, None
        while pid is None and time.monotonic() < deadline:
            for d in os.listdir("/proc"):
                if d.isdigit():
                    try:
                        with open(f"/proc/{d}/stat") as f:
                            ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                        with open(f"/proc/{d}/cmdline", "rb") as f:
                            cmd = f.read().split(b"\0")
                    except OSError:
                        continue
                    if ppid == rig.pid and b"view" in cmd and b"--ready" in cmd:
                        pid = int(d)
            time.sleep(0.1)
        assert pid is not None, "no view process under the rig"
        while not (out / "capture.log").exists() or (out / "capture.log").stat().st_size < 50_000:
            assert rig.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = rig.communicate(timeout=120)
    finally:
        if rig.poll() is None:
            rig.kill()
    assert "live view at http://127.0.0.1:" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert rig.returncode in (0, 3) and summary["completed"], (rig.returncode, stdout, stderr)
    assert summary["verdict"]["exit_code"] == rig.returncode
