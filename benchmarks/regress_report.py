"""The regression check's results for CI systems: JUnit XML and a Markdown summary with a plot.

Input is the list of check records of :func:`benchmarks.regress.checks`
(``study, where, metric, baseline, new, limit, status, message``).

JUnit (:func:`write_junit`): one ``<testsuite>`` per study, one ``<testcase>``
per cell row x metric (``classname`` ``zhangbench.<study>``, ``name`` the
cell, detector, calibrator and metric). A regression is a ``<failure>`` whose
``message`` is the line ``zhangbench regress`` prints and whose text gives the
baseline, the new value and the limit; an unavailable calibrator is
``<skipped>``. The attributes are the ones JUnit readers require (``tests``,
``failures``, ``errors``, ``skipped``, ``time`` on suites; ``name``,
``classname``, ``time`` on cases).

Markdown (:func:`write_summary`): a verdict line, the table of failures and
changes, worst first (the change measured in units of its tolerance:
``(new - baseline) / (limit - baseline)``, 1 at the limit), and a small bar
plot of the changed metrics written beside it (``SUMMARY.png``).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from scenes.io import atomic_write_bytes, atomic_write_text

#: Changes smaller than this fraction of the tolerance band count as unchanged in the summary.
CHANGED = 1e-3
#: Rows of the summary table and bars of its plot.
MAX_ROWS = 25
MAX_BARS = 15


def severity(rec: dict) -> float:
    """How far a metric moved towards its limit: ``(new - baseline) / (limit - baseline)``; inf for a failure without numbers."""
    if rec["status"] == "fail" and (rec["new"] is None or rec["baseline"] is None):
        return math.inf
    b, n, lim = rec["baseline"], rec["new"], rec["limit"]
    if b is None or n is None or lim is None:
        return 0.0
    if rec["metric"] == "ok":  # count of successes: each one lost is a failure
        return math.inf if n < b else 0.0
    band = lim - b
    if band <= 0:
        return math.inf if n > lim else 0.0
    return (n - b) / band


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.6g}"


def junit_xml(recs: list[dict]) -> ET.Element:
    """The ``<testsuites>`` element of the checks."""
    root = ET.Element("testsuites", name="zhangbench regress")
    by_study: dict[str, list[dict]] = {}
    for r in recs:
        by_study.setdefault(r["study"], []).append(r)
    totals = {"tests": 0, "failures": 0, "skipped": 0}
    for study, rs in by_study.items():
        fails = sum(r["status"] == "fail" for r in rs)
        skips = sum(r["status"] == "skip" for r in rs)
        suite = ET.SubElement(root, "testsuite", name=study, tests=str(len(rs)), failures=str(fails), errors="0",
                              skipped=str(skips), time="0")
        for r in rs:
            case = ET.SubElement(suite, "testcase", classname=f"zhangbench.{study}",
                                 name=f"{r['where'].removeprefix(study).strip()}: {r['metric']}", time="0")
            detail = f"baseline {_fmt(r['baseline'])}, new {_fmt(r['new'])}, limit {_fmt(r['limit'])}"
            if r["status"] == "fail":
                el = ET.SubElement(case, "failure", message=r["message"], type="regression")
                el.text = f"{r['message']}\n{detail}\n"
            elif r["status"] == "skip":
                ET.SubElement(case, "skipped", message=r["message"])
            else:
                ET.SubElement(case, "system-out").text = detail
        totals["tests"] += len(rs)
        totals["failures"] += fails
        totals["skipped"] += skips
    root.set("tests", str(totals["tests"]))
    root.set("failures", str(totals["failures"]))
    root.set("errors", "0")
    root.set("skipped", str(totals["skipped"]))
    root.set("time", "0")
    return root


def write_junit(path: str | os.PathLike, recs: list[dict]) -> Path:
    """Write the JUnit XML file (atomically)."""
    root = junit_xml(recs)
    ET.indent(root)
    return atomic_write_bytes(path, ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n")


def _changed(recs: list[dict]) -> list[dict]:
    """Failures and metrics that moved, worst first."""
    out = [r for r in recs if r["status"] == "fail" or abs(severity(r)) >= CHANGED]
    return sorted(out, key=lambda r: (r["status"] != "fail", -severity(r)))


def summary_markdown(recs: list[dict], baseline: str = "", title: str = "zhangbench regress", plot_name: str | None = None) -> str:
    """The Markdown text of the summary (see the module docstring)."""
    fails = [r for r in recs if r["status"] == "fail"]
    cells = len({(r["study"], r["where"]) for r in recs})
    verdict = (f"**{len(fails)} regression(s)**" if fails else "**no regression**")
    lines = [f"### {title}: {'FAILED' if fails else 'passed'}", "",
             f"{verdict} in {len(recs)} checks ({cells} cell rows){f' against `{baseline}`' if baseline else ''}."]
    skipped = [r for r in recs if r["status"] == "skip"]
    if skipped:
        lines.append(f"{len(skipped)} not compared (calibrator unavailable here).")
    changed = _changed(recs)
    if changed:
        lines += ["", "Worst changes first; *change* is (new - baseline) / (limit - baseline): 1 is the limit.", "",
                  "| | study / cell | metric | baseline | new | limit | change |", "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
        for r in changed[:MAX_ROWS]:
            mark = {"fail": "FAIL", "improved": "better"}.get(r["status"], "")
            sev = severity(r)
            lines.append(f"| {mark} | {r['where']} | `{r['metric']}` | {_fmt(r['baseline'])} | {_fmt(r['new'])} | "
                         f"{_fmt(r['limit'])} | {'-' if math.isinf(sev) else f'{sev:+.2f}'} |")
        if len(changed) > MAX_ROWS:
            lines.append(f"| | ... {len(changed) - MAX_ROWS} more | | | | | |")
        if plot_name:
            lines += ["", f"![changed metrics]({plot_name})"]
    else:
        lines += ["", "No metric moved (every change below 0.1 % of its tolerance)."]
    for r in fails:
        if r["baseline"] is None or r["new"] is None:
            lines.append(f"- {r['message']}")
    return "\n".join(lines) + "\n"


def plot_changes(path: str | os.PathLike, recs: list[dict]) -> Path | None:
    """A horizontal bar plot of the changed metrics (change in tolerance units, the limit at 1); None if nothing moved."""
    bars = [r for r in _changed(recs) if not math.isinf(severity(r))][:MAX_BARS]
    if not bars:
        return None
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 0.9 + 0.28 * len(bars)), dpi=100)
    sev = [severity(r) for r in bars][::-1]
    labels = [f"{r['where'].split(' ', 1)[-1]}: {r['metric']}" for r in bars][::-1]
    colours = ["#c0392b" if r["status"] == "fail" else "#2e86c1" if severity(r) < 0 else "#909497" for r in bars][::-1]
    ax.barh(range(len(bars)), sev, color=colours)
    ax.axvline(1.0, color="#c0392b", ls="--", lw=1, label="limit")
    ax.axvline(0.0, color="black", lw=0.6)
    ax.set_yticks(range(len(bars)), labels, fontsize=7)
    ax.set_xlabel("change in units of the tolerance (limit = 1)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def write_summary(path: str | os.PathLike, recs: list[dict], baseline: str = "", title: str = "zhangbench regress") -> Path:
    """Write the Markdown summary and, when a metric moved, its plot ``<path without suffix>.png`` beside it."""
    path = Path(path)
    png = path.with_suffix(".png")
    plotted = plot_changes(png, recs)
    return atomic_write_text(path, summary_markdown(recs, baseline, title, png.name if plotted else None))
