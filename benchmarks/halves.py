"""Agreement of two calibrations from disjoint halves of the views: a score without a truth.

On real photographs nothing says where the corners truly are, but a better
detector makes calibrations from *different* views agree better. The views
(sorted by name) are split into the even- and odd-numbered ones, each half
is calibrated alone, and the two cameras are compared by their projection
field: the ray of one model through a pixel, projected by the other, after
the best rotation of the camera frame is taken out (as mrcal's
``show-projection-diff`` removes the implied transformation). Three regions:

- ``common`` (the score): the corners that lie where *both* halves saw
  corners, cells of the image one corner spacing wide (the median distance
  between neighbouring corners) holding corners of each half
  (:func:`common_corners`). Like mrcal's ``show-projection-diff``, which
  compares two models only where both have data, it leaves out the
  image regions that one half saw and the other does not: there one model
  extrapolates its distortion (a weakly determined k3 can take a half's
  model anywhere), which measures the model's extrapolation, not the
  detector;
- ``observed``: every corner of every view (including those extrapolated
  regions);
- the whole image (:func:`benchmarks.score.aligned_field`, where the corners of
  few views leave the image's corners to extrapolation of the distortion).

The RMS of the field, pixels, is the disagreement. With several observation files, ``--common`` keeps only the
views every file has, so the detectors are compared on the same photographs.

One split is one draw: which views fall in a half sets how well its distortion is pinned down where
the other half saw corners, and on OpenCV's webcams the score of one method moves by a factor of 3-4
from split to split, more than methods differ. ``--splits K`` scores K splits (the first the even and
odd views, the others seeded random halves, :func:`split_halves`) and gives their mean and spread;
methods compared on the same K splits are paired.

A calibrator that fits the images (``--method photometric_sharp``) needs them:
``--images FOLDER --board COLSxROWS:SQUARE_M`` (the folder the observations
were detected in; :func:`calib.cli.image_set`). Each half then runs with the
calibrator's default options, as ``zhangbench calibrate FOLDER --method ...``.

``--board-from OTHER.json`` calibrates on the board as measured from other observations of it
(:class:`benchmarks.board_residuals.MeasuredBoard`; a stereo pair's other camera: independent data):
a method that fits the images draws it (``ImageSet.board_shape``), the others get the corners' object
points where it is built (zhang takes their heights in its last stage, :data:`calib.zhang.inputs.BUILT_TOL`).

``--pixels auto|all|corners|edges`` (with ``--corner-radius PX``) fits a photometric method on all the
board's pixels, on the inner corners' discs only, or on the edges between them; ``auto`` (the default) is
all, or on photographs the corners' discs where the edge test refutes the edges (``PhotometricOptions.pixels``).

Run: ``python -m benchmarks.halves OBS.json [OBS.json ...] [--method zhang] [--weights auto|none]
[--images FOLDER --board 9x6:0.025 [--board-from OTHER.json] [--pixels auto|all|corners|edges]] [--splits K]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
from tqdm import tqdm

from benchmarks.board_residuals import MeasuredBoard, board_error, built_observations
from benchmarks.score import aligned_field, projection_field
from scenes.camera import pixel_rays, pixel_rays_3d, project_jacobians, project_points
from scenes.rotation import rvec_to_matrix
from calib.zhang.jacobians import skew
from calib.observations import Observations, read_observations
from calib.calibrators.registry import calibrate_observations, check_model
from calib.cli import image_set
from scenes.errors import InputError


def split_halves(obs: Observations, split: int = 0) -> tuple[Observations, Observations]:
    """Two disjoint halves of the views (sorted by name), as two observations.

    ``split`` 0: the even- and odd-numbered views; ``k > 0``: a random half of them (seed ``k``,
    ``numpy.random.default_rng``) and the rest, each half in name order.
    """
    views = sorted(obs.views, key=lambda v: v.name)
    if len(views) < 6:
        raise InputError(f"{len(views)} views: two halves need at least 3 views each")
    if isinstance(split, bool) or not isinstance(split, (int, np.integer)) or split < 0:
        raise InputError(f"split must be an integer >= 0, got {split!r}")
    if split == 0:
        a, b = views[0::2], views[1::2]
    else:
        perm = np.random.default_rng(int(split)).permutation(len(views))
        half = set(perm[:len(views) // 2].tolist())
        a = [v for i, v in enumerate(views) if i in half]
        b = [v for i, v in enumerate(views) if i not in half]
    return dataclasses.replace(obs, views=a), dataclasses.replace(obs, views=b)


def halves_difference(obs: Observations, method: str = "zhang", model: dict | None = None,
                      weights: str = "auto", images=None, split: int = 0, options=None) -> dict:
    """Calibrate each half and compare (``images``: the :class:`~calib.calibrators.registry.ImageSet`, for a
    calibrator that fits the images; ``options``: a :class:`calib.photometric.PhotometricOptions` for
    ``method`` photometric or photometric_sharp, instead of its defaults).

    Returns
    -------
    dict
        ``aligned_rms_px`` (the field after the implied rotation), ``rms_px``
        (as is), ``common_rms_px`` (the score) and ``common_predicted_px`` (what
        the halves' noise alone predicts for it, :func:`predicted_difference`),
        ``rms_a_px`` / ``rms_b_px`` (each half's reprojection RMS), the two cameras, and ``pixels_used``: for
        a photometric method, the board's pixels each half's fit used (``stages["photometric"]["pixel_region"]``:
        ``"all"``, ``"corners"`` or ``"edges"``; with ``pixels = "auto"``, what its edge test chose), else None.
    """
    a, b = split_halves(obs, split)
    if options is None:
        ra = calibrate_observations(method, a, model or {}, weights=weights, images=images)
        rb = calibrate_observations(method, b, model or {}, weights=weights, images=images)
    else:
        ra, rb = (_photometric(method, half, model, images, options) for half in (a, b))
    aligned, _ = aligned_field(ra.camera, rb.camera)
    plain = projection_field(ra.camera, rb.camera)
    rms = lambda f: float(np.sqrt(np.nanmean(np.sum(f.error_px[f.valid] ** 2, axis=1))))  # noqa: E731
    observed = np.concatenate([v.image_points for v in obs.views])
    common, cell_px = common_corners(a, b)
    return {"aligned_rms_px": rms(aligned), "rms_px": rms(plain), "observed_rms_px": observed_difference(
            ra.camera, rb.camera, observed), "common_rms_px": observed_difference(ra.camera, rb.camera, common),
            "common_predicted_px": predicted_difference(ra, rb, common),
            "common_fraction": len(common) / len(observed), "cell_px": cell_px,
            "rms_a_px": ra.rms, "rms_b_px": rb.rms, "camera_a": ra.camera, "camera_b": rb.camera,
            "pixels_used": _pixels_used(ra, rb)}


def _pixels_used(*results):
    """Per result, the board's pixels its photometric fit used (None for a method that fits no pixels)."""
    regions = [r.stages.get("photometric", {}).get("pixel_region") for r in results]
    if any(reg is None for reg in regions):
        return None
    return tuple(reg.get("used", reg["pixels"]) for reg in regions)


#: The calibrators that take :class:`calib.photometric.PhotometricOptions` (``halves_difference``'s ``options``).
PHOTOMETRIC = ("photometric", "photometric_sharp")


def _photometric(method: str, obs: Observations, model, images, options):
    """One half by the photometric calibrator ``method`` (the registry's function of that name) with ``options``."""
    from calib import photometric  # noqa: PLC0415 (only where it runs)

    if method not in PHOTOMETRIC:
        raise InputError(f"photometric options need --method {' or '.join(PHOTOMETRIC)}, got {method!r}")
    if images is None:
        raise InputError(f"--method {method} fits the images: give --images FOLDER --board COLSxROWS:SQUARE_M")
    return getattr(photometric, f"calibrate_{method}")(obs, check_model(model or {}), images, options)


def predicted_difference(ra, rb, uv_px: np.ndarray) -> float:
    """The RMS of the score at ``uv_px`` (N, 2) that the two halves' own noise predicts, pixels.

    Linearised, the aligned difference at a pixel is ``J_a d_a - J_b d_b + J_w w``: the intrinsics'
    errors ``d`` (covariances ``C_a``, ``C_b`` from each result's ``covariance``) moving the projection
    of the pixel's ray (``J = d uv / d intrinsics``), and the rotation ``w`` that
    :func:`observed_difference` fits taken out (``J_w = d uv / d p . [p]_x``, projected out of the
    stacked columns). So the expected score is ``sqrt(trace(Q (J_a C_a J_a^T + J_b C_b J_b^T) Q) / N)``,
    ``Q`` the projector orthogonal to ``J_w``. A score well above it is model error (the lens model,
    the board's shape, a photometric fit's edge model) that the noise does not account for. NaN when a
    result has no ``covariance``.
    """
    if getattr(ra, "covariance", None) is None or getattr(rb, "covariance", None) is None:
        return float("nan")
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    rays, ok = pixel_rays_3d(uv, ra.camera)
    p = rays[ok & (rays[:, 2] > 0)]
    if not len(p):
        return float("nan")
    total = 0.0
    for r in (ra, rb):
        _, dq_dp, dq_di = project_jacobians(p, r.camera)  # (N, 2, 3), (N, 2, n) in camera.param_names order
        cov = r.covariance
        idx = [list(r.camera.param_names).index(n) for n in cov.params]
        J = dq_di[:, :, idx].reshape(-1, len(idx))  # (2N, n)
        Jw = -np.einsum("nij,njk->nik", dq_dp, skew(p)).reshape(-1, 3)  # d(w x p)/dw = -[p]_x
        Qb, _ = np.linalg.qr(Jw)
        w, V = np.linalg.eigh(cov.intrinsics)  # C = L L^T (a fixed parameter's zero row and column allowed)
        M = J @ (V * np.sqrt(np.clip(w, 0.0, None)))
        M -= Qb @ (Qb.T @ M)
        total += float(np.sum(M * M))
    return float(np.sqrt(total / len(p)))


def corner_spacing_px(obs: Observations) -> float:
    """The median distance from each corner to its nearest neighbour in the same view, pixels."""
    d = []
    for v in obs.views:
        q = np.asarray(v.image_points, float)
        if len(q) < 2:
            continue
        dd = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
        np.fill_diagonal(dd, np.inf)
        d.append(dd.min(axis=1))
    if not d:
        raise InputError("no view has two corners: no corner spacing to compare the halves on")
    return float(np.median(np.concatenate(d)))


def common_corners(a: Observations, b: Observations, cell_px: float | None = None) -> tuple[np.ndarray, float]:
    """The corners of both halves that lie in image cells where each half saw corners.

    Parameters
    ----------
    a, b : Observations
        The two halves.
    cell_px : float, optional
        The cells' side, pixels; default :func:`corner_spacing_px` of both halves
        together (a cell then holds about one corner of a view: "nearby" means
        within about a square).

    Returns
    -------
    uv_px : (M, 2) ndarray
        The corners, pixels (those of ``a``, then those of ``b``).
    cell_px : float
    """
    if cell_px is None:
        cell_px = corner_spacing_px(dataclasses.replace(a, views=list(a.views) + list(b.views)))
    pa = np.concatenate([v.image_points for v in a.views])
    pb = np.concatenate([v.image_points for v in b.views])
    ca, cb = (np.floor(p / cell_px).astype(np.int64) for p in (pa, pb))
    both = set(map(tuple, ca)) & set(map(tuple, cb))
    pts = np.concatenate([pa, pb])
    keep = np.array([tuple(c) in both for c in np.concatenate([ca, cb])], bool)
    if not keep.any():
        raise InputError(f"the two halves saw corners in no common {cell_px:.0f}-pixel cell of the image: "
                         "nothing to compare them on")
    return pts[keep], float(cell_px)


def observed_difference(cam_a, cam_b, uv_px: np.ndarray, iterations: int = 10) -> float:
    """RMS over ``uv_px`` of ``project_a(R ray_b(q)) - q``, with the rotation ``R`` that minimises it, pixels."""
    xy, ok = pixel_rays(np.asarray(uv_px, float), cam_b)
    X = np.concatenate([xy[ok], np.ones((int(ok.sum()), 1))], axis=1)
    q = np.asarray(uv_px, float)[ok]

    def residual(rvec):
        return (project_points(X @ rvec_to_matrix(rvec).T, cam_a) - q).ravel()

    rvec, r = np.zeros(3), residual(np.zeros(3))
    for _ in range(iterations):  # Gauss-Newton, numerical Jacobian (3 parameters), as benchmarks.score.aligned_field
        J = np.stack([(residual(rvec + 1e-7 * e) - r) / 1e-7 for e in np.eye(3)], axis=1)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        r_new = residual(rvec + step)
        if not np.all(np.isfinite(r_new)) or r_new @ r_new >= r @ r:
            break
        rvec, r = rvec + step, r_new
    return float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, axis=1))))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("observations", nargs="+")
    parser.add_argument("--method", default="zhang")
    parser.add_argument("--weights", default="auto", choices=("auto", "none"))
    parser.add_argument("--common", action="store_true", help="only the views every file has")
    parser.add_argument("--radial", type=int, default=3, choices=(0, 1, 2, 3), help="radial coefficients (default 3)")
    parser.add_argument("--images", metavar="FOLDER", help="the images (for a --method that fits them)")
    parser.add_argument("--board", metavar="COLSxROWS:SQUARE_M", help="the board of --images")
    parser.add_argument("--board-from", metavar="OBS.json",
                        help="calibrate on the board measured from these observations (benchmarks.board_residuals."
                             "MeasuredBoard: another camera of the same board)")
    parser.add_argument("--pixels", choices=("auto", "all", "corners", "edges"),
                        help="with --method photometric(_sharp): fit all the board's pixels, only the inner corners' "
                             "discs, or only the edges between them; auto: all, or on photographs the corners' discs where "
                             "the edge test refutes the edges "
                             "(PhotometricOptions.pixels; default auto)")
    parser.add_argument("--corner-radius", type=float, metavar="PX",
                        help="the corner discs' radius for --pixels auto|corners|edges, pixels (default 8; at most a quarter of "
                             "each corner's spacing, PhotometricOptions.corner_radius_squares)")
    parser.add_argument("--splits", type=int, default=1, metavar="K",
                        help="score K splits (the even/odd one, then seeded random halves) and their mean (default 1)")
    args = parser.parse_args(argv)
    if args.splits < 1:
        parser.error(f"--splits must be >= 1, got {args.splits}")
    options = None
    if args.pixels is not None or args.corner_radius is not None:
        if args.method not in PHOTOMETRIC:
            parser.error(f"--pixels and --corner-radius are options of --method {' or '.join(PHOTOMETRIC)}, "
                         f"not {args.method}")
        from calib.photometric import PhotometricOptions  # noqa: PLC0415 (only where it runs)

        if args.pixels is None:
            parser.error("--corner-radius is the radius of --pixels auto|corners|edges: give --pixels")
        options = PhotometricOptions(pixels=args.pixels)
        if args.corner_radius is not None:
            options = dataclasses.replace(options, corner_radius_px=args.corner_radius)
    try:
        all_obs = [read_observations(p) for p in args.observations]
        shape = MeasuredBoard.from_error(board_error(read_observations(args.board_from))) if args.board_from else None
        if args.common:
            names = set.intersection(*(set(o.names) for o in all_obs))
            all_obs = [dataclasses.replace(o, views=[v for v in o.views if v.name in names]) for o in all_obs]
        for path, obs in zip(args.observations, all_obs):
            images = image_set(args.images, args.board, obs) if args.images else None
            if shape is not None and images is not None:  # drawn by a method that fits the images
                images = dataclasses.replace(images, board_shape=shape)
            elif shape is not None:  # the corners' object points where it is built
                obs = built_observations(obs, shape)
            scores = []
            bar = tqdm(range(args.splits), desc="halves", unit="split", file=sys.stderr, dynamic_ncols=True,
                       disable=args.splits == 1)
            for k in bar:
                d = halves_difference(obs, args.method, {"radial": args.radial}, weights=args.weights, images=images,
                                      split=k, options=options)
                scores.append([d["common_rms_px"], d["observed_rms_px"], d["common_predicted_px"]])
                tag = f" split {k}" if args.splits > 1 else ""
                bar.write(f"{path}{tag}: {obs.detector}, {len(obs.views)} views -> halves differ by "
                          f"{d['common_rms_px']:.4f} px RMS where both halves saw corners (their noise predicts "
                          f"{d['common_predicted_px']:.4f}) "
                          f"({100 * d['common_fraction']:.0f} % of the corners, {d['cell_px']:.0f}-pixel cells), "
                          f"{d['observed_rms_px']:.4f} px at every corner, {d['aligned_rms_px']:.4f} px over the whole "
                          f"image (aligned; {d['rms_px']:.4f} px as is); reprojection RMS {d['rms_a_px']:.4f} / "
                          f"{d['rms_b_px']:.4f} px" + (f"; pixels {' / '.join(d['pixels_used'])}" if d["pixels_used"] else ""),
                          file=sys.stdout)
            bar.close()
            if args.splits > 1:
                c, o, _ = np.array(scores).T
                pred = np.array([x[2] for x in scores])
                print(f"{path}: over {args.splits} splits, where both halves saw corners: mean {c.mean():.4f} px "
                      f"(median {np.median(c):.4f}, {c.min():.4f}-{c.max():.4f}; RMS {np.sqrt(np.mean(c * c)):.4f} "
                      f"against {np.sqrt(np.mean(pred * pred)):.4f} predicted by the halves' noise); at every "
                      f"corner: mean {o.mean():.4f} px")
    except InputError as exc:
        print(f"halves: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
