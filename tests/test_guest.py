"""The SocketCAN tests (tests/test_socketcan.py) in a Linux guest whose
kernel has CAN (tests/guest.py): booted with no network device, they run
against vcan0 there, and their JUnit comes back through the guest's shared
folder, read by junitparser. Where no guest can start (no QEMU, no kernel
with vcan, not root) this skips with the reason; the guest never outlives
the test."""

from __future__ import annotations

import pathlib
import subprocess

import pytest

import guest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_socketcan_suite_in_a_guest(tmp_path):
    try:
        guest.check()
    except guest.GuestUnavailable as e:
        pytest.skip(f"no guest here: {e}")
    work = tmp_path / "guest"
    # pytest's plugins not loaded (hypothesis alone is 1.9 s of imports on the host, minutes over 9p under TCG):
    # these tests use none of them
    script = (f"cd {ROOT} && PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 .venv/bin/python -m pytest -q -p no:cacheprovider "
              f"tests/test_socketcan.py --durations=0 --junitxml /mnt/junit.xml -o junit_family=xunit2\n")
    code, output, wall_s = guest.run(script, work=work, timeout_s=720)
    from junitparser import JUnitXml

    assert (work / "junit.xml").exists(), output[-3000:] + (work / "console.txt").read_text(errors="replace")[-2000:]
    suites = list(JUnitXml.fromfile(str(work / "junit.xml")))
    cases = [c for s in suites for c in s]
    assert code == 0 and len(cases) == 3, output[-3000:]
    assert all(c.is_passed and not c.is_skipped for c in cases), output[-3000:]
    left = subprocess.run(["pgrep", "-f", f"fsdev local,id=w,path={work}"], capture_output=True, text=True)
    assert left.stdout.strip() == ""  # no QEMU of this guest left running
