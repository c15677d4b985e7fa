"""A flash into a running rig, open against locked: `hil run` at 1 kHz with
its XCP slave open, then a second run with it locked (`--xcp-key`); into
each, `hil gains flash` as a user runs it, alternating two tables: the whole
command (a process, its imports included) and its XCP session alone (from
CONNECT to the switch, as its JSON report says). The figure is the locked flash's
median time against the open one's, measured in this run; and the XCP
commands each sent. Everything runs in a network namespace of its own.

    .venv/bin/python bench/bench_xcp.py [--flashes 3] [--json]   # as root; about 1.5 min
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
PORT = 43201


def _rig(out: pathlib.Path, duration_s: float, key: pathlib.Path | None) -> subprocess.Popen:
    argv = [sys.executable, "-m", "hil", "run", "--duration", str(duration_s), "--out", str(out), "--quiet",
            "--no-lockstep", "--no-plot", "--port", str(PORT)] + (["--xcp-key", str(key)] if key else [])
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_started(rig: subprocess.Popen, out: pathlib.Path) -> None:
    deadline = time.monotonic() + 60
    while not (out / "capture.log").exists() or (out / "capture.log").stat().st_size < 10_000:
        if rig.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"bench_xcp: the rig did not start: {rig.communicate()[0][-2000:]}")
        time.sleep(0.1)


def _one_rig(tmp: pathlib.Path, mode: str, key: pathlib.Path | None, flashes: int) -> dict:
    from firmware_model import gains as G
    from hil.design import paper

    tables = [G.quantize(paper.K_AUG * s, "q31") for s in (1.05, 1.0)]
    files = []
    for k, t in enumerate(tables):
        files.append(tmp / f"{mode}-{k}.bin")
        G.write(t, files[-1])
    out = tmp / mode
    rig = _rig(out, 12.0 + 4.0 * flashes, key)
    cli, session_s, commands = [], [], []
    try:
        _wait_started(rig, out)
        for k in range(flashes):
            argv = [sys.executable, "-m", "hil", "gains", "flash", str(files[k % 2]), "--no-validate", "--json",
                    "--interface", "udp_multicast", "--port", str(PORT), "--timeout", "2"]
            argv += ["--key-file", str(key)] if key else []
            t0 = time.perf_counter()
            r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=120)
            cli.append(time.perf_counter() - t0)
            if r.returncode != 0:
                raise SystemExit(f"bench_xcp: {mode} flash failed: {r.stderr}")
            rep = json.loads(r.stdout)
            commands.append(rep["commands"])
            session_s.append(rep["session_s"])
        rig.communicate(timeout=120)
    finally:
        if rig.poll() is None:
            rig.kill()
    s = json.loads((out / "summary.json").read_text())
    return {"mode": mode, "cli_s": [round(x, 3) for x in cli], "session_s": [round(x, 4) for x in session_s],
            "commands": commands, "verdict": s["verdict"]["status"], "missed_ticks": s["controller"]["missed_ticks"],
            "xcp_protection": s["controller"]["xcp_protection"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--flashes", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if not args.inside:
        ip = shutil.which("ip") or "/usr/sbin/ip"
        argv = ["unshare", "--net", "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh", sys.executable,
                __file__, "--inside", "--flashes", str(args.flashes)] + (["--json"] if args.json else [])
        raise SystemExit(subprocess.call(argv, cwd=ROOT))
    from firmware_model import xcp_key as KEY

    with tempfile.TemporaryDirectory(prefix="bench-xcp-") as d:
        tmp = pathlib.Path(d)
        key = tmp / "board.key"
        KEY.write_key_file(key, KEY.new_secret())
        runs = [_one_rig(tmp, "open", None, args.flashes), _one_rig(tmp, "locked", key, args.flashes)]
    o, lk = runs
    ratio_cli = statistics.median(lk["cli_s"]) / statistics.median(o["cli_s"])
    ratio_session = statistics.median(lk["session_s"]) / statistics.median(o["session_s"])
    result = {"runs": runs, "locked_over_open_cli": round(ratio_cli, 3),
              "locked_over_open_session": round(ratio_session, 3), "pid": os.getpid()}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"{'':>8} {'hil gains flash, s':>22} {'session, s':>22} {'commands':>10} {'rig':>18}")
    for r in runs:
        print(f"{r['mode']:>8} {statistics.median(r['cli_s']):>22.3f} {statistics.median(r['session_s']):>22.4f} "
              f"{r['commands'][0]:>10} {r['verdict'] + ', missed ' + str(r['missed_ticks']):>18}")
    print(f"locked / open: {ratio_cli:.3f}x the whole command, {ratio_session:.3f}x the XCP session")


if __name__ == "__main__":
    main()
