"""The CLI against bad input, as a hostile user would try it: each case is a
command line with a bad file or option; each must end with exit 2, a message
that names the file, field or option, and no traceback, within a short time.
Prints one line per case and a table of the classes for docs/RELIABILITY.md.

    .venv/bin/python bench/hostile_inputs.py [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from firmware_model import gains as G  # noqa: E402
from hil.design import paper  # noqa: E402
from hil.engine import scenario as S  # noqa: E402

HIL = [sys.executable, "-m", "hil"]


def _tables(d: pathlib.Path) -> list[tuple[str, pathlib.Path, str]]:
    t = G.quantize(paper.K_AUG, "q31")
    G.write(t, d / "ok.h")
    G.write(t, d / "ok.json")
    G.write(t, d / "ok.bin")
    h, j, b = (d / "ok.h").read_text(), G.to_json(t), (d / "ok.bin").read_bytes()
    out = []

    def put(name, data, words):
        p = d / name
        (p.write_bytes if isinstance(data, bytes) else p.write_text)(data)
        out.append((name, p, words))

    put("truncated.bin", b[:30], "bytes")
    put("magic.bin", b"XXXX" + b[4:], "magic")
    put("crc.bin", b[:-1] + bytes([b[-1] ^ 1]), "crc32")
    put("empty.json", "", "empty")
    put("number.json", "5", "top level")
    put("inf.json", json.dumps(dict(j, values=[[float("inf")] * 10] * 2)), "values")
    put("big.json", json.dumps(dict(j, values=[[2 ** 70] * 10] * 2)), "values")
    put("q31range.json", json.dumps(dict(j, values=[[2 ** 31] * 10] * 2)), "values")
    put("dims.json", json.dumps(dict(j, values=[[1] * 9] * 2)), "values")
    put("negperiod.json", json.dumps(dict(j, period_us=-1)), "period_us")
    put("fmtlist.json", json.dumps(dict(j, numeric_format=["q31"])), "numeric_format")
    put("shiftnull.json", json.dumps(dict(j, shift=None)), "shift")
    put("shift.json", json.dumps(dict(j, shift=32767)), "shift")
    put("crc.json", json.dumps(dict(j, crc32="0x0")), "crc32")
    put("notjson.json", "{", "JSON")
    put("hugevalue.h", h.replace(str(int(t.raw[0, 0])), "99999999999999999999", 1), "FLEXARM_K[0][0]")
    put("negperiod.h", h.replace(f"#define FLEXARM_PERIOD_US {t.period_us}u", "#define FLEXARM_PERIOD_US -5"),
        "period_us")
    put("word.h", h.replace(str(int(t.raw[1, 1])), "oops", 1), "FLEXARM_K[1][1]")
    put("nodefine.h", h.replace("#define FLEXARM_K_SHIFT", "// #define FLEXARM_K_SHIFT"), "FLEXARM_K_SHIFT")
    put("twice.h", h.replace("#define FLEXARM_K_SHIFT", "#define FLEXARM_K_SHIFT 1\n#define FLEXARM_K_SHIFT"),
        "twice")
    put("dims.h", h.replace("FLEXARM_K[2][10]", "FLEXARM_K[2][9]"), "FLEXARM_K")
    put("binary.h", b, "UTF-8")
    put("huge.json", " " * (2 << 20), "bytes")
    (d / "dir.h").mkdir()
    out.append(("dir.h", d / "dir.h", "directory"))
    os.mkfifo(d / "fifo.bin")
    out.append(("fifo.bin", d / "fifo.bin", "regular"))
    (d / "zero.bin").symlink_to("/dev/zero")
    out.append(("zero.bin", d / "zero.bin", "regular"))
    out.append(("missing.h", d / "missing.h", "cannot read"))
    out.append(("suffix.txt", d / "ok.txt", "cannot read"))
    return out


def _scenarios(d: pathlib.Path) -> list[tuple[str, pathlib.Path, str]]:
    base = (S.SCENARIO_DIR / "fixed-point.toml").read_text()
    cases = {
        "period1": ("period_s = 0.001", "period_s = 1.0", "period_s"),
        "period5": ("period_s = 0.001", "period_s = 5.0", "period_s"),
        "periodneg": ("period_s = 0.001", "period_s = -0.001", "period_s"),
        "period0": ("period_s = 0.001", "period_s = 0", "period_s"),
        "periodtiny": ("period_s = 0.001", "period_s = 1e-9", "period_s"),
        "horizon_huge": ("horizon_s = 20.0", "horizon_s = 1e9", "horizon_s"),
        "horizon_hours": ("horizon_s = 20.0", "horizon_s = 1e5", "horizon_s"),
        "horizon_str": ("horizon_s = 20.0", 'horizon_s = "20"', "horizon_s"),
        "x0_huge": ("state = [0, 0, 0, 0, 0, 0, 0, 0]", "state = [1e6, 0, 0, 0, 0, 0, 0, 0]", "initial.state"),
        "x0_short": ("state = [0, 0, 0, 0, 0, 0, 0, 0]", "state = [0, 0]", "initial.state"),
        "pi0": ('theta1_rad = "pi/2"', 'theta1_rad = "pi/0"', "zero"),
        "nan": ('theta1_rad = "pi/2"', "theta1_rad = nan", "theta1_rad"),
        "inf": ('theta1_rad = "pi/2"', "theta1_rad = inf", "theta1_rad"),
        "name_abs": ('name = "fixed-point"', 'name = "/tmp/x"', "name"),
        "name_up": ('name = "fixed-point"', 'name = ".."', "name"),
        "name_up2": ('name = "fixed-point"', 'name = "../../x"', "name"),
        "desired_key": ("[desired]", "[desired]\nthetaX_rad = 1", "desired.thetaX_rad"),
        "initial_key": ("[initial]", "[initial]\nspeed = 1", "initial.speed"),
        "initial_num": ("[initial]\nstate = [0, 0, 0, 0, 0, 0, 0, 0]\n", "", None),
        "dist_amp": ('mode = "none"', 'mode = "measurement"\ntheta1_amplitude_rad = 1e6', "theta1_amplitude_rad"),
        "unknown_top": ("paper_table = 2", "paper_table = 2\nspeed = 3", "speed"),
        "faults_kind": ('mode = "none"', 'mode = "none"\n[faults]\nnope = {}', "faults.nope"),
        "faults_key": ('mode = "none"', 'mode = "none"\n[faults]\ndrop = {p = 2}', "key 'p'"),
        "bad_toml": ("[desired]", "[desired", "TOML"),
    }
    out = []
    for name, (a, b, words) in cases.items():
        text = base.replace(a, b)
        if name == "initial_num":
            text = text.replace("[desired]", "initial = 5\n[desired]")
            words = "initial"
        p = d / f"{name}.toml"
        p.write_text(text)
        out.append((name, p, words))
    (d / "dir.toml").mkdir()
    out.append(("dir.toml", d / "dir.toml", "regular"))
    os.mkfifo(d / "fifo.toml")
    out.append(("fifo.toml", d / "fifo.toml", "regular"))
    (d / "loop.toml").symlink_to(d / "loop.toml")
    out.append(("loop.toml", d / "loop.toml", "symbolic link"))
    return out


def _captures(d: pathlib.Path) -> list[tuple[str, pathlib.Path]]:
    """Capture files no reader can parse: empty, random, truncated, bit-flipped."""
    import gzip

    import can

    from bus import frames as F

    contract = F.Contract()
    msgs = []
    for k in range(300):
        for fid, data in F.tick_frames(contract, k, [k, -k, k, k], [0, 0, 0, 0]):
            msgs.append(can.Message(timestamp=k * 1e-3, arbitration_id=fid, data=data, is_extended_id=False))
    for suffix in ("blf", "log.gz"):
        with can.Logger(str(d / f"good.{suffix}")) as w:
            for m in msgs:
                w.on_message_received(m)
    from bus.capture import write_mf4

    write_mf4(d / "good.blf", d / "good.mf4")
    blf, gz, mf4 = ((d / f"good.{x}").read_bytes() for x in ("blf", "log.gz", "mf4"))
    noise = np.random.default_rng(1).integers(0, 256, 8000, dtype=np.uint8).tobytes()
    flipped = bytearray(blf)
    flipped[::101] = bytes(b ^ 0xA5 for b in flipped[::101])
    out = []
    for name, data in {"empty.blf": b"", "random.blf": noise, "truncated.blf": blf[: len(blf) // 2],
                       "flipped.blf": bytes(flipped), "truncated.log.gz": gz[: len(gz) // 2],
                       "gzip-noise.log.gz": gzip.compress(noise), "random.db": noise, "random.mf4": noise,
                       "truncated.mf4": mf4[: len(mf4) // 2], "header-only.mf4": mf4[:64],
                       "random.log": noise, "random.asc": noise, "random.csv": noise}.items():
        (d / name).write_bytes(data)
        out.append((name, d / name))
    return out


def _suites(d: pathlib.Path) -> list[tuple[str, pathlib.Path, str]]:
    """hil test suite files: (name, path, a word the message must hold)."""
    ok = '[[case]]\nid = "A"\n[[case.assert]]\nkind = "stable"\n'
    texts = {
        "empty": ("", "no cases"),
        "binary": ("\x00\xff" * 100, "suite"),
        "not toml": ("[[case]\n", "TOML"),
        "deep nesting": ("x = " + "[" * 5000 + "]" * 5000 + "\n", "TOML"),
        "case not table": ("case = 5\n", "case"),
        "suite not table": ("suite = 5\n" + ok, "suite"),
        "no id": ('[[case]]\n[[case.assert]]\nkind = "stable"\n', "id"),
        "id with slash": ('[[case]]\nid = "a/b"\n[[case.assert]]\nkind = "stable"\n', "id"),
        "no assert": ('[[case]]\nid = "A"\n', "case.assert"),
        "assert not table": ('[[case]]\nid = "A"\nassert = [5]\n', "case.assert"),
        "unknown kind": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "maybe"\n', "kind"),
        "unknown signal": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "bound"\nsignal = "x"\nlimit = 1\n',
                           "signal"),
        "band nan": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "settle"\nsignal = "link1_error_rad"\n'
                     'band = nan\nwithin_s = 1\n', "band"),
        "band negative": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "settle"\nsignal = "link1_error_rad"\n'
                          'band = -1\nwithin_s = 1\n', "band"),
        "window reversed": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "stable"\nfrom_s = 2\nto_s = 1\n',
                            "to_s"),
        "condition code": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "never"\n'
                           'condition = "__import__(\'os\')"\n', "condition"),
        "frame unknown": ('[[case]]\nid = "A"\ntargets = ["rig"]\n[[case.assert]]\nkind = "frame_cycle"\n'
                          'frame = "FA_NOPE"\n', "frame"),
        "baseline missing": ('[[case]]\nid = "A"\n[[case.assert]]\nkind = "baseline"\nfile = "nope.csv"\n'
                             'signal = "link1_rad"\nabs_tol = 0.1\n', "baseline"),
        "matrix huge": ('[[case]]\nid = "A"\n[case.matrix]\nlatency_ticks = {start = 0, stop = 1e6, step = 1}\n'
                        '[[case.assert]]\nkind = "stable"\n', "latency_ticks"),
        "matrix product": ('[[case]]\nid = "A"\n[case.matrix]\nlatency_ticks = {start = 0, stop = 199, step = 1}\n'
                           'dac_bits = {start = 4, stop = 16, step = 1}\nperiod_ms = {start = 1, stop = 5, step = 1}\n'
                           '[[case.assert]]\nkind = "stable"\n', "combinations"),
        "matrix not list": ('[[case]]\nid = "A"\n[case.matrix]\nlatency_ms = 5\n[[case.assert]]\nkind = "stable"\n',
                            "latency_ms"),
        "setting wrong type": ('[[case]]\nid = "A"\nformat = 31\n[[case.assert]]\nkind = "stable"\n', "format"),
        "faults not list": ('[[case]]\nid = "A"\nfaults = 5\n[[case.assert]]\nkind = "stable"\n', "faults"),
        "gains a folder": ('[suite]\ngains = "."\n' + ok, "gains"),
        "horizon huge": ('[suite]\nhorizon_s = 1e9\n' + ok, "horizon_s"),
        "targets bad": ('[[case]]\nid = "A"\ntargets = ["board"]\n[[case.assert]]\nkind = "stable"\n', "targets"),
    }
    out = []
    for name, (text, words) in texts.items():
        p = d / f"suite_{len(out)}.hil.toml"
        p.write_text(text, encoding="latin-1")
        out.append((name, p, words))
    (d / "suite_dir.hil.toml").mkdir()
    out.append(("a folder", d / "suite_dir.hil.toml", "suite_dir"))
    os.mkfifo(d / "suite_fifo.hil.toml")
    out.append(("a FIFO", d / "suite_fifo.hil.toml", "suite_fifo"))
    (d / "suite_zero.hil.toml").symlink_to("/dev/zero")
    out.append(("/dev/zero", d / "suite_zero.hil.toml", "suite_zero"))
    out.append(("missing", d / "nope.hil.toml", "no such file"))
    # the requirements file a suite names: the same hostile files, and the formats' own faults
    reqs = {"req_binary.toml": "\x00\xff" * 100, "req_huge.csv": "id\n" + "A" * (2 << 20) + "\n",
            "req_badcsv.csv": "id,title\nA,b,c,d\n", "req_badid.toml": '[[requirement]]\nid = "A B"\n',
            "req_xml.reqif": "<REQ-IF" + "<x>" * 50000, "req_zip.reqifz": "not a zip"}
    for name, text in reqs.items():
        (d / name).write_text(text, encoding="latin-1")
    (d / "req_suffix.txt").write_text("id\nA\n")
    (d / "req_dir.toml").mkdir()
    os.mkfifo(d / "req_fifo.csv")
    (d / "req_zero.csv").symlink_to("/dev/zero")
    for name in [*reqs, "req_dir.toml", "req_fifo.csv", "req_zero.csv", "req_none.toml", "req_suffix.txt"]:
        p = d / f"suite_{len(out)}.hil.toml"
        p.write_text(f'[suite]\nrequirements_file = "{name}"\n' + ok)
        out.append((f"requirements {name}", p, name))
    return out


def cases(d: pathlib.Path) -> list[tuple[str, str, list[str], str]]:
    """(class, name, argv, a word the message must hold)."""
    out = []
    for name, p, words in _tables(d):
        out.append(("gain table", name, ["validate-gains", str(p), "--quiet"], words))
    ok = str(d / "ok.h")
    for name, p, words in _scenarios(d):
        out.append(("scenario file", name, ["firmware", "run", ok, "--scenario", str(p)], words))
    for name, p in _captures(d):
        out.append(("capture file", name, ["replay", str(p), "--no-plot"], name))
    for name, p, words in _suites(d):
        out.append(("test suite", name, ["test", str(p), "--out", str(d / "t")], words))
    good = d / "good.hil.toml"
    good.write_text('[[case]]\nid = "A"\n[[case.assert]]\nkind = "stable"\n')
    (d / "notacase").mkdir()
    (d / "badcase").mkdir()
    (d / "badcase" / "case.toml").write_bytes(os.urandom(200))
    (d / "badcase" / "replay.json").write_text("{}")
    (d / "cmp").mkdir()
    (d / "cmp" / "results.json").write_text('{"cases": 5}')
    for name, argv, words in [
        ("test no file", ["test"], "suite file"),
        ("test -k bad", ["test", str(good), "-k", "A and ("], "-k"),
        ("test -k none", ["test", str(good), "-k", "nothing"], "-k"),
        ("test junit dir", ["test", str(good), "--junit", str(d)], "--junit"),
        ("test html in /proc", ["test", str(good), "--html", "/proc/x.html"], "--html"),
        ("test out file", ["test", str(good), "--out", ok], "--out"),
        ("test workers", ["test", str(good), "--workers", "0"], "--workers"),
        ("test dask rig", ["test", str(good), "--target", "rig", "--dask", "tcp://127.0.0.1:1"], "--dask"),
        ("test rig-args", ["test", str(good), "--rig-args", "'unclosed"], "--rig-args"),
        ("test compare none", ["test", str(good), "--compare", str(d / "nope")], "--compare"),
        ("test compare bad", ["test", str(good), "--compare", str(d / "cmp")], "--compare"),
        ("test replay none", ["test", "--replay", str(d / "notacase")], "--replay"),
        ("test replay bad", ["test", "--replay", str(d / "badcase")], "--replay"),
    ]:
        out.append(("test option", name, argv, words))
    for name, argv, words in [
        ("replay plot in /proc", ["replay", str(d / "good.blf"), "--plot", "/proc/x.png"], "--plot"),
        ("validate out in /proc", ["validate-gains", ok, "--out", "/proc/x.json"], "--out"),
        ("envelope nan", ["validate-gains", ok, "--envelope-angle", "nan"], "--envelope-angle"),
        ("envelope negative", ["validate-gains", ok, "--envelope-angle", "-1"], "--envelope-angle"),
        ("scenarios empty", ["validate-gains", ok, "--scenarios", ","], "--scenarios"),
        ("scenarios unknown", ["validate-gains", ok, "--scenarios", "nope"], "nope"),
        ("rmse-tol", ["validate-gains", ok, "--rmse-tol", "0"], "--rmse-tol"),
        ("period inf", ["gains", "export", "--period", "inf", "--out", str(d / "g.h")], "period"),
        ("period negative", ["gains", "export", "--period", "-1", "--out", str(d / "g.h")], "period"),
        ("export suffix", ["gains", "export", "--out", str(d / "g.txt")], "suffix"),
        ("latency", ["firmware", "run", ok, "--latency", "-1"], "--latency"),
        ("latency huge", ["firmware", "run", ok, "--latency", "1e9"], "--latency"),
        ("cutoff", ["firmware", "run", ok, "--cutoff", "0"], "--cutoff"),
        ("cutoff nyquist", ["firmware", "run", ok, "--cutoff", "600"], "--cutoff"),
        ("dac bits", ["firmware", "run", ok, "--dac-bits", "0"], "dac_bits"),
        ("i-max", ["firmware", "run", ok, "--i-max", "-5"], "i_max"),
        ("i-max huge", ["firmware", "run", ok, "--i-max", "1e300"], "i_max"),
        ("counts", ["firmware", "run", ok, "--counts-per-rev", "a,b"], "--counts-per-rev"),
        ("hold ticks", ["firmware", "run", ok, "--hold-ticks", "-1"], "--hold-ticks"),
        ("rearm ticks", ["firmware", "run", ok, "--rearm-ticks", "0"], "--rearm-ticks"),
        ("joint check", ["firmware", "run", ok, "--joint-check", "-1"], "--joint-check"),
        ("drive ticks", ["firmware", "run", ok, "--current-sense", "--drive-ticks", "0"], "--drive-ticks"),
        ("fault kind", ["firmware", "run", ok, "--fault", "explode"], "--fault"),
        ("fault key", ["firmware", "run", ok, "--fault", "drop:q=1"], "--fault"),
        ("fault id", ["firmware", "run", ok, "--fault", "drop:id=FA_NOPE"], "FA_NOPE"),
        ("fault value", ["firmware", "run", ok, "--fault", "drop:p=nan"], "--fault"),
        ("run duration", ["run", "--duration", "-1", "--out", str(d / "r")], "--duration"),
        ("run out file", ["run", "--duration", "1", "--out", str(d / "ok.h")], "--out"),
        ("run out under file", ["run", "--duration", "1", "--out", str(d / "ok.h" / "x")], "--out"),
        ("run fault at", ["run", "--duration", "1", "--out", str(d / "r"), "--fault", "kill:node=controller,at_s=5"],
         "at_s"),
        ("run restart", ["run", "--duration", "1", "--out", str(d / "r"), "--fault", "restart-transport"],
         "remote"),
        ("scenario out file", ["scenario", "fixed-point", "--out", str(d / "ok.h")], "--out"),
        ("sweep out file", ["sweep", str(ROOT / "sweeps" / "bus.toml"), "--out", str(d / "ok.h")], "--out"),
        ("sweep workers", ["sweep", str(ROOT / "sweeps" / "bus.toml"), "--workers", "0"], "--workers"),
        ("validate out dir", ["validate-gains", ok, "--out", str(d)], "--out"),
        ("export out-dir file", ["firmware", "export", ok, "--out-dir", ok], "--out-dir"),
        ("no command", [], "usage"),
        ("unknown command", ["explode"], "invalid choice"),
    ]:
        out.append(("option", name, argv, words))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = pathlib.Path(tmp)
        for cls, name, argv, words in cases(d):
            t0 = time.time()
            r = subprocess.run([*HIL, *argv], capture_output=True, text=True, timeout=120, cwd=tmp)
            wall = time.time() - t0
            said = r.stderr + r.stdout  # validate-gains reports an unreadable table in its report (exit 2)
            ok = r.returncode == 2 and "Traceback" not in said and words.lower() in said.lower()
            lines = [ln for ln in said.strip().splitlines() if words.lower() in ln.lower()] or \
                said.strip().splitlines() or [""]
            rows.append({"class": cls, "case": name, "exit": r.returncode, "ok": ok, "wall_s": round(wall, 2),
                         "message": lines[0].strip()[:160]})
            if not args.json:
                print(f"{'ok ' if ok else 'BAD'} {cls:<14} {name:<20} exit {r.returncode} {wall:5.2f} s  "
                      f"{rows[-1]['message']}")
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("\n| class | tried | exit 2, named, no traceback | slowest (s) |\n|---|---|---|---|")
    for cls in dict.fromkeys(r["class"] for r in rows):
        rs = [r for r in rows if r["class"] == cls]
        print(f"| {cls} | {len(rs)} | {sum(r['ok'] for r in rs)} | {max(r['wall_s'] for r in rs):.1f} |")


if __name__ == "__main__":
    main()
