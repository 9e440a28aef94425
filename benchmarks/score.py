"""Scores of a calibration against the truth, in pure numpy (no file I/O).

The errors of ``../shared/DESIGN.md`` "What a score means":

- parameter errors (estimated minus true, by the lens table's names: ``fx fy cx cy skew`` then the
  lens's coefficients, :data:`scenes.lenses.LENSES`; only K's when the two lens models differ),
- the projection error field over a dense pixel grid,
- pose errors per view (rotation angle in degrees, translation in metres),
- the reported RMS against the RMS to the true corners,
- detection error (observed minus true corners: bias vector and RMS),
- agreement between calibrators (the projection-field difference of each pair).

Conventions (pixel centres, frames, distortion order) are in
:mod:`scenes.conventions`. The truth objects only need the attributes of
:class:`scenes.truth.GroundTruth` / ``ViewTruth`` (``camera``, ``views`` with
``name rvec tvec object_points image_points visible``); calibration results
are :class:`calib.result.CalibrationResult`.

Every error is exactly zero when the estimate *is* the truth: the projection
field compares the estimated and the true model on the same true rays (not
against the grid pixel, which would add the round-off of the Newton
inversion), and rotation angles use the chord formula, which is exact at zero.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Iterable, Mapping, Sequence

import numpy as np

from scenes.board_shape import fit_mrcal_warp, mrcal_warp_basis
from calib.uncertainty.projection import projection_covariance, rms_stdev
from scenes.camera import Camera, pixel_rays, project, project_points  # noqa: F401 (pixel_rays: re-exported)
from scenes.grid import pixel_grid, true_rays  # noqa: F401 (re-exported: callers of benchmarks.score)
from scenes.lenses import INTRINSIC_K_NAMES
from scenes.rotation import rotation_angle_deg, rvec_to_matrix

# --------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------


def parameter_errors(estimated: Camera, true: Camera) -> dict[str, float]:
    """Estimated minus true intrinsics and distortion.

    Returns
    -------
    errors : dict
        ``<name>_err`` for every name of ``true.param_names`` (the lens table's; pixels for
        ``fx fy cx cy skew``, dimensionless for the distortion), plus
        ``fx_rel_pct`` and ``fy_rel_pct``: the relative focal length errors in
        percent, as Zhang (1999) reports them.
    """
    if estimated.model == true.model:
        err = estimated.to_vector() - true.to_vector()
        out = {f"{name}_err": float(e) for name, e in zip(true.param_names, err)}
    else:  # a different lens model (a model-mismatch study): only K compares; the field says the rest
        n_k = len(INTRINSIC_K_NAMES)
        err = estimated.to_vector()[:n_k] - true.to_vector()[:n_k]
        out = {f"{name}_err": float(e) for name, e in zip(true.param_names[:n_k], err)}
    out["fx_rel_pct"] = 100.0 * out["fx_err"] / true.fx
    out["fy_rel_pct"] = 100.0 * out["fy_err"] / true.fy
    return out


# --------------------------------------------------------------------------
# Projection error field
# --------------------------------------------------------------------------


@dataclasses.dataclass
class ProjectionField:
    """Where the estimated model sends the true rays of a pixel grid.

    Attributes
    ----------
    grid_shape : (int, int)
        ``(rows, cols)`` of the grid.
    uv_px : (rows * cols, 2) ndarray, pixels
        Where the true model projects each ray (the grid pixel, up to the
        round-off of inverting the distortion); NaN outside the true lens's
        one-to-one region.
    error_px : (rows * cols, 2) ndarray, pixels
        Estimated minus true projection of the same ray; NaN where invalid.
    valid : (rows * cols,) bool ndarray
        Pixels inside the true lens's one-to-one region with a ray in front of
        the camera.
    """

    grid_shape: tuple[int, int]
    uv_px: np.ndarray
    error_px: np.ndarray
    valid: np.ndarray

    @property
    def norm_px(self) -> np.ndarray:
        """(rows * cols,) ndarray, pixels: length of each error vector (NaN where invalid)."""
        return np.linalg.norm(self.error_px, axis=1)

    @property
    def rms_px(self) -> float:
        """RMS of the error lengths over the valid pixels."""
        n = self.norm_px[self.valid]
        return float(np.sqrt(np.mean(n**2))) if n.size else math.nan

    @property
    def max_px(self) -> float:
        """Largest error length over the valid pixels."""
        n = self.norm_px[self.valid]
        return float(np.max(n)) if n.size else math.nan


def _projectable(camera: Camera, X: np.ndarray) -> np.ndarray:
    """Rays the camera's model can project: any for a fisheye, in front (``Z > 0``) for the pinhole family."""
    return np.ones(len(X), bool) if camera.lens.family == "angle" else X[:, 2] > 1e-12


def projection_field(estimated: Camera, true: Camera, cols: int = 64) -> ProjectionField:
    """The projection error field: true rays of a pixel grid, projected by both models.

    Parameters
    ----------
    estimated, true : Camera
        The estimate must describe the same image size as the truth.
    cols : int
        Grid points along ``u``.
    """
    if tuple(estimated.image_size) != tuple(true.image_size):
        raise ValueError(
            f"estimated camera is {list(estimated.image_size)} px but the truth is "
            f"{list(true.image_size)} px; they must be the same image"
        )
    shape, X, ok = true_rays(true, cols)
    ok = ok & _projectable(estimated, np.nan_to_num(X))
    uv_true = np.full((len(X), 2), np.nan)
    uv_est = np.full((len(X), 2), np.nan)
    uv_true[ok] = project_points(X[ok], true)
    uv_est[ok] = project_points(X[ok], estimated)
    valid = ok & np.all(np.isfinite(uv_est), axis=1)
    err = np.where(valid[:, None], uv_est - uv_true, np.nan)
    return ProjectionField(shape, uv_true, err, valid)


def aligned_field(estimated: Camera, true: Camera, cols: int = 64, iterations: int = 10) -> tuple[ProjectionField, np.ndarray]:
    """The projection error field after the best rotation of the camera frame is taken out.

    A small rotation of the estimated camera frame (absorbed by the
    estimated poses of the board) moves every projection almost uniformly;
    parameters that trade off against such a rotation (the principal point,
    above all) make the plain field look worse than what a user of the
    calibration sees for relative directions. Like mrcal's "implied
    transformation" (rotation only here), this finds the rotation ``R``
    minimising ``sum |project_est(R ray) - project_true(ray)|^2`` by
    Gauss-Newton (numerical Jacobian, 3 parameters) and returns the field that is left.

    Returns
    -------
    field : ProjectionField
    rvec : (3,) ndarray, radians
        The rotation taken out (estimated frame from true frame).
    """
    shape, X, ok = true_rays(true, cols)
    ok = ok & _projectable(estimated, np.nan_to_num(X))
    uv_true = np.full((len(X), 2), np.nan)
    uv_true[ok] = project_points(X[ok], true)
    Xv = X[ok]

    def residual(rvec):
        return (project_points(Xv @ rvec_to_matrix(rvec).T, estimated) - uv_true[ok]).ravel()

    rvec = np.zeros(3)
    r = residual(rvec)
    if Xv.size and np.any(r != 0.0):
        h = 1e-7
        for _ in range(iterations):
            J = np.stack([(residual(rvec + h * e) - r) / h for e in np.eye(3)], axis=1)
            step, *_ = np.linalg.lstsq(J, -r, rcond=None)
            r_new = residual(rvec + step)
            if not np.all(np.isfinite(r_new)) or r_new @ r_new >= r @ r:
                break
            rvec, r = rvec + step, r_new
            if np.linalg.norm(step) < 1e-12:
                break
    err = np.full((len(X), 2), np.nan)
    err[ok] = r.reshape(-1, 2)
    valid = ok & np.all(np.isfinite(err), axis=1)
    err[~valid] = np.nan
    return ProjectionField(shape, uv_true, err, valid), rvec


def mean_pcam_field(result, truth, cols: int = 64) -> ProjectionField:
    """The projection error of points at infinity fixed in the board frames (mrcal's mean-pcam), over a pixel grid.

    What :func:`calib.uncertainty.projection.projection_stdev` predicts at infinity,
    measured: a true ray ``d`` (true camera frame) is carried into every
    view's board frame by the true pose, back by the estimated pose, averaged
    over the views (``d' = (1/V) sum_v R_est,v R_true,v^T d``) and projected
    by the estimated model; the error is that minus the true projection of ``d``.
    Views are matched by name.
    """
    true_views = {v.name: v for v in truth.views}
    pairs = [(r, true_views[n].rvec) for n, r in zip(result.view_names, result.rvecs) if n in true_views]
    shape, X, ok = true_rays(truth.camera, cols)
    ok = ok & _projectable(result.camera, np.nan_to_num(X))
    uv_true = np.full((len(X), 2), np.nan)
    err = np.full((len(X), 2), np.nan)
    if pairs and np.any(ok):
        R_est = rvec_to_matrix(np.array([np.asarray(r, float).reshape(3) for r, _ in pairs]))
        R_true = rvec_to_matrix(np.array([np.asarray(t, float).reshape(3) for _, t in pairs]))
        # the mean implied frame rotation minus I, from the differences (exactly 0 for equal poses)
        dM = np.mean((R_est - R_true) @ R_true.transpose(0, 2, 1), axis=0)
        uv_true[ok] = project_points(X[ok], truth.camera)
        err[ok] = project_points(X[ok] + X[ok] @ dM.T, result.camera) - uv_true[ok]
    valid = ok & np.all(np.isfinite(err), axis=1)
    err[~valid] = np.nan
    return ProjectionField(shape, uv_true, err, valid)


def predicted_projection_std(result, cols: int = 64) -> float:
    """The predicted RMS projection error at infinity (mean-pcam) over the grid, pixels; NaN without a covariance.

    ``sqrt(mean trace Cov(q))`` over the pixel grid
    (:func:`calib.uncertainty.projection.projection_covariance`): the expected RMS of
    :func:`mean_pcam_field` when the calibration's covariance is honest.
    """
    if getattr(result, "covariance", None) is None:
        return math.nan
    _, uv = pixel_grid(result.camera.image_size, cols)
    return rms_stdev(projection_covariance(result, uv, distance_m=None, method="mean-pcam"))


def field_difference_rms(a: Camera, b: Camera, true: Camera, cols: int = 64) -> float:
    """RMS over the true rays of a pixel grid of ``|project_a - project_b|``, pixels.

    How far two calibrations disagree about where the same ray lands.
    """
    fa = projection_field(a, true, cols)
    fb = projection_field(b, true, cols)
    valid = fa.valid & fb.valid
    if not np.any(valid):
        return math.nan
    d = fa.error_px[valid] - fb.error_px[valid]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


# --------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------


#: Rotation angle of ``R_est R_true^T`` in degrees (:func:`scenes.rotation.rotation_angle_deg`).
rotation_error_deg = rotation_angle_deg


def pose_errors(result, truth) -> dict[str, tuple[float, float]]:
    """Per-view pose errors, views matched by name.

    Parameters
    ----------
    result : CalibrationResult
    truth : GroundTruth

    Returns
    -------
    errors : dict of view name -> (rotation_deg, translation_m)
        Only views present in both.
    """
    true_views = {v.name: v for v in truth.views}
    out = {}
    for name, rvec, tvec in zip(result.view_names, result.rvecs, result.tvecs):
        tv = true_views.get(name)
        if tv is None:
            continue
        rot = rotation_error_deg(rvec_to_matrix(np.asarray(rvec, float)), rvec_to_matrix(np.asarray(tv.rvec, float)))
        trans = float(np.linalg.norm(np.asarray(tvec, float).reshape(3) - np.asarray(tv.tvec, float).reshape(3)))
        out[name] = (rot, trans)
    return out


# --------------------------------------------------------------------------
# Reprojection against the true corners
# --------------------------------------------------------------------------


def true_corner_residuals(result, truth) -> dict[str, np.ndarray]:
    """Estimated projection of the true board points minus their true image points.

    The estimated model and the estimated pose of each view project the
    truth's (visible) object points; the residual to the true image points is
    what the calibration gets wrong, free of detection noise.

    Returns
    -------
    residuals : dict of view name -> (N, 2) ndarray, pixels
    """
    return _residuals_by_view(result, truth.views, use_visible=True)


def rms_of(residuals: Iterable[np.ndarray]) -> float:
    """OpenCV's RMS, ``sqrt(sum |e|^2 / N_points)``, over all residual arrays (pixels)."""
    arrs = [np.asarray(r, float).reshape(-1, 2) for r in residuals]
    arrs = [a for a in arrs if len(a)]
    if not arrs:
        return math.nan
    e = np.concatenate(arrs)
    return float(np.sqrt(np.sum(e**2) / len(e)))


def observation_residuals(result, observations) -> dict[str, np.ndarray]:
    """Estimated projection of the observed board points minus the observed image points.

    These are the residual vectors the calibrator itself minimised.

    Returns
    -------
    residuals : dict of view name -> (N, 2) ndarray, pixels
    """
    return _residuals_by_view(result, observations.views, use_visible=False)


def _residuals_by_view(result, views, use_visible: bool) -> dict[str, np.ndarray]:
    """``project(object_points, pose of result) - image_points`` for each of ``views`` the result has a pose of."""
    by_name = {v.name: v for v in views}
    warp = board_warp_of(result)
    grid = np.concatenate([np.asarray(v.object_points, float) for v in views]) if warp is not None else None
    out = {}
    for name, rvec, tvec in zip(result.view_names, result.rvecs, result.tvecs):
        v = by_name.get(name)
        if v is None:
            continue
        keep = np.asarray(v.visible, bool) if use_visible else slice(None)
        P = np.asarray(v.object_points, float)[keep]
        if warp is not None:  # the result's own board: bowed as it found (scenes.board_shape)
            P = P + np.column_stack([np.zeros((len(P), 2)), mrcal_warp_basis(P, grid) @ warp])
        uv = project(P, rvec, tvec, result.camera)
        out[name] = uv - np.asarray(v.image_points, float)[keep]
    return out


# --------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------


def detection_errors(observations, truth, tol_m: float = 1e-9) -> dict[str, np.ndarray]:
    """Observed minus true image points, matched by view name and object point.

    Parameters
    ----------
    observations : Observations
    truth : GroundTruth
    tol_m : float, metres
        Largest distance between an observed and a true object point that
        counts as the same board corner.

    Returns
    -------
    errors : dict of view name -> (N, 2) ndarray, pixels

    Raises
    ------
    ValueError
        An observed view or board point that the truth does not have.
    """
    true_views = {v.name: v for v in truth.views}
    out = {}
    for ov in observations.views:
        tv = true_views.get(ov.name)
        if tv is None:
            raise ValueError(f"observed view {ov.name!r} is not in the ground truth")
        obj_true = np.asarray(tv.object_points, float)
        obj = np.asarray(ov.object_points, float)
        if len(obj) == 0:
            out[ov.name] = np.zeros((0, 2))
            continue
        d = np.linalg.norm(obj[:, None, :] - obj_true[None, :, :], axis=2)
        idx = np.argmin(d, axis=1)
        far = d[np.arange(len(obj)), idx] > tol_m
        if np.any(far):
            i = int(np.argmax(far))
            raise ValueError(
                f"view {ov.name!r}: observed object point {i} {obj[i].tolist()} is not a board corner of the truth"
            )
        out[ov.name] = np.asarray(ov.image_points, float) - np.asarray(tv.image_points, float)[idx]
    return out


def detection_summary(errors: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Bias vector (mean error, pixels) and RMS of detection errors over all views."""
    arrs = [np.asarray(e, float).reshape(-1, 2) for e in errors.values()]
    e = np.concatenate(arrs) if arrs else np.zeros((0, 2))
    if len(e) == 0:
        return {"det_bias_u_px": math.nan, "det_bias_v_px": math.nan, "det_rms_px": math.nan, "det_points": 0}
    bias = e.mean(axis=0)
    return {
        "det_bias_u_px": float(bias[0]),
        "det_bias_v_px": float(bias[1]),
        "det_rms_px": float(np.sqrt(np.sum(e**2) / len(e))),
        "det_points": int(len(e)),
    }


# --------------------------------------------------------------------------
# All together
# --------------------------------------------------------------------------


def board_warp_of(result) -> np.ndarray | None:
    """(2,) ndarray, metres: the board bow a result found (``--board-warp``), or None."""
    bw = getattr(result, "board_warp", None)
    return None if not bw else np.asarray(bw["board_warp_m"], float).reshape(2)


def board_scores(result, truth) -> dict[str, float]:
    """The board's error of a result that fitted one (``board_warp_m``); empty otherwise.

    The true bow is mrcal's model fitted to the truth's ``board_points_m`` (exact
    for an mrcal-warped board, 0 for a flat one; :func:`scenes.board_shape.fit_mrcal_warp`).
    ``board_warp_{x,y}_err_m`` are estimate minus truth, ``board_warp_{x,y}_z`` the same in the
    result's reported standard deviations (when it has them).
    """
    warp = board_warp_of(result)
    if warp is None:
        return {}
    v0 = truth.views[0]
    true = fit_mrcal_warp(v0.object_points, v0.board_points_m)
    out = {}
    sd = result.board_warp.get("board_warp_stddev_m")
    for i, axis in enumerate("xy"):
        out[f"board_warp_{axis}_m"] = float(warp[i])
        out[f"board_warp_{axis}_err_m"] = float(warp[i] - true[i])
        if sd is not None and sd[i] > 0:
            out[f"board_warp_{axis}_z"] = float((warp[i] - true[i]) / sd[i])
    return out


def score_calibration(result, truth, field_cols: int = 64) -> dict[str, float]:
    """Every score of one calibration result against the truth, as a flat dict.

    Returns
    -------
    scores : dict
        :func:`parameter_errors`; ``proj_rms_px``, ``proj_max_px`` (the
        projection error field); ``proj_aligned_rms_px``, ``proj_aligned_max_px``
        and ``frame_rot_deg`` (the field after the best camera-frame rotation
        is taken out, and that rotation; :func:`aligned_field`);
        ``proj_meanpcam_rms_px`` (:func:`mean_pcam_field`), ``proj_std_px``
        (its prediction from the result's covariance,
        :func:`predicted_projection_std`) and ``proj_z2`` (their squared
        ratio), both only for a result with a covariance; ``rot_err_deg`` and ``trans_err_m`` (RMS over
        the matched views), ``rot_err_max_deg``, ``trans_err_max_m``;
        ``rms_reported_px`` (the calibrator's own RMS) and ``rms_true_px``
        (to the true corners); ``views_matched``.
    """
    out = parameter_errors(result.camera, truth.camera)
    field = projection_field(result.camera, truth.camera, field_cols)
    out["proj_rms_px"] = field.rms_px
    out["proj_max_px"] = field.max_px
    aligned, rvec = aligned_field(result.camera, truth.camera, field_cols)
    out["proj_aligned_rms_px"] = aligned.rms_px
    out["proj_aligned_max_px"] = aligned.max_px
    out["frame_rot_deg"] = float(np.degrees(np.linalg.norm(rvec)))
    # The projection uncertainty the calibration predicts, and the error it predicts (points at
    # infinity fixed in the board frames); proj_z2 = (measured / predicted)^2 averages 1 when honest.
    out["proj_meanpcam_rms_px"] = mean_pcam_field(result, truth, field_cols).rms_px
    std = predicted_projection_std(result, field_cols)
    if math.isfinite(std) and std > 0:  # only for a result with a covariance
        out["proj_std_px"] = std
        out["proj_z2"] = (out["proj_meanpcam_rms_px"] / std) ** 2
    poses = pose_errors(result, truth)
    if poses:
        rot = np.array([p[0] for p in poses.values()])
        tr = np.array([p[1] for p in poses.values()])
        out["rot_err_deg"] = float(np.sqrt(np.mean(rot**2)))
        out["rot_err_max_deg"] = float(rot.max())
        out["trans_err_m"] = float(np.sqrt(np.mean(tr**2)))
        out["trans_err_max_m"] = float(tr.max())
    else:
        for k in ("rot_err_deg", "rot_err_max_deg", "trans_err_m", "trans_err_max_m"):
            out[k] = math.nan
    out["views_matched"] = len(poses)
    out["rms_reported_px"] = float(result.rms)
    out["rms_true_px"] = rms_of(true_corner_residuals(result, truth).values())
    out.update(board_scores(result, truth))
    return out


def agreement(results: Sequence, truth, field_cols: int = 64) -> dict[tuple[str, str], float]:
    """Projection-field RMS difference between each pair of calibrations, pixels.

    Parameters
    ----------
    results : sequence of CalibrationResult
        Usually calibrations of the same observations by different methods.

    Returns
    -------
    agreement : dict of (method_a, method_b) -> RMS pixels, ``a`` before ``b`` in input order
    """
    out = {}
    for a, b in itertools.combinations(results, 2):
        out[(a.method, b.method)] = field_difference_rms(a.camera, b.camera, truth.camera, field_cols)
    return out


def truth_as_calibration(truth, method: str = "truth"):
    """The truth shaped as a calibration result (true camera and poses, zero RMS).

    Scoring it gives exactly zero errors; tests and reports use it as the
    reference row.
    """
    from calib.model import Model
    from calib.result import CalibrationResult

    names = [v.name for v in truth.views]
    return CalibrationResult(
        method=method,
        model=Model(lens=truth.camera.model),
        camera=truth.camera,
        rms=0.0,
        view_names=names,
        rvecs=[np.asarray(v.rvec, float).reshape(3) for v in truth.views],
        tvecs=[np.asarray(v.tvec, float).reshape(3) for v in truth.views],
        per_view_rms=np.zeros(len(names)),
        message="the ground truth itself",
    )
