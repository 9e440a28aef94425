"""Study ``model_mismatch``: what a lens model too small for the lens costs, and how it hides it.

Truths from the richer models with realistic coefficients (a wide lens of the
rational model, the same with thin-prism terms, and the 180-degree fisheye of
``scenes/library/fisheye.toml``), seen through the spec's seeded pose sampler
(:data:`VIEWS` views, oracle corners with :data:`SIGMA_PX` px noise), each
calibrated by zhang with every model of the lens table (the true one as the
reference row) and by mrcal's ``LENSMODEL_SPLINED_STEREOGRAPHIC``, which fits
any lens and is scored by its projection field only.

Per fitted model (medians over :data:`TRIALS` seeded trials: a rich model's
uncertainty can explode in one trial where the views leave its terms
undetermined, and a mean would show only that trial; failures and fits that did
not converge are counted in the table):

``rms_px``
    The reported RMS reprojection error (OpenCV's definition): what a user sees.
``proj_rms_px`` / ``proj_max_px``
    The projection error over the whole image, as the uncertainty predicts it
    (mrcal's mean-pcam, :func:`benchmarks.score.mean_pcam_field`): the true ray
    of every pixel of a grid, a point at infinity fixed in the board frames
    (carried by the true poses and back by the fitted ones, averaged), projected
    by the fitted model, minus the pixel; only where the fitted model can see the
    ray (in front of it and inside its one-to-one region; ``coverage`` is that
    fraction of the image).
``proj_seen_rms_px``
    The same over the pixels near an observed corner (within :data:`SEEN_PX`),
    where the fit had data.
``proj_std_px``
    The projection uncertainty the fit reports (mean-pcam at infinity, its
    covariance; zhang's fits only): what the user believes the error is.

Run: ``python -m benchmarks.model_mismatch [--trials N] [--out DIR]``; writes
``report.md`` (the first table is the answer), ``rows.json`` and
``error_fields.png`` (one error field per truth and fitted model).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from benchmarks.score import predicted_projection_std
from calib.calibrators.registry import calibrate_observations
from calib.detection.detect import oracle_observations
from calib.errors import CalibrationError
from scenes import lenses
from scenes.camera import Camera, project_points
from scenes.errors import InputError
from scenes.grid import true_rays
from scenes.io import atomic_write_bytes, atomic_write_text, check_output_file, make_dir
from scenes.spec import LIBRARY, load_spec, rng_for
from scenes.truth import make_ground_truth

#: Views per trial, corner noise (px), trials, field grid columns.
VIEWS = 20
SIGMA_PX = 0.2
TRIALS = 5
FIELD_COLS = 48
#: A field pixel counts as observed within this distance of a corner of some view, pixels.
SEEN_PX = 40.0
#: The study's seed.
SEED = 1818

_WIDE_RATIONAL = (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004)
_PRISM = (0.0015, -0.0004, -0.0011, 0.0003)


def truths() -> dict[str, object]:
    """The truth specs: a wide rational lens, the same with thin-prism terms, and the library's fisheye."""
    base = load_spec()
    wide_cam = Camera((1280, 960), 640.0, 641.0, 641.3, 478.2, 0.0, _WIDE_RATIONAL, "rational")
    prism_cam = dataclasses.replace(wide_cam, dist=_WIDE_RATIONAL + _PRISM, model="thin_prism")
    fisheye = load_spec(LIBRARY / "fisheye.toml")
    close = dataclasses.replace(base.poses, ranges=dataclasses.replace(base.poses.ranges, distance_m=(0.2, 0.45),
                                                                       center_fraction=0.85))
    return {
        "wide (rational)": dataclasses.replace(base, camera=wide_cam, poses=close),
        "wide (thin_prism)": dataclasses.replace(base, camera=prism_cam, poses=close),
        "fisheye 180 deg": fisheye,
    }


def fits_for(truth_lens: str) -> list[str]:
    """The fitted models of a truth: every lens of the table, the fisheye only where it can be the truth's kind."""
    pinhole = [m for m, lens in lenses.LENSES.items() if lens.family == "pinhole"]
    return pinhole + (["fisheye"] if truth_lens == "fisheye" else []) + ["mrcal splined"]


def _seen_mask(uv_grid: np.ndarray, observations) -> np.ndarray:
    pts = np.concatenate([np.asarray(v.image_points, float) for v in observations.views])
    d2 = ((uv_grid[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
    return d2.min(axis=1) < SEEN_PX ** 2


def _can_see(camera: Camera, X: np.ndarray) -> np.ndarray:
    """Rays the fitted camera images one-to-one: any inside a fisheye's field; in front and inside the radius otherwise."""
    X = np.nan_to_num(X)
    if camera.lens.family == "angle":
        theta = np.arctan2(np.hypot(X[:, 0], X[:, 1]), X[:, 2])
        return theta < camera.lens.field_radius(camera.dist)
    front = X[:, 2] > 1e-9
    r = np.hypot(X[:, 0], X[:, 1]) / np.where(front, X[:, 2], 1.0)
    return front & (r < camera.lens.field_radius(camera.dist))


def _mean_pcam_rays(X: np.ndarray, result, truth) -> np.ndarray:
    """The rays moved as :func:`benchmarks.score.mean_pcam_field` moves them (views matched by name)."""
    from scenes.rotation import rvec_to_matrix  # noqa: PLC0415

    R_est = rvec_to_matrix(np.array([np.asarray(r, float).reshape(3) for r in result.rvecs]))
    R_true = rvec_to_matrix(np.array([np.asarray(truth.view(n).rvec, float).reshape(3) for n in result.view_names]))
    dM = np.mean((R_est - R_true) @ R_true.transpose(0, 2, 1), axis=0)
    return X + np.nan_to_num(X) @ dM.T


def field_errors(uv_est: np.ndarray, uv_true: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(M,) error lengths, pixels, NaN where the fit gives no projection."""
    e = np.full(len(uv_true), np.nan)
    good = ok & np.all(np.isfinite(uv_est), axis=1)
    e[good] = np.linalg.norm(uv_est[good] - uv_true[good], axis=1)
    return e


def one_trial(spec, trial: int) -> tuple[list[dict], dict]:
    """Every fit of one seeded trial of one truth: rows of metrics, and the error fields (for the plot)."""
    spec = dataclasses.replace(spec, seed=int(rng_for(SEED, spec.name, trial).integers(2**31)))
    spec = spec.with_overrides(views=VIEWS)
    truth = make_ground_truth(spec)
    obs = oracle_observations(truth, SIGMA_PX, rng_for(spec.seed, "oracle"))
    cam = truth.camera
    shape, X, ok = true_rays(cam, FIELD_COLS)
    uv_true = np.full((len(X), 2), np.nan)
    uv_true[ok] = project_points(X[ok], cam)
    seen = ok & _seen_mask(np.nan_to_num(uv_true), obs)
    rows, fields = [], {}
    for fit in fits_for(cam.model):
        row = {"truth": None, "truth_lens": cam.model, "fit": fit, "trial": trial}
        if fit == "mrcal splined":
            from calib.calibrators.mrcal.client import is_available, splined_projection  # noqa: PLC0415 (system mrcal)

            if not is_available()[0]:
                continue
            fov = 170.0 if cam.model == "fisheye" else 120.0
            true_r = [truth.view(v.name).rvec for v in obs.views]
            out = splined_projection(obs, X[ok], fov_x_deg=fov, true_rvecs=true_r)
            uv = np.full((len(X), 2), np.nan)
            uv[ok] = out["uv_px"]
            can = ok.copy()
            row.update(rms_px=out["rms_px"], proj_std_px=math.nan)
        else:
            try:
                res = calibrate_observations("zhang", obs, {"lens": fit})
            except (CalibrationError, InputError) as exc:
                row.update(error=str(exc))
                rows.append(row)
                continue
            Xm = _mean_pcam_rays(X, res, truth)
            can = ok & _can_see(res.camera, Xm)
            uv = np.full((len(X), 2), np.nan)
            uv[can] = project_points(Xm[can], res.camera)
            row.update(rms_px=float(res.rms), proj_std_px=predicted_projection_std(res, FIELD_COLS),
                       converged=bool(res.converged))
        err = field_errors(uv, uv_true, can)
        row["coverage"] = float(np.mean(np.isfinite(err[ok])))
        row["proj_rms_px"] = _rms(err[ok])
        row["proj_max_px"] = float(np.nanmax(err[ok])) if np.isfinite(err[ok]).any() else math.nan
        row["proj_seen_rms_px"] = _rms(err[seen])
        rows.append(row)
        fields[fit] = (shape, err)
    return rows, fields


def _rms(e: np.ndarray) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def summarise(rows: list[dict]) -> list[dict]:
    """Median of each metric over the trials, per (truth, fit); failures and non-converged fits counted."""
    out = []
    keys = ("rms_px", "proj_seen_rms_px", "proj_rms_px", "proj_max_px", "proj_std_px", "coverage")
    for t in dict.fromkeys(r["truth"] for r in rows):
        for f in dict.fromkeys(r["fit"] for r in rows if r["truth"] == t):
            rs = [r for r in rows if r["truth"] == t and r["fit"] == f and "error" not in r]
            s = {"truth": t, "fit": f, "trials": len(rs),
                 "failed": sum(1 for r in rows if r["truth"] == t and r["fit"] == f and "error" in r),
                 "not_converged": sum(1 for r in rs if r.get("converged") is False)}
            for k in keys:
                v = np.array([r.get(k, math.nan) for r in rs], float)
                s[k] = float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan
            out.append(s)
    return out


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.2e}"


def report(summary: list[dict], trials: int) -> str:
    lines = [
        "# model_mismatch: what a too-small lens model costs",
        "",
        f"{VIEWS} views per trial (the spec's pose sampler), oracle corners with {SIGMA_PX} px noise, "
        f"{trials} trials; medians over the trials. zhang fits every model of the lens table; mrcal's splined "
        "model is scored by its projection field only (no coefficients, no zhang covariance).",
        "",
        "| truth | fitted model | reported RMS (px) | reported uncertainty (px) | projection error where observed (px) "
        "| projection error, whole image (px) | max (px) | image it sees | trials (failed, not converged) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in summary:
        lines.append(f"| {s['truth']} | {s['fit']} | {_num(s['rms_px'])} | {_num(s['proj_std_px'])} | "
                     f"{_num(s['proj_seen_rms_px'])} | {_num(s['proj_rms_px'])} | {_num(s['proj_max_px'])} | "
                     f"{100 * s['coverage']:.0f} % | {s['trials']} ({s['failed']}, {s['not_converged']}) |")
    lines += ["", "Columns: see `benchmarks/model_mismatch.py`. The reported RMS is what the calibrator says; the "
              "projection error is against the truth, over the pixels near observed corners and over the whole "
              "image (where the fitted model sees the ray at all).", ""]
    return "\n".join(lines)


def plot_fields(fields: dict, path: Path) -> None:
    """One panel per (truth, fitted model): the error length over the image, log colour scale."""
    import matplotlib  # noqa: PLC0415 (measured cost: only when plotting)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    from matplotlib.colors import LogNorm  # noqa: PLC0415

    truths_ = list(fields)
    ncol = max(len(v) for v in fields.values())
    fig, axes = plt.subplots(len(truths_), ncol, figsize=(3.2 * ncol, 2.6 * len(truths_)), squeeze=False)
    norm = LogNorm(vmin=1e-2, vmax=1e2)
    im = None
    for i, t in enumerate(truths_):
        for j in range(ncol):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            items = list(fields[t].items())
            if j >= len(items):
                ax.axis("off")
                continue
            fit, (shape, err) = items[j]
            img = np.clip(err.reshape(shape), 1e-2, 1e2)
            im = ax.imshow(img, norm=norm, cmap="magma")
            ax.set_title(f"{t}\nfit: {fit}, RMS {_num(_rms(err))} px", fontsize=7)
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.8, label="projection error (px), clipped to [0.01, 100]")
    import io  # noqa: PLC0415

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run(trials: int, out: Path, progress: bool = True) -> list[dict]:
    from tqdm import tqdm  # noqa: PLC0415

    specs = truths()
    rows, fields = [], {}
    bar = tqdm(total=trials * len(specs), desc="model_mismatch", unit="trial", disable=not progress)
    for name, spec in specs.items():
        for trial in range(trials):
            r, f = one_trial(spec, trial)
            for row in r:
                row["truth"] = name
            rows += r
            if trial == 0:
                fields[name] = f
            bar.update(1)
    bar.close()
    summary = summarise(rows)
    make_dir(out)
    atomic_write_text(out / "rows.json", json.dumps({"rows": rows, "summary": summary}, indent=1, default=float))
    atomic_write_text(out / "report.md", report(summary, trials) + "\n![error fields](error_fields.png)\n")
    plot_fields(fields, out / "error_fields.png")
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.model_mismatch", description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=TRIALS)
    parser.add_argument("--out", default="results/model_mismatch")
    args = parser.parse_args(argv)
    try:
        if args.trials < 1:
            raise InputError(f"--trials must be a positive integer, got {args.trials}")
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out} exists and is not a folder")
        for name in ("rows.json", "report.md", "error_fields.png"):  # before the work, not after it
            check_output_file(out / name, "--out")
    except InputError as exc:
        print(f"model_mismatch: {exc}", file=sys.stderr)
        return 2
    summary = run(args.trials, out)
    print(report(summary, args.trials))
    print(f"wrote {out}/report.md, rows.json, error_fields.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
