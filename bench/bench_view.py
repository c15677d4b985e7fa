"""The live view at 1 kHz: the rig (hil run, 1 kHz) without the view, then
with `--view` and a real browser on the page (Debian's chromium through
playwright): the update rate the page reached, the view process's CPU, its
memory at start and end, and the rig's on-time figure with and without it.
Everything runs in a network namespace of its own (the browser and the server
meet on its loopback; nothing leaves the machine). --screenshot FILE keeps
the page as it was halfway through (the docs' picture is drawn by the
browser test instead: make pictures).

    .venv/bin/python bench/bench_view.py [--duration 60] [--screenshot FILE] [--json]   # as root
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
PORT = 8790


def netns_argv(argv: list[str]) -> list[str]:
    ip = shutil.which("ip") or "/usr/sbin/ip"
    return ["unshare", "--net", "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh", *argv]


def rig(out: pathlib.Path, duration_s: float, view: bool) -> subprocess.Popen:
    argv = [sys.executable, "-m", "hil", "run", "--duration", str(duration_s), "--out", str(out), "--quiet",
            "--no-lockstep"] + (["--view", "--view-port", str(PORT)] if view else [])
    return subprocess.Popen(netns_argv(argv), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def view_pid(rig_pid: int, timeout_s: float = 60) -> int:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for d in pathlib.Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    cmd = (d / "cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                if b"view" in cmd and b"--ready" in cmd and b"hil" in cmd:
                    return int(d.name)
        time.sleep(0.1)
    raise RuntimeError("the view process did not start")


def cpu_s(pid: int) -> float:
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_kb(pid: int) -> int:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def on_time(out: pathlib.Path) -> float:
    return json.loads((out / "summary.json").read_text())["on_time_percent"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--screenshot", type=pathlib.Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench-view-"))
    try:
        base = rig(tmp / "without", args.duration, False)
        base.communicate(timeout=args.duration + 300)
        r = rig(tmp / "with", args.duration, True)
        vpid = view_pid(r.pid)
        wrapper = tmp / "chromium"
        wrapper.write_text(f"#!/bin/sh\nexec {shutil.which('nsenter')} --net=/proc/{vpid}/ns/net -- "
                           f"{shutil.which('chromium')} \"$@\"\n")
        wrapper.chmod(0o755)
        rates = []
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(wrapper), args=[
                "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--no-first-run",
                "--disable-sync", "--metrics-recording-only", "--disable-default-apps"])
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 1400})
                for _ in range(300):
                    try:
                        page.goto(f"http://127.0.0.1:{PORT}/")
                        break
                    except Exception:  # noqa: BLE001 - the server is still starting
                        time.sleep(0.1)
                page.wait_for_function("Number(document.body.dataset.frames) > 0", timeout=60_000)
                cpu0, rss0, t0 = cpu_s(vpid), rss_kb(vpid), time.monotonic()
                rss_end, shot = rss0, False
                while True:
                    try:
                        ended = page.get_attribute("body", "data-ended") == "1"
                        rates.append(int(page.get_attribute("body", "data-rate") or 0))
                        cpu1, rss_end, t1 = cpu_s(vpid), rss_kb(vpid), time.monotonic()
                    except Exception:  # noqa: BLE001 - the view process has ended
                        break
                    if ended:
                        break
                    if args.screenshot and not shot and t1 - t0 > args.duration / 2:
                        page.screenshot(path=str(args.screenshot), full_page=True)
                        shot = True
                    page.wait_for_timeout(1000)
                updates = int(page.get_attribute("body", "data-updates"))
                dropped = int(page.get_attribute("body", "data-dropped"))
            finally:
                browser.close()
        r.communicate(timeout=300)
        steady = sorted(rates[2:-2] or rates)
        result = {
            "duration_s": args.duration,
            "page_updates_per_s": {"median": steady[len(steady) // 2], "min": steady[0]},
            "page_updates": updates, "updates_dropped_by_server": dropped,
            "view_cpu_percent": round(100 * (cpu1 - cpu0) / (t1 - t0), 1),
            "view_rss_kb": {"start": rss0, "end": rss_end},
            "rig_on_time_percent": {"without_view": on_time(tmp / "without"), "with_view": on_time(tmp / "with")},
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"live view, 1 kHz rig, {args.duration:g} s (chromium on the page):")
    print(f"  page updates: median {result['page_updates_per_s']['median']}/s, min "
          f"{result['page_updates_per_s']['min']}/s ({updates} in all; {dropped} skipped by the server)")
    print(f"  view process: {result['view_cpu_percent']} % of a CPU; RSS {rss0} kB at start, {rss_end} kB at the end")
    print(f"  rig on time: {result['rig_on_time_percent']['without_view']:.2f} % without the view, "
          f"{result['rig_on_time_percent']['with_view']:.2f} % with it")


if __name__ == "__main__":
    main()
