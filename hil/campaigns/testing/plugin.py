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

* Requirements: ``@pytest.mark.requirement("REQ-31", ...)`` on a test names what
  it checks, as ``requirements = [...]`` does on a case; ``--hil-requirements
  FILE`` (TOML, CSV or ReqIF) is the list to trace against (an ID no file
  holds is a usage error naming the test). The trace matrix (requirement ->
  tests -> verdict and least margin) goes to ``--hil-out``: trace.json,
  trace.csv, trace.reqif, with the JUnit properties ``requirement``.
* ``--hil-coverage``: the firmware C's lines and branches the hil cases and
  the ``hil_lockstep`` runs reached (gcc's coverage, summed by gcovr; under
  xdist each worker dumps its own counts): ``--hil-out``/coverage.xml and
  coverage/index.html, and each requirement's coverage in trace.json.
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
    g.addoption("--hil-requirements", default=None, metavar="FILE",
                help="requirements file (TOML, CSV, ReqIF) to trace the tests against: the matrix in --hil-out")
    g.addoption("--hil-coverage", action="store_true",
                help="firmware coverage of the hil cases and hil_lockstep runs (gcc --coverage, gcovr): "
                     "coverage.xml and coverage/index.html in --hil-out")


_config = None  # the session's config (pytest_runtest_logreport is given only the report)


def pytest_configure(config):
    global _config
    _config = config
    config.addinivalue_line("markers", "requirement(*ids): the requirement IDs a test checks (the hil trace matrix)")
    config._hil_trace = {}  # nodeid -> {requirements, verdict, assertions (their margins), coverage}
    if config.getoption("--hil-coverage", False):
        from hil.campaigns.testing import coverage

        out = pathlib.Path(config.getoption("--hil-out"))
        try:
            if not hasattr(config, "workerinput"):  # the xdist controller (or the only process) builds it once
                coverage.build()
                import shutil

                shutil.rmtree(out / "coverage", ignore_errors=True)
            coverage.activate(out / "coverage" / "counts")
        except coverage.CoverageError as e:
            raise pytest.UsageError(str(e)) from None


def _requirements_file(config):
    path = config.getoption("--hil-requirements")
    if not path:
        return None
    from hil.campaigns.testing import trace as R

    if not hasattr(config, "_hil_requirements"):
        try:
            config._hil_requirements = R.load(path)
        except R.RequirementsError as e:
            raise pytest.UsageError(f"--hil-requirements: {e}") from None
    return config._hil_requirements


def pytest_collection_modifyitems(config, items):
    reqs = _requirements_file(config)
    known = {q.id for q in reqs} if reqs is not None else None
    for item in items:
        ids = [i for m in item.iter_markers("requirement") for i in m.args]
        bad = [i for i in ids if not isinstance(i, str) or not i]
        if bad:
            raise pytest.UsageError(f"{item.nodeid}: @pytest.mark.requirement takes requirement IDs as text, got "
                                    f"{bad[0]!r}")
        if not isinstance(item, HilCaseItem):
            item.user_properties.extend(("requirement", i) for i in ids)
        named = [v for k, v in item.user_properties if k == "requirement"]
        lost = [i for i in named if known is not None and i not in known]
        if lost:
            raise pytest.UsageError(f"{item.nodeid}: requirement {', '.join(map(repr, lost))} is not in "
                                    f"--hil-requirements {config.getoption('--hil-requirements')}")


def pytest_runtest_logreport(report):
    """The trace: each test's verdict (from its call, or its setup where that failed or skipped)."""
    config = _config
    if config is None or not hasattr(config, "_hil_trace"):
        return
    reqs = [v for k, v in report.user_properties if k == "requirement"]
    cov = next((v for k, v in report.user_properties if k == "hil_coverage"), None)
    entry = config._hil_trace.get(report.nodeid)
    if report.when == "setup" and (report.failed or report.skipped):
        verdict = "error" if report.failed else "skipped"
    elif report.when == "call":
        verdict = "passed" if report.passed else "skipped" if report.skipped else "failed"
    elif report.when == "teardown" and report.failed and entry is not None:
        verdict = "error"
    else:
        return
    margins = []  # the case's assertions as its margin properties give them
    for k, v in report.user_properties:
        if str(k).startswith("margin[") and isinstance(v, str):
            num, _, unit = v.partition(" ")
            try:
                margins.append({"label": k.split("] ", 1)[-1], "margin": float(num), "unit": unit})
            except ValueError:
                continue
    config._hil_trace[report.nodeid] = {"requirements": reqs, "verdict": verdict, "assertions": margins,
                                        "coverage": cov or (entry or {}).get("coverage")}


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session, exitstatus):
    """The trace matrix and the coverage report, in the controller (xdist) or the only process."""
    config = session.config
    if hasattr(config, "workerinput"):
        return
    entries = dict(sorted(config._hil_trace.items()))  # xdist reports in completion order
    reqs = _requirements_file(config)
    coverage_on = config.getoption("--hil-coverage")
    if not coverage_on and reqs is None and not any(e["requirements"] for e in entries.values()):
        return
    from hil.campaigns.testing import coverage
    from hil.campaigns.testing import trace as R

    out = pathlib.Path(config.getoption("--hil-out"))
    out.mkdir(parents=True, exist_ok=True)
    results = [{"id": nid, "requirements": e["requirements"], "skipped": e["verdict"] == "skipped",
                "error": e["verdict"] == "error", "passed": e["verdict"] == "passed", "assertions": e["assertions"]}
               for nid, e in entries.items()]
    rows = R.matrix(reqs, results)
    cov = None
    if coverage_on:
        measured = {nid for nid, e in entries.items() if e.get("coverage")}
        by_req = {q["id"]: sum(1 for c in q["cases"] if c["case"] in measured) for q in rows}
        try:
            cov = coverage.report(out, out / "coverage" / "counts", "pytest", by_req)
            cov["cases_measured"] = len(measured)
        except coverage.CoverageError as e:
            config._hil_coverage_error = str(e)
    R.write(out, rows, config.getoption("--hil-requirements"),
            {k: coverage.brief(v) for k, v in cov["requirements"].items()} if cov else None)
    config._hil_summary = (rows, cov, out)
    if cov:
        from _pytest.junitxml import xml_key

        xml = config.stash.get(xml_key, None)
        if xml is not None:
            for key in ("line_percent", "branch_percent", "cases_measured"):
                xml.add_global_property(f"coverage.{key}", "" if cov.get(key) is None else str(cov[key]))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    summary = getattr(config, "_hil_summary", None)
    if getattr(config, "_hil_coverage_error", None):
        terminalreporter.write_line(f"hil coverage: {config._hil_coverage_error}", red=True)
    if summary is None:
        return
    from hil.campaigns.testing import trace as R

    rows, cov, out = summary
    t = R.totals(rows)
    terminalreporter.write_sep("-", "hil requirements")
    terminalreporter.write_line(f"{t['passed']} passed, {t['failed']} failed, {t['skipped']} only skipped, "
                                f"{t['not covered']} not covered of {t['requirements']}: {out / 'trace.csv'}")
    for line in R.problems(rows):
        terminalreporter.write_line(f"  {line}")
    if cov:
        from hil.campaigns.testing.coverage import percent_text as pct

        terminalreporter.write_line(f"firmware coverage ({cov['cases_measured']} runs): lines "
                                    f"{pct(cov['line_percent'])}, branches {pct(cov['branch_percent'])}: "
                                    f"{out / 'coverage.xml'}")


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
        if (result.get("run") or {}).get("coverage"):
            self.user_properties.append(("hil_coverage", result["run"]["coverage"]))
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
        self.coverage = None  # with --hil-coverage: the folder of this run's counts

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


def _lockstep_run(settings: dict, framed: bool, folder: pathlib.Path | None, base_dir: pathlib.Path,
                  requirements: list[str] | None = None):
    from hil.campaigns.testing import coverage, runner
    from hil.campaigns.testing import suite as T

    case = T.make_case(settings, base_dir=base_dir)
    measured = requirements is not None and coverage.measures(case)
    if measured:
        coverage.begin_case()
    spec, series, info = runner.run_lockstep(case, trace=framed, radius=True)
    run = HilRun(case, spec, series, folder)
    if measured:
        run.coverage = coverage.end_case(requirements)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        series.write_csv(folder / "series.csv")
    return run


@pytest.fixture
def hil_lockstep(request, tmp_path):
    """Run settings (a case's keys: scenario, gains, horizon_s, latency_ms,
    faults, format, ...) in virtual time; ``framed=True`` (the default where
    faults are given) records the controller's side (mode, safe,
    fault_active, cmd_age_ticks). Paths (gains, scenario files) are relative
    to the test file's folder. Returns a :class:`HilRun`; its series.csv is
    kept in the test's tmp_path."""
    from hil.campaigns.testing import coverage

    n = [0]
    reqs = None
    if coverage.active():  # the counts of the test's runs, added to those of the tests with its requirements
        reqs = [i for m in request.node.iter_markers("requirement") for i in m.args]

    def run(framed: bool | None = None, **settings):
        n[0] += 1
        framed = bool(settings.get("faults")) if framed is None else framed
        r = _lockstep_run(settings, framed, tmp_path / f"run{n[0]}", request.path.parent, reqs)
        props = request.node.user_properties
        if r.coverage is not None and not any(k == "hil_coverage" for k, _ in props):
            props.append(("hil_coverage", str(r.coverage)))
        return r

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
