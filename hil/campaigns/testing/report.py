"""The reports of ``hil test``: a plot per assertion (its signal, band or
limit, the failure window shaded), JUnit XML (the schema Jenkins, GitLab and
GitHub readers take: requirement IDs and margins as properties) and one
self-contained HTML file (plots inlined, no external link)."""

from __future__ import annotations

import base64
import datetime
import html
import math
import pathlib
import socket
import xml.etree.ElementTree as ET

import numpy as np

from hil.campaigns.testing import signals as S

PLOT_POINTS = 1500  # min/max pairs a line: a one-tick spike survives


def _decimate(t: np.ndarray, x: np.ndarray, buckets: int = PLOT_POINTS):
    """Per bucket the min and the max, in time order: what a pixel column
    shows (a one-tick spike survives). Short series are drawn as they are."""
    n = len(t)
    if n <= 8 * buckets:
        return t, x
    size = n // buckets
    m = size * buckets
    xb = x[:m].reshape(buckets, size)
    safe = np.where(np.isfinite(xb), xb, 0.0)
    i, j = np.argmin(safe, axis=1), np.argmax(safe, axis=1)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    base = np.arange(buckets) * size
    idx = np.column_stack([base + lo, base + hi]).ravel()
    idx = np.concatenate([idx, np.arange(m, n)])  # the tail that fills no bucket
    return t[idx], x[idx]


def _signals_of(a) -> list[str]:
    p = a.params
    if a.kind in ("settle", "bound", "rmse"):
        return [p["signal"]]
    if a.kind == "response":
        return list(dict.fromkeys([p["when"].signal, p["then"].signal]))
    if a.kind == "never":
        return [p["condition"].signal]
    if a.kind == "baseline":
        return p["signals"]
    if a.kind == "stable":
        return ["link1_error_rad", "link2_error_rad"]
    return []


def plot_assertion(a, outcome, series, path: pathlib.Path) -> None:
    """One PNG: the assertion's signals against time, its band or limit, and
    the window where it failed shaded red (a frame's cycle: its intervals)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 2.6), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    p = a.params
    t = series.t_s
    if a.kind == "delay_margin":
        probes = getattr(series, "delay_margin_probes", None) or []
        if probes:
            lat, rho = zip(*probes)
            ax.plot(lat, rho, "o-", ms=2, lw=0.8, label="spectral radius")
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        base = getattr(series, "delay_margin_from_ms", None)
        if base is not None:
            ax.axvline(base, color="grey", ls=":", lw=0.8, label="the case's latency")
            dm = getattr(series, "delay_margin_ms", math.nan)
            if math.isfinite(dm):
                ax.axvline(base + dm, color="red", lw=0.8, label="first unstable")
        ax.set_ylabel("spectral radius")
        ax.set_xlabel("latency, ms")
    elif a.kind == "frame_cycle":
        ends = np.array([ts for ts, fid in (series.frames or []) if fid == p["frame_id"]], dtype=float)
        if len(ends) > 1:
            td, iv = _decimate(ends[1:], np.diff(ends) * 1e3)
            ax.plot(td, iv, lw=0.8, label=f"{p['frame']} interval")
        for y in (p["period_ms"] - p["tolerance_ms"], p["period_ms"] + p["tolerance_ms"]):
            ax.axhline(y, color="k", ls="--", lw=0.8)
        ax.set_ylabel("ms")
    else:
        for name in _signals_of(a):
            if name in series:
                td, xd = _decimate(t, np.asarray(series[name], dtype=float))
                ax.plot(td, xd, lw=0.8, label=name)
        if a.kind == "baseline":
            try:
                base = S.read_csv(p["file"])
                for name in p["signals"]:
                    if name in base:
                        td, xd = _decimate(base["time_s"], base[name])
                        ax.plot(td, xd, lw=0.8, ls=":", color="k", label=f"{name} (baseline)")
            except ValueError:
                pass
        if a.kind == "settle":
            ax.axhspan(p["target"] - p["band"], p["target"] + p["band"], color="green", alpha=0.15, lw=0)
            for y in (p["target"] - p["band"], p["target"] + p["band"]):
                ax.axhline(y, color="k", ls="--", lw=0.8)
            ax.axvline(p["from_s"] + p["within_s"], color="grey", ls=":", lw=0.8)
        elif a.kind == "bound":
            lims = [p["limit"], -p["limit"]] if p["limit"] is not None else [p["min"], p["max"]]
            for y in lims:
                if y is not None:
                    ax.axhline(y, color="k", ls="--", lw=0.8)
        elif a.kind == "never" and p["condition"].op is not None:
            c = p["condition"]
            for y in ([c.threshold, -c.threshold] if c.absolute else [c.threshold]):
                ax.axhline(y, color="k", ls="--", lw=0.8)
        ax.set_ylabel(", ".join(sorted({S.unit(n) for n in _signals_of(a)})) or "")
    if outcome.window is not None:
        lo, hi = outcome.window
        if hi - lo < series.period_s:
            hi = lo + max(series.period_s, 0.002 * (t[-1] if len(t) else 1.0))
        ax.axvspan(lo, hi, color="red", alpha=0.25, lw=0)
    margin = "-" if outcome.margin is None else f"{outcome.margin:.4g} {outcome.unit}".strip()
    ax.set_title(f"{'PASS' if outcome.passed else 'FAIL'}  {a.label}  (margin {margin})", fontsize=9)
    if a.kind != "delay_margin":
        ax.set_xlabel("s")
    ax.grid(True, lw=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    fig.subplots_adjust(left=0.11, right=0.98, top=0.88, bottom=0.18)
    fig.savefig(path)


# -- JUnit ------------------------------------------------------------------------------------------------
def _fmt_margin(m) -> str:
    if m is None:
        return ""
    return str(m)


def junit(suite_name: str, results: list[dict], path: pathlib.Path, target: str, duration_s: float,
          coverage: dict | None = None) -> None:
    """JUnit XML: one testsuite, one testcase a case (classname SUITE.BASE_ID,
    name the case id), requirement IDs and every margin as properties, a
    failure per failed assertion in the message, an error where a case did
    not run, skipped with its reason."""
    from bus.files import atomic_write

    tests = len(results)
    failures = sum(1 for r in results if r.get("passed") is False and not r.get("error"))
    errors = sum(1 for r in results if r.get("error"))
    skipped = sum(1 for r in results if r.get("skipped"))
    root = ET.Element("testsuites", name=suite_name, tests=str(tests), failures=str(failures), errors=str(errors),
                      skipped=str(skipped), time=f"{duration_s:.3f}")
    ts = ET.SubElement(root, "testsuite", name=suite_name, tests=str(tests), failures=str(failures),
                       errors=str(errors), skipped=str(skipped), time=f"{duration_s:.3f}",
                       timestamp=datetime.datetime.now().isoformat(timespec="seconds"), hostname=socket.gethostname())
    props = ET.SubElement(ts, "properties")
    ET.SubElement(props, "property", name="target", value=target)
    if coverage:
        from hil.campaigns.testing.coverage import brief

        for key, v in brief(coverage).items():
            ET.SubElement(props, "property", name=f"coverage.{key}", value="" if v is None else str(v))
    for r in results:
        tc = ET.SubElement(ts, "testcase", classname=f"{suite_name}.{r['base_id']}", name=r["id"],
                           time=f"{r.get('wall_s', 0.0):.3f}")
        cp = ET.SubElement(tc, "properties")
        for req in r.get("requirements", []):
            ET.SubElement(cp, "property", name="requirement", value=req)
        ET.SubElement(cp, "property", name="target", value=r.get("target", target))
        for i, a in enumerate(r.get("assertions", []), 1):
            ET.SubElement(cp, "property", name=f"margin[{i}] {a['label']}",
                          value=_fmt_margin(a.get("margin")) + (f" {a['unit']}" if a.get("unit") else ""))
        for k, v in (r.get("run", {}).get("timing") or {}).items():
            ET.SubElement(cp, "property", name=f"rig.{k}", value=str(v))
        if r.get("run", {}).get("rig_status"):
            ET.SubElement(cp, "property", name="rig.verdict", value=r["run"]["rig_status"])
        if r.get("skipped"):
            ET.SubElement(tc, "skipped", message=r["skipped"])
        elif r.get("error"):
            e = ET.SubElement(tc, "error", message=r["error"][:500], type="CaseError")
            e.text = r["error"]
        elif not r.get("passed"):
            bad = [a for a in r["assertions"] if not a["passed"]]
            f = ET.SubElement(tc, "failure", message="; ".join(f"{a['label']}: {a['message']}" for a in bad)[:1000],
                              type="AssertionFailure")
            f.text = "\n".join(f"{a['label']}: {a['message']} (margin {_fmt_margin(a.get('margin'))} "
                               f"{a.get('unit', '')})" for a in bad)
        out = ET.SubElement(tc, "system-out")
        out.text = "\n".join([f"folder: {r.get('folder', '')}"] + [
            f"{'PASS' if a['passed'] else 'FAIL'} {a['label']}: {a['message']} (margin "
            f"{_fmt_margin(a.get('margin'))} {a.get('unit', '')})" for a in r.get("assertions", [])])
    ET.indent(root)
    with atomic_write(path) as fh:
        fh.write('<?xml version="1.0" encoding="utf-8"?>\n')
        fh.write(ET.tostring(root, encoding="unicode"))
        fh.write("\n")


# -- HTML -------------------------------------------------------------------------------------------------
_CSS = """body{font-family:sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse}
td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%;text-align:left}.pass{color:#176f2c}
.fail{color:#b00020;font-weight:bold}.skip{color:#777}details{margin:0.4em 0}img{max-width:100%}
summary{cursor:pointer}.num{text-align:right;font-variant-numeric:tabular-nums}"""


def html_report(suite_name: str, title: str, results: list[dict], path: pathlib.Path, target: str,
                duration_s: float, shrunk: list[dict] | None = None, trace: list[dict] | None = None,
                changed: list[dict] | None = None, coverage: dict | None = None) -> None:
    """One HTML file, every plot inlined as data (no external link, no script)."""
    from bus.files import atomic_write

    def esc(v) -> str:
        return html.escape(str(v))

    n = len(results)
    passed = sum(1 for r in results if r.get("passed") is True)
    failed = sum(1 for r in results if r.get("passed") is False)
    skipped = sum(1 for r in results if r.get("skipped"))
    rows, details = [], []
    for r in results:
        status = "skip" if r.get("skipped") else "pass" if r.get("passed") else "fail"
        word = {"skip": "SKIP", "pass": "PASS", "fail": "ERROR" if r.get("error") else "FAIL"}[status]
        worst = [a for a in r.get("assertions", []) if isinstance(a.get("margin"), (int, float))]
        least = min(worst, key=lambda a: a["margin"]) if worst else None
        least_text = "" if least is None else esc(f"{least['margin']:.4g} {least['unit']}")
        rows.append(f"<tr><td class={status}>{word}</td><td><a href='#{esc(r['id'])}'>{esc(r['id'])}</a></td>"
                    f"<td>{esc(', '.join(r.get('requirements', [])))}</td>"
                    f"<td class=num>{least_text}</td>"
                    f"<td>{'' if least is None else esc(least['label'])}</td></tr>")
        parts = [f"<details id='{esc(r['id'])}'{' open' if status == 'fail' else ''}><summary class={status}>"
                 f"{word} {esc(r['id'])}{(' - ' + esc(r['title'])) if r.get('title') else ''}</summary>"]
        if r.get("skipped"):
            parts.append(f"<p>skipped: {esc(r['skipped'])}</p>")
        if r.get("error"):
            parts.append(f"<p class=fail>error: {esc(r['error'])}</p>")
        if r.get("spec"):
            parts.append("<p>" + esc("; ".join(f"{k} {v}" for k, v in r["spec"].items() if v not in (None, [], "")))
                         + "</p>")
        timing = (r.get("run") or {}).get("timing")
        if timing:
            parts.append(f"<p>rig: {esc(r['run'].get('rig_status'))}; "
                         + esc(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                         for k, v in timing.items())) + "</p>")
        if r.get("assertions"):
            parts.append("<table><tr><th></th><th>assertion</th><th>margin</th><th>measured</th></tr>")
            for a in r["assertions"]:
                m = "" if a.get("margin") is None else f"{a['margin']} {a['unit']}"
                parts.append(f"<tr><td class={'pass' if a['passed'] else 'fail'}>{'PASS' if a['passed'] else 'FAIL'}"
                             f"</td><td>{esc(a['label'])}</td><td class=num>{esc(m)}</td>"
                             f"<td>{esc(a['message'])}</td></tr>")
            parts.append("</table>")
        folder = pathlib.Path(r.get("folder", ""))
        for name in r.get("plots", []):
            try:
                data = base64.b64encode((folder / name).read_bytes()).decode()
            except OSError:
                continue
            parts.append(f"<div><img alt='{esc(name)}' src='data:image/png;base64,{data}'></div>")
        parts.append("</details>")
        details.append("".join(parts))
    shrink = ""
    if shrunk:
        shrink = ("<h2>Margins that shrank</h2><table><tr><th>case</th><th>assertion</th><th>before</th><th>now</th>"
                  "</tr>" + "".join(f"<tr><td>{esc(d['case'])}</td><td>{esc(d['assertion'])}</td><td class=num>"
                                    f"{d['before']:.4g}</td><td class=num>{d['now']:.4g}</td></tr>" for d in shrunk)
                  + "</table>")
    trace_html = _trace_html(trace, changed, coverage, esc)
    doc = (f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>{esc(suite_name)}: hil test</title>"
           f"<style>{_CSS}</style></head><body><h1>{esc(suite_name)}</h1>"
           f"{f'<p>{esc(title)}</p>' if title else ''}"
           f"<p>{passed} passed, {failed} failed, {skipped} skipped of {n} cases; target {esc(target)}; "
           f"{duration_s:.1f} s; {esc(datetime.datetime.now().isoformat(timespec='seconds'))}</p>"
           f"<table><tr><th></th><th>case</th><th>requirements</th><th>least margin</th><th>of</th></tr>"
           f"{''.join(rows)}</table>{shrink}{trace_html}<h2>Cases</h2>{''.join(details)}</body></html>\n")
    with atomic_write(path) as fh:
        fh.write(doc)


def _trace_html(trace, changed, coverage, esc) -> str:
    """The trace matrix (requirement, status, its cases with verdict and least margin, its coverage), the
    requirements whose status changed, and the firmware coverage per file."""
    from hil.campaigns.testing.coverage import percent_text as _pct

    out = []
    if trace:
        cls = {"passed": "pass", "failed": "fail", "skipped": "skip", "not covered": "fail", "not selected": "skip"}
        out.append("<h2 id=trace>Requirements</h2><table><tr><th>requirement</th><th>status</th><th>title</th>"
                   "<th>cases (verdict, least margin)</th>" + ("<th>lines</th><th>branches</th>" if coverage else "")
                   + "</tr>")
        for r in trace:
            cases = "<br>".join(
                f"<a href='#{esc(c['case'])}'>{esc(c['case'])}</a> {esc(c['verdict'])}"
                + (f" ({esc(format(c['least_margin']['margin'], '.4g'))} {esc(c['least_margin']['unit'])})"
                   if c.get("least_margin") else "") for c in r["cases"]) or "-"
            cov = ""
            if coverage:
                q = (coverage.get("requirements") or {}).get(r["id"]) or {}
                cov = (f"<td class=num>{_pct(q.get('line_percent'))}</td>"
                       f"<td class=num>{_pct(q.get('branch_percent'))}</td>")
            out.append(f"<tr><td>{esc(r['id'])}</td><td class={cls[r['status']]}>{esc(r['status'])}</td>"
                       f"<td>{esc(r['title'])}</td><td>{cases}</td>{cov}</tr>")
        out.append("</table>")
    if changed:
        out.append("<h2>Requirements whose status changed</h2><table><tr><th>requirement</th><th>before</th>"
                   "<th>now</th></tr>" + "".join(f"<tr><td>{esc(d['id'])}</td><td>{esc(d['before'])}</td>"
                                                 f"<td>{esc(d['now'])}</td></tr>" for d in changed) + "</table>")
    if coverage:
        out.append(f"<h2 id=coverage>Firmware coverage</h2><p>{coverage['cases_measured']} cases on the C back-end "
                   f"(gcc --coverage, summed by gcovr): lines {_pct(coverage['line_percent'])} "
                   f"({coverage['lines_covered']}/{coverage['lines']}), branches {_pct(coverage['branch_percent'])} "
                   f"({coverage['branches_covered']}/{coverage['branches']}); the annotated sources are in "
                   f"coverage/index.html beside results.json.</p><table><tr><th>file</th><th>lines</th><th>branches"
                   "</th></tr>" + "".join(f"<tr><td>{esc(n)}</td><td class=num>{_pct(f['line_percent'])}</td>"
                                         f"<td class=num>{_pct(f['branch_percent'])}</td></tr>"
                                         for n, f in coverage["files"].items()) + "</table>")
    return "".join(out)


def is_finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)
