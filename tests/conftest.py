import pathlib

import pytest

from plant_fmu import fmu as fmu_mod

BUILD = pathlib.Path(__file__).resolve().parent.parent / "build"


def pytest_configure(config):
    # a suite started as a background job (make test &) inherits SIGINT ignored, and every hil process it starts
    # would too, so that the tests of Ctrl-C would send it to processes that cannot see it: a handler of our
    # own here makes the children's SIGINT the default again (exec resets a handler, not an ignored signal)
    import signal

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    missing = [v for v in (2, 3) if not (BUILD / f"flexarm_fmi{v}.fmu").exists()]
    if missing:
        raise pytest.UsageError(f"FMUs missing in {BUILD} (FMI {missing}): run `make fmu` (make test does)")
    if not (BUILD / "libflexarm_fw.so").exists():
        raise pytest.UsageError(f"{BUILD}/libflexarm_fw.so missing: run `make firmware` (make test does)")


_CACHES_CLEARED_FOR: set = set()


@pytest.fixture(autouse=True)
def _caches_built_by_the_mutant():
    """The mutation benchmark (bench/bench_mutation.py) runs each mutant's tests in a process forked from one
    that ran them on the unmutated code: what that code cached there (the contracts, the CRC and stuffing
    tables) would answer in the mutant's place. Under mutmut, the caches of the project's modules are emptied
    before each test of its first run (which finds the tests that reach each function: every test that uses a
    cached result reaches the code that builds it) and once in each mutant's run, so that the mutant builds its
    own."""
    import os
    import sys

    mutant = os.environ.get("MUTANT_UNDER_TEST")
    if mutant and (mutant == "stats" or mutant not in _CACHES_CLEARED_FOR):
        _CACHES_CLEARED_FOR.add(mutant)
        for name, module in list(sys.modules.items()):
            if name.split(".")[0] in ("bus", "firmware_model", "hil", "plant_fmu"):
                for value in list(vars(module).values()):
                    if callable(getattr(value, "cache_clear", None)):
                        value.cache_clear()
    yield


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def fmi_version(request):
    return request.param


@pytest.fixture
def plant(fmi_version):
    with fmu_mod.PlantFMU(fmi_version=fmi_version) as p:
        yield p


def free_port(udp: bool = False) -> int:
    """A port free on loopback now (the kernel's choice), so that two runs of
    the suite at once never meet on one."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hil_run_argv() -> list[str]:
    """`hil run` on a udp_multicast port of its own: two runs of the suite at once never share a bus."""
    import sys

    return [sys.executable, "-m", "hil", "run", "--port", str(free_port(udp=True))]


#: a network namespace with loopback and one uplink (a veth pair, IPv6 off so that the kernel itself sends
#: nothing), a default route through it: whatever a command sends off this host goes out on up0, and its
#: bytes are counted there, for this command alone (the machine's other traffic is in other namespaces)
_UPLINKED = r"""set -e
sysctl -qw net.ipv6.conf.all.disable_ipv6=1 net.ipv6.conf.default.disable_ipv6=1
ip link set lo up
ip link add up0 type veth peer name up1
ip addr add 10.77.0.1/24 dev up0
ip link set up1 up
ip link set up0 up
ip route add default via 10.77.0.2
tx() { awk -F'[: ]+' '$2 == "up0" {print $11}' /proc/net/dev; }
before=$(tx)
set +e
"$@"
rc=$?
echo "off-host bytes: $(( $(tx) - before ))" >&2
exit $rc
"""


def netns_argv() -> list[str]:
    """The command that runs another in a network namespace of its own (unshare; as a user, in a user namespace)."""
    import os

    return ["unshare", "--net"] if os.geteuid() == 0 else ["unshare", "--user", "--map-root-user", "--net"]


def capture_frames(log, *names: str) -> dict[str, list[tuple[float, dict]]]:
    """The frames ``names`` of a capture (.log, .blf, .asc: python-can's reader for its suffix), decoded by
    cantools with the DBC (raw values): name -> [(timestamp, signals)], in the capture's order."""
    import can
    import cantools

    from bus import frames as F

    db = cantools.database.load_file(str(F.DBC_PATH))
    by_id = {db.get_message_by_name(n).frame_id: db.get_message_by_name(n) for n in names}
    out: dict[str, list[tuple[float, dict]]] = {n: [] for n in names}
    for m in can.LogReader(str(log)):
        msg = by_id.get(m.arbitration_id)
        if msg is not None:
            out[msg.name].append((m.timestamp, msg.decode(bytes(m.data), decode_choices=False)))
    return out


def uplinked(argv: list[str]) -> list[str]:
    """``argv`` in a network namespace of its own with an uplink (:data:`_UPLINKED`); its stderr's last line
    says how many bytes it sent off the host (:func:`off_host_bytes`). Skips where no namespace can be made."""
    import shutil
    import subprocess

    netns = netns_argv()
    probe = subprocess.run([*netns, "sh", "-c", _UPLINKED, "sh", "true"], capture_output=True, text=True)
    if probe.returncode != 0 or shutil.which("ip") is None:
        pytest.skip(f"cannot make a network namespace with a veth uplink here: {probe.stderr.strip()[-200:]}")
    return [*netns, "sh", "-c", _UPLINKED, "sh", *argv]


def off_host_bytes(stderr: str) -> int:
    """The bytes an :func:`uplinked` command sent off the host, from its stderr."""
    line = [ln for ln in stderr.splitlines() if ln.startswith("off-host bytes: ")][-1]
    return int(line.split(": ")[1])


#: the modules whose every test runs the rig in real time, a browser, or a guest under emulation: these run one at
#: a time after the rest (make test), so that no other test takes their CPUs; tests elsewhere that do the same
#: carry @pytest.mark.serial
SERIAL_MODULES = {"test_rig", "test_guest", "test_socketcan", "test_view", "test_host", "test_slcan"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in SERIAL_MODULES:
            item.add_marker(pytest.mark.serial)


#: a rig run during which the hypervisor took at least this share of the CPUs in one 100 ms window (the run's
#: summary.json, host.steal, measured from /proc/stat) says nothing of the code's timing
STOLEN_WINDOW_PERCENT = 50.0
_RERUNS: list[str] = []
_TMP_PATH = pytest.StashKey[pathlib.Path]()


@pytest.fixture(autouse=True)
def _serial_tmp_path(request):
    """A `serial` test's tmp_path, kept on its item, where its rig runs leave their summaries."""
    if request.node.get_closest_marker("serial") is not None and "tmp_path" in request.fixturenames:
        request.node.stash[_TMP_PATH] = request.getfixturevalue("tmp_path")


def _stolen(item) -> str | None:
    """What the runs of a test recorded of the hypervisor's steal, where it took a CPU window from them."""
    import json

    tmp = item.stash.get(_TMP_PATH, None)
    worst = []
    for summary in (sorted(pathlib.Path(tmp).rglob("summary.json")) if tmp else []):
        try:
            steal = (json.loads(summary.read_text()).get("host") or {}).get("steal") or {}
        except (OSError, ValueError):
            continue
        if (steal.get("worst_window_percent") or 0) >= STOLEN_WINDOW_PERCENT:
            worst.append(f"{steal['worst_window_percent']:.0f} % of a 100 ms window, {steal['steal_percent']:.0f} % "
                         f"of the run")
    return "; ".join(worst) or None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    """A `serial` test that fails where its rig run recorded the hypervisor taking its CPUs (STOLEN_WINDOW_PERCENT)
    runs once more, and the terminal summary lists it with the steal; a second failure is the verdict. Any other
    failure is the verdict at once."""
    if item.get_closest_marker("serial") is None:
        return None
    from _pytest.runner import runtestprotocol

    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    reports = runtestprotocol(item, nextitem=nextitem, log=False)
    why = _stolen(item) if any(r.failed for r in reports) else None
    if why:
        _RERUNS.append(f"{item.nodeid}: failed while the hypervisor took {why}; run again")
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
    for report in reports:
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_terminal_summary(terminalreporter):
    if _RERUNS:
        terminalreporter.section("run again: the hypervisor took the CPUs")
        for line in _RERUNS:
            terminalreporter.write_line(line)
