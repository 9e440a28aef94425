"""The summary of a study: per cell, detector and calibrator, the median and spread of every metric.

Spread is the 16th and 84th percentiles (the +-1 sigma band of a Gaussian,
robust to the occasional wild trial). Signed errors (``*_err``,
``*_rel_pct``, ``det_bias_*``) also get an ``abs_`` twin, the size of the
error, which is what the plots and the regression check compare.

Input rows are :meth:`benchmarks.store.Store.rows`; the summary is plain
data (a list of dicts), written as ``summary.json`` and ``summary.csv``.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from scenes.io import atomic_write_text, write_json

PERCENTILES = (16.0, 84.0)


_NUMBER = re.compile(r"(?<![\w^.-])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?!\w)")


def error_kind(message: str) -> str:
    """An error message with its numbers replaced by ``#``, so failures of one kind count together."""
    return _NUMBER.sub("#", message or "unknown")


def _signed(name: str) -> bool:
    return name.endswith("_err") or name.endswith("_rel_pct") or name.startswith("det_bias_")


def metric_values(row: dict) -> dict[str, float]:
    """Trial-level and calibrator metrics of one row, with the ``abs_`` twins."""
    out = {}
    for k, v in {**row["metrics"], **row["cal_metrics"]}.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        out[k] = float(v)
        if _signed(k):
            out[f"abs_{k}"] = abs(float(v))
    return out


def stats(values: list[float]) -> dict[str, float]:
    """median, p16, p84, mean, n of the finite values (NaN statistics when there are none)."""
    a = np.asarray([v for v in values if math.isfinite(v)], float)
    if a.size == 0:
        return {"median": math.nan, "p16": math.nan, "p84": math.nan, "mean": math.nan, "n": 0}
    lo, hi = np.percentile(a, PERCENTILES)
    return {"median": float(np.median(a)), "p16": float(lo), "p84": float(hi), "mean": float(a.mean()), "n": int(a.size)}


def summarize(rows: list[dict], calibrators: list[str] | None = None) -> list[dict]:
    """Group rows by (cell, detector, calibrator).

    Parameters
    ----------
    rows : list of dict
        :meth:`benchmarks.store.Store.rows`.
    calibrators : list of str, optional
        The study's calibrators (default: those seen in the rows). A trial that
        failed before calibrating counts as a failure of every calibrator.

    Returns
    -------
    summary : list of dict
        ``cell, factors, detector, calibrator, trials, ok, failed, unavailable,
        errors (the five most common kinds of error message, numbers as ``#``
        (:func:`error_kind`), with counts), metrics {name: stats}``,
        ordered by cell, detector, calibrator.
    """
    trials: dict[str, dict] = {}
    for r in rows:
        t = trials.setdefault(r["trial_id"], {"row": r, "cals": {}})
        if r["calibrator"]:
            t["cals"][r["calibrator"]] = r
    if calibrators is None:
        calibrators = []
        for r in rows:
            if r["calibrator"] and r["calibrator"] not in calibrators:
                calibrators.append(r["calibrator"])
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for t in trials.values():
        cells[(t["row"]["cell"], t["row"]["detector"])].append(t)
    out = []
    for (cell, det) in sorted(cells):
        group = cells[(cell, det)]
        for cal in calibrators:
            ok, failed, unavailable = 0, 0, 0
            errors: dict[str, int] = defaultdict(int)
            per_metric: dict[str, list[float]] = defaultdict(list)
            for t in group:
                r = t["cals"].get(cal)
                if t["row"]["status"] != "ok" or r is None:
                    failed += 1
                    errors[error_kind(t["row"]["error"] or "calibrator did not run")] += 1
                elif r["cal_status"] == "unavailable":
                    unavailable += 1
                    errors[error_kind(r["cal_error"])] += 1
                elif r["cal_status"] != "ok":
                    failed += 1
                    errors[error_kind(r["cal_error"])] += 1
                else:
                    ok += 1
                    for k, v in metric_values(r).items():
                        per_metric[k].append(v)
            out.append(
                {
                    "cell": cell,
                    "factors": group[0]["row"]["factors"],
                    "detector": det,
                    "calibrator": cal,
                    "trials": len(group),
                    "ok": ok,
                    "failed": failed,
                    "unavailable": unavailable,
                    "errors": dict(sorted(errors.items(), key=lambda kv: -kv[1])[:5]),
                    "metrics": {**{k: stats(v) for k, v in sorted(per_metric.items())}, **efficiencies(per_metric)},
                }
            )
    return out


def efficiencies(per_metric: dict[str, list[float]]) -> dict[str, dict]:
    """``efficiency_<p>`` = mean CRLB variance / mean squared error over the trials, where both are known.

    1 is as good as any unbiased estimator can be; bias and a poor detector make it smaller.
    ``efficiency_field`` compares ``crlb_field_rms_px`` with ``proj_rms_px``. Stored like
    a statistic (``median = mean =`` the value, percentiles NaN, ``n`` the trials used).
    """
    out = {}
    pairs = [(k[len("crlb_"):], k, f"{k[len('crlb_'):]}_err") for k in per_metric if k.startswith("crlb_")]
    pairs = [(p, c, e) for p, c, e in pairs if p != "field_rms_px"] + [("field", "crlb_field_rms_px", "proj_rms_px")]
    for name, crlb_key, err_key in pairs:
        c = np.asarray(per_metric.get(crlb_key, []), float)
        e = np.asarray(per_metric.get(err_key, []), float)
        if c.size == 0 or c.size != e.size:
            continue
        ok = np.isfinite(c) & np.isfinite(e)
        if not ok.any():
            continue
        mse = float(np.mean(e[ok] ** 2))
        value = float(np.mean(c[ok] ** 2)) / mse if mse > 0 else math.nan
        out[f"efficiency_{name}"] = {"median": value, "p16": math.nan, "p84": math.nan, "mean": value,
                                     "n": int(ok.sum())}
    return out


def summary_to_csv(summary: list[dict]) -> str:
    """Long format: one line per (cell, detector, calibrator, metric)."""
    factor_keys = sorted({k for s in summary for k in s["factors"]})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["cell"] + factor_keys + ["detector", "calibrator", "trials", "ok", "failed", "unavailable",
                                         "metric", "median", "p16", "p84", "mean", "n"])
    for s in summary:
        base = [s["cell"]] + [s["factors"].get(k, "") for k in factor_keys]
        base += [s["detector"], s["calibrator"], s["trials"], s["ok"], s["failed"], s["unavailable"]]
        if not s["metrics"]:
            w.writerow(base + [""] * 6)
        for m, st in s["metrics"].items():
            w.writerow(base + [m] + [repr(st[k]) if isinstance(st[k], float) else st[k] for k in ("median", "p16", "p84", "mean", "n")])
    return buf.getvalue()


def _jsonable(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable(v) for v in obj]
    return obj


def write_summary(summary: list[dict], out_dir) -> None:
    """``summary.json`` (NaN as null) and ``summary.csv``, atomically."""
    out_dir = Path(out_dir)
    write_json(out_dir / "summary.json", _jsonable(summary))
    atomic_write_text(out_dir / "summary.csv", summary_to_csv(summary))
