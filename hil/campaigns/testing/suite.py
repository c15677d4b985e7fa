"""Test-suite files of ``hil test`` (TOML, docs/reference/suite-file.md): a ``[suite]``
table of defaults and ``[[case]]`` s, each with its settings, an optional
``[case.matrix]`` (one case per combination, named ``ID[key=value,...]``)
and its ``[[case.assert]]`` s (:mod:`hil.campaigns.testing.asserts`).

Every setting a sweep point takes (``hil.campaigns.sweep.SETTINGS``: latency_ms,
period_ms, format, encoder_bits, bitrate, fault, ...) may stand in
``[suite]`` as a default or in a case, and every case is built into a
:class:`hil.engine.spec.RunSpec` by the sweep's own rules, so a case runs exactly
as the same point of a sweep. A bad file is a :class:`SuiteError` naming
the file, the line and the key, before anything runs.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import pathlib
import re
import tomllib

from hil.engine import faults as X
from hil.campaigns import sweep as W
from hil.settings import values as V
from hil.campaigns.testing import asserts as A
from hil.campaigns.testing import signals as S
from hil.errors import HilError

SUITE_KEYS = {"name", "title", "scenario", "gains", "horizon_s", "backend", "engine", "solver", "solver_substeps",
              "solver_first_step_us", "faults", "seed", "targets", "requirements_file"}
CASE_KEYS = {"id", "title", "requirements", "scenario", "gains", "horizon_s", "faults", "seed", "matrix", "assert",
             "targets", "skip"}
TARGETS = ("lockstep", "rig")
MAX_CASES = 10_000
ID_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


class SuiteError(HilError, ValueError):
    """A suite file that cannot be run: names the file, line and key."""

    exit_code = 2


@dataclasses.dataclass
class Case:
    """One case, its matrix expanded: ``sweep`` carries the suite's and the
    case's settings as a one-point sweep, ``point`` the matrix values."""

    id: str
    base_id: str
    title: str
    requirements: tuple[str, ...]
    sweep: W.Sweep
    point: dict
    asserts: list[A.Assertion]
    targets: tuple[str, ...]
    scenario_ref: str  # the scenario as the file named it (a name or a path), for the rig
    gains_ref: str  # "paper" or the table's path as resolved
    skip: str | None = None
    settings: dict = dataclasses.field(default_factory=dict)  # as the file gave them: suite defaults, then the case
    assert_tables: list = dataclasses.field(default_factory=list)  # the [[case.assert]] tables as given

    @property
    def signals(self) -> set[str]:
        out = set()
        for a in self.asserts:
            out |= a.signals()
        return out

    @property
    def needs_trace(self) -> bool:
        """Whether the case names a controller-side signal (the run goes framed through the Python loop)."""
        return bool(self.signals & set(S.NODE_SIGNALS)) or any(a.kind == "frame_cycle" for a in self.asserts)

    def spec(self):
        return W.build_spec(self.sweep, self.point)


@dataclasses.dataclass
class Suite:
    name: str
    title: str
    path: pathlib.Path
    cases: list[Case]
    requirements: list | None = None  # the requirements file's (hil.campaigns.testing.trace.Requirement), if named
    requirements_path: pathlib.Path | None = None

    def select(self, expr: str | None) -> list[Case]:
        return [c for c in self.cases if matches(expr, c)]


def matches(expr: str | None, case: Case) -> bool:
    """pytest's ``-k`` on a case: words are substrings of the id, the
    requirement IDs or the title (case-insensitive), joined with and, or,
    not and parentheses; a word with * or ? is a glob on the id."""
    if not expr:
        return True
    hay = " ".join((case.id, *case.requirements, case.title)).lower()
    tokens = re.findall(r"\(|\)|[^\s()]+", expr)
    py = []
    for tok in tokens:
        low = tok.lower()
        if low in ("and", "or", "not", "(", ")"):
            py.append(low)
        elif any(ch in tok for ch in "*?["):
            py.append(repr(fnmatch.fnmatchcase(case.id.lower(), low)))
        else:
            py.append(repr(low in hay))
    try:
        return bool(eval(" ".join(py), {"__builtins__": {}}, {}))  # noqa: S307 - only True/False/and/or/not/()
    except SyntaxError:
        raise SuiteError(f"-k: {expr!r} is not an expression (words, and, or, not, parentheses)") from None


def check_expression(expr: str | None) -> None:
    if expr:
        dummy = Case("x", "x", "", (), None, {}, [], TARGETS, "", "")  # type: ignore[arg-type]
        matches(expr, dummy)


def load(path: str | pathlib.Path) -> Suite:
    path = pathlib.Path(path)
    from bus.files import UnreadableFile, read_input

    if not path.exists() and not path.is_symlink():
        raise SuiteError(f"{path}: no such file")
    try:
        text = read_input(path, "a test suite (TOML)")
    except UnreadableFile as e:
        raise SuiteError(str(e)) from None
    return loads(text, path)


def loads(text: str, path: pathlib.Path) -> Suite:
    """The suite of a file's text; ``path`` names it in messages and anchors its relative paths."""
    path = pathlib.Path(path)
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as e:
        raise SuiteError(f"{path}: not valid TOML ({'nested too deeply' if isinstance(e, RecursionError) else e})") \
            from None
    base = path.parent
    lines = text.splitlines()
    case_lines = [i for i, ln in enumerate(lines, 1) if ln.strip().startswith("[[case]]")]
    assert_lines = [i for i, ln in enumerate(lines, 1) if ln.strip().startswith("[[case.assert]]")]

    def line_in(start: int | None, key: str) -> int | None:
        """The line of ``key =`` from line ``start`` on, up to the next [[case]]."""
        if start is None:
            return None
        for i in range(start, len(lines) + 1):
            s = lines[i - 1].strip()
            if i > start and s.startswith("[[case]]"):
                return None
            if re.match(rf"^{re.escape(key)}\s*=", s):
                return i
        return None

    def err(line: int | None, key: str, msg: str) -> SuiteError:
        return SuiteError(f"{path}:{line}: key '{key}': {msg}" if line else f"{path}: key '{key}': {msg}")

    for key in data:
        if key not in ("suite", "case"):
            raise err(V.line_of(text, key), key, "unknown table (a suite file has [suite] and [[case]])")
    top = data.get("suite", {})
    if not isinstance(top, dict):
        raise err(None, "suite", "expected a table")
    suite_line = next((i for i, ln in enumerate(lines, 1) if ln.strip() == "[suite]"), None)
    for key in top:
        if key not in SUITE_KEYS and key not in V.SETTINGS:
            raise err(line_in(suite_line, key), f"suite.{key}", "unknown key (allowed: the suite's "
                      f"{', '.join(sorted(SUITE_KEYS))}, or a setting: {', '.join(V.SETTINGS)})")
    name = top.get("name", path.name.split(".")[0])
    if not isinstance(name, str) or not ID_RE.match(name):
        raise err(line_in(suite_line, "name"), "suite.name", f"expected a plain name (letters, digits, _ . -), "
                  f"got {name!r}")
    title = top.get("title", "")
    if not isinstance(title, str):
        raise err(line_in(suite_line, "title"), "suite.title", f"expected text, got {title!r}")
    requirements, req_path = None, None
    if "requirements_file" in top:
        from hil.campaigns.testing import trace as R

        rf = top["requirements_file"]
        if not isinstance(rf, str) or not rf:
            raise err(line_in(suite_line, "requirements_file"), "suite.requirements_file",
                      f"expected a file name, got {rf!r}")
        req_path = pathlib.Path(rf) if pathlib.Path(rf).is_absolute() else base / rf
        try:
            requirements = R.load(req_path)
        except R.RequirementsError as e:
            raise SuiteError(f"{path}:{line_in(suite_line, 'requirements_file')}: key 'suite.requirements_file': "
                             f"{e}") from None
    known = {r.id for r in requirements} if requirements is not None else None
    cases_raw = data.get("case", [])
    if not isinstance(cases_raw, list) or not cases_raw:
        raise err(None, "case", "no cases: a suite has at least one [[case]]")
    cases: list[Case] = []
    seen: set[str] = set()
    assert_at = iter(assert_lines)
    for n, raw in enumerate(cases_raw):
        start = case_lines[n] if n < len(case_lines) else None
        where = f"{path}:{start}" if start else str(path)
        if not isinstance(raw, dict):
            raise err(start, "case", "expected a table")
        for key in raw:
            if key not in CASE_KEYS and key not in V.SETTINGS:
                raise err(line_in(start, key), f"case.{key}", f"unknown key (allowed: {', '.join(sorted(CASE_KEYS))},"
                          f" or a setting: {', '.join(V.SETTINGS)})")
        cid = raw.get("id")
        if not isinstance(cid, str) or not ID_RE.match(cid):
            raise err(line_in(start, "id") or start, "case.id", f"each case needs an id of letters, digits, "
                      f"_ . - (got {cid!r})")
        if cid in seen:
            raise err(line_in(start, "id"), "case.id", f"{cid!r} appears twice")
        seen.add(cid)
        merged = {**{k: v for k, v in top.items() if k not in ("name", "title", "requirements_file")},
                  **{k: v for k, v in raw.items() if k not in ("id", "title", "matrix", "assert")}}
        reqs = raw.get("requirements", [])
        if not isinstance(reqs, list) or not all(isinstance(r, str) and r for r in reqs):
            raise err(line_in(start, "requirements"), "case.requirements", "expected a list of requirement IDs")
        unknown = [r for r in reqs if known is not None and r not in known]
        if unknown:
            raise err(line_in(start, "requirements"), "case.requirements",
                      f"case {cid}: {', '.join(map(repr, unknown))} {'is' if len(unknown) == 1 else 'are'} not in "
                      f"the requirements file {req_path}")
        ctitle = raw.get("title", "")
        if not isinstance(ctitle, str):
            raise err(line_in(start, "title"), "case.title", f"expected text, got {ctitle!r}")
        skip = raw.get("skip")
        if skip is not None and not isinstance(skip, str):
            raise err(line_in(start, "skip"), "case.skip", "expected the reason as text")
        targets = merged.get("targets", list(TARGETS))
        if not isinstance(targets, list) or not targets or any(t not in TARGETS for t in targets):
            raise err(line_in(start, "targets"), "case.targets", f"expected a list of {', '.join(TARGETS)}")
        matrix = raw.get("matrix", {})
        if not isinstance(matrix, dict):
            raise err(line_in(start, "matrix"), "case.matrix", "expected a table of settings to lists")
        asserts_raw = raw.get("assert", [])
        if not isinstance(asserts_raw, list) or not asserts_raw:
            raise err(start, "case.assert", f"case {cid}: no [[case.assert]]: a case needs a pass criterion")
        asserts = []
        for araw in asserts_raw:
            aline = next(assert_at, None)
            try:
                asserts.append(A.parse(araw, f"{path}:{aline}" if aline else where, base))
            except A.AssertionSpecError as e:
                msg = str(e)
                key = re.search(r": key '([A-Za-z0-9_]+)'", msg)
                kline = _line_after(lines, aline, key.group(1)) if key and aline else None
                if kline:  # the line of the key itself, not of its [[case.assert]]
                    msg = msg.replace(f"{path}:{aline}:", f"{path}:{kline}:", 1)
                raise SuiteError(msg) from None
        sweep, sc_ref, gains_ref = _sweep_of(merged, matrix, path, text, start, line_in, err)
        combos = sweep.grid() if sweep.axes else [{}]
        if len(cases) + len(combos) > MAX_CASES:
            raise err(line_in(start, "matrix"), "case.matrix", f"more than {MAX_CASES} cases in one suite")
        for point in combos:
            full = cid + ("[" + ",".join(f"{k}={_show(v)}" for k, v in point.items()) + "]" if point else "")
            case = Case(full, cid, ctitle, tuple(reqs), sweep, point, asserts, tuple(targets), sc_ref, gains_ref,
                        skip, {k: v for k, v in merged.items() if k not in ("requirements", "skip")}, asserts_raw)
            try:
                spec = case.spec()
            except (ValueError, W.SweepError) as e:
                key = V.blame(str(e), point) if point else next(iter(merged), "case")
                raise err(line_in(start, key) or start, f"case.{key}", f"case {full} is not a valid run: {e}") \
                    from None
            if "targets" not in merged:  # by default the targets that give what its assertions need
                case.targets = tuple(t for t in TARGETS if _fits(case, spec, t)) or case.targets
            _check_signals(case, spec, err, start, line_in)
            cases.append(case)
    return Suite(name, title, path, cases, requirements, req_path)


def _line_after(lines: list[str], start: int, key: str) -> int | None:
    """The line of ``key =`` in the table that starts at line ``start``."""
    for i in range(start + 1, len(lines) + 1):
        s = lines[i - 1].strip()
        if s.startswith("["):
            return None
        if re.match(rf"^{re.escape(key)}\s*=", s):
            return i
    return None


def make_case(settings: dict, asserts: list[dict] = (), case_id: str = "case",
              base_dir: pathlib.Path | None = None) -> Case:
    """One case from Python values (the pytest fixtures): ``settings`` as a
    case's keys (scenario, gains, horizon_s, latency_ms, faults, ...),
    ``asserts`` as its [[case.assert]] tables. Checked as a file would be."""
    base_dir = pathlib.Path(base_dir or pathlib.Path.cwd())
    lines = ["[[case]]", f"id = {_toml(case_id)}"]
    lines += [f"{k} = {_toml(v)}" for k, v in settings.items()]
    for a in asserts or [{"kind": "stable"}]:
        lines.append("[[case.assert]]")
        lines += [f"{k} = {_toml(v)}" for k, v in a.items()]
    suite = loads("\n".join(lines) + "\n", base_dir / "fixture.hil.toml")
    if len(suite.cases) != 1:
        raise SuiteError("make_case: settings with a matrix give several cases; run them one by one")
    return suite.cases[0]


def case_toml(case: Case, folder: pathlib.Path) -> str:
    """The case alone as a suite file that loads to the same run (``hil test
    --replay``): its settings with the matrix point fixed, its gain table
    written beside it (``gains.bin``), its scenario file copied
    (``scenario.toml``), file paths made absolute. Data only: replaying a
    bundle runs nothing it holds."""
    import shutil

    from firmware_model import gains as G

    s = {k: v for k, v in case.settings.items() if k not in case.point}
    s.update(case.point)
    g = s.get("gains", "paper")
    if g != "paper":
        G.write(case.sweep.tables[g], folder / "gains.bin")
        s["gains"] = "gains.bin"
    if pathlib.Path(case.scenario_ref).suffix == ".toml":
        shutil.copyfile(case.scenario_ref, folder / "scenario.toml")
        s["scenario"] = "scenario.toml"
    s["targets"] = list(case.targets)
    lines = ["# the case " + case.id + " of " + str(case.sweep.path) + ", for hil test --replay", "[[case]]",
             f"id = {_toml(case.base_id)}", f"title = {_toml(case.title)}",
             f"requirements = {_toml(list(case.requirements))}"]
    lines += [f"{k} = {_toml(v)}" for k, v in s.items()]
    for a, table in zip(case.asserts, case.assert_tables):
        lines.append("[[case.assert]]")
        for k, v in table.items():
            lines.append(f"{k} = {_toml(str(pathlib.Path(a.params['file']).resolve()) if k == 'file' else v)}")
    return "\n".join(lines) + "\n"


def _toml(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise SuiteError(f"make_case: {v!r} is not a finite number")
        return repr(v)
    if isinstance(v, (str, pathlib.Path)):
        return json.dumps(str(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    raise SuiteError(f"make_case: {v!r} is not a setting value (text, number, list)")


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _sweep_of(s: dict, matrix: dict, path, text, start, line_in, err):
    """The one-point sweep of a case's merged settings (suite defaults, then its own)."""
    def werr(key, msg, table=None):
        return err(line_in(start, key), key, msg)

    for key in ("gains", "solver"):
        if key in s and not isinstance(s[key], str):
            raise err(line_in(start, key), key, f"expected text, got {s[key]!r}")
    sc_ref = s.get("scenario", "fixed-point")
    scen_path = pathlib.Path(sc_ref) if isinstance(sc_ref, str) else None
    if scen_path is not None and scen_path.suffix == ".toml" and not scen_path.is_absolute():
        scen_path = path.parent / scen_path
        sc_ref = str(scen_path.resolve())
    sc = V.scenario_of(sc_ref, s.get("horizon_s"), werr)
    backend = V.choice_of(s.get("backend", "c"), "backend", W.backend_names(), werr)
    engine = V.choice_of(s.get("engine", "native"), "engine", W.ENGINES, werr)

    fixed = {k: V.parse_values([v], k, werr)[0] for k, v in s.items() if k in V.SETTINGS}
    axes = {}
    for k, v in matrix.items():
        if k not in V.SETTINGS:
            raise err(line_in(start, k), f"case.matrix.{k}", f"not a setting (allowed: {', '.join(V.SETTINGS)})")
        if k in fixed:
            raise err(line_in(start, k), f"case.matrix.{k}", "also set as a fixed setting of the case or suite")
        axes[k] = V.parse_values(v, k, werr)
    if math.prod(len(v) for v in axes.values()) > MAX_CASES:
        raise err(line_in(start, "matrix"), "case.matrix", f"more than {MAX_CASES} combinations")
    V.exclusive({**axes, **fixed}, werr)
    gains_values = axes.get("gains", [fixed.get("gains", "paper")])
    tables = V.tables_of(gains_values, path.parent, werr)
    gains_ref = next((str(g if pathlib.Path(g).is_absolute() else path.parent / g) for g in reversed(gains_values)
                      if g != "paper"), "paper")
    plan = sc.faults
    own = s.get("faults", [])
    if isinstance(own, str):
        own = [own]
    if not isinstance(own, list):
        raise err(line_in(start, "faults"), "faults", "expected a list of faults, KIND:key=value,...")
    extra = []
    for f in own:
        if not isinstance(f, str):
            raise err(line_in(start, "faults"), "faults", f"expected a fault as text, got {f!r}")
        try:
            extra.append(X.parse(f))
        except X.FaultError as e:
            raise err(line_in(start, "faults"), "faults", str(e)) from None
    seed = s.get("seed", plan.seed)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise err(line_in(start, "seed"), "seed", f"expected a whole number, got {seed!r}")
    plan = X.FaultPlan(plan.faults + tuple(extra), seed)
    solver = V.solver_of({k: s[k] for k in ("solver", "solver_substeps", "solver_first_step_us") if k in s},
                       lambda key, msg: err(line_in(start, key), key, msg))
    sweep = W.Sweep(pathlib.Path(path).stem, pathlib.Path(path), sc, backend, fixed, axes, tables, plan, engine,
                    solver)
    return sweep, sc_ref, gains_ref


def _misfit(a, spec, target: str) -> str | None:
    """Why assertion ``a`` cannot be checked on ``target`` (None: it can)."""
    missing = sorted(a.signals() - S.available(target, spec.bitrate))
    if missing:
        return (f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not a signal of the {target} target "
                f"(targets = [...] to run it elsewhere; hil test --signals)")
    if a.kind == "frame_cycle" and target == "lockstep" and not spec.bitrate:
        return "a frame's cycle needs a timed bus in lock-step (set bitrate) or targets = [\"rig\"]"
    return None


def _fits(case: Case, spec, target: str) -> bool:
    return all(_misfit(a, spec, target) is None for a in case.asserts)


def _check_signals(case: Case, spec, err, start, line_in) -> None:
    """Every signal an assertion names must be one the case's targets give."""
    for target in case.targets:
        for a in case.asserts:
            why = _misfit(a, spec, target)
            if why:
                raise err(start, "case.assert", f"case {case.id}: {a.label}: {why}")
