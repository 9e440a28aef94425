"""``calibrate(...)``: Zhang's method from correspondences to a :class:`~calib.result.CalibrationResult`.

The stages, each in its own module and each inspectable in ``result.stages``
(Z. Zhang, "A Flexible New Technique for Camera Calibration", Microsoft
Research technical report MSR-TR-98-71, 1998, updated 2008):

1. :mod:`calib.zhang.homography` -- a homography per view (Section 2.2, Appendix A);
2. :mod:`calib.zhang.closed_form` -- the intrinsics in closed form from the
   constraints ``h1^T B h2 = 0``, ``h1^T B h1 = h2^T B h2`` (Sections 2.3, 3.1, Appendix B);
3. :mod:`calib.zhang.extrinsics` -- each view's pose from ``K^-1 H`` (Section 3.1, Appendix C);
4. :mod:`calib.zhang.distortion_init` -- a linear estimate of the radial terms (Section 3.3);
5. :mod:`calib.zhang.problem` and :mod:`calib.zhang.lm` -- maximum likelihood:
   the reprojection error as a problem of its own (residuals and per-view
   blocks of the normal equations, analytic Jacobians of
   :mod:`calib.zhang.jacobians`), minimised by Levenberg-Marquardt with the
   Schur complement over the per-view 6 x 6 blocks (Sections 3.2, 3.3);
6. outputs: K, distortion (OpenCV's order), poses, RMS (OpenCV's definition),
   per-view RMS, the covariance of every parameter and the standard
   deviations (below), the stopping rule, the cost per iteration.

Standard deviations (the same as ``cv2.calibrateCameraExtended``)
------------------------------------------------------------------
With ``n_free`` free parameters in all (the free intrinsics *and* 6 per view)
and ``N`` points::

    sigma^2 = F / (2 N - n_free)                      (unbiased residual variance, px^2)
    Cov     = sigma^2 (J^T J)^-1                      (over all free parameters)
    stddev_i = sqrt(Cov_ii)

at the optimum. OpenCV computes exactly this (``calibrateCameraInternal``:
``sigma2 = norm(allErrors)^2 / (2 * total - nparams_nz)`` and the inverse of
``J^T J`` restricted to the free parameters, extrinsics included; Hartley &
Zisserman 2004, Section 5.1.3). The intrinsic block of ``(J^T J)^-1`` is the
inverse of the Schur complement (:func:`calib.solve.arrow.arrow_inverse`). With
``fix_aspect``, ``fx = a fy`` and its standard deviation is ``a`` times that of ``fy``.
The whole covariance (intrinsics and all poses, factored in ``O(V)``
numbers) is ``result.covariance`` (:class:`calib.covariance.ParameterCovariance`):
what :func:`calib.uncertainty.projection.projection_stdev` propagates to pixels.

Model options
-------------
``skew`` (estimate ``K[0, 1]``, else 0), ``radial`` (0-3 coefficients
``k1..k3``; the others are 0), ``tangential`` (``p1, p2``, else 0),
``fix_aspect`` (``fx = aspect_ratio * fy``), ``fix_principal_point``
(``(cx, cy) = principal_point``, by default the image centre
``((w - 1) / 2, (h - 1) / 2)`` in the pixel convention of
:mod:`scenes.conventions`, as OpenCV does).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from calib.covariance import ParameterCovariance
from calib.model import Model, ModelError, Supports
from calib.result import CalibrationResult
from calib.zhang.closed_form import check_normals_not_parallel, ill_conditioned, initial_intrinsics
from calib.zhang.distortion_init import initial_radial
from calib.errors import CalibrationError
from calib.zhang.extrinsics import poses_from_homographies
from calib.zhang.homography import estimate_homographies
from calib.zhang.inputs import PackedViews, pack_views
from calib.zhang.lm import LMResult, levenberg_marquardt
from calib.zhang.problem import ParameterMap, ReprojectionProblem
from calib.zhang.weights import unwhiten_residuals, with_covariances
from scenes.camera import Camera
from scenes.conventions import PARAM_NAMES
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix

#: Every model flag is supported.
SUPPORTS = Supports()


def calibrate(
    object_points: Sequence[np.ndarray],
    image_points: Sequence[np.ndarray],
    image_size,
    *,
    skew: bool = False,
    radial: int = 3,
    tangential: bool = True,
    fix_aspect: bool = False,
    fix_principal_point: bool = False,
    aspect_ratio: float = 1.0,
    principal_point=None,
    max_iter: int = 100,
    ftol: float = 1e-15,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    view_names: Sequence[str] | None = None,
    point_covariances: Sequence[np.ndarray] | None = None,
) -> CalibrationResult:
    """Calibrate a camera from views of a planar target by Zhang's method.

    Shaped like ``cv2.calibrateCamera``, so either can be swapped for the other.

    Parameters
    ----------
    object_points : list of (N_i, 3) or (N_i, 2) array_like
        Board points per view on the plane z = 0 (metres, or any unit: the
        translations come out in it).
    image_points : list of (N_i, 2) array_like, pixels
        Where each board point was seen (:mod:`scenes.conventions`).
    image_size : (int, int)
        ``(width, height)``, pixels.
    skew : bool
        Estimate ``K[0, 1]`` (Zhang's gamma); otherwise it is 0.
    radial : int
        Number of radial coefficients, 0-3 (``k1``, ``k2``, ``k3``).
    tangential : bool
        Estimate ``p1, p2``; otherwise they are 0.
    fix_aspect : bool
        Hold ``fx / fy = aspect_ratio``.
    fix_principal_point : bool
        Hold ``(cx, cy) = principal_point``.
    aspect_ratio : float
        ``fx / fy`` when ``fix_aspect``.
    principal_point : (2,) array_like, pixels, optional
        When ``fix_principal_point``; default ``((w - 1) / 2, (h - 1) / 2)``.
    max_iter : int
        Levenberg-Marquardt iterations at most (accepted steps; the refused
        trials of an iteration do not count, see :mod:`calib.zhang.lm`).
    ftol, xtol, gtol : float
        Stopping tolerances; the rules are in :mod:`calib.zhang.lm`.
    view_names : list of str, optional
    point_covariances : list of (N_i, 2, 2) array_like, pixels^2, optional
        Each image point's covariance (a detector's, e.g. ``refine``): the
        refinement then minimises ``sum e^T C^-1 e`` (:mod:`calib.zhang.weights`)
        and the covariance of the result follows the whitened residuals
        (``sigma`` unitless, 1 when the covariances are right). The closed-form
        stages stay unweighted; ``rms`` stays in pixels.

    Returns
    -------
    CalibrationResult
        ``method = "zhang"``; ``covariance`` holds the covariance of every
        parameter; ``stages`` holds the homographies, the closed-form K, the
        initial distortion and poses, and the per-view pose standard
        deviations (``"pose_stddev"``, (V, 6): rvec radians, t board units).

    Raises
    ------
    CalibrationError
        Bad input, with the reason (:data:`calib.errors.REASONS`) and the view.
    """
    model = _model(skew, radial, tangential, fix_aspect, fix_principal_point)
    _check_options(aspect_ratio, max_iter)
    views = with_covariances(pack_views(object_points, image_points, image_size, view_names), point_covariances)
    params = ParameterMap(model, aspect_ratio=aspect_ratio,
                          principal_point=_principal_point(model, principal_point, views.image_size))
    full0, poses0, stages = initial_estimate(views, model, params)        # stages 1-4
    problem = ReprojectionProblem(views, params)                          # stage 5: the ML problem
    _check_enough_residuals(problem, views)
    lm = levenberg_marquardt(problem, params.free(full0), poses0,         # ... and its minimum
                             max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)
    _check_fallback_refined(lm, params, views, stages)
    return _result(views, model, params, lm, stages)


def initial_estimate(views: PackedViews, model: Model, params: ParameterMap):
    """Stages 1-4: homographies, closed-form K, poses, linear radial distortion.

    Returns
    -------
    full0 : (10,) ndarray
        Initial intrinsics in the order of :data:`scenes.conventions.PARAM_NAMES`, on the model.
    poses0 : (V, 6) ndarray
    stages : dict
    """
    aspect = params.aspect_ratio
    H, dlt_sv = estimate_homographies(views.board_xy, views.uv_px, views.mask)
    # the full closed form, or the constrained one when that fails (cf.fallback says why)
    cf = initial_intrinsics(H, views.image_size, skew=model.skew, principal_point=params.principal_point,
                            aspect=aspect, names=views.names)
    # Put K on the model (e.g. with skew estimated and a fixed aspect, the closed form cannot impose fx = a fy).
    K = cf.K
    full = np.zeros(10)
    full[:5] = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    if model.fix_aspect:
        f = np.sqrt(full[0] * full[1] / aspect)
        full[0], full[1] = aspect * f, f
    full = params.full(params.free(full))
    K_model = np.array([[full[0], full[4], full[2]], [0.0, full[1], full[3]], [0.0, 0.0, 1.0]])
    R, rvecs, t = poses_from_homographies(K_model, H)
    # Zhang's linear estimate of his two radial terms (k1, k2); k3, not in Zhang's model, starts at
    # 0: its linear estimate is badly conditioned (strongly correlated with k2) and starts LM worse.
    k_rad = initial_radial(K_model, R, t, views.board_xy, views.uv_px, views.mask, min(model.radial, 2))
    full[5:5 + len(k_rad)] = k_rad
    stages = {
        "closed_form_failure": cf.failure,  # popped by _check_fallback_refined
        "homographies": [Hi for Hi in H],
        "dlt_singular_values": dlt_sv,
        "K_closed_form": cf.K,
        "b_closed_form": cf.b,
        "closed_form_singular_values": cf.singular_values,
        "closed_form_fallback": cf.fallback,
        "K_initial": K_model,
        "dist_initial": full[5:].copy(),  # (k1, k2, p1, p2, k3)
        "rvecs_initial": rvecs.copy(),
        "tvecs_initial": t.copy(),
    }
    return full, np.concatenate([rvecs, t], axis=1), stages


# --------------------------------------------------------------------------
# The pieces calibrate() calls, in its order
# --------------------------------------------------------------------------


def _model(skew, radial, tangential, fix_aspect, fix_principal_point) -> Model:
    try:
        return Model(skew=skew, radial=radial, tangential=tangential, fix_aspect=fix_aspect,
                     fix_principal_point=fix_principal_point)
    except ModelError as exc:
        raise CalibrationError("bad_option", str(exc).replace("model.", "", 1)) from None


def _check_options(aspect_ratio, max_iter) -> None:
    if not (np.isfinite(aspect_ratio) and aspect_ratio > 0):
        raise CalibrationError("bad_option", f"aspect_ratio must be a positive number (fx / fy), got {aspect_ratio!r}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise CalibrationError("bad_option", f"max_iter must be a non-negative integer, got {max_iter!r}")


def _principal_point(model: Model, principal_point, image_size):
    """The fixed principal point (default the image centre, :mod:`scenes.conventions`), or None."""
    if not model.fix_principal_point:
        return None
    w, h = image_size
    pp = (0.5 * (w - 1), 0.5 * (h - 1)) if principal_point is None else tuple(map(float, principal_point))
    if len(pp) != 2 or not np.all(np.isfinite(pp)):
        raise CalibrationError("bad_option", f"principal_point must be two finite pixel coordinates, got {principal_point!r}")
    return pp


def _check_enough_residuals(problem: ReprojectionProblem, views: PackedViews) -> None:
    if problem.n_free >= 2 * views.n_points:
        raise CalibrationError(
            "too_few_points",
            f"{problem.n_free} free parameters but only {2 * views.n_points} residuals (2 per point); "
            "add points or views",
        )


def _check_fallback_refined(lm: LMResult, params: ParameterMap, views: PackedViews, stages: dict) -> None:
    """Refuse with the full closed form's error when the refinement from the constrained start did not give a camera.

    The constrained closed form (:func:`calib.zhang.closed_form.initial_intrinsics`)
    is only a start; when the full one failed, the refinement must converge to
    a camera with positive focal lengths and its principal point in the image
    (wrong correspondences, for example, give neither), or there is no answer.
    """
    failure = stages.pop("closed_form_failure", None)
    if failure is None:
        return
    full = params.full(lm.g)
    K = np.array([[full[0], full[4], full[2]], [0.0, full[1], full[3]], [0.0, 0.0, 1.0]])
    bad = "" if lm.converged else f"it did not converge ({lm.message})"
    bad = bad or ill_conditioned(K, views.image_size).replace("the closed form", "it")
    if bad:
        raise CalibrationError(failure.reason, f"{failure}; refining from the constrained closed form (principal "
                                               f"point at the image centre, no skew) gave no camera either: {bad}")
    # The up-front check of parallel boards saw them through homographies bent by the lens; the refined poses
    # see them without it. Boards parallel to the image or to each other leave the focal length to the noise.
    normals = np.stack([rvec_to_matrix(p[:3])[:, 2] for p in lm.poses])
    check_normals_not_parallel(normals, views.names, why="refined from the constrained closed form (the full one "
                                                         f"failed: {failure.reason}), ")


def _fallback_note(why: str) -> str:
    """The start of ``message`` when the constrained closed form started the refinement (``""`` otherwise)."""
    if not why:
        return ""
    return (f"closed form: {why}; started instead from the constrained closed form (principal point at the image "
            "centre, no skew, fx and fy from the homographies, as OpenCV's initIntrinsicParams2D) and refined "
            "every parameter of the model. ")


def _result(views: PackedViews, model: Model, params: ParameterMap, lm: LMResult, stages: dict) -> CalibrationResult:
    """Outputs: the camera, RMS as OpenCV defines it, per-view RMS, the covariance and OpenCV's standard deviations."""
    e_px = lm.residuals if views.whiten is None else unwhiten_residuals(lm.residuals, views.whiten)
    e2 = e_px * e_px
    per_view = np.sqrt(e2.sum(axis=1) / views.counts)
    rms = float(np.sqrt(e2.sum() / views.n_points))
    dof = 2 * views.n_points - (len(params.names) + 6 * views.n_views)
    covariance, stddev = None, {}
    pose_sd = np.full((views.n_views, 6), np.nan)
    try:
        if lm.blocks is None:
            raise np.linalg.LinAlgError("no Jacobian at a finite point")
        covariance = ParameterCovariance.from_normal_blocks(lm.blocks.U, lm.blocks.W, lm.blocks.Vb, params.A,
                                                            np.sqrt(lm.cost / dof), dof,
                                                            "unbiased" if views.whiten is None else "whitened",
                                                            observed_px=views.uv_px[views.mask > 0])
        sd = covariance.stddev()
        stddev = {n: sd.get(n, 0.0) for n in PARAM_NAMES if n in params.names or (n == "fx" and model.fix_aspect)}
        pose_sd = np.sqrt(np.maximum(covariance.pose_variances(), 0.0))
    except np.linalg.LinAlgError:
        stages["covariance_error"] = "J^T J is singular at the optimum: the parameters are not all determined"
    stages["pose_stddev"] = pose_sd
    stages["evaluations"] = lm.evaluations
    try:
        camera = Camera.from_vector(views.image_size, params.full(lm.g))
    except InputError as exc:  # only if the optimiser diverged to something that is not a camera
        raise CalibrationError("degenerate_views", f"the optimisation did not give a valid camera ({exc})") from None
    return CalibrationResult(
        method="zhang",
        model=model,
        camera=camera,
        rms=rms,
        view_names=list(views.names),
        rvecs=[p[:3].copy() for p in lm.poses],
        tvecs=[p[3:].copy() for p in lm.poses],
        per_view_rms=per_view,
        stddev=stddev,
        iterations=lm.iterations,
        converged=lm.converged,
        message=_fallback_note(stages.get("closed_form_fallback", "")) + lm.message,
        cost_history=lm.cost_history,
        stages=stages,
        covariance=covariance,
    )
