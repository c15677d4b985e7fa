"""The pytest plugin of ``hil test`` (entry point ``pytest11``: ``flexarm-hil``).

* Every ``*.hil.toml`` file pytest meets is collected as test items, one a
  case (``suite.hil.toml::LAT-MAP[latency_ms=20]``), run in lock-step (or on
  the rig with ``--hil-target rig``). pytest's ``-k``, ``-x``, ``--junitxml``
  (requirement IDs and margins as properties) and xdist (``-n``) work as for
  any test; each case leaves its folder under ``--hil-out``.
* Fixtures: ``hil_lockstep`` runs a case given as settings in virtual time
  and returns a :class:`HilRun` (its signals and the assertion helpers);
  ``hil_rig`` (module scope) runs cases on the CAN rig, each a ``hil run``
  of its own, the rig's set-up checked once for the module.

    def test_latency_budget(hil_lockstep):
        run = hil_lockstep(scenario="fixed-point", horizon_s=5, latency_ms=2)
        run.settle("link1_error_rad", band=0.02, within_s=3, hold_s=1)
        assert run.margin("bound", signal="current1_a", limit=1500) > 100
"""

from __future__ import annotations

import pathlib

import pytest

SUFFIX = ".hil.toml"


def pytest_addoption(parser):
    g = parser.getgroup("flexarm-hil", "hil test cases (*.hil.toml) and fixtures")
    g.addoption("--hil-target", choices=("lockstep", "rig"), default="lockstep",
                help="where *.hil.toml cases run (default lockstep)")
    g.addoption("--hil-out", default="runs/pytest-hil", metavar="DIR",
                help="folder of the case folders (default runs/pytest-hil)")
    g.addoption("--hil-no-plots", action="store_true", help="no PNG per assertion")
    g.addoption("--hil-rig-args", default="", metavar="ARGS", help="more hil run options for rig cases")


def pytest_collect_file(parent, file_path):
    if file_path.name.endswith(SUFFIX):
        return HilSuiteFile.from_parent(parent, path=file_path)
    return None


class HilSuiteFile(pytest.File):
    def collect(self):
        from hil.campaigns.testing import suite as T

        try:
            suite = T.load(self.path)
        except T.SuiteError as e:
            raise self.CollectError(str(e)) from None  # pytest shows the message, not a traceback
        target = self.config.getoption("--hil-target")
        for case in suite.cases:
            item = HilCaseItem.from_parent(self, name=case.id, case=case, target=target)
            for req in case.requirements:
                item.user_properties.append(("requirement", req))
            if case.skip:
                item.add_marker(pytest.mark.skip(reason=case.skip))
            elif target not in case.targets:
                item.add_marker(pytest.mark.skip(reason=f"not a {target} case (targets = {list(case.targets)})"))
            yield item


class HilCaseFailure(Exception):
    def __init__(self, result: dict):
        super().__init__(result.get("error") or "assertions failed")
        self.result = result


class HilCaseItem(pytest.Item):
    def __init__(self, *, case, target: str, **kw):
        super().__init__(**kw)
        self.case, self.target = case, target

    def runtest(self):
        from hil.campaigns.testing import runner

        out = pathlib.Path(self.config.getoption("--hil-out"))
        folder = runner.case_folder(out / self.path.name.removesuffix(SUFFIX), self.case.id)
        plots = not self.config.getoption("--hil-no-plots")
        if self.target == "rig":
            import shlex

            result = runner.run_rig(self.case, folder, shlex.split(self.config.getoption("--hil-rig-args")), plots)
        else:
            _, result = runner.run_indexed((0, self.case, folder, plots))
        self.user_properties.append(("target", self.target))
        self.user_properties.append(("folder", str(folder)))
        for i, a in enumerate(result.get("assertions", []), 1):
            self.user_properties.append((f"margin[{i}] {a['label']}", f"{a.get('margin')} {a.get('unit', '')}".strip()))
        _attach_html_extras(self, result)
        if not result.get("passed"):
            raise HilCaseFailure(result)

    def repr_failure(self, excinfo):
        if isinstance(excinfo.value, HilCaseFailure):
            r = excinfo.value.result
            lines = [f"hil case {r['id']} failed ({r.get('folder', '')})"]
            if r.get("error"):
                lines.append(f"  error: {r['error']}")
            for a in r.get("assertions", []):
                lines.append(f"  {'ok ' if a['passed'] else 'NOT'} {a['label']}: margin {a.get('margin')} "
                             f"{a.get('unit', '')} ({a['message']})")
            return "\n".join(lines)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, None, f"hil case {self.case.id}"


def _attach_html_extras(item, result: dict) -> None:
    """With pytest-html, each assertion's plot goes into the report (inlined with --self-contained-html)."""
    plugin = item.config.pluginmanager.getplugin("html")
    if plugin is None or not result.get("plots"):
        return
    try:
        from pytest_html import extras
    except ImportError:
        return
    import base64

    folder = pathlib.Path(result["folder"])
    found = getattr(item, "extras", [])
    for name in result["plots"]:
        try:
            found.append(extras.png(base64.b64encode((folder / name).read_bytes()).decode(), name))
        except OSError:
            continue
    item.extras = found


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    if isinstance(item, HilCaseItem) and call.when == "call":
        rep = outcome.get_result()
        extra = getattr(item, "extras", None)
        if extra:
            rep.extras = getattr(rep, "extras", []) + extra


class HilRun:
    """One run's signals (``series``) and its assertions: ``check(kind, ...)``
    gives the :class:`hil.campaigns.testing.asserts.Outcome`, ``margin(kind, ...)`` its
    margin, and ``settle``, ``bound``, ``rmse``, ``stable``, ``response``,
    ``never``, ``frame_cycle``, ``baseline`` assert (pytest shows the margin
    and the message) and return the outcome."""

    def __init__(self, case, spec, series, folder: pathlib.Path | None = None):
        self.case, self.spec, self.series, self.folder = case, spec, series, folder

    def __getitem__(self, name: str):
        return self.series[name]

    def check(self, kind: str, **params):
        from hil.campaigns.testing import asserts as A

        a = A.parse({"kind": kind, **params}, f"{kind} assertion", pathlib.Path.cwd())
        have = set(self.series.data)
        missing = a.signals() - have
        if missing:
            raise ValueError(f"{a.label}: {', '.join(sorted(missing))} not in this run's signals (a controller-side "
                             f"signal needs framed=True in hil_lockstep)")
        return A.evaluate(a, self.series)

    def margin(self, kind: str, **params):
        return self.check(kind, **params).margin

    def _assert(self, kind, **params):
        o = self.check(kind, **params)
        assert o.passed, f"{o.label}: {o.message} (margin {o.margin} {o.unit})"
        return o

    def settle(self, signal, **p):
        return self._assert("settle", signal=signal, **p)

    def bound(self, signal, **p):
        return self._assert("bound", signal=signal, **p)

    def rmse(self, signal, **p):
        return self._assert("rmse", signal=signal, **p)

    def stable(self, **p):
        return self._assert("stable", **p)

    def response(self, when, then, **p):
        return self._assert("response", when=when, then=then, **p)

    def never(self, condition, **p):
        return self._assert("never", condition=condition, **p)

    def frame_cycle(self, frame, **p):
        return self._assert("frame_cycle", frame=frame, **p)

    def baseline(self, file, **p):
        return self._assert("baseline", file=str(file), **p)


def _lockstep_run(settings: dict, framed: bool, folder: pathlib.Path | None, base_dir: pathlib.Path):
    from hil.campaigns.testing import runner
    from hil.campaigns.testing import suite as T

    case = T.make_case(settings, base_dir=base_dir)
    spec, series, info = runner.run_lockstep(case, trace=framed, radius=True)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        series.write_csv(folder / "series.csv")
    return HilRun(case, spec, series, folder)


@pytest.fixture
def hil_lockstep(request, tmp_path):
    """Run settings (a case's keys: scenario, gains, horizon_s, latency_ms,
    faults, format, ...) in virtual time; ``framed=True`` (the default where
    faults are given) records the controller's side (mode, safe,
    fault_active, cmd_age_ticks). Paths (gains, scenario files) are relative
    to the test file's folder. Returns a :class:`HilRun`; its series.csv is
    kept in the test's tmp_path."""
    n = [0]

    def run(framed: bool | None = None, **settings):
        n[0] += 1
        framed = bool(settings.get("faults")) if framed is None else framed
        return _lockstep_run(settings, framed, tmp_path / f"run{n[0]}", request.path.parent)

    return run


#: the settings that configure the controller (the board): fixed for the module's rig, the same in every case
CONTROLLER_SETTINGS = ("gains", "format", "period_ms", "latency_ms", "latency_ticks", "clock_mhz", "velocity_source",
                       "velocity_cutoff_hz", "backend", "scenario", "encoder_bits", "counts_per_rev", "dac_bits",
                       "i_max_a", "rate_lsb_rad_s")


class HilRig:
    """The CAN rig of a module: the controller node (``hil controller``, the
    emulated board) started once on a bus of its own, and each case a plant
    and capture against it (``hil run --backend external``), as with a board
    on the bench. ``settings`` configure the controller
    (:data:`CONTROLLER_SETTINGS`); a case may change the rest (horizon,
    faults)."""

    def __init__(self, folder: pathlib.Path, rig_args: list[str], base_dir: pathlib.Path, settings: dict):
        import socket
        import subprocess
        import sys

        from hil.campaigns.testing import runner
        from hil.campaigns.testing import suite as T

        self.folder, self.rig_args, self.base_dir, self.n = folder, rig_args, base_dir, 0
        self.settings = dict(settings)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as so:  # a udp_multicast port of its own
            so.bind(("127.0.0.1", 0))
            self.port = so.getsockname()[1]
        case = T.make_case({**self.settings, "targets": ["rig"]}, [{"kind": "stable"}], "controller", base_dir)
        spec = case.spec()
        argv = runner.rig_argv(case, spec, folder / "controller")
        # hil run's firmware and board options are hil controller's too; the run's own go
        skip = {"--duration": 1, "--out": 1, "--no-lockstep": 0, "--quiet": 0, "--fault": 1, "--fault-seed": 1}
        keep = []
        i = 4
        while i < len(argv):
            if argv[i] in skip:
                i += 1 + skip[argv[i]]
                continue
            keep.append(argv[i])
            i += 1
        self.stderr = open(folder / "controller.stderr", "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "hil", "controller", *keep, "--duration", "86400",
                                      "--port", str(self.port), "--out", str(folder / "controller.json")],
                                     stdout=subprocess.DEVNULL, stderr=self.stderr)

    def run(self, asserts: list[dict], **settings) -> dict:
        """Run a case against the module's controller and check ``asserts``;
        returns the case's result (passed, assertions with margins, the
        rig's timing). A controller setting that differs is refused."""
        from hil.campaigns.testing import runner
        from hil.campaigns.testing import suite as T

        clash = sorted(k for k in settings if k in CONTROLLER_SETTINGS and settings[k] != self.settings.get(k))
        if clash:
            raise ValueError(f"hil_rig: {', '.join(clash)} configure the controller, started once for the module "
                             f"(hil_rig_settings); a case cannot change them")
        if self.proc.poll() is not None:
            raise RuntimeError(f"hil_rig: the controller exited ({self.proc.returncode}); see "
                               f"{self.folder / 'controller.stderr'}")
        self.n += 1
        case = T.make_case({**self.settings, **settings, "targets": ["rig"]}, asserts, f"rig{self.n}", self.base_dir)
        return runner.run_rig(case, self.folder / f"rig{self.n}",
                              [*self.rig_args, "--backend", "external", "--port", str(self.port)])

    def close(self) -> None:
        import signal
        import subprocess

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.stderr.close()


@pytest.fixture(scope="module")
def hil_rig_settings():
    """The controller's settings of a module's ``hil_rig`` (override it in the module): gains, format, latency,
    scenario (its set points), board. Default: the paper's gains in q31 on the C node."""
    return {}


@pytest.fixture(scope="module")
def hil_rig(request, tmp_path_factory, hil_rig_settings):
    """The CAN rig for a module's tests (:class:`HilRig`); skipped where it cannot run here (no build)."""
    import shlex

    from firmware_model import cref

    if not cref.LIBRARY.exists():
        pytest.skip("the rig needs the build (make fmu firmware)")
    rig = HilRig(tmp_path_factory.mktemp("hil-rig"), shlex.split(request.config.getoption("--hil-rig-args")),
                 request.path.parent, hil_rig_settings)
    yield rig
    rig.close()
