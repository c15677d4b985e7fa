"""Bad input refused the way a good Unix tool refuses it: exit 2, a message
naming the file, line, field or option, no traceback, before any long work;
and run folders that say what they hold (manifest.json) and are never
written by two runs at once."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bus.files import FolderBusy, run_folder
from firmware_model import gains as G
from hil.design import paper
from hil.engine import scenario as S

HIL = [sys.executable, "-m", "hil"]
ROOT = pathlib.Path(__file__).resolve().parents[1]
TABLE = G.quantize(paper.K_AUG, "q31")


def hil(*args, timeout=120):
    return subprocess.run([*HIL, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def refused(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def _scenario(tmp_path, name, replace=(), extra=""):
    text = (S.SCENARIO_DIR / "fixed-point.toml").read_text()
    for a, b in replace:
        assert a in text, a
        text = text.replace(a, b)
    p = tmp_path / f"{name}.toml"
    p.write_text(text + extra)
    return p


SCENARIO_CASES = [
    ("period1", [("period_s = 0.001", "period_s = 1.0")], "", "field 'period_s'"),
    ("period_tiny", [("period_s = 0.001", "period_s = 1e-9")], "", "field 'period_s'"),
    ("horizon", [("horizon_s = 20.0", "horizon_s = 1e9")], "", "field 'horizon_s'"),
    ("horizon_hours", [("horizon_s = 20.0", "horizon_s = 1e5")], "", "field 'horizon_s'"),
    ("pi0", [('theta1_rad = "pi/2"', 'theta1_rad = "pi/0"')], "", "divides by zero"),
    ("nan", [('theta1_rad = "pi/2"', "theta1_rad = nan")], "", "desired.theta1_rad"),
    ("traversal", [('name = "fixed-point"', 'name = "../../x"')], "", "field 'name'"),
    ("absolute", [('name = "fixed-point"', 'name = "/tmp/x"')], "", "field 'name'"),
    ("desired_extra", [("[desired]", "[desired]\nthetaX_rad = 1")], "", "desired.thetaX_rad"),
    ("initial_num", [("[initial]\nstate = [0, 0, 0, 0, 0, 0, 0, 0]\n", ""), ("[desired]", "initial = 5\n[desired]")],
     "", "field 'initial'"),
    ("faults", [], '\n[faults]\ndrop = {p = 3}\n', "key 'p'"),
]


@pytest.mark.parametrize("name,replace,extra,words", SCENARIO_CASES, ids=[c[0] for c in SCENARIO_CASES])
def test_bad_scenarios_are_refused_at_once(tmp_path, name, replace, extra, words):
    p = _scenario(tmp_path, name, replace, extra)
    with pytest.raises(S.ScenarioError, match=None) as e:
        S.load(p)
    assert words in str(e.value) and str(p) in str(e.value)


def test_bad_scenarios_through_the_cli(tmp_path):
    t0 = time.time()
    refused(hil("scenario", tmp_path / "nope.toml"), "no such file")
    big = _scenario(tmp_path, "huge", [("period_s = 0.001", "period_s = 5.0")])
    h = tmp_path / "t.h"
    G.write(TABLE, h)
    refused(hil("firmware", "run", h, "--scenario", big), "period_s")
    d = tmp_path / "dir.toml"
    d.mkdir()
    refused(hil("scenario", d), "not a regular file")
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    refused(hil("scenario", fifo), "not a regular file")
    assert time.time() - t0 < 60  # refused, not run


def test_gain_table_edge_cases(tmp_path):
    h = tmp_path / "t.h"
    G.write(TABLE, h)
    text = h.read_text()
    # valid C the reader accepts: suffixes, parentheses, comments inside the array and a commented-out #define
    variants = {
        "suffix": text.replace(f"#define FLEXARM_PERIOD_US {TABLE.period_us}u", f"#define FLEXARM_PERIOD_US "
                                                                                 f"{TABLE.period_us}UL"),
        "parens": text.replace(f"#define FLEXARM_K_SHIFT {TABLE.shift}", f"#define FLEXARM_K_SHIFT ({TABLE.shift})"),
        "comments": text.replace("= {\n", "= { /* K_LQR | K_I */\n").replace(
            "#define FLEXARM_K_SHIFT", "/* #define FLEXARM_K_SHIFT 99 */\n// #define FLEXARM_K_SHIFT 98\n"
                                       "#define FLEXARM_K_SHIFT"),
        "int_min": text.replace(str(int(TABLE.raw[0, 0])), f"({int(TABLE.raw[0, 0]) + 1} - 1)", 1),
    }
    for name, v in variants.items():
        p = tmp_path / f"{name}.h"
        p.write_text(v)
        t = G.read(p)
        assert np.array_equal(t.raw, TABLE.raw) and t.shift == TABLE.shift, name
    twice = tmp_path / "twice.h"
    twice.write_text(text.replace("#define FLEXARM_K_SHIFT", "#define FLEXARM_K_SHIFT 3\n#define FLEXARM_K_SHIFT"))
    with pytest.raises(G.GainTableError, match=r"twice.h:\d+: field 'FLEXARM_K_SHIFT': defined twice"):
        G.read(twice)
    word = tmp_path / "word.h"
    word.write_text(text.replace(str(int(TABLE.raw[1, 3])), "oops", 1))
    with pytest.raises(G.GainTableError, match=r"word.h:(1[5-9]|2\d): field 'FLEXARM_K\[1\]\[3\]': cannot read"):
        G.read(word)
    d = G.to_json(TABLE)
    for field, value, words in (("shift", None, "field 'shift'"), ("numeric_format", ["q31"], "numeric_format"),
                                ("period_us", -1, "period_us"), ("shift", 32767, "field 'shift'")):
        p = tmp_path / "j.json"
        p.write_text(json.dumps(dict(d, **{field: value})))
        with pytest.raises(G.GainTableError, match=words):
            G.read(p)
    p.write_text("5")
    with pytest.raises(G.GainTableError, match="top level must be an object"):
        G.read(p)
    z = tmp_path / "zero.bin"
    z.symlink_to("/dev/zero")
    with pytest.raises(G.GainTableError, match="not a regular file"):
        G.read(z)


def test_validate_gains_refuses_checks_that_cannot_run(tmp_path):
    h = tmp_path / "t.h"
    G.write(TABLE, h)
    refused(hil("validate-gains", h, "--envelope-angle", "nan"), "--envelope-angle")
    refused(hil("validate-gains", h, "--envelope-angle", "-1"), "--envelope-angle")
    refused(hil("validate-gains", h, "--scenarios", ","), "--scenarios")
    f = tmp_path / "file"
    f.write_text("x")
    refused(hil("validate-gains", h, "--out", f / "report.json"), "is a file")
    refused(hil("gains", "export", "--period", "inf", "--out", tmp_path / "g.h"), "period")
    refused(hil("firmware", "run", h, "--hold-ticks", "-1"), "--hold-ticks")
    refused(hil("firmware", "run", h, "--joint-check", "nan"), "--joint-check")


def test_two_hil_processes_into_one_out(tmp_path):
    """A second `hil sweep` into the folder a first one is writing: refused at once with exit 2, naming the
    first one's pid, nothing of the first's disturbed (it completes, its manifest whole); the negative
    control: once the first has finished, the folder is free (`--resume` takes it, with nothing left to run)."""
    sweep = tmp_path / "s.toml"
    sweep.write_text('name = "s"\nscenario = "fixed-point"\ngains = "paper"\nhorizon_s = 10\nbackend = "c"\n'
                     '[axes]\nlatency_ms = {start = 0, stop = 30, step = 1}\n')
    out = tmp_path / "one"
    first = subprocess.Popen([sys.executable, "-m", "hil", "sweep", str(sweep), "--workers", "1", "--out", str(out),
                              "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120  # a guard against a hang, not a verdict
        while not (out / "manifest.json").exists():
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.01)
        second = hil("sweep", sweep, "--workers", "1", "--out", out, "--quiet")
        still_running = first.poll() is None
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert still_running  # the refusal came while the first held the folder
    assert second.returncode == 2 and f"another run (pid {first.pid})" in second.stderr, second.stderr
    assert first.returncode == 0, err
    m = json.loads((out / "manifest.json").read_text())
    assert m["completed"] is True and m["pid"] == first.pid and "results.csv" in m["files"]
    again = hil("sweep", "--resume", out, "--workers", "1", "--quiet")
    assert again.returncode == 0, again.stderr


def test_run_folders_have_a_manifest_and_one_writer(tmp_path):
    out = tmp_path / "runs"
    r = hil("scenario", "fixed-point", "--out", out, "--no-plots", "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "fixed-point" / "manifest.json").read_text())
    assert m["completed"] is True and m["reason"] is None and "results.json" in m["files"]
    assert not (out / "fixed-point" / ".lock").exists()
    # a second writer is refused while the first holds the folder
    with run_folder(tmp_path / "busy", "test") as state:
        with pytest.raises(FolderBusy, match=rf"another run \(pid {os.getpid()}\)"):
            with run_folder(tmp_path / "busy", "test"):
                pass
        m = json.loads((tmp_path / "busy" / "manifest.json").read_text())
        assert m["completed"] is False and m["reason"] == "running"
        state.completed = True
    assert json.loads((tmp_path / "busy" / "manifest.json").read_text())["completed"] is True
    f = tmp_path / "afile"
    f.write_text("x")
    refused(hil("scenario", "fixed-point", "--out", f), "is a file")


def test_sigterm_leaves_an_incomplete_manifest_and_no_temporary_files(tmp_path):
    """SIGTERM to a sweep in the middle: exit 143 (128 + SIGTERM), manifest.json
    says not completed and why, no hidden half-written file is left."""
    sweep = tmp_path / "s.toml"
    # long enough (about 6 s in the native engine) that results.csv, first saved after 2 s, comes mid-way
    sweep.write_text('name = "s"\nscenario = "fixed-point"\nhorizon_s = 10\n[axes]\n'
                     'latency_ticks = {start = 0, stop = 3.9, step = 0.1}\n')
    out = tmp_path / "out"
    p = subprocess.Popen([*HIL, "sweep", str(sweep), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "results.csv").exists():
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and "Traceback" not in err, (p.returncode, err)
    m = json.loads((out / "manifest.json").read_text())
    assert m["completed"] is False and "interrupted" in m["reason"] and "SIGTERM" in m["reason"], m["reason"]
    assert not [q.name for q in out.iterdir() if q.name.startswith(".")]


def _stretched(folder: pathlib.Path, horizon_s: float, scenario: str = "vibration") -> str:
    """A scenario file: ``scenario`` stretched to ``horizon_s``, for a run that lasts as long as a test needs
    however fast the host (the paper's 20 s scenarios finish in about 2 s with the emulator and the accurate
    solver, in a fraction of a second in the engine)."""
    text = (ROOT / "hil" / "engine" / "scenarios" / f"{scenario}.toml").read_text()
    assert "horizon_s" in text
    path = folder / f"{scenario}-{horizon_s:g}.toml"
    path.write_text("\n".join(f"horizon_s = {horizon_s}" if ln.startswith("horizon_s") else ln
                              for ln in text.splitlines()) + "\n")
    return str(path)


#: validate-gains the slow way (the emulator, the adaptive solver)
SLOW = ("--backend", "python", "--solver", "accurate")


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_a_long_run_answers_ctrl_c_within_a_second(tmp_path):
    """validate-gains runs a scenario stretched to 600 s with the firmware
    in the loop (minutes with the emulator and the accurate solver): SIGINT
    2 s after the CLI has its handlers ends it within a second, exit 130, no
    traceback."""
    h = tmp_path / "t.h"
    G.write(TABLE, h)
    p = subprocess.Popen([*HIL, "validate-gains", str(h), "--quiet", "--scenarios",
                          _stretched(tmp_path, 600.0, "fixed-point"),
                          *SLOW], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _interrupted_within_a_second(p, 2.0)


def _interrupted_within_a_second(p: subprocess.Popen, after_s: float) -> None:
    """SIGINT to ``p`` ``after_s`` after its CLI has its handlers: it must still be running then, end within a
    second, exit 130 with the one-line message and no traceback."""
    _wait_for_handlers(p.pid)
    time.sleep(after_s)
    assert p.poll() is None, "finished before the interrupt: the test needs a longer run"
    t0 = time.time()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert time.time() - t0 < 1.0 and p.returncode == 130 and "Traceback" not in err, (p.returncode, err)
    assert "interrupted (SIGINT)" in err, err


def _wait_for_handlers(pid: int, timeout_s: float = 30.0) -> None:
    """Until the process has its SIGTERM handler (SigCgt in /proc/PID/status):
    hil.cli.main installs it first thing, so the time it takes the
    interpreter to start, longer on a busy machine, is not counted."""
    end = time.time() + timeout_s
    while time.time() < end:
        try:
            with open(f"/proc/{pid}/status") as f:
                caught = next(int(ln.split()[1], 16) for ln in f if ln.startswith("SigCgt:"))
        except (OSError, StopIteration):
            return
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.002)
    raise AssertionError(f"process {pid} did not install its SIGTERM handler within {timeout_s:g} s")


@pytest.mark.serial  # the rig in real time, or a wall-clock promise
def test_an_interrupt_while_the_libraries_import_ends_the_command(tmp_path):
    """SIGINT in the first 0.55 s after the CLI has its handlers, while numpy, scipy and fmpy are importing:
    every time exit 130 with the one-line message, never a traceback, never
    a run that goes on to exit 0 (an interrupt swallowed by a library's
    optional import)."""
    import random

    h = tmp_path / "t.h"
    G.write(TABLE, h)
    rng = random.Random(11)
    for _ in range(12):
        p = subprocess.Popen([*HIL, "validate-gains", str(h), "--quiet", *SLOW], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        _wait_for_handlers(p.pid)  # from there on the CLI answers; before it, the interpreter is still starting
        time.sleep(rng.uniform(0.0, 0.55))
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 130 and "Traceback" not in err and "interrupted (SIGINT)" in err, \
            (p.returncode, err, out[-300:])


def test_an_interrupt_inside_a_codec_keeps_its_signal():
    """Python remakes an exception raised inside a codec with the codec's
    words (a clean-clone run's SIGINT, landing while a zip member's name was
    decoded, read "interrupted (decoding with 'cp437' codec failed ...)"):
    the signal is read from the original, the remade one's cause."""
    import codecs

    from bus.files import signal_of
    from hil.signals import interrupted_exit_code

    def search(name):
        if name == "flexarm_test_interrupted":
            def decode(data, errors="strict"):
                raise KeyboardInterrupt(NEXT[0])
            return codecs.CodecInfo(None, decode, name=name)
        return None

    NEXT = ["SIGTERM"]
    codecs.register(search)
    try:
        for sent, name, code in (("SIGTERM", "SIGTERM", 143), ("", "SIGINT", 130)):
            NEXT[0] = sent
            with pytest.raises(KeyboardInterrupt) as got:
                b"x".decode("flexarm_test_interrupted")
            assert "codec failed" in str(got.value)  # the remade one: its words are not the signal's
            assert signal_of(got.value) == name and interrupted_exit_code(got.value) == code
    finally:
        codecs.unregister(search)
    assert signal_of(KeyboardInterrupt()) == "SIGINT" and signal_of(KeyboardInterrupt("SIGTERM")) == "SIGTERM"


def test_bad_dbc_files_are_refused_with_their_name(tmp_path):
    """The contract's loader (bus.frames.Contract): garbage, an empty file, a
    folder, a missing file, overlapping signals, a frame without the CRC and
    alive counter where they belong: each a FrameError naming the file."""
    from bus import frames as F

    good = pathlib.Path(F.DBC_PATH).read_text()
    cases = {"garbage.dbc": "garbage {{{", "empty.dbc": "",
             "overlap.dbc": good.replace("BO_ 16 FA_CMD: 8 CONTROLLER",
                                         'BO_ 16 FA_CMD: 8 CONTROLLER\n SG_ x : 0|8@1+ (1,0) [0|255] "" PLANT'),
             "nocrc.dbc": good.replace(" SG_ crc : 0|8@1+ (1,0) [0|255] \"\" PLANT\n", "", 1)}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "dir.dbc").mkdir()
    for name in (*cases, "dir.dbc", "missing.dbc"):
        with pytest.raises(F.FrameError, match=str(tmp_path / name)):
            F.Contract(tmp_path / name)


@pytest.mark.parametrize("backend", ["python", "c"])
def test_an_i_max_the_output_scale_cannot_hold_is_refused(backend):
    """--i-max 1e300 used to run on the Python back-end (zero current) and
    diverge on the C one: arm_scale's int8 shift cannot hold the scale.
    Both refuse it now, naming the field."""
    from bus.board import IoSpec
    from firmware_model.backends import create
    from firmware_model.firmware import FirmwareConfig, FirmwareConfigError

    with pytest.raises(FirmwareConfigError, match=r"^i_max_a: .*int8"):
        create(backend, FirmwareConfig(io=IoSpec(i_max_a=1e300)), TABLE)
    create(backend, FirmwareConfig(io=IoSpec(i_max_a=1e6)), TABLE)  # large but representable


@pytest.mark.parametrize("argv,words", [
    (["controller", "--duration", "-1"], "--duration"),
    (["controller", "--duration", "nan"], "--duration"),
    (["capture", "--decode", "--duration", "0"], "--duration"),
    (["plant", "--wait", "inf"], "--wait"),
    (["plant", "--rt-priority", "1000"], "--rt-priority"),
    (["plant", "--cpu", "99"], "--cpu"),
    (["capture", "--decode", "--cpu", "-1"], "--cpu"),
    (["sweep", "x.toml", "--workers", "1000"], "--workers"),
    (["sweep", "x.toml", "--dask", ""], "--dask"),
    (["replay", "x.log", "--bitrate", "0"], "--bitrate"),
    (["replay", "x.log", "--bitrate", "-5"], "--bitrate"),
    (["capture", "--decode", "--interface", "slcan", "--channel", "/dev/null", "--duration", "1"], "slcan"),
    (["controller", "--interface", "remote", "--channel", "ws://127.0.0.1:9/", "--duration", "2"], "remote"),
    (["firmware", "run", "{table}", "--fault", "kill:node=plant,at_s=1"], "hil run"),
    (["firmware", "run", "{table}", "--fault", "drop:id=FA_CMD,p=0.1,p=0.2"], "twice"),
    (["firmware", "run", "{table}", "--fault", "drop:"], "write 'drop' alone for the kind's defaults"),
    (["design", "--g", "nan"], "argument --g"),
    (["design", "--g", "inf"], "argument --g"),
    (["design", "--g", "1e308"], "argument --g"),
])
def test_values_that_cannot_be_meant_are_refused(tmp_path, argv, words):
    """A duration of 0, -1 or nan, an impossible priority or CPU, a zero
    bitrate, 1000 workers, an empty scheduler address, a bus that cannot be
    opened here, a node fault in lock-step, a fault key given twice or a
    colon with no keys, a gravity of nan, inf or 1e308: each refused before
    any work (nothing on stdout; a bus within its connect timeout) with exit
    2, the option or the interface named, no traceback. Before: `--duration
    0` ran for ever, `-1` exited 0, `--bitrate 0` divided by zero, a bus that
    could not open was a traceback with exit 1, `--g nan` named no option and
    `drop:` ran as `drop`."""
    table = tmp_path / "t.h"
    G.write(TABLE, table)
    r = subprocess.run([*HIL, *[a.format(table=table) for a in argv]], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, (r.returncode, r.stderr[-800:])
    assert r.stdout == ""


@pytest.mark.parametrize("kind", ["gains number", "scenario number", "huge range", "deep nesting", "dev zero",
                                  "fifo", "q number", "q dev zero", "design dev zero", "bad results"])
def test_hostile_sweep_and_design_inputs_are_named(tmp_path, kind):
    """Inputs that used to raise (TypeError, OverflowError, RecursionError,
    AttributeError) or to read until memory ran out or block for ever: each
    refused with exit 2 within seconds, the file or key named, no traceback."""
    s = tmp_path / "s.toml"
    base = 'name = "s"\nscenario = "fixed-point"\nhorizon_s = 0.2\n[axes]\nlatency_ticks = [0, 1]\n'
    argv = ["sweep", str(s), "--out", str(tmp_path / "out"), "--quiet"]
    name = str(s)
    if kind == "gains number":
        s.write_text("gains = 5\n" + base)
        name = "gains"
    elif kind == "scenario number":
        s.write_text(base.replace('scenario = "fixed-point"', "scenario = 5"))
        name = "scenario"
    elif kind == "huge range":
        s.write_text(base.replace("[0, 1]", "{start = 0, stop = 1e308, step = 1e-308}"))
        name = "latency_ticks"
    elif kind == "deep nesting":
        s.write_text(base.replace("[0, 1]", "[" * 5000 + "]" * 5000))
    elif kind == "dev zero":
        argv[1] = name = "/dev/zero"
    elif kind == "fifo":
        os.mkfifo(tmp_path / "f.toml")
        argv[1] = name = str(tmp_path / "f.toml")
    elif kind in ("q number", "q dev zero"):
        q = tmp_path / "q.json"
        q.write_text("5")
        argv = ["design", "--q", "/dev/zero" if kind == "q dev zero" else str(q)]
        name = "/dev/zero" if kind == "q dev zero" else str(q)
    elif kind == "design dev zero":
        h = tmp_path / "t.h"
        G.write(TABLE, h)
        argv = ["validate-gains", str(h), "--design", "/dev/zero"]
        name = "/dev/zero"
    else:  # a run folder whose results.csv is random bytes: --resume names it
        s.write_text(base)
        out = tmp_path / "out"
        assert subprocess.run([*HIL, *argv], capture_output=True, timeout=120).returncode == 0
        (out / "results.csv").write_bytes(bytes(range(256)) * 8)
        argv, name = ["sweep", "--resume", str(out), "--quiet"], "results.csv"
    r = subprocess.run([*HIL, *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and name in r.stderr and "Traceback" not in r.stderr, (r.returncode, r.stderr[-800:])


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_xcp_view_and_capture_stopped_by_a_signal(tmp_path, sig, code):
    """docs/reference/exit-codes.md: hil xcp waiting for a slave (--wait) and hil view serving a live bus end at
    SIGINT or SIGTERM with 128 + N and the one-line message; hil capture, whose end that signal is, exits 0
    with every file it writes complete (the BLF read back by python-can, the MF4 by asammdf). Each in a
    network namespace of its own (its bus cannot leave the machine)."""
    import shlex

    from conftest import netns_argv

    def start(argv):
        return subprocess.Popen([*netns_argv(), "sh", "-c", "ip link set lo up && exec " + shlex.join([*HIL, *argv])],
                                cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    ran = 0
    for argv, first_line in ((["xcp", "info", "--wait", "120"], None), (["view", "--http-port", "0"], "hil view: http"),
                             (["capture", "--out", "cap", "--ready"], "READY")):
        p = start(argv)
        if first_line:
            line = p.stdout.readline()  # it is serving, or on the bus
            assert line.startswith(first_line), (argv, line, p.stderr.read()[-800:] if p.poll() is not None else "")
        else:
            _wait_for_handlers(p.pid)
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)
        assert "Traceback" not in err, (argv, err)
        if argv[0] == "capture":
            assert p.returncode == 0, (p.returncode, err)
            import can

            with can.BLFReader(str(tmp_path / "cap" / "capture.blf")) as r:
                assert list(r) == []  # a whole file with no frame: nobody was on the bus
            from asammdf import MDF

            with MDF(str(tmp_path / "cap" / "capture.mf4")) as m:
                assert m.version.startswith("4")
        else:
            assert p.returncode == code and f"interrupted ({signal.Signals(sig).name})" in err, (argv, p.returncode,
                                                                                               err[-800:])
        ran += 1
    assert ran == 3


def test_a_long_firmware_run_computes_its_reference_beside_it_to_the_same_figures(tmp_path):
    """hil firmware run of 4.2 stretched to 120 s (past BESIDE_TICKS: the float reference in a thread beside
    the firmware's run): the reference's RMSE the same, to every bit, as the reference run alone in this
    process, and the firmware's as a run of the same spec alone."""
    from hil.commands import firmware as cmd
    from hil.design import lqr as design_mod
    from hil.engine.spec import RunSpec, run_spec
    from plant_fmu.fmu import PlantFMU
    from plant_fmu.reference import Params
    from plant_fmu.solver import FAST
    from firmware_model.firmware import FirmwareConfig

    scen = _stretched(tmp_path, 120.0)
    sc = S.load(scen)
    assert sc.horizon_s / sc.period_s >= cmd.BESIDE_TICKS
    h = tmp_path / "t.bin"
    G.write(TABLE, h)
    r = hil("firmware", "run", str(h), "--scenario", scen, "--json", "--quiet", timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    params = Params(g=sc.g_mps2)
    with PlantFMU(fmi_version=3) as plant:
        ref = S.run_closed_loop(plant, sc, "lqr_ki", params, gains=design_mod.paper_design(params), solver=FAST,
                                engine="native", keep_rows=False).metrics()
        spec = RunSpec(sc, TABLE, FirmwareConfig(fmt="q31"), "c", solver_substeps=FAST.substeps,
                       solver_first_step_s=FAST.first_step_s)
        fw = run_spec(spec, plant, params, keep_rows=False)[0].run.metrics()
    assert got["solver"]["substeps"] == FAST.substeps
    assert got["reference_rmse"] == ref["rmse"] and got["rmse"] == fw["rmse"], (got["reference_rmse"], ref["rmse"])


@pytest.mark.serial  # a wall-clock promise
def test_ctrl_c_in_a_long_firmware_run_stops_both_runs_and_leaves_no_fmu(tmp_path):
    """SIGINT 1 s into hil firmware run of 4.2 stretched to 3,600 s (the float reference in its thread beside
    the firmware's run): exit 130 within a second, the one-line message, and neither run's extracted FMU left
    in $TMPDIR."""
    h = tmp_path / "t.bin"
    G.write(TABLE, h)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.Popen([*HIL, "firmware", "run", str(h), "--scenario", _stretched(tmp_path, 3600.0), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(tmp)})
    _interrupted_within_a_second(p, 1.0)
    assert not list(tmp.iterdir()), [q.name for q in tmp.iterdir()]
