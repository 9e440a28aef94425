"""A study's results folder: trials CSV, summary, plots and ``report.md`` embedding them.

``results/<study>/``::

    trials.sqlite    the store (benchmarks.store), one row per finished trial
    trials.csv       the same, one line per (trial, calibrator)
    summary.json/csv median and 16-84 percentiles per cell, detector, calibrator
    plots/*.png      metric vs swept factor; projection error field; residual vectors
    report.md        all of the above, readable
"""

from __future__ import annotations

import math
from pathlib import Path

from benchmarks import error_sources, plots, score
from benchmarks.metrics import axis_label
from benchmarks.store import Store, export_csv
from benchmarks.study import Study, Trial
from benchmarks.summary import summarize, write_summary
from benchmarks.trial import calibrate_all, prepare
from scenes.io import atomic_write_text


def representative_trial(study: Study) -> Trial:
    """The trial whose details (field, residuals) the report shows: middle value of the plotted factor, trial 0."""
    cells = study.cells()
    x = study.plot.get("x")
    cell = 0
    if x:
        values = study.factors[x]
        mid = values[len(values) // 2]
        cell = next(i for i, c in enumerate(cells) if c[x] == mid)
    return next(t for t in study.iter_trials() if t.cell == cell and t.index == 0)


def trial_details(trial: Trial, cache_dir=None) -> dict:
    """Re-run one trial in this process, keeping what the plots need.

    Returns
    -------
    details : dict
        ``truth, observations, results`` (successful calibrations), ``scores``
        (per calibrator, as in the store), ``fields`` (method -> ProjectionField),
        ``residuals`` (method -> view -> (N, 2) px, projection minus observation),
        ``points`` (view -> (N, 2) observed px).
    """
    truth, obs = prepare(trial, cache_dir)
    scores, results = calibrate_all(trial, truth, obs)
    return {
        "truth": truth,
        "observations": obs,
        "results": results,
        "scores": scores,
        "fields": {r.method: score.projection_field(r.camera, truth.camera, trial.field_cols) for r in results},
        "residuals": {r.method: score.observation_residuals(r, obs) for r in results},
        "points": {v.name: v.image_points for v in obs.views},
    }


def _fmt(st: dict | None) -> str:
    if not st or st["n"] == 0 or not math.isfinite(st["median"]):
        return "–"
    return f"{st['median']:.3g} [{st['p16']:.3g}, {st['p84']:.3g}]"


def _short(text: str, limit: int = 220) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _factor_text(factors: dict) -> str:
    return ", ".join(f"{k} = {v}" for k, v in factors.items()) or "(base)"


def write_results(study: Study, out_dir: str | Path, cache_dir=None, with_plots: bool = True) -> Path:
    """Write CSV, summary, plots and ``report.md`` from the study's store; returns the report's path."""
    out_dir = Path(out_dir)
    with Store(out_dir / "trials.sqlite", study) as store:
        rows = store.rows()
        export_csv(store, out_dir / "trials.csv")
    summary = summarize(rows, list(study.calibrators))
    write_summary(summary, out_dir)
    metrics = list(study.plot["metrics"])
    x = study.plot.get("x")
    figures: list[tuple[str, str]] = []
    notes: list[str] = []
    if with_plots and error_sources.FACTOR in study.factors:
        p = error_sources.plot_first_table(summary, out_dir / "plots" / "error_sources.png")
        if p is not None:
            figures.append(("What each error source costs against the clean board: projection error, rise of the "
                            "reported RMS, shift of fx in reported standard deviations", p.name))
    if with_plots:
        for m in metrics:
            p = plots.plot_metric(summary, x, m, out_dir / "plots" / f"{m}.png",
                                  title=f"{study.name}: {axis_label(m)}", log=study.plot.get("log"))
            if p is not None:
                figures.append((f"{axis_label(m)} against {x or 'the cell'}: median, band 16-84 percentiles", p.name))
        rep = representative_trial(study)
        try:
            d = trial_details(rep, cache_dir)
            size = d["truth"].camera.image_size
            where = f"trial {rep.trial_id} ({_factor_text(rep.factors)}, detector {rep.detector})"
            p = plots.plot_fields(d["fields"], size, out_dir / "plots" / "projection_field.png",
                                  title=f"projection error field, {where}")
            if p is not None:
                figures.append((f"Projection error field of {where}", p.name))
            p = plots.plot_residuals(d["residuals"], d["points"], size, out_dir / "plots" / "residuals.png",
                                     title=f"residual vectors, {where}")
            if p is not None:
                figures.append((f"Residual vectors of {where}", p.name))
        except Exception as exc:  # noqa: BLE001 (the report says why the detail plots are missing)
            notes.append(f"The detail plots of trial {rep.trial_id} could not be made: {type(exc).__name__}: {exc}")
    text = render_report(study, summary, metrics, figures, notes, n_trials=len({r['trial_id'] for r in rows}))
    return atomic_write_text(out_dir / "report.md", text)


HONESTY_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2")


def honesty_table(summary: list[dict]) -> list[str]:
    """Uncertainty honesty: the spread over trials of (error / reported stddev), per calibrator.

    Half the 16-84 percentile width of ``<p>_z`` is 1 when the calibrator's
    reported standard deviation matches its actual error; above 1 it is
    overconfident. Only cells with at least 10 successful trials are shown.
    """
    rows = []
    for s in summary:
        cells = []
        for p in HONESTY_PARAMS:
            st = s["metrics"].get(f"{p}_z")
            cells.append("–" if not st or st["n"] < 10 else f"{(st['p84'] - st['p16']) / 2:.2f}")
        if any(c != "–" for c in cells):
            rows.append("| " + " | ".join([_factor_text(s["factors"]), s["detector"], s["calibrator"]] + cells) + " |")
    if not rows:
        return []
    head = ["cell", "detector", "calibrator"] + [f"`{p}`" for p in HONESTY_PARAMS]
    return ["", "## Uncertainty honesty", "",
            "Half the 16-84 percentile width, over the trials, of each parameter's error divided by the "
            "standard deviation the calibrator reported: 1 when the reported uncertainty is honest, above 1 "
            "when it is overconfident (the width itself is uncertain by roughly 1 / sqrt(trials)).", "",
            "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + rows


def projection_honesty_table(summary: list[dict]) -> list[str]:
    """Projection uncertainty: the predicted RMS (``proj_std_px``) beside the measured errors, and their ratio.

    ``proj_std_px`` is what the calibration's own covariance predicts for the
    RMS over the image of the projection error of points at infinity fixed in
    the board frames (mrcal's mean-pcam); ``proj_meanpcam_rms_px`` is that
    error measured against the truth, and ``sqrt(mean proj_z2)`` (the RMS over
    trials of measured / predicted) is 1 when the prediction is honest, above 1
    when it is overconfident. Cells with at least 10 trials with a prediction.
    """
    rows = []
    for s in summary:
        z2 = s["metrics"].get("proj_z2")
        if not z2 or z2["n"] < 10 or not math.isfinite(z2["mean"]):
            continue
        m = s["metrics"]
        rows.append("| " + " | ".join([
            _factor_text(s["factors"]), s["detector"], s["calibrator"],
            _fmt(m.get("proj_rms_px")), _fmt(m.get("proj_meanpcam_rms_px")), _fmt(m.get("proj_std_px")),
            f"{math.sqrt(z2['mean']):.2f} (n = {z2['n']})"]) + " |")
    if not rows:
        return []
    head = ["cell", "detector", "calibrator", "`proj_rms_px`", "`proj_meanpcam_rms_px`", "`proj_std_px`",
            "measured / predicted"]
    return ["", "## Projection uncertainty honesty", "",
            "`proj_std_px` is the RMS projection uncertainty over the image that each calibration predicts from "
            "its own covariance (intrinsics and poses; points at infinity fixed in the board frames, as mrcal's "
            "`mean-pcam`); `proj_meanpcam_rms_px` is that error measured against the truth, `proj_rms_px` the "
            "plain projection error field. The last column is the RMS over the trials of measured / predicted: "
            "1 when the predicted uncertainty is honest, above 1 when it is overconfident (uncertain by roughly "
            "1 / sqrt(2 trials)).", "",
            "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + rows


EFFICIENCY_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "field")


def efficiency_table(summary: list[dict]) -> list[str]:
    """Efficiency against the Cramér–Rao bound (studies with ``bound = true``), per cell and calibrator."""
    rows = []
    for s in summary:
        m = s["metrics"]
        if not any(f"efficiency_{p}" in m for p in EFFICIENCY_PARAMS):
            continue
        cells = []
        for p in EFFICIENCY_PARAMS:
            st = m.get(f"efficiency_{p}")
            cells.append("–" if not st else f"{st['median']:.3g}")
        crlb = m.get("crlb_fx")
        field = m.get("crlb_field_rms_px")
        rerr = m.get("render_error_rel_noise")
        rshift = m.get("render_error_shift_std")
        cells += ["–" if not crlb else f"{crlb['median']:.3g}", "–" if not field else f"{field['median']:.3g}",
                  "–" if not rerr else f"{rerr['median']:.2g}", "–" if not rshift else f"{rshift['median']:.2g}"]
        rows.append("| " + " | ".join([_factor_text(s["factors"]), s["detector"], s["calibrator"]] + cells) + " |")
    if not rows:
        return []
    head = (["cell", "detector", "calibrator"] + [f"eff `{p}`" for p in EFFICIENCY_PARAMS]
            + ["CRLB std `fx` [px]", "CRLB field RMS [px]", "render error / noise", "render shift / CRLB std"])
    return ["", "## Efficiency against the Cramér–Rao bound", "",
            "`efficiency_<p>` = mean over the trials of the bound's variance (each trial's own views) divided by "
            "the mean squared error: 1 is as good as any unbiased estimator can be from these pixels, 0.01 means "
            "the error's RMS is 10 x the bound's std. `field` compares the projection-field bound with "
            "`proj_rms_px`. The bound is for the bilinear board model (`benchmarks/bound.py`) and assumes a "
            "render without Monte-Carlo error; the last two columns are that error relative to the sensor noise "
            "on the edge pixels, and the largest shift over the parameters it causes in an efficient estimate, in "
            "units of the bound's std (medians over trials; both should be below 0.1).", "",
            "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + rows


def render_report(study: Study, summary: list[dict], metrics: list[str], figures, notes, n_trials: int) -> str:
    """The Markdown text of ``report.md``."""
    total = len(study.cells()) * len(study.detectors) * study.trials
    lines = [f"# Study `{study.name}`", ""]
    if study.description:
        lines += [study.description.strip(), ""]
    lines += [
        "| setting | value |",
        "| --- | --- |",
        f"| base dataset spec | `{study.base}` |",
        f"| truth | `{study.truth}` |",
        f"| factors | {'; '.join(f'`{k}` = {v}' for k, v in study.factors.items()) or '(none)'} |",
        f"| detectors | {', '.join(study.detectors)} |",
        f"| calibrators | {', '.join(study.calibrators)} |",
        f"| model | {', '.join(f'{k}={v}' for k, v in study.model.items())} |",
        *[f"| model where {', '.join(f'{k} = {v}' for k, v in e['when'].items())} | "
          f"{', '.join(f'{k}={v}' for k, v in e['model'].items())} |" for e in getattr(study, "cell_model", ())],
        f"| trials per cell | {study.trials} (seed {study.seed}) |",
        f"| trials stored | {n_trials} of {total} |",
        "",
        "Spread is given as the 16th and 84th percentiles over the trials: `median [p16, p84]`.",
        "",
    ]
    first = error_sources.first_table(summary) if error_sources.FACTOR in study.factors else []
    if first:  # the study's answer comes first, its figure right after it
        lines += first
    for caption, name in figures:
        lines += [f"![{caption}](plots/{name})", "", f"*{caption}.*", ""]
    lines += ["## Summary", ""]
    head = ["cell", "detector", "calibrator", "ok / trials"] + [f"`{m}`" for m in metrics]
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for s in summary:
        row = [_factor_text(s["factors"]), s["detector"], s["calibrator"], f"{s['ok']} / {s['trials']}"]
        row += [_fmt(s["metrics"].get(m)) for m in metrics]
        lines.append("| " + " | ".join(row) + " |")
    lines += honesty_table(summary)
    lines += projection_honesty_table(summary)
    lines += efficiency_table(summary)
    failures = [s for s in summary if s["failed"] or s["unavailable"]]
    if failures:
        lines += ["", "## Failures and unavailable calibrators", "",
                  "| cell | detector | calibrator | failed | unavailable | most common errors |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for s in failures:
            errs = "; ".join(f"{n}x {_short(e)}" for e, n in s["errors"].items()).replace("|", "/")
            lines.append(f"| {_factor_text(s['factors'])} | {s['detector']} | {s['calibrator']} | {s['failed']} | "
                         f"{s['unavailable']} | {errs} |")
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", "Tables: `trials.csv` (every trial and calibrator), `summary.csv` / `summary.json` (these statistics "
              "for every metric).", ""]
    return "\n".join(lines)
