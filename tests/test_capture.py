"""The capture's writers (bus/capture.py): the .log, .asc, .blf and
capture.csv of a capture read back frame for frame by python-can and by
can-utils' log2asc and asc2log (readers nobody here wrote), what a flush
leaves readable without a close, and the analysis of what was written."""

import csv
import shutil
import subprocess

import can
import pytest

from bus import capture as C
from bus import frames as F

CONTRACT = F.Contract()


def _frames(n_ticks=50):
    msgs, t = [], 1_700_000_000.0
    for k in range(n_ticks):
        for fid, data in F.tick_frames(CONTRACT, k, [k, -k, 3 * k, 40000 + k], [k, 0, -k, 7]):
            msgs.append(can.Message(timestamp=t, arbitration_id=fid, data=data, is_extended_id=False))
            t += 0.000137
        fid, data = CONTRACT.encode(F.CMD, dict(code1=-k, code2=k, tick=k), k)
        msgs.append(can.Message(timestamp=t + 0.0002, arbitration_id=fid, data=data, is_extended_id=False))
        t += 0.001
    return msgs


def test_capture_files_are_read_back_by_python_can(tmp_path):
    msgs = _frames()
    cap = C.Capture(tmp_path, CONTRACT)
    for m in msgs:
        cap.on_message_received(m)
    cap.close()
    for fmt in ("log", "asc", "blf"):
        back = C.read(tmp_path / f"capture.{fmt}")
        assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
               [(m.arbitration_id, bytes(m.data)) for m in msgs], fmt
        gaps = [b.timestamp - a.timestamp for a, b in zip(back, back[1:])]
        want = [b.timestamp - a.timestamp for a, b in zip(msgs, msgs[1:])]
        assert max(abs(g - w) for g, w in zip(gaps, want)) < 2e-6, fmt
    with open(tmp_path / "capture.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(msgs) and all(r["crc_ok"] == "1" for r in rows)
    cmd = [r for r in rows if r["frame"] == F.CMD]
    assert [int(r["FA_CMD.code1"]) for r in cmd] == [-k for k in range(50)]
    enc = [r for r in rows if r["frame"] == F.ENC_MOTOR]
    assert [int(r["FA_ENC_MOTOR.count4"]) for r in enc] == [40000 + k for k in range(50)]
    a = C.analyse(C.read(tmp_path / "capture.log"), CONTRACT, 1_000_000)
    assert a["frames"][F.SYNC] == {"frames": 50, "bad_crc": 0, "lost": 0, "stale": 0}
    assert a["commands_matched"] == 50
    assert a["latency_us"]["p50"] == pytest.approx(137.0 + 200.0, abs=1.0)  # one frame gap, then 200 us
    assert a["bits"] == sum(F.frame_bits(m.arbitration_id, bytes(m.data)) for m in msgs)


def test_a_flushed_capture_reads_back_without_its_close(tmp_path):
    """What Capture.flush (every 100 ms) has written is readable even if the
    capture process dies before closing its files: python-can reads every
    frame of the .log, .asc and .blf files and the CSV has every row."""
    import shutil as sh

    msgs = _frames()
    cap = C.Capture(tmp_path / "live", CONTRACT)
    for m in msgs:
        cap.on_message_received(m)
    cap.flush()
    dead = tmp_path / "dead"  # the files as a SIGKILL would leave them: copied before any close
    sh.copytree(tmp_path / "live", dead)
    cap.close()
    for fmt in ("log", "asc", "blf"):
        back = C.read(dead / f"capture.{fmt}")
        assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
               [(m.arbitration_id, bytes(m.data)) for m in msgs], fmt
    assert len((dead / "capture.csv").read_text().splitlines()) == len(msgs) + 1


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils is not installed (apt-get install can-utils)")
def test_capture_files_are_read_by_can_utils(tmp_path):
    msgs = _frames()
    cap = C.Capture(tmp_path, CONTRACT, formats=("log", "asc"))
    for m in msgs:
        cap.on_message_received(m)
    cap.close()
    out = tmp_path / "from_log.asc"
    subprocess.run(["log2asc", "-I", str(tmp_path / "capture.log"), "-O", str(out), "vcan0"], check=True)
    lines = [ln.split() for ln in out.read_text().splitlines() if " Rx " in ln]
    assert len(lines) == len(msgs)
    assert [(int(ln[2], 16), bytes(int(b, 16) for b in ln[6:])) for ln in lines] == \
           [(m.arbitration_id, bytes(m.data)) for m in msgs]
    r = subprocess.run(["asc2log", "-I", str(tmp_path / "capture.asc")], capture_output=True, text=True, check=True)
    frames = [ln.split()[2] for ln in r.stdout.splitlines() if "#" in ln]
    assert [(int(f.split("#")[0], 16), bytes.fromhex(f.split("#")[1])) for f in frames] == \
           [(m.arbitration_id, bytes(m.data)) for m in msgs]


@pytest.mark.parametrize("formats, source", [(("log", "asc", "blf", "csv", "mf4"), "blf"), (("log", "mf4"), "log"),
                                             (("asc", "mf4"), "blf")])
def test_the_mf4_is_made_at_close_from_the_blf_or_the_log(tmp_path, formats, source):
    """capture.mf4 is written at close from the BLF where there is one, else from the log, and a BLF is
    added for it where neither was asked; python-can's MF4 reader gives every frame back; a capture told to
    leave the MF4 to its caller writes none; the frame count is the frames given; the folder is made with
    its parents."""
    msgs = _frames(10)
    folder = tmp_path / "a" / "b"
    cap = C.Capture(folder, CONTRACT, formats=formats)
    assert set(cap.paths) == ({*formats} - {"mf4"}) | {source} and cap.mf4 == folder / "capture.mf4"
    for m in msgs:
        cap.on_message_received(m)
    cap.close()
    assert cap.frames == len(msgs)
    back = list(C.iter_frames(folder / "capture.mf4"))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
    assert abs(back[-1].timestamp - back[0].timestamp - (msgs[-1].timestamp - msgs[0].timestamp)) < 2e-6
    later = C.Capture(tmp_path / "later", CONTRACT, formats=formats, mf4_at_close=False)
    later.on_message_received(msgs[0])
    later.close()
    assert not (tmp_path / "later" / "capture.mf4").exists() and later.mf4 == tmp_path / "later" / "capture.mf4"


def test_capture_csv_rows_of_every_kind(tmp_path):
    """capture.csv: a contract frame's every signal under FRAME.signal (alive too), crc_ok 1; a frame whose
    CRC fails: its name, crc_ok 0 and no values; a frame of another ID: no name, crc_ok empty, no values."""
    fid, data = CONTRACT.encode(F.CMD, {"code1": -3, "code2": 4, "tick": 9}, 5)
    bad = bytes([data[0] ^ 1]) + data[1:]
    w = C.DecodedCsvWriter(tmp_path / "c.csv", CONTRACT)
    for d, i in ((data, fid), (bad, fid), (b"\x01\x02", 0x123)):
        w.on_message_received(can.Message(timestamp=2.5, arbitration_id=i, data=d, is_extended_id=False))
    w.stop()
    with open(tmp_path / "c.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    good, broken, other = rows
    assert (good["frame"], good["crc_ok"], good["FA_CMD.alive"], good["FA_CMD.code1"], good["FA_CMD.tick"]) == \
        ("FA_CMD", "1", "5", "-3", "9")
    assert (broken["frame"], broken["crc_ok"], broken["FA_CMD.code1"], broken["FA_CMD.alive"]) == ("FA_CMD", "0", "", "")
    assert (other["frame"], other["crc_ok"], other["frame_id"], other["data"], other["dlc"]) == ("", "", "0x123",
                                                                                               "0102", "2")
    assert all(v == "" for k, v in other.items() if "." in k) and good["timestamp_s"] == "2.500000"
    assert "\r\n" in (tmp_path / "c.csv").read_bytes().decode()  # csv's own line ends, not translated
