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
Exit status: 0 no regression, 1 regressions (each named on its own line).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

from scenes.errors import InputError
from scenes.io import check_output_file, make_dir, read_json, write_json

from benchmarks.study import load_study
from benchmarks.summary import summarize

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


def compare(study: str, base_rows: list[dict], new_rows: list[dict], tol: dict) -> tuple[list[str], list[str]]:
    """Compare a new summary with the baseline's.

    Returns
    -------
    regressions : list of str
        One line per metric (or count) that got worse beyond tolerance.
    notes : list of str
        Skipped comparisons (unavailable calibrators, missing cells) and improvements.
    """
    regressions, notes = [], []
    new = {(r["cell"], r["detector"], r["calibrator"]): r for r in new_rows}
    for b in base_rows:
        key = (b["cell"], b["detector"], b["calibrator"])
        where = f"{study} [{', '.join(f'{k}={v}' for k, v in b['factors'].items()) or 'base'}] {b['detector']} {b['calibrator']}"
        n = new.get(key)
        if n is None:
            regressions.append(f"{where}: missing from this run")
            continue
        if n["unavailable"] and n["ok"] == 0:
            if b["ok"]:
                notes.append(f"{where}: calibrator unavailable here, not compared")
            continue
        if n["ok"] < b["ok"]:
            regressions.append(f"{where}: successful calibrations {b['ok']} -> {n['ok']} of {n['trials']}")
        for m, bv in b["median"].items():
            nv = n["median"].get(m)
            if bv is None or (isinstance(bv, float) and math.isnan(bv)):
                continue
            if nv is None or (isinstance(nv, float) and math.isnan(nv)):
                regressions.append(f"{where}: {m} missing (baseline {bv:.6g})")
                continue
            limit = bv * (1.0 + tol["rel"]) + tol["abs"]
            if nv > limit:
                regressions.append(
                    f"{where}: {m} got worse: {bv:.6g} -> {nv:.6g} (limit {limit:.6g} = baseline x {1 + tol['rel']:g} + {tol['abs']:g})"
                )
            elif nv < bv * (1.0 - tol["rel"]) - tol["abs"]:
                notes.append(f"{where}: {m} improved: {bv:.6g} -> {nv:.6g} (consider --update)")
    return regressions, notes


class BaselineError(InputError):
    """A baseline file that is not one (bad JSON, wrong format, missing fields); the message names the file."""


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def read_baseline(path: str | Path) -> dict:
    """Read and check a baseline file (``zhangbench.baseline/1``); errors name the file and the field."""
    path = Path(path)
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
            if not isinstance(r["median"], dict) or not all(v is None or _is_number(v) for v in r["median"].values()):
                raise BaselineError(f"{where}.rows[{i}].median must map metric names to numbers")
            if not isinstance(r["factors"], dict) or isinstance(r["ok"], bool) or not isinstance(r["ok"], int):
                raise BaselineError(f"{where}.rows[{i}]: 'factors' must be an object and 'ok' an integer")
    return base


def run_regression(out_root: Path, workers=None, cache_dir=None, only=None, progress=True) -> dict:
    """Run the regression studies afresh into ``out_root``; returns ``{study: baseline rows}``."""
    from benchmarks.runner import run_study  # noqa: PLC0415
    from benchmarks.store import Store, clear_results  # noqa: PLC0415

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


def run(args) -> int:
    path = Path(args.baseline)
    base = None
    # check the baseline, --out and --cache before spending a minute on the studies
    if not args.update:
        base = read_baseline(path)
    else:
        check_output_file(path, "--baseline")
        old = read_baseline(path) if path.exists() else {"studies": {}}
    if args.out:
        make_dir(args.out, "--out")
    if args.cache:
        from benchmarks.cache import check_cache_dir  # noqa: PLC0415

        check_cache_dir(args.cache)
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
    regressions, notes = [], []
    for name, data in new.items():
        b = base["studies"].get(name)
        if b is None:
            notes.append(f"{name}: not in the baseline, not compared (run with --update)")
            continue
        if b.get("spec_hash") != data["spec_hash"]:
            regressions.append(f"{name}: the study spec changed since the baseline was made; rerun with --update")
            continue
        r, n = compare(name, b["rows"], data["rows"], b["tolerance"])
        regressions += r
        notes += n
    for n in notes:
        print(f"note: {n}")
    for r in regressions:
        print(f"REGRESSION: {r}")
    checked = sum(len(b["rows"]) for k, b in base["studies"].items() if k in new)
    if regressions:
        print(f"zhangbench regress: {len(regressions)} regression(s) against {path}")
        return 1
    print(f"zhangbench regress: no regression ({checked} cell x calibrator rows checked against {path})")
    return 0
