"""``zhangbench regress``: rerun the regression studies, fail on any metric worse than the baseline.

The regression studies are ``benchmarks/studies/regress_oracle.toml`` (oracle
corners, no rendering) and ``regress_render.toml`` (two tiny renders). Their
summary is committed as ``results/baseline/baseline.json``. A metric is
*worse* when its median over the trials of a cell exceeds the baseline's by
more than the tolerance::

    new > base * (1 + rel) + abs

with ``rel`` and ``abs`` per study and metric, stated and justified in the
baseline file itself (see :data:`TOLERANCES`). The number of successful
calibrations of a cell may not drop. A calibrator that is unavailable here
(e.g. mrcal not installed) is reported and skipped, not counted as a regression.

``zhangbench regress --update`` rewrites the baseline from this run.
Exit status: 0 no regression, 1 regressions (each named on its own line),
2 bad input (a missing or invalid baseline, an unknown study or calibrator).

Anyone's calibrator (``--calibrator``)::

    zhangbench regress --calibrator NAME|cmd:'PROG {observations} {output}' [--detector D]
                       [--studies regress_oracle,regress_render,MY_STUDY.toml] --baseline FILE [--update]
                       [--junit FILE] [--summary FILE]

runs the studies with that one calibrator (a registered name, a
``zhangbench.calibrators`` entry point or a ``cmd:`` program,
:mod:`calib.plugins`) and, with ``--detector``, that detector in place of the
rendered studies' own; the baseline is the user's file. Rows are keyed by
``--label`` (default: the calibrator's name, ``cmd`` for a program), so the
same baseline serves a checkout at any path. An unavailable calibrator is a
failure here, not a note. ``--junit`` and ``--summary`` write the checks for
CI systems (:mod:`benchmarks.regress_report`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

from benchmarks import regress_report
from benchmarks.metrics import metric
from benchmarks.runner import run_study
from benchmarks.store import Store, clear_results
from benchmarks.study import StudyError, load_study, parse_study
from benchmarks.summary import summarize
from calib.detection.detect import DETECTORS
from calib.detection.plugins import is_external_detector
from calib.errors import PluginError
from calib.plugins import is_command
from scenes.errors import InputError
from scenes.io import check_output_file, make_dir, number, read_json, write_json

STUDIES = ("regress_oracle", "regress_render")
FORMAT = "zhangbench.baseline/1"
BASELINE = Path(__file__).resolve().parent.parent / "results" / "baseline" / "baseline.json"

#: Metrics compared (medians over the trials of a cell), per study.
METRICS = {
    "regress_oracle": ("proj_rms_px", "proj_max_px", "proj_aligned_rms_px", "abs_fx_err", "abs_fy_err", "abs_cx_err", "abs_cy_err",
                       "abs_k1_err", "rot_err_deg", "trans_err_m", "rms_true_px", "rms_reported_px"),
    "regress_render": ("det_rms_px", "proj_rms_px", "proj_max_px", "proj_aligned_rms_px", "abs_fx_err", "abs_cx_err", "abs_cy_err",
                       "rot_err_deg", "rms_true_px", "rms_reported_px"),
}

#: Tolerances, with the reasons written into the baseline file.
TOLERANCES = {
    "regress_oracle": {
        "rel": 0.05,
        "abs": 1e-6,
        "why": (
            "Oracle trials are fully determined by the seed: the same code gives the same medians to round-off "
            "(about 1e-12 relative). Other numpy/LAPACK/OpenCV/mrcal builds change where an optimiser stops, at "
            "its convergence tolerance (about 1e-8 relative in the parameters). A real regression (a wrong "
            "Jacobian term, a lost distortion coefficient, a bad initialisation) changes medians by tens of "
            "percent or more. 5 % relative plus 1e-6 absolute (in the metric's unit) separates the two."
        ),
    },
    "regress_render": {
        "rel": 0.25,
        "abs": 0.01,
        "why": (
            "Rendered trials depend on Mitsuba's sampling and the LLVM backend's vector width, which may change "
            "the noise draws across machines and versions; with only two trials the medians then move by a "
            "fraction of their own size. 25 % relative plus 0.01 (px, deg or m) keeps that out while a broken "
            "renderer, sensor or detector (errors of several times the baseline) is still caught."
        ),
    },
}


def configure(parser) -> None:
    parser.add_argument("--update", action="store_true", help="rewrite the baseline from this run")
    parser.add_argument("--baseline", default=str(BASELINE), help=f"baseline file (default: {BASELINE})")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    parser.add_argument("--out", default=None, help="keep the runs' results here (default: a temporary folder)")
    parser.add_argument("--cache", default=None,
                        help="render cache folder (default: a fresh one, so the renderer itself is checked too)")
    parser.add_argument("--only", choices=STUDIES, default=None, help="run only this regression study")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--calibrator", default=None, metavar="NAME|cmd:'PROG {observations} {output}'",
                        help="check this calibrator (yours) against --baseline instead of zhangbench's own")
    parser.add_argument("--detector", default=None, metavar="NAME|cmd:'PROG {image} {output}'",
                        help="with --calibrator: the detector of the rendered studies (default: theirs, sb)")
    parser.add_argument("--studies", default=None, metavar="A,B,STUDY.toml",
                        help=f"with --calibrator: comma-separated studies (default: {','.join(STUDIES)})")
    parser.add_argument("--label", default=None,
                        help="with --calibrator: its name in the baseline (default: the name, or 'cmd' for a program)")
    parser.add_argument("--junit", default=None, metavar="FILE", help="write JUnit XML: one test case per cell x metric")
    parser.add_argument("--summary", default=None, metavar="FILE",
                        help="write a Markdown summary (worst changes first) and FILE's .png plot beside it")


def baseline_rows(summary: list[dict], metrics) -> list[dict]:
    """The part of a summary the baseline keeps: counts and medians of the compared metrics."""
    rows = []
    for s in summary:
        rows.append(
            {
                "cell": s["cell"],
                "factors": s["factors"],
                "detector": s["detector"],
                "calibrator": s["calibrator"],
                "trials": s["trials"],
                "ok": s["ok"],
                "unavailable": s["unavailable"],
                "median": {m: s["metrics"][m]["median"] for m in metrics if m in s["metrics"]},
            }
        )
    return rows


def _with_errors(rows: list[dict], summary: list[dict]) -> list[dict]:
    """``rows`` with each cell's most common error kinds (for messages; not written to a baseline)."""
    errors = {(s["cell"], s["detector"], s["calibrator"]): s.get("errors", {}) for s in summary}
    return [{**r, "errors": errors.get((r["cell"], r["detector"], r["calibrator"]), {})} for r in rows]


def checks(study: str, base_rows: list[dict], new_rows: list[dict], tol: dict, unavailable_ok: bool = True) -> list[dict]:
    """Every comparison of a new summary with the baseline's, one record per cell row and metric.

    Returns
    -------
    list of dict
        ``study, where (cell, detector, calibrator), metric ("ok" for the count
        of successful calibrations, "cell" for a missing row), baseline, new,
        limit (None where there is none), status ("pass", "fail", "skip",
        "improved") and message`` (the line printed for a failure or a note).
        An unavailable calibrator is a skip, or a failure when
        ``unavailable_ok`` is False (a user's calibrator must run).
    """
    out = []
    new = {(r["cell"], r["detector"], r["calibrator"]): r for r in new_rows}

    def rec(where, metric, status, message, base=None, value=None, limit=None):
        out.append({"study": study, "where": where, "metric": metric, "baseline": base, "new": value,
                    "limit": limit, "status": status, "message": f"{where}: {message}"})

    for b in base_rows:
        key = (b["cell"], b["detector"], b["calibrator"])
        where = f"{study} [{', '.join(f'{k}={v}' for k, v in b['factors'].items()) or 'base'}] {b['detector']} {b['calibrator']}"
        n = new.get(key)
        if n is None:
            rec(where, "cell", "fail", "missing from this run")
            continue
        if n["unavailable"] and n["ok"] == 0:
            if not unavailable_ok:
                rec(where, "ok", "fail", f"calibrator unavailable here ({n['unavailable']} of {n['trials']} trials)",
                    b["ok"], 0, b["ok"])
            elif b["ok"]:
                rec(where, "ok", "skip", "calibrator unavailable here, not compared", b["ok"], 0)
            continue
        ok_status = "fail" if n["ok"] < b["ok"] else "pass"
        rec(where, "ok", ok_status, f"successful calibrations {b['ok']} -> {n['ok']} of {n['trials']}"
            + (f" ({_first_error(n)})" if ok_status == "fail" and _first_error(n) else ""), b["ok"], n["ok"], b["ok"])
        for m, bv in b["median"].items():
            nv = n["median"].get(m)
            if bv is None or (isinstance(bv, float) and math.isnan(bv)):
                continue
            if nv is None or (isinstance(nv, float) and math.isnan(nv)):
                rec(where, m, "fail", f"{m} missing (baseline {bv:.6g})", bv)
                continue
            upper, lower = bv * (1.0 + tol["rel"]) + tol["abs"], bv * (1.0 - tol["rel"]) - tol["abs"]
            if _better(m) == "higher":  # an efficiency: worse is lower
                limit, worse, better = lower, nv < lower, nv > upper
                rule = f"baseline x {1 - tol['rel']:g} - {tol['abs']:g}"
            else:
                limit, worse, better = upper, nv > upper, nv < lower
                rule = f"baseline x {1 + tol['rel']:g} + {tol['abs']:g}"
            if worse:
                rec(where, m, "fail", f"{m} got worse: {bv:.6g} -> {nv:.6g} (limit {limit:.6g} = {rule})", bv, nv, limit)
            elif better:
                rec(where, m, "improved", f"{m} improved: {bv:.6g} -> {nv:.6g} (consider --update)", bv, nv, limit)
            else:
                rec(where, m, "pass", f"{m}: {bv:.6g} -> {nv:.6g} (limit {limit:.6g})", bv, nv, limit)
    return out


def _better(name: str) -> str:
    """Which way a compared median improves (:mod:`benchmarks.metrics`); an unregistered name counts as an error."""
    m = metric(name)
    return m.better if m is not None else "lower"


def _first_error(row: dict) -> str:
    errors = row.get("errors") or {}
    return next(iter(errors), "")


def compare(study: str, base_rows: list[dict], new_rows: list[dict], tol: dict, unavailable_ok: bool = True) -> tuple[list[str], list[str]]:
    """Compare a new summary with the baseline's (:func:`checks` as lines).

    Returns
    -------
    regressions : list of str
        One line per metric (or count) that got worse beyond tolerance.
    notes : list of str
        Skipped comparisons (unavailable calibrators, missing cells) and improvements.
    """
    recs = checks(study, base_rows, new_rows, tol, unavailable_ok)
    return ([r["message"] for r in recs if r["status"] == "fail"],
            [r["message"] for r in recs if r["status"] in ("skip", "improved")])


class BaselineError(InputError):
    """A baseline file that is not one (bad JSON, wrong format, missing fields); the message names the file."""


def _is_number(v) -> bool:
    """A finite JSON number (:func:`scenes.io.number`: a 400-digit integer is not one)."""
    try:
        number(v, "")
    except InputError:
        return False
    return True


def read_baseline(path: str | Path) -> dict:
    """Read and check a baseline file (``zhangbench.baseline/1``); errors name the file and the field."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise BaselineError(f"baseline file not found: {path} (create it with --update)")
    base = read_json(path, "baseline file")
    if not isinstance(base, dict) or base.get("format") != FORMAT or not isinstance(base.get("studies"), dict):
        raise BaselineError(f"{path}: not a baseline file (field 'format' must be {FORMAT!r}, 'studies' an object)")
    for name, b in base["studies"].items():
        where = f"{path}: studies.{name}"
        if not isinstance(b, dict):
            raise BaselineError(f"{where} must be an object")
        if not isinstance(b.get("spec_hash"), str):
            raise BaselineError(f"{where}.spec_hash must be a string")
        tol = b.get("tolerance")
        if not isinstance(tol, dict) or not all(_is_number(tol.get(k)) and tol[k] >= 0 for k in ("rel", "abs")):
            raise BaselineError(f"{where}.tolerance must have numbers 'rel' and 'abs' >= 0")
        rows = b.get("rows")
        if not isinstance(rows, list):
            raise BaselineError(f"{where}.rows must be a list")
        for i, r in enumerate(rows):
            keys = ("cell", "factors", "detector", "calibrator", "ok", "median")
            if not isinstance(r, dict) or any(k not in r for k in keys):
                raise BaselineError(f"{where}.rows[{i}] must be an object with {', '.join(keys)}")
            if isinstance(r["cell"], bool) or not isinstance(r["cell"], int) or r["cell"] < 0:
                raise BaselineError(f"{where}.rows[{i}].cell must be a cell index (an integer >= 0), got {r['cell']!r}")
            for k in ("detector", "calibrator"):
                if not isinstance(r[k], str) or not r[k]:
                    raise BaselineError(f"{where}.rows[{i}].{k} must be a name (a string), got {r[k]!r}")
            if not isinstance(r["median"], dict) or not all(v is None or _is_number(v) for v in r["median"].values()):
                raise BaselineError(f"{where}.rows[{i}].median must map metric names to numbers")
            if not isinstance(r["factors"], dict) or isinstance(r["ok"], bool) or not isinstance(r["ok"], int):
                raise BaselineError(f"{where}.rows[{i}]: 'factors' must be an object and 'ok' an integer")
    return base


def run_regression(out_root: Path, workers=None, cache_dir=None, only=None, progress=True) -> dict:
    """Run the regression studies afresh into ``out_root``; returns ``{study: baseline rows}``."""
    out = {}
    for name in STUDIES if only is None else (only,):
        study = load_study(name)
        folder = out_root / name
        clear_results(folder)  # only what a study wrote: anything else under --out is the user's
        run_study(study, folder, workers=workers, cache_dir=cache_dir, progress=progress)
        with Store(folder / "trials.sqlite", study) as store:
            summary = summarize(store.rows(), list(study.calibrators))
        out[name] = {"spec_hash": study.content_hash(), "rows": baseline_rows(summary, METRICS[name])}
    return out


def check_targets(baseline: Path, update: bool, junit=None, summary=None, out=None, cache=None) -> None:
    """Refuse, before any study runs, every file and folder the run would write but could not.

    ``--baseline`` when it is to be written (``update``), ``--junit``,
    ``--summary`` (and the plot beside it, :func:`benchmarks.regress_report.write_summary`),
    ``--out`` and ``--cache``; two of them naming the same file, or a report
    naming the baseline it is checked against, are refused too.
    """
    targets = [("--baseline", baseline)] if update else []
    targets += [(flag, Path(p)) for flag, p in (("--junit", junit), ("--summary", summary)) if p]
    if summary:
        targets.append(("--summary's plot", Path(summary).with_suffix(".png")))
    for flag, p in targets:
        check_output_file(p, flag)
    seen = {os.path.realpath(baseline): "--baseline"}
    for flag, p in targets[1 if update else 0:]:
        real = os.path.realpath(p)
        if real in seen:
            raise InputError(f"{flag} {p} is the file {seen[real]} names; give each its own file")
        seen[real] = flag
    if out:
        make_dir(out, "--out")
    if cache:
        from benchmarks.cache import check_cache_dir  # noqa: PLC0415

        check_cache_dir(cache)


def _run_own(args) -> int:
    """``zhangbench regress`` without ``--calibrator``: zhangbench's calibrators against the committed baseline."""
    path = Path(args.baseline)
    base = None
    # check the baseline, the reports, --out and --cache before spending a minute on the studies
    check_targets(path, args.update, args.junit, args.summary, args.out, args.cache)
    if not args.update:
        base = read_baseline(path)
    else:
        old = read_baseline(path) if path.exists() else {"studies": {}}
    tmp = None
    if args.out:
        out_root = Path(args.out)
    else:
        tmp = tempfile.mkdtemp(prefix="zhangbench-regress-")
        out_root = Path(tmp)
    try:
        cache = args.cache if args.cache else out_root / "render-cache"
        new = run_regression(out_root, args.workers, cache, args.only, progress=not args.quiet)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    if args.update:
        studies = dict(old.get("studies", {}))
        for name, data in new.items():
            studies[name] = {**data, "metrics": list(METRICS[name]), "tolerance": TOLERANCES[name]}
        write_json(path, {
            "format": FORMAT,
            "rule": "a metric regresses when new_median > baseline_median * (1 + rel) + abs; "
                    "the count of successful calibrations per cell may not drop",
            "studies": studies,
        })
        print(f"zhangbench regress: baseline written to {path}")
        return 0
    return report_checks(evaluate(base, new), path, junit=args.junit, summary=args.summary)


# ------------------------------------------------------------ anyone's calibrator

#: Metrics and tolerances of a user's study (not one of :data:`STUDIES`), by kind: oracle corners or rendered.
KIND_METRICS = {"oracle": METRICS["regress_oracle"], "render": METRICS["regress_render"]}
KIND_TOLERANCES = {"oracle": TOLERANCES["regress_oracle"], "render": TOLERANCES["regress_render"]}


def study_kind(study) -> str:
    """``"oracle"`` for an oracle-corner study (no rendering), else ``"render"``."""
    return "oracle" if tuple(study.detectors) == ("oracle",) else "render"


def default_label(name: str) -> str:
    """A calibrator's or detector's name in a baseline: itself, or ``cmd`` for an external program."""
    return "cmd" if is_command(name) else name


def calibrator_studies(calibrator: str, studies=STUDIES, detector: str | None = None) -> list:
    """The studies to run for one calibrator: each with ``calibrators = [calibrator]`` (and ``detector``).

    Returns
    -------
    list of (Study as given, Study to run)

    Raises
    ------
    InputError
        A study named twice; ``detector`` unknown, or given while every study is
        oracle-only (it would be ignored).
    """
    if detector is not None:
        try:
            known = detector in DETECTORS or is_external_detector(detector)
        except PluginError as exc:
            raise InputError(f"--detector: {exc}") from None
        if not known:
            raise InputError(f"--detector: unknown detector {detector!r} (known: {list(DETECTORS)}, "
                             "zhangbench.detectors entry points, cmd:'PROGRAM {image} {output}')")
    given_all = []
    for name in studies:
        given = load_study(name)
        if any(g.name == given.name for g in given_all):
            raise InputError(f"--studies names the study {given.name!r} twice")
        given_all.append(given)
    if detector is not None and all(study_kind(g) == "oracle" for g in given_all):
        raise InputError(f"--detector {detector!r} would be ignored: the studies "
                         f"{', '.join(g.name for g in given_all)} use oracle corners only (no images to detect in)")
    out = []
    for given in given_all:
        raw = {**given.raw, "calibrators": [calibrator]}
        if detector is not None and study_kind(given) == "render":
            raw["detectors"] = [detector]
        try:
            out.append((given, parse_study(raw, path=given.path)))
        except StudyError as exc:
            raise InputError(f"--studies {given.name}: {exc}") from None
    return out


def run_calibrator_regression(calibrator: str, out_root: Path, studies=STUDIES, detector: str | None = None,
                              label: str | None = None, workers=None, cache_dir=None, progress=True) -> dict:
    """Run the regression studies for one calibrator into ``out_root``.

    Returns
    -------
    dict
        ``{study name: {"spec_hash", "rows", "metrics", "tolerance", "calibrator", "detector"}}``;
        rows name the calibrator ``label`` (default :func:`default_label`), and
        the detector by its label when ``detector`` replaced the study's.
        ``spec_hash`` is the study's own (before the calibrator was put in), so
        the baseline stays valid wherever the calibrator's program lives.
    """
    label = label or default_label(calibrator)
    det_label = default_label(detector) if detector else None

    out = {}
    for given, study in calibrator_studies(calibrator, studies, detector):
        kind = study_kind(given)
        metrics = METRICS.get(given.name, KIND_METRICS[kind])
        folder = out_root / given.name
        clear_results(folder)  # only what a study wrote: anything else under --out is the user's
        run_study(study, folder, workers=workers, cache_dir=cache_dir, progress=progress)
        with Store(folder / "trials.sqlite", study) as store:
            summary = summarize(store.rows(), list(study.calibrators))
        rows = _with_errors(baseline_rows(summary, metrics), summary)
        for r in rows:
            r["calibrator"] = label
            if det_label and r["detector"] == detector:
                r["detector"] = det_label
        out[given.name] = {"spec_hash": given.content_hash(), "rows": rows, "metrics": list(metrics),
                           "tolerance": TOLERANCES.get(given.name, KIND_TOLERANCES[kind]),
                           "calibrator": calibrator, "detector": detector}
    return out


def write_baseline(path: Path, new: dict, old: dict | None = None) -> Path:
    """Write (or update) a baseline file with the runs in ``new``; other studies of ``old`` are kept."""
    studies = dict((old or {}).get("studies", {}))
    for name, data in new.items():
        entry = {k: v for k, v in data.items() if k != "rows"}
        entry["rows"] = [{k: v for k, v in r.items() if k != "errors"} for r in data["rows"]]
        entry.setdefault("metrics", list(METRICS.get(name, ())))
        entry.setdefault("tolerance", TOLERANCES.get(name))
        studies[name] = entry
    return write_json(path, {
        "format": FORMAT,
        "rule": "a metric regresses when new_median > baseline_median * (1 + rel) + abs; "
                "the count of successful calibrations per cell may not drop",
        "studies": studies,
    })


def evaluate(base: dict, new: dict, unavailable_ok: bool = True) -> list[dict]:
    """All checks of the runs in ``new`` against the baseline ``base`` (:func:`checks` records)."""
    recs = []
    for name, data in new.items():
        b = base["studies"].get(name)
        if b is None:
            recs.append({"study": name, "where": name, "metric": "study", "baseline": None, "new": None, "limit": None,
                         "status": "fail" if not unavailable_ok else "skip",
                         "message": f"{name}: not in the baseline, not compared (run with --update)"})
            continue
        if b.get("spec_hash") != data["spec_hash"]:
            recs.append({"study": name, "where": name, "metric": "spec", "baseline": None, "new": None, "limit": None,
                         "status": "fail",
                         "message": f"{name}: the study spec changed since the baseline was made; rerun with --update"})
            continue
        recs += checks(name, b["rows"], data["rows"], b["tolerance"], unavailable_ok)
    return recs


def report_checks(recs: list[dict], path: Path, junit=None, summary=None, title: str = "zhangbench regress") -> int:
    """Print the notes and regressions, write the JUnit / Markdown files asked for; returns the exit status."""
    for r in recs:
        if r["status"] in ("skip", "improved"):
            print(f"note: {r['message']}")
    fails = [r for r in recs if r["status"] == "fail"]
    for r in fails:
        print(f"REGRESSION: {r['message']}")
    if junit:
        regress_report.write_junit(junit, recs)
    if summary:
        regress_report.write_summary(summary, recs, baseline=str(path), title=title)
    rows = len({(r["study"], r["where"]) for r in recs if r["metric"] not in ("study", "spec")})
    if fails:
        print(f"zhangbench regress: {len(fails)} regression(s) against {path}")
        return 1
    print(f"zhangbench regress: no regression ({rows} cell x calibrator rows checked against {path})")
    return 0


@dataclasses.dataclass
class Outcome:
    """What :func:`regress_calibrator` found: the exit status, the checks and the lines it printed."""

    status: int
    checks: list
    regressions: list
    updated: bool = False


def regress_calibrator(calibrator: str, baseline: str | os.PathLike, studies=STUDIES, detector: str | None = None,
                       label: str | None = None, update: bool = False, workers=None, cache_dir=None, out=None,
                       junit=None, summary=None, progress=True) -> Outcome:
    """Run the regression studies for ``calibrator`` and compare with (or, ``update``, write) ``baseline``.

    The engine of ``zhangbench regress --calibrator`` and of the pytest
    fixture ``zhangbench_regress`` (:mod:`benchmarks.pytest_plugin`).
    """
    path = Path(baseline)
    studies = tuple(studies)
    if not studies:
        raise InputError("--studies: name at least one study")
    # everything that can be refused is refused before running anything
    check_targets(path, update, junit, summary, out, cache_dir)
    base = None if update else read_baseline(path)
    old = read_baseline(path) if update and path.exists() else None
    calibrator_studies(calibrator, studies, detector)  # the studies, --detector and a study named twice
    tmp = None
    if out:
        out_root = Path(out)
    else:
        tmp = tempfile.mkdtemp(prefix="zhangbench-regress-")
        out_root = Path(tmp)
    try:
        cache = cache_dir if cache_dir else out_root / "render-cache"
        new = run_calibrator_regression(calibrator, out_root, studies, detector, label, workers, cache, progress)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    if update:
        bad = [f"{n} [{r['cell']}]: {_first_error(r) or 'no successful calibration'}"
               for n, d in new.items() for r in d["rows"] if r["ok"] == 0]
        for line in bad:
            print(f"zhangbench regress: warning: {line}", file=sys.stderr)
        write_baseline(path, new, old)
        print(f"zhangbench regress: baseline written to {path}")
        return Outcome(0, [], [], updated=True)
    recs = evaluate(base, new, unavailable_ok=False)
    status = report_checks(recs, path, junit=junit, summary=summary,
                           title=f"zhangbench regress: {label or default_label(calibrator)}")
    return Outcome(status, recs, [r["message"] for r in recs if r["status"] == "fail"])


def _run_calibrator(args) -> int:
    studies = tuple(s.strip() for s in (args.studies or ",".join(STUDIES)).split(",") if s.strip())
    if args.only:
        raise InputError("--only is for zhangbench's own regression; with --calibrator use --studies")
    return regress_calibrator(args.calibrator, args.baseline, studies, args.detector, args.label, args.update,
                              args.workers, args.cache, args.out, args.junit, args.summary,
                              progress=not args.quiet).status


def run(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be >= 1")
    if args.calibrator is not None:
        if args.baseline == str(BASELINE):
            raise InputError("--calibrator needs --baseline FILE (your own baseline; --update creates it)")
        return _run_calibrator(args)
    for flag in ("detector", "studies", "label"):
        if getattr(args, flag) is not None:
            raise InputError(f"--{flag} needs --calibrator")
    return _run_own(args)
