"""Requirements and their trace (``hil test``, docs/reference/requirements-file.md).

A suite may name a requirements file (``requirements_file`` in ``[suite]``):

* TOML: ``[[requirement]]`` tables with ``id``, ``title``, ``text``;
* CSV: a header row ``id,title,text`` (``title`` and ``text`` may be empty);
* ReqIF (``.reqif``, or ``.reqifz``, its zip), the exchange format of requirement tools,
  read with the ``reqif`` package: each SPEC-OBJECT is one requirement, its ID the
  attribute named ``ReqIF.ForeignID`` (or ``ID``), else its IDENTIFIER; its title
  ``ReqIF.Name`` (or ``Title``, or its LONG-NAME); its text ``ReqIF.Text`` (or ``Text``,
  ``Description``).

The **trace matrix** is requirement -> cases -> verdict and least margin, with each
requirement's status: ``passed`` (every case that ran passed), ``failed`` (a case
failed or could not run), ``skipped`` (covered only by skipped cases), ``not
covered`` (no case names it) and ``not selected`` (only cases ``-k`` left out
name it). It is written as ``trace.csv`` and ``trace.json`` in the run folder
and as ``trace.reqif`` (the requirements with their status as attributes, for
a requirement tool to take back).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pathlib
import re
import tomllib

from hil.errors import HilError

STATUSES = ("failed", "passed", "skipped", "not covered", "not selected")
ID_RE = re.compile(r"^[A-Za-z0-9_.:/-]+$")
SUFFIXES = (".toml", ".csv", ".reqif", ".reqifz")


class RequirementsError(HilError, ValueError):
    """A requirements file that cannot be used: names the file, line or object and field."""

    exit_code = 2


@dataclasses.dataclass(frozen=True)
class Requirement:
    id: str
    title: str = ""
    text: str = ""


def load(path: str | pathlib.Path) -> list[Requirement]:
    """The requirements of a TOML, CSV or ReqIF file, in the file's order."""
    from bus.files import UnreadableFile, read_input, read_input_bytes

    path = pathlib.Path(path)
    if not path.exists():
        raise RequirementsError(f"{path}: no such file (requirements_file)")
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        what = suffix or "a name without a suffix"
        raise RequirementsError(f"{path}: a requirements file is .toml, .csv, .reqif or .reqifz, not {what}")
    try:
        if suffix in (".reqif", ".reqifz"):
            data = read_input_bytes(path, "a requirements file (ReqIF)")
            reqs = _from_reqif(path, data)
        else:
            text = read_input(path, "a requirements file")
            reqs = _from_toml(path, text) if suffix == ".toml" else _from_csv(path, text)
    except UnreadableFile as e:
        raise RequirementsError(str(e)) from None
    if not reqs:
        raise RequirementsError(f"{path}: no requirements in it")
    return reqs


def _check(path, where: str, rid, title, text) -> Requirement:
    if not isinstance(rid, str) or not ID_RE.match(rid):
        raise RequirementsError(f"{path}{where}: field 'id': expected an ID of letters, digits and _ . : / -, "
                                f"got {rid!r}")
    for key, v in (("title", title), ("text", text)):
        if not isinstance(v, str):
            raise RequirementsError(f"{path}{where}: field '{key}': expected text, got {v!r}")
    return Requirement(rid, title.strip(), text.strip())


def _unique(path, reqs: list[tuple[str, Requirement]]) -> list[Requirement]:
    seen: dict[str, str] = {}
    for where, r in reqs:
        if r.id in seen:
            raise RequirementsError(f"{path}{where}: field 'id': {r.id!r} appears twice (first{seen[r.id]})")
        seen[r.id] = where
    return [r for _, r in reqs]


def _from_toml(path, text: str) -> list[Requirement]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RequirementsError(f"{path}: not valid TOML ({e})") from None
    extra = sorted(k for k in data if k != "requirement")
    if extra:
        raise RequirementsError(f"{path}: key '{extra[0]}': unknown (a requirements file has [[requirement]] tables)")
    rows = data.get("requirement", [])
    if not isinstance(rows, list):
        raise RequirementsError(f"{path}: key 'requirement': expected [[requirement]] tables")
    starts = [i for i, ln in enumerate(text.splitlines(), 1) if ln.strip().startswith("[[requirement]]")]
    out = []
    for n, row in enumerate(rows):
        where = f":{starts[n]}" if n < len(starts) else ""
        if not isinstance(row, dict):
            raise RequirementsError(f"{path}{where}: expected a [[requirement]] table")
        unknown = sorted(set(row) - {"id", "title", "text"})
        if unknown:
            raise RequirementsError(f"{path}{where}: field '{unknown[0]}': unknown (allowed: id, title, text)")
        out.append((where, _check(path, where, row.get("id"), row.get("title", ""), row.get("text", ""))))
    return _unique(path, out)


def _from_csv(path, text: str) -> list[Requirement]:
    rows = list(csv.reader(io.StringIO(text)))
    while rows and not any(c.strip() for c in rows[0]):
        rows.pop(0)
    if not rows:
        return []
    header = [c.strip().lower() for c in rows[0]]
    if "id" not in header:
        raise RequirementsError(f"{path}:1: field 'id': the header row names no id column (expected id,title,text)")
    unknown = [c for c in header if c not in ("id", "title", "text")]
    if unknown:
        raise RequirementsError(f"{path}:1: field {unknown[0]!r}: unknown column (allowed: id, title, text)")
    col = {k: header.index(k) for k in ("id", "title", "text") if k in header}
    out = []
    for n, row in enumerate(rows[1:], 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) > len(header):
            raise RequirementsError(f"{path}:{n}: {len(row)} fields, the header has {len(header)} (quote a text "
                                    f"with a comma in it)")
        cell = {k: (row[i].strip() if i < len(row) else "") for k, i in col.items()}
        out.append((f":{n}", _check(path, f":{n}", cell["id"], cell.get("title", ""), cell.get("text", ""))))
    return _unique(path, out)


_ID_NAMES = ("reqif.foreignid", "id", "identifier", "req-id", "requirement id")
_TITLE_NAMES = ("reqif.name", "reqif.chaptername", "title", "name", "heading")
_TEXT_NAMES = ("reqif.text", "text", "description", "statement")


def _from_reqif(path, data: bytes) -> list[Requirement]:
    from reqif.parser import ReqIFParser, ReqIFZParser

    try:
        if path.suffix.lower() == ".reqifz":
            import tempfile

            with tempfile.TemporaryDirectory() as d:  # ReqIFZParser reads a path
                tmp = pathlib.Path(d) / "file.reqifz"
                tmp.write_bytes(data)
                bundles = list(ReqIFZParser.parse(str(tmp)).reqif_bundles.values())
        else:
            bundles = [ReqIFParser.parse_from_string(data.decode("utf-8-sig"))]
    except RequirementsError:
        raise
    except Exception as e:  # noqa: BLE001 - the reader's errors are many (lxml, its own schema errors)
        raise RequirementsError(f"{path}: not a ReqIF file the reqif package can read ({type(e).__name__}: "
                                f"{str(e).splitlines()[0][:200] if str(e) else ''})") from None
    out = []
    for bundle in bundles:
        content = bundle.core_content.req_if_content if bundle.core_content else None
        objects = (content.spec_objects or []) if content else []
        for obj in objects:
            names = _attribute_names(bundle, obj)
            values = {names.get(a.definition_ref.strip(), a.definition_ref.strip()).lower(): _text(a)
                      for a in obj.attributes}  # a reference's text may carry the XML's line breaks
            rid = next((values[k] for k in _ID_NAMES if values.get(k)), obj.identifier)
            title = next((values[k] for k in _TITLE_NAMES if values.get(k)), obj.long_name or "")
            text = next((values[k] for k in _TEXT_NAMES if values.get(k)), obj.description or "")
            where = f": SPEC-OBJECT {obj.identifier}"
            out.append((where, _check(path, where, rid.strip(), title, text)))
    if not out:
        raise RequirementsError(f"{path}: a ReqIF file with no SPEC-OBJECTs: no requirement to trace")
    return _unique(path, out)


def _attribute_names(bundle, obj) -> dict[str, str]:
    """The LONG-NAMEs of a spec object's attribute definitions, by their IDENTIFIER."""
    try:
        t = bundle.lookup.get_spec_type_by_ref(obj.spec_object_type)
    except (KeyError, AttributeError):
        return {}
    return {d.identifier: (d.long_name or d.identifier) for d in (getattr(t, "attribute_definitions", None) or [])}


def _text(attr) -> str:
    v = attr.value_stripped_xhtml if getattr(attr, "value_stripped_xhtml", None) else attr.value
    if isinstance(v, list):
        v = " ".join(map(str, v))
    v = re.sub(r"<[^>]+>", " ", str(v or ""))  # XHTML to its words
    return re.sub(r"\s+", " ", v).strip()


# -- the matrix ---------------------------------------------------------------------------------------------
def verdict(r: dict) -> str:
    if r.get("skipped"):
        return "skipped"
    if r.get("error"):
        return "error"
    return "passed" if r.get("passed") else "failed"


def least_margin(r: dict) -> dict | None:
    """The assertion of a case closest to failing: its label, margin and unit."""
    ms = [a for a in r.get("assertions", []) if isinstance(a.get("margin"), (int, float))]
    if not ms:
        return None
    a = min(ms, key=lambda a: a["margin"])
    return {"assertion": a["label"], "margin": a["margin"], "unit": a.get("unit", "")}


def matrix(requirements: list[Requirement] | None, results: list[dict], unselected: set[str] = frozenset()) \
        -> list[dict]:
    """One row a requirement: its cases with verdict and least margin, and its status. Without a requirements
    file the rows are the IDs the cases name, in order of first mention. ``unselected``: the requirements of
    the suite's cases that -k left out (a requirement only they name is ``not selected``, not ``not covered``)."""
    by_req: dict[str, list[dict]] = {}
    for r in results:
        for rid in r.get("requirements", []):
            by_req.setdefault(rid, []).append(r)
    reqs = list(requirements) if requirements is not None else [Requirement(rid) for rid in by_req]
    rows = []
    for q in reqs:
        cases = [{"case": r["id"], "verdict": verdict(r), "least_margin": least_margin(r)}
                 for r in by_req.get(q.id, [])]
        verdicts = {c["verdict"] for c in cases}
        if not cases:
            status = "not selected" if q.id in unselected else "not covered"
        elif verdicts & {"failed", "error"}:
            status = "failed"
        elif verdicts == {"skipped"}:
            status = "skipped"
        else:
            status = "passed"
        rows.append({"id": q.id, "title": q.title, "text": q.text, "status": status, "cases": cases})
    return rows


def problems(rows: list[dict]) -> list[str]:
    """A line for each requirement that failed (with its failed cases) or that no case covers."""
    out = []
    for r in rows:
        if r["status"] in ("failed", "not covered"):
            cases = ", ".join(f"{c['case']} {c['verdict']}" for c in r["cases"] if c["verdict"] in ("failed", "error"))
            out.append(f"{r['status'].upper()}: {r['id']}" + (f" {r['title']}" if r["title"] else "")
                       + (f" ({cases})" if cases else ""))
    return out


def totals(rows: list[dict]) -> dict:
    return {s: sum(1 for r in rows if r["status"] == s) for s in STATUSES} | {"requirements": len(rows)}


def write(folder: pathlib.Path, rows: list[dict], source: str | None, coverage: dict | None = None) -> None:
    """trace.json, trace.csv and trace.reqif in ``folder`` (each written whole or not at all)."""
    from bus.files import atomic_write

    doc = {"requirements_file": source, "totals": totals(rows), "requirements": rows}
    if coverage is not None:
        for r in rows:
            r["coverage"] = coverage.get(r["id"])
    with atomic_write(folder / "trace.json") as f:
        json.dump(doc, f, indent=2)
    with atomic_write(folder / "trace.csv") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["requirement", "title", "status", "case", "verdict", "least_margin", "unit", "assertion",
                    "line_percent", "branch_percent"])
        for r in rows:
            cov = r.get("coverage") or {}
            cells = [cov.get("line_percent", ""), cov.get("branch_percent", "")]
            if not r["cases"]:
                w.writerow([r["id"], r["title"], r["status"], "", "", "", "", "", *cells])
            for c in r["cases"]:
                m = c["least_margin"] or {}
                w.writerow([r["id"], r["title"], r["status"], c["case"], c["verdict"], m.get("margin", ""),
                            m.get("unit", ""), m.get("assertion", ""), *cells])
    with atomic_write(folder / "trace.reqif") as f:
        f.write(to_reqif(rows))


def to_reqif(rows: list[dict]) -> str:
    """The requirements with their verdicts as a ReqIF document: one SPEC-OBJECT a requirement, with
    ReqIF.ForeignID, ReqIF.Name, ReqIF.Text and the attributes HIL.Status and HIL.Cases."""
    import datetime
    from xml.sax.saxutils import escape, quoteattr

    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    attrs = ("ReqIF.ForeignID", "ReqIF.Name", "ReqIF.Text", "HIL.Status", "HIL.Cases")

    def ident(s: str) -> str:
        return "_" + re.sub(r"[^A-Za-z0-9_.-]", "_", s)

    defs = "".join(f"<ATTRIBUTE-DEFINITION-STRING IDENTIFIER={quoteattr(ident('AD-' + a))} LAST-CHANGE="
                   f"{quoteattr(now)} LONG-NAME={quoteattr(a)}><TYPE><DATATYPE-DEFINITION-STRING-REF>_DT-STRING"
                   f"</DATATYPE-DEFINITION-STRING-REF></TYPE></ATTRIBUTE-DEFINITION-STRING>" for a in attrs)
    objs = []
    for r in rows:
        cases = "; ".join(f"{c['case']}: {c['verdict']}" for c in r["cases"])
        vals = dict(zip(attrs, (r["id"], r["title"], r["text"], r["status"], cases)))
        values = "".join(f"<ATTRIBUTE-VALUE-STRING THE-VALUE={quoteattr(v)}><DEFINITION>"
                         f"<ATTRIBUTE-DEFINITION-STRING-REF>{escape(ident('AD-' + a))}"
                         f"</ATTRIBUTE-DEFINITION-STRING-REF></DEFINITION></ATTRIBUTE-VALUE-STRING>"
                         for a, v in vals.items())
        objs.append(f"<SPEC-OBJECT IDENTIFIER={quoteattr(ident('REQ-' + r['id']))} LAST-CHANGE={quoteattr(now)}>"
                    f"<VALUES>{values}</VALUES><TYPE><SPEC-OBJECT-TYPE-REF>_SOT-REQ</SPEC-OBJECT-TYPE-REF></TYPE>"
                    f"</SPEC-OBJECT>")
    hier = "".join(f"<SPEC-HIERARCHY IDENTIFIER={quoteattr(ident('SH-' + r['id']))} LAST-CHANGE={quoteattr(now)}>"
                   f"<OBJECT><SPEC-OBJECT-REF>{escape(ident('REQ-' + r['id']))}</SPEC-OBJECT-REF></OBJECT>"
                   f"</SPEC-HIERARCHY>" for r in rows)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<REQ-IF xmlns="http://www.omg.org/spec/ReqIF/20110401/reqif.xsd">'
            f"<THE-HEADER><REQ-IF-HEADER IDENTIFIER=\"_HEADER\"><CREATION-TIME>{now}</CREATION-TIME>"
            "<REQ-IF-TOOL-ID>flexarm-hil</REQ-IF-TOOL-ID><REQ-IF-VERSION>1.0</REQ-IF-VERSION>"
            "<SOURCE-TOOL-ID>hil test</SOURCE-TOOL-ID><TITLE>hil test: requirements and verdicts</TITLE>"
            "</REQ-IF-HEADER></THE-HEADER><CORE-CONTENT><REQ-IF-CONTENT><DATATYPES>"
            f"<DATATYPE-DEFINITION-STRING IDENTIFIER=\"_DT-STRING\" LAST-CHANGE={quoteattr(now)} LONG-NAME=\"text\" "
            "MAX-LENGTH=\"100000\"/></DATATYPES><SPEC-TYPES>"
            f"<SPEC-OBJECT-TYPE IDENTIFIER=\"_SOT-REQ\" LAST-CHANGE={quoteattr(now)} LONG-NAME=\"Requirement\">"
            f"<SPEC-ATTRIBUTES>{defs}</SPEC-ATTRIBUTES></SPEC-OBJECT-TYPE>"
            f"<SPECIFICATION-TYPE IDENTIFIER=\"_ST\" LAST-CHANGE={quoteattr(now)} LONG-NAME=\"Verdicts\"/>"
            f"</SPEC-TYPES><SPEC-OBJECTS>{''.join(objs)}</SPEC-OBJECTS><SPECIFICATIONS>"
            f"<SPECIFICATION IDENTIFIER=\"_SPEC\" LAST-CHANGE={quoteattr(now)} LONG-NAME=\"hil test\"><TYPE>"
            f"<SPECIFICATION-TYPE-REF>_ST</SPECIFICATION-TYPE-REF></TYPE><CHILDREN>{hier}</CHILDREN>"
            "</SPECIFICATION></SPECIFICATIONS></REQ-IF-CONTENT></CORE-CONTENT></REQ-IF>\n")


def changes(now: list[dict], before: list[dict] | None) -> list[dict]:
    """Requirements whose status differs from an earlier run's trace (new ones included), failures first."""
    if before is None:
        return []
    old = {r["id"]: r["status"] for r in before}
    new = {r["id"]: r["status"] for r in now}
    out = [{"id": rid, "before": old.get(rid, "absent"), "now": s} for rid, s in new.items()
           if old.get(rid, "absent") != s]
    out += [{"id": rid, "before": s, "now": "absent"} for rid, s in old.items() if rid not in new]
    return sorted(out, key=lambda d: (d["now"] != "failed", d["id"]))
