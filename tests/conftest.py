import pathlib

import pytest

from plant_fmu import fmu as fmu_mod

BUILD = pathlib.Path(__file__).resolve().parent.parent / "build"


def pytest_configure(config):
    missing = [v for v in (2, 3) if not (BUILD / f"flexarm_fmi{v}.fmu").exists()]
    if missing:
        raise pytest.UsageError(f"FMUs missing in {BUILD} (FMI {missing}): run `make fmu` (make test does)")
    if not (BUILD / "libflexarm_fw.so").exists():
        raise pytest.UsageError(f"{BUILD}/libflexarm_fw.so missing: run `make firmware` (make test does)")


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
