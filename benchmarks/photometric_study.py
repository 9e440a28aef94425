"""The photometric calibrator against the Cramér-Rao bound: run a study and write its report.

::

    python -m benchmarks.photometric_study [STUDY] [--trials N] [--out DIR] [--report-only]
                                           [--render-once-spp N] [--render-draws K]

``STUDY`` (default ``photometric_efficiency``, ``benchmarks/studies/``) must give
the poses explicitly (``[poses] list``), so that every trial of a cell sees the
same views and only the sensor noise and the render's sample pattern change:
the bound is then one number per cell, and the spread of each calibrator's
errors over the trials is compared with it.

Per trial: the dataset is rendered (through the render cache), its corners
detected with SB, and Zhang, OpenCV and the photometric fit (started from that
Zhang result) calibrate it; each result's parameter errors and projection
field (:mod:`benchmarks.score`) are appended to ``DIR/trials.jsonl`` (so a
killed run resumes; trials run cell-interleaved, so a run cut short is still
balanced). Per cell, once: the bound (:func:`calib.uncertainty.bound.crlb`) with the black
and white levels as nuisances, on the pixels the photometric fit uses (its
mask at the true poses, :mod:`calib.photometric.region`), and for reference
on every pixel the board covers (:func:`benchmarks.bound.bound_of_views`).

Render once (``--render-once-spp N``, off by default). Without it each trial
renders its views with its own sampler seed, so the render's Monte-Carlo error
is fresh noise in every trial that the bound does not contain (on the exact
board at 1024 spp it is 0.28 of the sensor noise on the edge pixels). With it,
every trial's dataset spec gets ``render.spp = N`` and ``render.seed`` = the
study's seed (:class:`scenes.spec.RenderSpec`): its views' sampler seeds no
longer depend on the trial, the poses are fixed, so the linear renders are the
same in every trial of a cell. They are rendered once per cell
(:func:`renderer.dataset.render_linear_views`, kept in
``DIR/linear/<cache key>.npz``) and each trial's dataset is written from them
by :func:`renderer.dataset.render_dataset` (its own sensor noise,
``rng_for(seed, "noise", view)``): the same valid dataset, bit for bit, that
rendering the trial's spec would give, only not rendered again. The render's
error is then one fixed image per cell, a fixed shift of every trial's
estimate: on the exact board the bound measures it exactly (the once-render
minus the analytic pixel-area image, through the bound's first-order shift)
and the report states it. Records carry ``render_once_spp``; an output folder
holding trials of the other kind is refused (default folder:
``results/<study>_render_once_<N>``).

Render draws (``--render-draws K``, exact board): the other half of that
decomposition. ``K`` independent renders of the views at the datasets' own spp,
each against the analytic image; the variance over them of the shift each
gives an efficient estimate is what a fresh render per trial adds to a
variance ratio (to first order), and their mean is the render's systematic
error.

Report (``DIR/report.md``): per parameter and for the projection field, the
mean squared error over the trials of each calibrator, the ratio to the bound's
variance (1 = efficient), and its Monte-Carlo uncertainty: a variance
estimated from ``n`` draws has relative standard error ``sqrt(2 / n)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from benchmarks.bound import board_window, error_rel_noise, jacobian_board_model, render_error_image, sharp_view_jacobian
from benchmarks.cache import cache_key, dataset_for
from benchmarks.score import aligned_field, parameter_errors, projection_field
from benchmarks.study import load_study
from calib.calibrators.registry import ImageSet, calibrate_observations, check_model
from calib.detection.detect import detect_dataset
from calib.photometric import PhotometricOptions, calibrate_photometric, region
from calib.photometric.calibrate import PhotometricOptions, _margin_px
from calib.uncertainty.bound import POSE_PARAMS, crlb, free_intrinsics
from scenes.errors import InputError
from scenes.io import atomic_write_text, owner_tag, write_json
from scenes.spec import DatasetSpec, LightingSpec, parse_spec
from scenes.truth import make_ground_truth, read_ground_truth, view_image_path

DEFAULT_STUDY = "photometric_efficiency"
METHODS = ("zhang", "opencv", "photometric", "photometric_sharp")
#: The photometric fits and their board models (PhotometricOptions.board).
PHOTOMETRIC_BOARDS = {"photometric": "bilinear", "photometric_sharp": "sharp"}


def _scores(result, truth, field_cols: int) -> dict:
    errs = parameter_errors(result.camera, truth.camera)
    return {
        "errors": {k[:-4]: float(v) for k, v in errs.items() if k.endswith("_err") and not k.startswith("abs_")},
        "proj_rms_px": float(projection_field(result.camera, truth.camera, field_cols).rms_px),
        "proj_aligned_rms_px": float(aligned_field(result.camera, truth.camera, field_cols)[0].rms_px),
        "stddev": {k: float(v) for k, v in result.stddev.items()},
    }


@dataclasses.dataclass(frozen=True)
class RenderOnce:
    """Render each cell's views once (module docstring): at ``spp`` samples per pixel, sampler seeds from ``seed``."""

    spp: int
    seed: int
    folder: Path

    def spec(self, spec: DatasetSpec) -> DatasetSpec:
        """``spec`` with ``render.spp`` and ``render.seed`` of this mode (the linear renders then shared by every seed)."""
        d = spec.to_dict()
        d["render"].update(spp=int(self.spp), seed=int(self.seed))
        return parse_spec(d, where=f"{spec.name}: rendered once at {self.spp} spp")

    def path(self, study, cell_index: int) -> Path:
        """Where the linear renders of one cell are kept: named by the cache key of the cell's once-spec."""
        spec = self.spec(study.cell_spec(study.cells()[cell_index], seed=study.seed))
        return self.folder / f"{cache_key(spec)}.npz"

    def render_cell(self, study, cell_index: int) -> Path:
        """Render one cell's linear views (once; kept as :meth:`path`) and return the file."""
        path = self.path(study, cell_index)
        if not path.is_file():
            from renderer.dataset import render_linear_views  # noqa: PLC0415 (Mitsuba only when rendering)

            spec = self.spec(study.cell_spec(study.cells()[cell_index], seed=study.seed))
            linear = render_linear_views(spec, progress=True)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.{owner_tag()}.tmp.npz")
            np.savez(tmp, **linear)
            os.replace(tmp, path)
        return path


def load_linear(path: Path) -> dict:
    """The linear renders kept by :meth:`RenderOnce.render_cell`: view name -> array."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _render_from(linear: dict, spec: DatasetSpec, out_dir: Path) -> None:
    """:func:`benchmarks.cache.dataset_for`'s ``render``: the dataset of ``spec`` written from its linear renders."""
    from renderer.dataset import render_dataset  # noqa: PLC0415 (renderer imports OpenCV)

    render_dataset(spec, out_dir, progress=False, exr=False, linear=linear)


def run_trial(trial, cache_dir=None, methods=METHODS, once: RenderOnce | None = None, linear_path=None) -> dict:
    """One trial: render (cached; with ``once``, from the cell's linear renders in ``linear_path``), detect,
    calibrate with ``methods``, score. Never raises."""
    rec = {"trial_id": trial.trial_id, "cell": trial.cell, "factors": trial.factors, "seed": trial.seed, "methods": {}}
    if once is not None:
        rec["render_once_spp"] = int(once.spp)
    t0 = time.perf_counter()
    try:
        spec = parse_spec(trial.spec, where=trial.trial_id)
        if once is None:
            folder = dataset_for(spec, cache_dir)
        else:
            spec = once.spec(spec)
            folder = dataset_for(spec, cache_dir, render=functools.partial(_render_from, load_linear(linear_path)))
        rec["render_s"] = time.perf_counter() - t0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs = detect_dataset(folder, detector="sb")
        truth = read_ground_truth(folder / "ground_truth.json")
        rec["views_observed"] = len(obs.views)
    except Exception as exc:  # noqa: BLE001 (recorded)
        rec["error"] = f"{type(exc).__name__}: {exc}"
        return rec
    model = check_model(trial.model)
    results = {}
    for method in methods:
        t = time.perf_counter()
        try:
            if method in PHOTOMETRIC_BOARDS:
                images = ImageSet({v.name: view_image_path(folder, v.name) for v in obs.views}, spec.target, spec.sensor)
                opts = PhotometricOptions(initial=results.get("zhang"), board=PHOTOMETRIC_BOARDS[method])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = calibrate_photometric(obs, model, images, opts)
            else:
                res = calibrate_observations(method, obs, model)
            results[method] = res
            out = _scores(res, truth, trial.field_cols)
            out.update(status="ok", time_s=time.perf_counter() - t, iterations=int(res.iterations),
                       converged=bool(res.converged))
            if method in PHOTOMETRIC_BOARDS:
                out["chi2_dof"] = float(res.stages["photometric"]["chi2_dof"])
        except Exception as exc:  # noqa: BLE001 (a failing calibrator is a result)
            out = {"status": "failed", "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
                   "time_s": time.perf_counter() - t}
        rec["methods"][method] = out
    rec["elapsed_s"] = time.perf_counter() - t0
    return rec


def cell_bound(study, cell_index: int, spp: int = 64, linear: dict | None = None, once_spp: int | None = None,
               render_draws: int = 0) -> dict:
    """The bound of one cell at its true camera and poses, and what the datasets' render error does to it.

    The bound (Jacobians at ``spp``) on the photometric fit's pixels (its mask at the
    true poses) and, for reference, on every pixel the board covers; both with the
    black and white levels as nuisances. The rendering error is that of the cell's
    own renderer at its own spp (:func:`benchmarks.bound.bound_of_views` explains
    the two numbers), on the fit's pixels.

    ``linear`` (view name -> linear render, :class:`RenderOnce` at ``once_spp``): the
    one render every trial of the cell shares. On the exact board its error is
    measured exactly, as the render minus the analytic pixel-area image (the
    model the sharp fit and the bound share), and with it the fixed first-order
    shift it gives every trial's estimate (``"render_once"``).

    ``render_draws`` (exact board): that many more independent renders of the views at
    the datasets' own spp, each against the analytic image: the spread of the shifts
    they give is what a fresh render per trial adds to the variance ratios
    (``"render_draws"``, :func:`_render_draws`).
    """
    from renderer import noise  # noqa: PLC0415 (renderer: Mitsuba/drjit and OpenCV, only for the bound)
    from renderer.jacobian import render_view_jacobian  # noqa: PLC0415
    from renderer.scene import BoardScene  # noqa: PLC0415

    cell = study.cells()[cell_index]
    spec = study.cell_spec(cell, seed=study.seed)
    truth = make_ground_truth(spec)
    model = check_model(study.model)
    board = dataclasses.replace(spec.target, model="bilinear")
    render = dataclasses.replace(spec.render, spp=spp, aperture_radius_m=0.0)
    lighting = LightingSpec("emissive", 1.0)
    names = free_intrinsics(model)
    opts = PhotometricOptions()
    scene = BoardScene(spec.camera, spec.target, spec.lighting, spec.render)  # the datasets' own renderer
    jacs, variances, masks, covered, errors = [], [], [], [], []
    sharp = jacobian_board_model(spec.target, spec.render) == "exact"
    if sharp:  # the sharp board's own bound (analytic pixel-area Jacobians), on the sharp fit's mask
        board = spec.target
    for i, v in enumerate(truth.views):
        win = board_window(truth.camera, board, v.rvec, v.tvec)
        if sharp:
            vj = sharp_view_jacobian(truth.camera, board, v.rvec, v.tvec, lighting=lighting,
                                     params=names + POSE_PARAMS, window=win)
        else:
            vj = render_view_jacobian(truth.camera, board, v.rvec, v.tvec, render=render, lighting=lighting,
                                      params=names + POSE_PARAMS, window=win, seed=9173 + i)
        margin = _margin_px(truth.camera, board, v.rvec, v.tvec, opts.slack_px)
        mask = region.board_mask(truth.camera, board, v.rvec, v.tvec, win, margin)
        # in the units of the Jacobian's image (unit radiance), as crlb wants them
        variances.append(noise.linear_variance(vj.image * spec.lighting.radiance, spec.sensor) / spec.lighting.radiance**2)
        errors.append(render_error_image(scene, v.rvec, v.tvec, win, 5501 + 2 * i) / spec.lighting.radiance)
        masks.append(mask)
        covered.append(vj.coverage >= 1.0 - 1e-9)
        jacs.append(vj)
    used = crlb(jacs, variances, model, camera=truth.camera, nuisances=("black", "white"), masks=masks,
                field_cols=study.field_cols, residuals=errors)
    full = crlb(jacs, variances, model, camera=truth.camera, nuisances=("black", "white"), masks=covered,
                field_cols=study.field_cols)
    out = {"cell": cell_index, "factors": cell, "spp": 0 if sharp else spp, "dataset_spp": spec.render.spp,
           "board_model": "exact" if sharp else "bilinear",
           "photometric_pixels": {"crlb_std": used["crlb_std"], "field_rms_px": used["field_rms_px"],
                                  "pixels": int(sum(int(m.sum()) for m in masks))},
           "all_covered_pixels": {"crlb_std": full["crlb_std"], "field_rms_px": full["field_rms_px"]},
           "render_error_rel_noise": error_rel_noise(errors, jacs, variances, masks),
           "render_error_shift": used["shift_std"]}
    def shift_of(images: dict):  # a render's error against the analytic image, and the shift it gives
        fixed = []
        for v, vj in zip(truth.views, jacs):
            u0, v0, u1, v1 = vj.window
            fixed.append(noise.to_mono(images[v.name])[v0:v1, u0:u1] / spec.lighting.radiance - vj.image)
        shifted = crlb(jacs, variances, model, camera=truth.camera, nuisances=("black", "white"), masks=masks,
                       field_cols=study.field_cols, residuals=fixed)
        return error_rel_noise(fixed, jacs, variances, masks), shifted["shift_std"]

    if linear is not None:
        out["render_once"] = {"spp": int(once_spp), "error_rel_noise": None, "shift": None}
        if sharp:  # the once-render against the analytic image of the same pixels
            rel, shift = shift_of(linear)
            out["render_once"].update(error_rel_noise=rel, shift=shift)
    if render_draws > 0 and sharp:
        out["render_draws"] = _render_draws(scene, truth, shift_of, render_draws, spec.render.spp)
    return out


def _render_draws(scene, truth, shift_of, draws: int, spp: int) -> dict:
    """The shifts that ``draws`` independent renders of the views at the datasets' ``spp`` give an efficient
    estimate (in bound stds): their mean (the render's systematic error) and variance over the renders
    (what a fresh render per trial adds to a variance ratio, to first order)."""
    from tqdm import tqdm  # noqa: PLC0415

    shifts, rels = [], []
    for k in tqdm(range(draws), desc="render draws", unit="render", file=sys.stderr, dynamic_ncols=True):
        images = {v.name: scene.render_view(v.rvec, v.tvec, 60013 + 16 * k + i) for i, v in enumerate(truth.views)}
        rel, shift = shift_of(images)
        shifts.append(shift)
        rels.append(rel)
    names = list(shifts[0])
    table = np.array([[s[n] for n in names] for s in shifts])
    return {"spp": int(spp), "draws": int(draws), "error_rel_noise": float(np.sqrt(np.mean(np.square(rels)))),
            "shift_mean": dict(zip(names, table.mean(axis=0).tolist())),
            "shift_var": dict(zip(names, table.var(axis=0, ddof=1).tolist() if draws > 1 else [math.nan] * len(names)))}


def _load(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by a kill
    return out


def _render_error_text(b: dict) -> str:
    """What the datasets' own render error does, from :func:`cell_bound`'s numbers."""
    shift = b.get("render_error_shift")
    if not shift:
        return "(rendering error not measured)"
    worst = max(shift, key=lambda k: abs(shift[k]))
    return (f"Rendering error of the datasets ({b.get('dataset_spp', '?')} spp, two renders with other seeds): "
            f"{b['render_error_rel_noise']:.3g} of the sensor noise (RMS over the edge pixels); one render's error "
            f"moves an efficient estimate by up to {abs(shift[worst]):.2g} of the bound's std ({worst}), a shift "
            f"that changes from trial to trial (each trial renders with its own seed), so it adds to a variance "
            f"ratio the mean square of such shifts ({max(abs(v) for v in shift.values()) ** 2:.2g} for this one "
            f"render's largest; one draw: --render-draws K measures their spread).")


def _render_once_text(b: dict) -> str:
    """The fixed render every trial shares (:class:`RenderOnce`), from :func:`cell_bound`'s ``render_once``."""
    once = b["render_once"]
    head = (f"Render once: every trial of this cell shares one render of its views at {once['spp']} spp "
            f"(render.seed fixed) and draws only its own sensor noise. ")
    if not once.get("shift"):
        return head + "Its error is not measured on this board (no analytic image)."
    shift = once["shift"]
    worst = max(shift, key=lambda k: abs(shift[k]))
    return (head + f"Its error (the render minus the analytic pixel-area image) is {once['error_rel_noise']:.3g} of "
            f"the sensor noise on the edge pixels; it shifts every trial's estimate by the same amount, at most "
            f"{abs(shift[worst]):.2g} of the bound's std ({worst}); column 'render shift'. For comparison, a fresh "
            f"render per trial at the study's {b.get('dataset_spp', '?')} spp (not used here): "
            + _render_error_text(b).split(": ", 1)[1])


def _render_draws_text(d: dict) -> str:
    """What a fresh render per trial does, from :func:`_render_draws`."""
    var = ", ".join(f"{k} {v:.3f}" for k, v in d["shift_var"].items())
    mean = ", ".join(f"{k} {v:+.3f}" for k, v in d["shift_mean"].items())
    return (f"Renders per trial, measured: {d['draws']} independent renders of the views at {d['spp']} spp, each "
            f"against the analytic image ({d['error_rel_noise']:.3g} of the sensor noise on the edge pixels, RMS). "
            f"Variance of the shift each gives an efficient estimate, in bound variances (what a fresh render per "
            f"trial adds to a variance ratio, to first order; relative uncertainty sqrt(2/{d['draws'] - 1}) = "
            f"{math.sqrt(2 / max(d['draws'] - 1, 1)):.2f}): {var}. Mean shift over the renders, in bound stds "
            f"(their systematic part): {mean}.")


def report(study, records: list[dict], bounds: dict) -> str:
    """The report's markdown (see the module docstring)."""
    names = list(free_intrinsics(study.model))
    lines = [f"# {study.name}", "", " ".join(study.description.split()), ""]
    for c, cell in enumerate(study.cells()):
        recs = [r for r in records if r.get("cell") == c and "methods" in r]
        b = bounds.get(str(c))
        lines += [f"## Cell {c}: {', '.join(f'{k} = {v}' for k, v in cell.items())}", ""]
        if not recs or b is None:
            lines += ["(no trials yet)", ""]
            continue
        ran = [m for m in METHODS if any(m in r["methods"] for r in recs)]
        ok = {m: [r["methods"][m] for r in recs if r["methods"].get(m, {}).get("status") == "ok"] for m in ran}
        # the photometric fit the bias columns describe: the sharp one where it ran, else the bilinear one
        fit = "photometric_sharp" if "photometric_sharp" in ran else "photometric"
        failed = {m: [r["methods"][m].get("error", "") for r in recs if r["methods"].get(m, {}).get("status") == "failed"]
                  for m in ran}
        n = {m: len(ok[m]) for m in ran}
        bu = b["photometric_pixels"]
        lines += [f"{len(recs)} trials; succeeded: " + ", ".join(f"{m} {n[m]}" for m in ran)
                  + (f". Failures: " + "; ".join(f"{m}: {e[0]}" for m, e in failed.items() if e) if any(failed.values()) else ""),
                  "",
                  f"Bound ({b.get('board_model', 'bilinear')} board): {bu['pixels']} pixels inside the squares by the photometric fit's margin, black and white "
                  f"levels per view as nuisances, Jacobians at {b['spp']} spp (0: analytic). For reference, on every pixel the board "
                  f"covers (its outer edge and border too) the field bound is {b['all_covered_pixels']['field_rms_px']:.4g} px "
                  f"against {bu['field_rms_px']:.4g} px here.", "",
                  _render_once_text(b) if "render_once" in b else _render_error_text(b), ""]
        if b.get("render_draws"):
            lines += [_render_draws_text(b["render_draws"]), ""]
        fixed = (b.get("render_once") or {}).get("shift") or {}
        mc = {m: math.sqrt(2.0 / n[m]) if n[m] else float("nan") for m in ran}
        lines += ["Mean squared error over the trials divided by the bound's variance (1 = efficient; "
                  "Monte-Carlo relative error sqrt(2/n): " + ", ".join(f"{m} {mc[m]:.2f}" for m in ran) + "); "
                  "bias in units of the bound's standard deviation; then the photometric fit's reported standard "
                  "deviation over the bound's, and how many times smaller its mean squared error is than Zhang's and "
                  "OpenCV's on SB corners.", ""]
        lines += ["| parameter | CRLB std | " + " | ".join(f"{m} MSE/CRLB" for m in ran)
                  + f" | {fit} bias / CRLB std" + (" | render shift / CRLB std" if fixed else "")
                  + f" | {fit} var/CRLB | reported/CRLB | zhang MSE / {fit} MSE | opencv MSE / {fit} MSE |",
                  "| --- | --- | " + " | ".join("---" for _ in ran) + " | --- | --- | --- | --- | --- |"
                  + (" --- |" if fixed else "")]
        for p in names + ["field"]:
            if p == "field":
                crlb_var = bu["field_rms_px"] ** 2
                vals = {m: np.array([o["proj_rms_px"] for o in ok[m]]) for m in ran}
                mse = {m: float(np.mean(vals[m] ** 2)) if n[m] else float("nan") for m in ran}
                label, std_txt = "projection field (px)", f"{bu['field_rms_px']:.4g}"
                bias_txt = var_txt = rep_txt = ""
            else:
                crlb_std = bu["crlb_std"][p]
                crlb_var = crlb_std**2
                vals = {m: np.array([o["errors"][p] for o in ok[m]]) for m in ran}
                mse = {m: float(np.mean(vals[m] ** 2)) if n[m] else float("nan") for m in ran}
                label, std_txt = p, f"{crlb_std:.4g}"
                ph = vals[fit]
                bias_txt = f"{np.mean(ph) / crlb_std:+.2f}" if len(ph) else ""
                var_txt = f"{np.var(ph, ddof=1) / crlb_var:.2f}" if len(ph) > 1 else ""
                rep = [o["stddev"].get(p, np.nan) for o in ok[fit]]
                rep_txt = f"{np.nanmean(rep) / crlb_std:.2f}" if rep else ""
            cells = " | ".join(f"{mse[m] / crlb_var:.3g}" for m in ran)
            gain = " | ".join(f"{mse[m] / mse[fit]:.3g}" if mse[fit] > 0 else "–"
                              for m in ("zhang", "opencv"))
            shift_txt = (f" {fixed[p]:+.3f} |" if p in fixed else " |") if fixed else ""
            lines.append(f"| {label} | {std_txt} | {cells} | {bias_txt} |{shift_txt} {var_txt} | {rep_txt} | {gain} |")
        lines.append("")
        ph = ok.get(fit, [])
        if ph and "zhang" in ok and "opencv" in ok:
            times = np.array([o["time_s"] for o in ph])
            its = np.array([o["iterations"] for o in ph])
            chi = np.array([o.get("chi2_dof", np.nan) for o in ph])
            lines += [f"{fit} fit: {np.median(times):.1f} s per calibration (median; min {times.min():.1f}, max "
                      f"{times.max():.1f}) on this machine, {np.mean(its):.1f} accepted steps on average, chi-square/dof "
                      f"{np.mean(chi):.3f}; Zhang {np.median([o['time_s'] for o in ok['zhang']]):.3f} s, OpenCV "
                      f"{np.median([o['time_s'] for o in ok['opencv']]):.3f} s.", ""]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.photometric_study", description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=DEFAULT_STUDY)
    ap.add_argument("--trials", help="this many trials per cell (default: the study's; more extends its seeded "
                                     "list, trial i's seed stays); a comma list gives one per cell")
    ap.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", help="output folder (default results/<study>)")
    ap.add_argument("--report-only", action="store_true", help="write the report from the trials done so far")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help=f"comma list of calibrators per trial (default: all of {', '.join(METHODS)})")
    ap.add_argument("--render-once-spp", type=int, default=0, metavar="N",
                    help="render each cell's views once at N spp (render.seed fixed) and draw only the sensor noise "
                         "per trial (module docstring); default off")
    ap.add_argument("--render-draws", type=int, default=0, metavar="K",
                    help="exact board: K more independent renders at the datasets' spp, for the spread of the shift "
                         "a fresh render per trial gives (cell_bound); default 0")
    args = ap.parse_args(argv)
    try:
        return _run(ap, args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _check_mode(records: list[dict], once_spp: int, trials_path: Path) -> None:
    """Refuse an output folder whose trials were made the other way (rendered per trial, or once at another spp)."""
    other = {r.get("render_once_spp", 0) for r in records} - {once_spp}
    if other:
        said = ", ".join("rendered per trial" if o == 0 else f"rendered once at {o} spp" for o in sorted(other))
        now = "rendered per trial" if once_spp == 0 else f"rendered once at {once_spp} spp"
        raise InputError(f"{trials_path} holds trials {said}; this run's are {now}: give another --out")


def _run(ap, args) -> int:
    study = load_study(args.study)
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    bad = [m for m in methods if m not in METHODS]
    if bad or not {"zhang", "opencv"} <= set(methods):
        ap.error(f"--methods: unknown {bad} (known: {', '.join(METHODS)}); zhang and opencv are needed (the fits "
                 "start from zhang, and the report compares with both)")
    if args.render_draws < 0 or args.render_draws == 1:
        ap.error(f"--render-draws must be 0 or at least 2 (a spread needs two renders), got {args.render_draws}")
    if args.render_once_spp < 0:
        ap.error(f"--render-once-spp must be a positive number of samples per pixel, got {args.render_once_spp}")
    once_spp = int(args.render_once_spp)
    once_check = RenderOnce(once_spp, study.seed, Path()) if once_spp else None
    if once_check is not None:  # the spp is checked (a square for the stratified sampler) before anything is written
        once_check.spec(study.base_spec())
    default_out = Path("results") / (study.name + (f"_render_once_{once_spp}" if once_spp else ""))
    out = Path(args.out or default_out)
    out.mkdir(parents=True, exist_ok=True)
    trials_path = out / "trials.jsonl"
    bounds_path = out / "bounds.json"
    records = _load(trials_path)
    _check_mode(records, once_spp, trials_path)
    once = RenderOnce(once_spp, study.seed, out / "linear") if once_spp else None
    done = {r["trial_id"] for r in records}
    bounds = json.loads(bounds_path.read_text()) if bounds_path.is_file() else {}
    if not args.report_only:
        from tqdm import tqdm  # noqa: PLC0415

        ncell = len(study.cells())
        caps = [study.trials] * ncell
        if args.trials:
            given = [int(x) for x in str(args.trials).split(",")]
            caps = [given[min(c, len(given) - 1)] for c in range(ncell)]
            study = dataclasses.replace(study, trials=max(caps))
        linear_paths = {}
        for c in range(ncell):
            linear = None
            if once is not None and caps[c] > 0:
                linear_paths[c] = once.render_cell(study, c)
                linear = load_linear(linear_paths[c])
            have = bounds.get(str(c), {})
            missing = (not have or (linear is not None and "render_once" not in have)
                       or (args.render_draws and have.get("render_draws", {}).get("draws", 0) < args.render_draws
                           and have.get("board_model") == "exact"))
            if caps[c] > 0 and missing:
                bounds[str(c)] = cell_bound(study, c, linear=linear, once_spp=once_spp or None,
                                            render_draws=args.render_draws)
                write_json(bounds_path, bounds)
        todo = sorted((t for t in study.trial_list() if t.index < caps[t.cell] and t.trial_id not in done),
                      key=lambda t: (t.index, t.cell))
        bar = tqdm(total=len(todo), desc=study.name, unit="trial", file=sys.stderr, dynamic_ncols=True)
        with open(trials_path, "a", encoding="utf-8") as f:
            def keep(rec):
                f.write(json.dumps(rec) + "\n")
                f.flush()
                records.append(rec)
                atomic_write_text(out / "report.md", report(study, records, bounds))
                bar.update(1)

            if args.workers > 1:
                from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: PLC0415

                with ProcessPoolExecutor(args.workers) as pool:
                    for fut in as_completed([pool.submit(run_trial, t, None, methods, once, linear_paths.get(t.cell))
                                             for t in todo]):
                        keep(fut.result())
            else:
                for t in todo:
                    keep(run_trial(t, None, methods, once, linear_paths.get(t.cell)))
        bar.close()
    atomic_write_text(out / "report.md", report(study, records, bounds))
    print(f"wrote {out / 'report.md'} ({len(records)} trials)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
