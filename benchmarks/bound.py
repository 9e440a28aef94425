"""``zhangbench bound``: the Cramér–Rao bound of a rendered dataset (renders its Jacobians).

::

    zhangbench bound DATASET [--skew] [--radial N] [--no-tangential] [--fix-aspect]
                     [--fix-principal-point] [--nuisances] [-o BOUND.json]

Output file ``zhangbench.bound/1``::

    {"format": "zhangbench.bound/1", "dataset", "model", "crlb_std": {free parameters},
     "field_rms_px", "views", "board_model", "texels_per_square", "spp", "jacobian_spp",
     "render_error_rel_noise", "render_error_shift_std", "render_error_shift", "nuisances"}

The bound (:mod:`calib.uncertainty.bound`) is for the dataset's own board
(``board_model`` says which):

``exact`` (sharp edges, the default)
    the sharp board integrated over each pixel's area, its Jacobians analytic
    (:mod:`calib.photometric.coverage`: the pixel's area inside the projected
    squares and the board's outline, and its derivative by the motion of the
    edges), nothing rendered; ``jacobian_spp`` is 0. Every pixel of the
    board's window counts, the outline's too (the board's edge against the
    background, which the scene fixes: black for ``emissive``, the
    environment's radiance for ``uniform``). A thin lens
    (``render.aperture_radius_m > 0``) blurs the edges beyond that model: such
    a dataset gets the bilinear board's bound.
``bilinear``
    the band-limited board's Jacobians by forward AD of renders
    (:mod:`renderer.jacobian`), with the spec's ``texels_per_square``, on the
    pixels the board covers completely (AD has no derivative of the outline's
    silhouette).

A sharp edge carries more information than a ramp one texel wide: on 6 views
of the default spec at 640 x 480 (``zhangbench render --views 6 --size 640x480``)
the sharp board's bound on fx, fy, cx, cy is 0.0070, 0.0069, 0.0061, 0.0056 px,
the bilinear board's 0.0266, 0.0260, 0.0219, 0.0193 (without the outline's
pixels the sharp board's would be 0.0121, 0.0120, 0.0091, 0.0081).

Rendering error: each view is rendered twice more by the dataset's own renderer
(:class:`renderer.scene.BoardScene`, the dataset's board model, sampler and
spp) with two other sampler seeds; ``e = (A - B) / sqrt(2)`` has the variance
of one render's Monte-Carlo error. Two numbers come from it:

``render_error_rel_noise``
    the RMS over the pixels an edge crosses of ``e / sensor noise std``;
``render_error_shift_std``
    the largest over the free intrinsics of the shift that the misfit ``e``
    causes in an efficient estimate (:func:`calib.uncertainty.bound.crlb` ``shift_std``),
    in units of the bound's standard deviation (per parameter in
    ``render_error_shift``).

The bound assumes the render is exact. The second number is the one that says
whether it matters: the error concentrates on the edge pixels, where the
Jacobian is, so a small RMS can still move the estimate. (Measured on the
photometric study's views before the sampler fix of :data:`renderer.jacobian.TEA_ROUNDS`:
an RMS of 0.09 of the noise moved k1 by 0.4 standard deviations.) Keep both
below 0.1 (raise ``render.spp`` otherwise); a study that quotes the bound checks them.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from calib.cli import add_model_flags
from calib.photometric.coverage import sharp_board
from scenes.errors import InputError

FORMAT = "zhangbench.bound/1"


def board_window(camera, target, rvec, tvec_m, pad_px: int = 2):
    """``(u0, v0, u1, v1)``: the pixel box of the board's image (outline sampled densely), clipped to the image."""
    from scenes.camera import project

    x0, y0, x1, y1 = target.outline_m()
    t = np.linspace(0.0, 1.0, 64)
    xs = np.concatenate([x0 + (x1 - x0) * t, np.full_like(t, x1), x1 - (x1 - x0) * t, np.full_like(t, x0)])
    ys = np.concatenate([np.full_like(t, y0), y0 + (y1 - y0) * t, np.full_like(t, y1), y1 - (y1 - y0) * t])
    uv = project(np.stack([xs, ys, np.zeros_like(xs)], 1), np.asarray(rvec, float), np.asarray(tvec_m, float), camera)
    w, h = camera.image_size
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if not len(uv):
        return (0, 0, w, h)
    u0 = int(np.clip(np.floor(uv[:, 0].min()) - pad_px, 0, w - 1))
    v0 = int(np.clip(np.floor(uv[:, 1].min()) - pad_px, 0, h - 1))
    u1 = int(np.clip(np.ceil(uv[:, 0].max()) + pad_px + 1, u0 + 1, w))
    v1 = int(np.clip(np.ceil(uv[:, 1].max()) + pad_px + 1, v0 + 1, h))
    return (u0, v0, u1, v1)


def render_error_image(scene, rvec, tvec_m, window, seed: int) -> np.ndarray:
    """One render's Monte-Carlo error over ``window``: ``(A - B) / sqrt(2)`` of two renders by ``scene``.

    Parameters
    ----------
    scene : renderer.scene.BoardScene
        The dataset's own renderer (its board model, sampler and spp).
    rvec, tvec_m : (3,) array-like
    window : (u0, v0, u1, v1)
    seed : int
        The two renders use ``seed`` and ``seed + 1``.

    Returns
    -------
    (H_w, W_w) float64 ndarray
        Radiance units; its variance is that of one render's error.
    """
    from renderer.noise import to_mono  # noqa: PLC0415 (renderer: its package imports OpenCV)

    u0, v0, u1, v1 = window
    a, b = (to_mono(scene.render_view(rvec, tvec_m, (int(seed) + k) & 0x7FFFFFFF))[v0:v1, u0:u1] for k in (0, 1))
    return (a - b) / math.sqrt(2.0)


def error_rel_noise(errors, jacobians, variances, masks) -> float:
    """RMS of ``error / noise std`` over the pixels of ``masks`` that an edge crosses (a non-zero Jacobian)."""
    err2 = n_edge = 0.0
    for e, vj, var, mask in zip(errors, jacobians, variances, masks):
        edge = mask & np.any(vj.jacobian != 0, axis=2)
        err2 += float(np.sum(e[edge] ** 2 / var[edge]))
        n_edge += float(np.count_nonzero(edge))
    return math.sqrt(err2 / n_edge) if n_edge else math.nan


def jacobian_board_model(target, render) -> str:
    """The board whose Jacobians the bound of a dataset uses: ``"exact"`` or ``"bilinear"``.

    An ``exact`` (sharp) chessboard seen through a pinhole (no thin lens: its
    defocus is not in the analytic model) gets the analytic edge-coverage
    Jacobians of the sharp board (:mod:`calib.photometric.coverage`); any other
    the bilinear board's, rendered by AD (:mod:`renderer.jacobian`).
    """
    aperture = float(getattr(render, "aperture_radius_m", 0.0) or 0.0)
    return "exact" if getattr(target, "model", "exact") == "exact" and aperture == 0.0 else "bilinear"


def sharp_view_jacobian(camera, target, rvec, tvec_m, *, lighting, params, window):
    """The sharp board's :class:`renderer.jacobian.ViewJacobian` of one view: analytic pixel-area coverage.

    The two radiances are the reflectances times ``lighting.radiance`` (the
    expected value of both presets the Jacobians support, as :mod:`renderer.jacobian`).
    """
    from renderer.jacobian import JACOBIAN_PRESETS, JacobianError, ViewJacobian  # noqa: PLC0415 (Mitsuba and drjit load)

    if str(lighting.preset) not in JACOBIAN_PRESETS:
        raise JacobianError(f"lighting.preset {lighting.preset!r}: image Jacobians support "
                            f"{', '.join(JACOBIAN_PRESETS)} only")
    radiance = float(lighting.radiance)
    levels = (float(target.dark) * radiance, float(target.light) * radiance)
    background = radiance if str(lighting.preset) == "uniform" else 0.0  # the constant environment; emissive: black
    image, jac, coverage = sharp_board(camera, target, rvec, tvec_m, levels=levels, window=window, params=params,
                                       background=background)
    return ViewJacobian(image=image, jacobian=jac, names=tuple(params), window=tuple(window), coverage=coverage)


#: The Jacobians' samples per pixel, at most: their Monte-Carlo error barely matters (on the photometric
#: study's views the bound from 16-spp Jacobians is within 0.5 % of that from 1024, from 64 within 0.1 %),
#: while the rendering error is measured at the dataset's own spp.
JACOBIAN_SPP = 64


def bound_of_views(camera, target, poses, *, render, lighting, sensor, model=None, nuisances=(), seed: int = 0,
                   render_error: bool = True, progress: bool = False, desc: str = "bound", jacobian_spp: int | None = None):
    """The bound of a set of views (renders their Jacobians).

    Parameters
    ----------
    camera : scenes.camera.Camera
        The true camera.
    target : scenes.target.Chessboard
        Its ``model`` chooses the Jacobians (:func:`jacobian_board_model`): ``exact``, the analytic
        sharp board; ``bilinear``, AD renders of the bilinear board (its ``texels_per_square``).
    poses : sequence of (rvec, tvec_m)
    render, lighting, sensor : the spec's sections
    model : dict, optional
        Model flags.
    nuisances : subset of ("black", "white")
    seed : int
        Sample pattern of the Jacobians' renders (the rendering error's two renders use other seeds).
    render_error : bool
        Measure the rendering error (two more renders per view by the dataset's renderer, at ``render.spp``).
    jacobian_spp : int, optional
        Samples per pixel of the Jacobians' renders (a perfect square for the stratified
        sampler); default ``render.spp`` up to :data:`JACOBIAN_SPP` (the largest square not above it).

    Returns
    -------
    dict
        :func:`calib.uncertainty.bound.crlb`'s keys plus ``"board_model"``, ``"render_error_rel_noise"``, ``"render_error_shift_std"``
        (NaN if not measured) and ``"render_error_shift"`` {name: shift / std}.
    """
    from tqdm import tqdm

    from calib.uncertainty.bound import POSE_PARAMS, BoundError, crlb, free_intrinsics
    from calib.result import DEFAULT_MODEL
    from renderer import noise
    from renderer.jacobian import check_params, render_view_jacobian

    from renderer.scene import BoardScene

    m = {**DEFAULT_MODEL, **lens_flags(camera, model)}
    names = free_intrinsics(m)
    if m["fix_aspect"]:
        names = ("fx",) + names
    sharp = jacobian_board_model(target, render) == "exact"
    board = target if sharp else dataclasses.replace(target, model="bilinear")
    if not sharp:
        check_params(names + POSE_PARAMS, camera)  # what the AD renders can differentiate, before the first view
    scene = BoardScene(camera, target, lighting, render) if render_error else None
    if jacobian_spp is None:
        jacobian_spp = min(int(render.spp), JACOBIAN_SPP)
        if render.sampler == "stratified":
            jacobian_spp = math.isqrt(jacobian_spp) ** 2
    jac_render = dataclasses.replace(render, spp=int(jacobian_spp))
    jacs, variances, masks, errors = [], [], [], []
    bar = tqdm(list(poses), desc=desc, unit="view", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    for i, (rvec, tvec) in enumerate(bar):
        win = board_window(camera, board, rvec, tvec)
        if sharp:
            vj = sharp_view_jacobian(camera, board, rvec, tvec, lighting=lighting, params=names + POSE_PARAMS,
                                     window=win)
        else:
            vj = render_view_jacobian(camera, board, rvec, tvec, render=jac_render, lighting=lighting,
                                      params=names + POSE_PARAMS, window=win, seed=seed + 7919 * i)
        var = noise.linear_variance(vj.image, sensor)
        # The bilinear board's AD lacks the outline's (silhouette's) derivative: its pixels are left
        # out. The sharp model has it exactly (the board's edge against the known background), so
        # every pixel of the window counts.
        mask = np.ones(vj.image.shape, bool) if sharp else vj.coverage >= 1.0
        jacs.append(vj)
        variances.append(var)
        masks.append(mask)
        if render_error:
            errors.append(render_error_image(scene, rvec, tvec, win, seed + 7919 * i + 1))
    bar.close()
    try:
        out = crlb(jacs, variances, m, camera=camera, nuisances=nuisances, masks=masks,
                   residuals=errors if render_error else None)
    except BoundError as exc:
        if "singular" in str(exc) and len(camera.lens.radial) > 3:  # the rational family's numerator and denominator
            raise BoundError(f"{exc} (lens {camera.model}: its numerator's k1 k2 k3 and denominator's k4 k5 k6 "
                             "trade off where the views see a small field; hold some with --radial N)") from None
        raise
    out["jacobian_spp"] = 0 if sharp else int(jacobian_spp)
    out["board_model"] = "exact" if sharp else "bilinear"
    out["render_error_rel_noise"] = error_rel_noise(errors, jacs, variances, masks) if render_error else math.nan
    shift = out.pop("shift_std", None)
    out["render_error_shift"] = shift or {}
    out["render_error_shift_std"] = max(abs(v) for v in shift.values()) if shift else math.nan
    return out


def lens_flags(camera, model=None) -> dict:
    """The model flags with the lens of the true camera: the bound differentiates the dataset's own lens.

    Without a ``lens`` flag the flags take ``camera.model`` (and, without ``radial``,
    all its radial terms); a ``lens`` flag naming another model is refused: the
    images have no derivative with respect to a lens that did not make them.
    """
    flags = dict(model or {})
    lens = flags.get("lens")
    if lens is None:
        flags["lens"] = camera.model
        if camera.model != "brown_conrady":
            flags.setdefault("radial", len(camera.lens.radial))
            flags.setdefault("tangential", bool(camera.lens.tangential))
    elif lens != camera.model:
        raise InputError(f"the bound is of the dataset's own lens, camera.model = {camera.model}; model lens {lens} "
                         f"names another (its images have no derivative with respect to {lens}'s coefficients): "
                         f"drop --lens or give --lens {camera.model}")
    return flags


def dataset_bound(dataset: str | Path, model=None, nuisances=(), progress: bool = True) -> dict:
    """The ``zhangbench.bound/1`` object of a dataset folder."""
    from calib.calibrators.registry import check_model
    from renderer.dataset import check_render_budget  # no Mitsuba import
    from scenes.spec import image_source_keys, load_spec
    from scenes.truth import read_ground_truth

    ds = Path(dataset)
    if not ds.is_dir():
        raise InputError(f"{ds} is not a dataset folder")
    for f in ("spec.toml", "ground_truth.json"):
        if not (ds / f).is_file():
            raise InputError(f"{ds} is not a dataset folder: it has no {f}")
    spec = load_spec(ds / "spec.toml")
    check_render_budget(spec, bilinear=True)  # the Jacobians are rendered with the bitmap board: memory first
    if spec.motion.active:
        raise InputError(f"{ds}: the bound models a still board, and this dataset's spec has [motion] (a moving "
                         "board, its blur and rolling shutter are not in the image Jacobians)")
    if not spec.board_shape.is_design:
        raise InputError(f"{ds}/spec.toml sets {', '.join('target.' + k for k in spec.board_shape.to_spec())}: the "
                         "bound models the board as designed (flat, true to size), not as built")
    unmodelled = image_source_keys(spec)
    if unmodelled:
        raise InputError(f"{ds}/spec.toml sets {', '.join(unmodelled)}: the bound models a grey sensor's PNG of a "
                         "sharp, evenly lit diffuse board (no PSF, vignetting, gloss, mosaic or JPEG)")
    truth = read_ground_truth(ds / "ground_truth.json")
    m = check_model(lens_flags(truth.camera, model))
    res = bound_of_views(truth.camera, spec.target, [(v.rvec, v.tvec) for v in truth.views], render=spec.render,
                         lighting=spec.lighting, sensor=spec.sensor, model=m, nuisances=tuple(nuisances),
                         seed=spec.seed, progress=progress)
    return {
        "format": FORMAT,
        "dataset": str(ds),
        "model": m,
        "crlb_std": res["crlb_std"],
        "field_rms_px": res["field_rms_px"],
        "views": len(truth.views),
        "board_model": res["board_model"],
        "dataset_board_model": spec.target.model,
        "texels_per_square": spec.target.texels_per_square,
        "spp": spec.render.spp,
        "jacobian_spp": res["jacobian_spp"],
        "render_error_rel_noise": res["render_error_rel_noise"],
        "render_error_shift_std": res["render_error_shift_std"],
        "render_error_shift": res["render_error_shift"],
        "nuisances": list(nuisances),
    }


def table(bound: dict, truth_camera=None) -> str:
    """A readable table: parameter, true value (if given), CRLB std."""
    lines = [f"Cramér–Rao bound of {bound['dataset']} ({bound['views']} views, board model {bound['board_model']}, "
             f"{bound['spp']} spp)"]
    lines.append(f"  {'param':>6}  {'truth':>14}  {'crlb_std':>12}")
    for name, std in bound["crlb_std"].items():
        true = ""
        if truth_camera is not None:
            value = truth_camera.to_vector()[truth_camera.param_names.index(name)]
            true = f"{value:14.6f}"
        lines.append(f"  {name:>6}  {true:>14}  {std:12.4g}")
    lines.append(f"  projection field RMS std: {bound['field_rms_px']:.4g} px")
    r = bound["render_error_rel_noise"]
    flag = "" if not r >= 0.1 else "  (above 0.1: raise render.spp)"
    lines.append(f"  rendering error / sensor noise (edge pixels, RMS): {r:.3g}{flag}")
    sh = bound.get("render_error_shift_std", math.nan)
    flag = "" if not sh >= 0.1 else "  (above 0.1: raise render.spp)"
    lines.append(f"  largest shift of an efficient estimate by the rendering error: {sh:.3g} crlb_std{flag}")
    return "\n".join(lines)


def _is_dataset(path) -> bool:
    return Path(path).is_dir() and all((Path(path) / f).is_file() for f in ("spec.toml", "ground_truth.json"))


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="a dataset folder (spec.toml, ground_truth.json)")
    add_model_flags(parser)  # those of calibrate
    parser.set_defaults(lens=None)  # the dataset's own lens (lens_flags), unless --lens names it
    parser.add_argument("--nuisances", action="store_true",
                        help="per-view black and white levels estimated too (the photometric calibrator's bound)")
    parser.add_argument("-o", "--output", metavar="BOUND.json", help="write the zhangbench.bound/1 file here")


def run(args: argparse.Namespace) -> int:
    from calib.cli import model_from_args
    from scenes.io import check_output_file, write_json
    from scenes.truth import dataset_inputs, read_ground_truth

    check_output_file(args.output, "-o", inputs=dataset_inputs(args.dataset))  # before rendering the Jacobians
    truth = read_ground_truth(Path(args.dataset) / "ground_truth.json") if _is_dataset(args.dataset) else None
    if args.lens is None:  # the dataset's own lens (lens_flags); a folder that is not a dataset is refused below
        args.lens = truth.camera.model if truth is not None else "brown_conrady"
    bound = dataset_bound(args.dataset, model_from_args(args), ("black", "white") if args.nuisances else (),
                          progress=True)
    truth = truth or read_ground_truth(Path(args.dataset) / "ground_truth.json")
    print(table(bound, truth.camera))
    if args.output:
        write_json(args.output, bound)
        print(f"wrote {args.output}")
    return 0
