"""hil view of a long recording: the first view (which indexes the capture
once, hil/view/index.py) and every later one, against the whole-file read
hil view did before the index (the baseline, measured in the same run on a
shorter capture: it holds every sample in memory, so an hour of it would not
fit a small machine).

    .venv/bin/python bench/bench_recording.py [--seconds 3600] [--short 180] [--keep DIR] [--browser] [--json]

The captures are written here in the rig's capture.log format (candump's
text, as python-can writes it) with the rig's frames at 1 kHz: the two
encoder frames, FA_SYNC and FA_CMD each tick, FA_STATUS every 10 ticks, both
heartbeats at 10 Hz (about 4,100 frames a second; a default 180 s hil run
records 741,588). For each capture: hil view's address line, its first
window (/window?t=Infinity: the JSON the page paints from), 20 slider
positions across the file, and the view process's peak resident memory
(VmHWM); the first view also the time until the whole file is indexed.
And hil replay --no-plot of each (it streams the file: its figures are the
whole capture's) against python-can's reader reading the file alone.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def write_capture(path: pathlib.Path, seconds: float) -> int:
    from bus import frames as F

    c = F.Contract()
    n = 0
    t0 = 1_800_000_000.0
    with open(path, "w") as f:
        for k in range(int(seconds * 1000)):
            t = t0 + k * 1e-3
            frames = F.tick_frames(c, k, [7 * k, 40 + k, 7 * k + 3, 41 + k], cmd_age=1)
            frames.append(c.encode(F.CMD, {"code1": k % 50, "code2": -k % 30, "tick": k & 0xFFFF}, k))
            if k % 10 == 0:
                status = dict.fromkeys(c.specs[F.STATUS].signals, 0)
                status.update(mode=F.MODES["run"], fw_tick=k & 0xFFFF)
                frames.append(c.encode(F.STATUS, status, k // 10))
            if k % 100 == 0:
                frames.append(c.encode(F.HB_PLANT, {"state": 1}, k // 100))
                frames.append(c.encode(F.HB_CTRL, {"state": 1}, k // 100))
            lines = []
            for j, (fid, data) in enumerate(frames):
                lines.append(f"({t + j * 1.3e-4:.6f}) vcan0 {fid:03X}#{data.hex().upper()} R\n")
            f.write("".join(lines))
            n += len(frames)
    return n


def peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _get(port: int, query: str) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/window?{query}", timeout=120) as r:
        return json.loads(r.read())


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_view(capture: pathlib.Path) -> dict:
    port = _free_port()
    t_start = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "hil", "view", str(capture), "--http-port", str(port)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out: dict = {}
    try:
        line = p.stdout.readline()
        out["address_s"] = round(time.perf_counter() - t_start, 3)
        out["indexing"] = "indexing" in line
        s = _get(port, "t=Infinity")
        out["first_window_s"] = round(time.perf_counter() - t_start, 3)
        out["first_window_kb"] = round(len(json.dumps(s)) / 1024, 1)
        if out["indexing"]:
            done = p.stdout.readline()
            out["indexed_s"] = round(time.perf_counter() - t_start, 1)
            out["indexed_line"] = done.strip()
        s = _get(port, "t=Infinity")
        t_last = s["t_last"]
        times = []
        for i in range(20):
            at = t_last * (i + 0.5) / 20
            t = time.perf_counter()
            w = _get(port, f"t={at}")
            times.append(time.perf_counter() - t)
            assert abs(w["t1"] - at) < 1e-9, (w["t1"], at)
        times.sort()
        out["slider_ms"] = {"median": round(times[10] * 1e3, 1), "max": round(times[-1] * 1e3, 1)}
        out["frames"], out["t_last_s"] = s["frames"], round(t_last, 3)
        out["peak_rss_mb"] = round(peak_rss_mb(p.pid), 1)
    finally:
        p.terminate()
        p.communicate(timeout=60)
    return out


BASELINE = """
import sys, time, resource
from bus.capture import iter_frames
from hil.view.model import Model
t = time.perf_counter()
m = Model(recorded=True)
for msg in iter_frames(sys.argv[1]):
    if not msg.is_error_frame:
        m.on_message_received(msg)
s = m.snapshot()
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, m.frames)
"""


MEASURED = """
import resource, subprocess, sys, time
t = time.perf_counter()
r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL)
assert r.returncode == 0, r.returncode
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)
"""
READ_ALONE = "import can, sys; n = sum(1 for _ in can.LogReader(sys.argv[1])); print(n)"


def measured(argv: list[str]) -> tuple[float, float]:
    """(wall s, peak resident MB) of a command in a process of its own."""
    r = subprocess.run([sys.executable, "-c", MEASURED, *argv], cwd=ROOT, capture_output=True, text=True, check=True)
    wall, rss = r.stdout.split()
    return round(float(wall), 2), round(float(rss), 1)


def painted(capture: pathlib.Path) -> float:
    """Seconds from starting hil view of a capture (indexed or not) to Debian's chromium (through playwright) having
    drawn its first window (the page's data-t set by its first render), both in a network namespace of
    their own (the browser's loopback is the view's, nothing else)."""
    import shutil as sh

    from playwright.sync_api import sync_playwright

    port = _free_port()
    ip = sh.which("ip") or "/usr/sbin/ip"
    with tempfile.TemporaryDirectory() as tmp:
        ready = pathlib.Path(tmp) / "up"
        holder = subprocess.Popen(["unshare", "--net", "sh", "-c", f'{ip} link set lo up && touch "$0" && exec sleep 600',
                                   str(ready)])
        try:
            while not ready.exists():
                time.sleep(0.05)
            wrapper = pathlib.Path(tmp) / "chromium"
            wrapper.write_text(f"#!/bin/sh\nexec {sh.which('nsenter')} --net=/proc/{holder.pid}/ns/net -- "
                               f"{sh.which('chromium')} \"$@\"\n")
            wrapper.chmod(0o755)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=str(wrapper), args=[
                    "--no-sandbox", "--disable-background-networking", "--disable-component-update",
                    "--no-first-run", "--disable-sync", "--metrics-recording-only", "--disable-default-apps"])
                try:
                    page = browser.new_page()
                    t0 = time.perf_counter()
                    view = subprocess.Popen([sh.which("nsenter"), f"--net=/proc/{holder.pid}/ns/net", "--",
                                             sys.executable, "-m", "hil", "view", str(capture), "--http-port",
                                             str(port)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
                    try:
                        view.stdout.readline()  # the address: the server is up
                        page.goto(f"http://127.0.0.1:{port}/")
                        page.wait_for_function("document.body.dataset.t !== ''", timeout=120_000)
                        return round(time.perf_counter() - t0, 3)
                    finally:
                        view.terminate()
                        view.communicate(timeout=60)
                finally:
                    browser.close()
        finally:
            holder.kill()
            holder.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3600.0, help="the long capture, s (default 3600)")
    ap.add_argument("--short", type=float, default=180.0, help="the baseline's capture, s (default 180)")
    ap.add_argument("--keep", metavar="DIR", help="write the captures here and keep them (reused when there)")
    ap.add_argument("--browser", action="store_true",
                    help="also the time to the page drawn in chromium, on the first view and a later one (as root)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = pathlib.Path(args.keep) if args.keep else pathlib.Path(tempfile.mkdtemp(prefix="bench-recording-"))
    work.mkdir(parents=True, exist_ok=True)
    out: dict = {}
    try:
        caps = {}
        for name, seconds in (("short", args.short), ("long", args.seconds)):
            cap = work / f"{name}-{seconds:g}s.log"
            if not cap.exists():
                t = time.perf_counter()
                n = write_capture(cap, seconds)
                print(f"wrote {cap}: {n} frames, {cap.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t:.0f} s",
                      file=sys.stderr)
            shutil.rmtree(f"{cap}.index", ignore_errors=True)  # the first view is a first view
            caps[name] = cap
        r = subprocess.run([sys.executable, "-c", BASELINE, str(caps["short"])], cwd=ROOT, capture_output=True,
                           text=True, check=True)
        wall, rss, frames = r.stdout.split()
        out["baseline_short"] = {"read_s": round(float(wall), 1), "peak_rss_mb": round(float(rss), 1),
                                 "frames": int(frames)}
        for name, cap in caps.items():
            first_painted = None
            if args.browser:  # a first view drawn (no index yet: the view begins it), then the index removed again
                first_painted = painted(cap)
                shutil.rmtree(f"{cap}.index", ignore_errors=True)
            out[f"{name}_first"] = open_view(cap)
            if first_painted is not None:
                out[f"{name}_first"]["painted_s"] = first_painted
            out[f"{name}_again"] = open_view(cap)
            if args.browser:
                out[f"{name}_again"]["painted_s"] = painted(cap)
            index = pathlib.Path(f"{cap}.index")
            out[f"{name}_index_mb"] = round(sum(p.stat().st_size for p in index.iterdir()) / 1e6)
            out[f"{name}_capture_mb"] = round(cap.stat().st_size / 1e6)
            # hil replay streams the capture (its figures are the whole file's); baseline: python-can's reader alone
            out[f"{name}_read_alone"] = measured([sys.executable, "-c", READ_ALONE, str(cap)])
            out[f"{name}_replay"] = measured([sys.executable, "-m", "hil", "replay", str(cap), "--no-plot"])
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    b, sf, sa, lf, la = (out[k] for k in ("baseline_short", "short_first", "short_again", "long_first", "long_again"))
    print(f"baseline (whole-file read, as before the index), {args.short:g} s capture ({b['frames']} frames): "
          f"{b['read_s']} s before the first window, {b['peak_rss_mb']} MB")
    for label, first, again, key in ((f"{args.short:g} s", sf, sa, "short"), (f"{args.seconds:g} s", lf, la, "long")):
        print(f"{label} capture ({again['frames']} frames, {out[key + '_capture_mb']} MB; index "
              f"{out[key + '_index_mb']} MB): first view address {first['address_s']} s, first window "
              f"{first['first_window_s']} s" + (f", drawn in chromium {first['painted_s']} s" if "painted_s" in first
                                                else "") +
              f", indexed in {first.get('indexed_s')} s, peak {first['peak_rss_mb']} MB; "
              f"later views address {again['address_s']} s, first window {again['first_window_s']} s, slider "
              f"median {again['slider_ms']['median']} ms (max {again['slider_ms']['max']}), peak "
              f"{again['peak_rss_mb']} MB" + (f", drawn in chromium {again['painted_s']} s" if "painted_s" in again
                                              else ""))
        (ra, _), (rp, rp_mb) = out[key + "_read_alone"], out[key + "_replay"]
        print(f"  hil replay --no-plot: {rp} s, {rp_mb} MB ({rp / ra:.1f}x python-can's reader alone, {ra} s)")


if __name__ == "__main__":
    main()
