"""``calibrate(...)``: Zhang's method from correspondences to a :class:`~calib.result.CalibrationResult`.

The stages, each in its own module, each kept in a frozen record (:func:`calibrate_stages`,
:class:`StageRecord`, what ``zhangbench explain`` reads) and inspectable in ``result.stages``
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

import dataclasses
from typing import Sequence

import numpy as np

from calib.covariance import ParameterCovariance
from calib.model import ALL_LENSES, Model, ModelError, Supports
from calib.result import CalibrationResult
from calib.zhang import board_warp as bw
from calib.zhang.closed_form import (ClosedForm, check_normals_not_parallel, conditioning, constraint_matrix,
                                     ill_conditioned, initial_intrinsics, unknowns)
from calib.zhang.distortion_init import initial_radial
from calib.errors import CalibrationError
from calib.zhang.extrinsics import poses_from_homographies
from calib.zhang.fisheye_init import fisheye_initial_estimate
from calib.zhang.homography import estimate_homographies
from calib.zhang.inputs import PackedViews, pack_views
from calib.zhang.jacobians import COEFF0, CX, CY, FX, FY, SKEW
from calib.zhang.lm import LMResult, levenberg_marquardt
from calib.zhang.problem import ParameterMap, ReprojectionProblem
from calib.zhang.weights import unwhiten_residuals, with_covariances
from scenes.camera import Camera
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix

#: Default iteration limit per lens. The rational and thin-prism models have a long, flat valley
#: (numerator and denominator terms trade against each other): on 20 views of the default pose set
#: with 0.2 px noise the rational fit needs 430 iterations to reach OpenCV's minimum (RMS equal to
#: 1e-14 px), and stops 3e-4 px above it at 100.
MAX_ITER = {"brown_conrady": 100, "rational": 1000, "thin_prism": 1000, "fisheye": 100}

#: Every model flag, every lens model and the board's bow are supported.
SUPPORTS = Supports(lenses=ALL_LENSES, board_warp=None)


def calibrate(
    object_points: Sequence[np.ndarray],
    image_points: Sequence[np.ndarray],
    image_size,
    *,
    skew: bool = False,
    radial: int | None = None,
    tangential: bool | None = None,
    fix_aspect: bool = False,
    fix_principal_point: bool = False,
    lens: str = "brown_conrady",
    aspect_ratio: float = 1.0,
    principal_point=None,
    board_warp: bool = False,
    max_iter: int | None = None,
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
        translations come out in it), or a built board's points with small
        heights (within :data:`calib.zhang.inputs.BUILT_TOL` of the board's
        extent), which the maximum-likelihood stage takes.
    image_points : list of (N_i, 2) array_like, pixels
        Where each board point was seen (:mod:`scenes.conventions`).
    image_size : (int, int)
        ``(width, height)``, pixels.
    skew : bool
        Estimate ``K[0, 1]`` (Zhang's gamma); otherwise it is 0.
    radial : int, optional
        Number of the lens's radial coefficients estimated, in order (brown_conrady
        ``k1 k2 k3``: 0-3; rational and thin_prism ``k1 .. k6``: 0-6; fisheye
        ``k1 .. k4``: 0-4); default all.
    tangential : bool, optional
        Estimate ``p1, p2``; otherwise they are 0 (default: where the lens has them).
    fix_aspect : bool
        Hold ``fx / fy = aspect_ratio``.
    fix_principal_point : bool
        Hold ``(cx, cy) = principal_point``.
    lens : str
        The lens model, a key of :data:`scenes.lenses.LENSES`. A fisheye starts
        from :mod:`calib.zhang.fisheye_init` (an equidistant initialisation).
    aspect_ratio : float
        ``fx / fy`` when ``fix_aspect``.
    principal_point : (2,) array_like, pixels, optional
        When ``fix_principal_point``; default ``((w - 1) / 2, (h - 1) / 2)``.
    board_warp : bool
        Also fit the board's bow, mrcal's two ``calobject_warp`` parameters
        (:mod:`calib.zhang.board_warp`); the result then carries ``board_warp``.
    max_iter : int, optional
        Levenberg-Marquardt iterations at most (accepted steps; the refused
        trials of an iteration do not count, see :mod:`calib.zhang.lm`);
        default :data:`MAX_ITER` of the lens.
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
    record = calibrate_stages(object_points, image_points, image_size, skew=skew, radial=radial,
                              tangential=tangential, fix_aspect=fix_aspect, fix_principal_point=fix_principal_point,
                              lens=lens, aspect_ratio=aspect_ratio, principal_point=principal_point,
                              board_warp=board_warp, max_iter=max_iter,
                              ftol=ftol, xtol=xtol, gtol=gtol, view_names=view_names,
                              point_covariances=point_covariances)
    if record.error is not None:
        raise record.error
    return record.refined


def calibrate_stages(object_points, image_points, image_size, *, skew=False, radial=None, tangential=None,
                     fix_aspect=False, fix_principal_point=False, lens="brown_conrady", aspect_ratio=1.0,
                     principal_point=None, board_warp=False, max_iter=None, ftol=1e-15, xtol=1e-10, gtol=1e-10,
                     view_names=None,
                     point_covariances=None) -> StageRecord:
    """Zhang's method stage by stage, as :func:`calibrate`, keeping every stage's :class:`StageRecord`.

    Parameters as :func:`calibrate`. A stage that refuses ends the record:
    ``refused_at`` names it, ``error`` is the refusal :func:`calibrate` raises,
    the later stages are None. What ``zhangbench explain`` shows
    (:mod:`benchmarks.lessons.walk`) is read from this record.

    Raises
    ------
    CalibrationError
        Bad options or input (before stage 1).
    """
    model = _model(skew, radial, tangential, fix_aspect, fix_principal_point, lens, board_warp)
    max_iter = MAX_ITER.get(model.lens, MAX_ITER["brown_conrady"]) if max_iter is None else max_iter
    _check_options(aspect_ratio, max_iter)
    if board_warp and point_covariances is not None:
        raise CalibrationError("bad_option", "board_warp does not take per-corner covariances (its problem, "
                               "calib.zhang.board_warp, weighs every corner alike)")
    views = with_covariances(pack_views(object_points, image_points, image_size, view_names), point_covariances)
    params = ParameterMap(model, aspect_ratio=aspect_ratio,
                          principal_point=_principal_point(model, principal_point, views.image_size))
    hom = homographies_stage(views)                                        # 1. Section 2.2, Appendix A
    if model.lens_model.family == "angle":                                 # a fisheye: Zhang's closed form
        return _refined_record(StageRecord(views, hom, None, equidistant=equidistant_stage(views, model, params)),
                               model, params, max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)
    closed = closed_form_stage(hom, views, model, params)                  # 2. Sections 2.3, 3.1, Appendix B
    if closed.error is not None:
        if model.lens != "brown_conrady" and closed.error.reason == "not_positive_definite":
            eq = equidistant_stage(views, model, params, refused=closed.error)   # a wide lens's raw points
            return _refined_record(StageRecord(views, hom, closed, equidistant=eq), model, params,
                                   max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)
        return StageRecord(views, hom, closed, refused_at="closed_form", error=closed.error)
    ext = extrinsics_stage(closed.K_model, hom)                            # 3. Section 3.1, Appendix C
    dist = distortion_init_stage(closed.K_model, ext, views, model, params)        # 4. Section 3.3
    return _refined_record(StageRecord(views, hom, closed, ext, dist),    # 5. Sections 3.2, 3.3
                           model, params, max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)


def _refined_record(record: StageRecord, model: Model, params: ParameterMap, **tolerances) -> StageRecord:
    """``record`` with stage 5 (:func:`refine`), or with its refusal."""
    try:
        refined = refine(record, model, params, **tolerances)
    except CalibrationError as exc:
        return dataclasses.replace(record, refused_at="refined", error=exc)
    return dataclasses.replace(record, refined=refined)


# --------------------------------------------------------------------------
# The record: one frozen dataclass per stage
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class HomographyStage:
    """Stage 1: a homography per view (:func:`calib.zhang.homography.estimate_homographies`).

    Attributes
    ----------
    H : (V, 3, 3) ndarray
        Board -> pixels after the geometric refinement, ``H[2, 2] = 1`` where possible.
    dlt_singular_values : (V, 9) ndarray
        Of the normalised DLT's matrix ``L``.
    H_dlt : (V, 3, 3) ndarray
        The normalised DLT's homography (denormalised, unscaled), before the refinement.
    T_board, T_image : (V, 3, 3) ndarray
        The normalising transforms of the board and image points.
    """

    H: np.ndarray
    dlt_singular_values: np.ndarray
    H_dlt: np.ndarray
    T_board: np.ndarray
    T_image: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ClosedFormStage:
    """Stage 2: the intrinsics in closed form (:func:`calib.zhang.closed_form.initial_intrinsics`).

    Attributes
    ----------
    N : (3, 3) ndarray
        The conditioning of the model's full closed form (:func:`~calib.zhang.closed_form.conditioning`).
    V : (2 V, 6) ndarray
        Its constraints ``V b = 0`` on the conditioned homographies ``N H``.
    P : (6, m) ndarray
        The model's unknowns, ``b = P c`` (:func:`~calib.zhang.closed_form.unknowns`).
    VP_singular_values : (m,) ndarray
        Of ``V P``, descending.
    result : ClosedForm or None
        ``K``, ``b`` and ``fallback`` (why the constrained closed form was
        used, ``""`` if not); None when the stage refused.
    K_model : (3, 3) ndarray or None
        ``result.K`` put on the model (fixed aspect, principal point, no skew): where stage 3 starts.
    error : CalibrationError or None
        The refusal.
    """

    N: np.ndarray
    V: np.ndarray
    P: np.ndarray
    VP_singular_values: np.ndarray
    result: ClosedForm | None = None
    K_model: np.ndarray | None = None
    error: CalibrationError | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class ExtrinsicsStage:
    """Stage 3: each view's pose from ``K^-1 H`` (:func:`calib.zhang.extrinsics.poses_from_homographies`).

    Attributes
    ----------
    R_cam_board : (V, 3, 3) ndarray
        The nearest rotations to ``Q``.
    rvecs : (V, 3) ndarray, radians
    tvecs : (V, 3) ndarray
        Board units.
    Q : (V, 3, 3) ndarray
        ``[r1 r2 r1 x r2]`` before the nearest rotation.
    """

    R_cam_board: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    Q: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class DistortionInitStage:
    """Stage 4: Zhang's linear estimate of the radial terms (:func:`calib.zhang.distortion_init.initial_radial`).

    Attributes
    ----------
    n_radial : int
        How many were estimated (``k1``, ``k2``: at most 2; ``k3`` starts at 0).
    dist : (n,) ndarray
        The lens's coefficients in the table's order (:mod:`scenes.lenses`), the
        start of the refinement.
    """

    n_radial: int
    dist: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class EquidistantStage:
    """Stages 2-4 for a fisheye (or a wide lens the closed form refused): :mod:`calib.zhang.fisheye_init`.

    Attributes
    ----------
    full0 : (5 + n,) ndarray
        The start: intrinsics in the order of the lens's ``param_names``, on the model.
    poses0 : (V, 6) ndarray
        rvec (radians) and t (board units) per view.
    stages : dict
        What ``result.stages`` shows of it (``initialisation`` says which start and why).
    """

    full0: np.ndarray
    poses0: np.ndarray
    stages: dict


@dataclasses.dataclass(frozen=True, eq=False)
class StageRecord:
    """Every stage of one run of :func:`calibrate_stages`, in the paper's order.

    Attributes
    ----------
    views : PackedViews
    homographies : HomographyStage
    closed_form : ClosedFormStage or None
        None for a fisheye, whose raw points the closed form does not apply to.
    extrinsics : ExtrinsicsStage or None
    distortion_init : DistortionInitStage or None
    equidistant : EquidistantStage or None
        The start instead of stages 2-4, for a fisheye or a wide lens the closed form refused.
    refined : CalibrationResult or None
        Stage 5, maximum likelihood, and the outputs.
    refused_at : str
        ``""``, ``"closed_form"`` or ``"refined"``: the stage that refused.
    error : CalibrationError or None
    """

    views: PackedViews
    homographies: HomographyStage
    closed_form: ClosedFormStage | None
    extrinsics: ExtrinsicsStage | None = None
    distortion_init: DistortionInitStage | None = None
    refined: CalibrationResult | None = None
    refused_at: str = ""
    error: CalibrationError | None = None
    equidistant: EquidistantStage | None = None


# --------------------------------------------------------------------------
# The stages
# --------------------------------------------------------------------------


def homographies_stage(views: PackedViews) -> HomographyStage:
    """Stage 1: the normalised DLT and its geometric refinement, per view."""
    H, dlt_sv, (H_dlt, T_board, T_image) = estimate_homographies(views.board_xy, views.uv_px, views.mask,
                                                                 with_dlt=True)
    return HomographyStage(H, dlt_sv, H_dlt, T_board, T_image)


def closed_form_stage(hom: HomographyStage, views: PackedViews, model: Model, params: ParameterMap) -> ClosedFormStage:
    """Stage 2: the full closed form, or the constrained one when that fails (``result.fallback`` says why)."""
    aspect = params.aspect_ratio
    N = conditioning(views.image_size, params.principal_point)
    Vm = constraint_matrix(N @ hom.H)
    P = unknowns(model.skew, params.principal_point is not None, aspect)
    try:
        cf = initial_intrinsics(hom.H, views.image_size, skew=model.skew, principal_point=params.principal_point,
                                aspect=aspect, names=views.names)
    except CalibrationError as exc:
        return ClosedFormStage(N, Vm, P, np.linalg.svd(Vm @ P, compute_uv=False), error=exc)
    sv = np.linalg.svd(Vm @ P, compute_uv=False) if cf.fallback else cf.singular_values
    # Put K on the model (e.g. with skew estimated and a fixed aspect, the closed form cannot impose fx = a fy).
    K = cf.K
    full = np.zeros(params.n_full)
    full[[FX, FY, CX, CY, SKEW]] = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    if model.fix_aspect:
        f = np.sqrt(full[FX] * full[FY] / aspect)
        full[FX], full[FY] = aspect * f, f
    full = params.full(params.free(full))
    K_model = np.array([[full[FX], full[SKEW], full[CX]], [0.0, full[FY], full[CY]], [0.0, 0.0, 1.0]])
    return ClosedFormStage(N, Vm, P, sv, cf, K_model)


def extrinsics_stage(K: np.ndarray, hom: HomographyStage) -> ExtrinsicsStage:
    """Stage 3: ``[r1 r2 t] = lambda K^-1 H``, ``r3 = r1 x r2``, then the nearest rotation."""
    return ExtrinsicsStage(*poses_from_homographies(K, hom.H, return_unorthonormal=True))


def distortion_init_stage(K: np.ndarray, ext: ExtrinsicsStage, views: PackedViews, model: Model,
                          params: ParameterMap) -> DistortionInitStage:
    """Stage 4: Zhang's linear estimate of his two radial terms (k1, k2).

    k3 (and a rational lens's k4..k6), not in Zhang's model, start at 0: k3's
    linear estimate is badly conditioned (strongly correlated with k2) and
    starts LM worse.
    """
    n_rad = min(model.radial, 2)
    k_rad = initial_radial(K, ext.R_cam_board, ext.tvecs, views.board_xy, views.uv_px, views.mask, n_rad)
    dist = np.zeros(params.lens.n_coeffs)
    for name, value in zip(params.lens.radial, k_rad):
        dist[params.lens.index(name) - COEFF0] = value
    return DistortionInitStage(n_rad, dist)


def equidistant_stage(views: PackedViews, model: Model, params: ParameterMap,
                      refused: CalibrationError | None = None) -> EquidistantStage:
    """Stages 2-4 for a fisheye: the equidistant initialisation (:mod:`calib.zhang.fisheye_init`).

    Also the start of a rational or thin-prism lens whose raw points the closed
    form ``refused`` (B not positive definite: a wide lens's distortion), with
    its coefficients at 0; ``stages["initialisation"]`` says so. Brown-Conrady
    keeps the refusal (the degeneracy lessons and studies rely on it).
    """
    full0, poses0, stages = fisheye_initial_estimate(views, model, params)
    if refused is not None:
        stages["initialisation"] = ("Zhang's closed form refused the raw points (B not positive definite), so: "
                                    + stages["initialisation"].replace("; k1..k4 by linear least squares on "
                                                                       "theta_d - theta", "; coefficients at 0"))
    return EquidistantStage(full0, poses0, stages)


def refine(record: StageRecord, model: Model, params: ParameterMap, *, max_iter: int, ftol: float, xtol: float,
           gtol: float) -> CalibrationResult:
    """Stage 5: maximum likelihood from stages 1-4 (Levenberg-Marquardt on the reprojection error), and the outputs."""
    views, closed, ext, eq = record.views, record.closed_form, record.extrinsics, record.equidistant
    if eq is not None:
        full0, poses0 = eq.full0, eq.poses0
    else:
        K = closed.K_model
        full0 = np.zeros(params.n_full)
        full0[[FX, FY, CX, CY, SKEW]] = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
        full0[COEFF0:] = record.distortion_init.dist
        poses0 = np.concatenate([ext.rvecs, ext.tvecs], axis=1)
    problem = ReprojectionProblem(views, params)                          # the ML problem
    _check_enough_residuals(problem, views, extra=2 if model.board_warp else 0)
    if model.board_warp:                                                  # ... with the board's bow
        return _warped_result(views, model, params, full0, poses0, _stages(record),
                              max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)
    lm = levenberg_marquardt(problem, params.free(full0), poses0,         # ... and its minimum
                             max_iter=max_iter, ftol=ftol, xtol=xtol, gtol=gtol)
    _check_fallback_refined(lm, params, views, None if eq is not None else closed.result.failure)
    return _result(views, model, params, lm, _stages(record))


def _stages(record: StageRecord) -> dict:
    """``result.stages`` of stages 1-4 (:class:`~calib.result.CalibrationResult`)."""
    if record.equidistant is not None:
        return dict(record.equidistant.stages)
    hom, cf, ext = record.homographies, record.closed_form.result, record.extrinsics
    return {
        "homographies": [Hi for Hi in hom.H],
        "dlt_singular_values": hom.dlt_singular_values,
        "K_closed_form": cf.K,
        "b_closed_form": cf.b,
        "closed_form_singular_values": cf.singular_values,
        "closed_form_fallback": cf.fallback,
        "initialisation": "Zhang's closed form on all points (Sections 3.1, 3.3)",
        "K_initial": record.closed_form.K_model,
        "dist_initial": record.distortion_init.dist.copy(),  # the lens coefficients, in the table's order
        "rvecs_initial": ext.rvecs.copy(),
        "tvecs_initial": ext.tvecs.copy(),
    }


# --------------------------------------------------------------------------
# The pieces calibrate() calls, in its order
# --------------------------------------------------------------------------


def _model(skew, radial, tangential, fix_aspect, fix_principal_point, lens, board_warp=False) -> Model:
    try:
        return Model(skew=skew, radial=radial, tangential=tangential, fix_aspect=fix_aspect,
                     fix_principal_point=fix_principal_point, lens=lens, board_warp=board_warp)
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


def _check_enough_residuals(problem: ReprojectionProblem, views: PackedViews, extra: int = 0) -> None:
    if problem.n_free + extra >= 2 * views.n_points:
        raise CalibrationError(
            "too_few_points",
            f"{problem.n_free + extra} free parameters but only {2 * views.n_points} residuals (2 per point); "
            "add points or views",
        )


def _warped_result(views: PackedViews, model: Model, params: ParameterMap, full0, poses0, stages, **lm_options):
    """Stage 5 with the board's bow (:mod:`calib.zhang.board_warp`), and its outputs."""
    lm, warp = bw.refine_with_warp(views, params, params.free(full0), poses0, **lm_options)
    result = _result(views, model, params, lm, stages)
    dof = 2 * views.n_points - warp["n_free"]
    result.board_warp = {"board_warp_m": warp["board_warp_m"]}
    if warp["blocks_full"] is None or dof <= 0:
        return result
    try:
        cov, cov_w = bw.marginal_covariance(warp, params, np.sqrt(lm.cost / dof), dof,
                                            views.uv_px[views.mask > 0])
    except np.linalg.LinAlgError:
        stages["covariance_error"] = "J^T J is singular at the optimum: the board's bow is not determined"
        return result
    result.covariance = cov
    result.stddev = bw.intrinsic_stddev(cov, params, model.fix_aspect)
    result.board_warp.update(board_warp_stddev_m=np.sqrt(np.maximum(np.diag(cov_w), 0.0)),
                             board_warp_covariance_m2=cov_w)
    stages["pose_stddev"] = np.sqrt(np.maximum(cov.pose_variances(), 0.0))
    return result


def _check_fallback_refined(lm: LMResult, params: ParameterMap, views: PackedViews,
                            failure: CalibrationError | None) -> None:
    """Refuse with the full closed form's error when the refinement from the constrained start did not give a camera.

    The constrained closed form (:func:`calib.zhang.closed_form.initial_intrinsics`)
    is only a start; when the full one failed, the refinement must converge to
    a camera with positive focal lengths and its principal point in the image
    (wrong correspondences, for example, give neither), or there is no answer.
    """
    if failure is None:
        return
    full = params.full(lm.g)
    K = np.array([[full[FX], full[SKEW], full[CX]], [0.0, full[FY], full[CY]], [0.0, 0.0, 1.0]])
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
                                                            observed_px=views.uv_px[views.mask > 0],
                                                            params=model.param_names)
        sd = covariance.stddev()
        stddev = {n: sd.get(n, 0.0) for n in model.param_names
                  if n in params.names or (n == "fx" and model.fix_aspect)}
        pose_sd = np.sqrt(np.maximum(covariance.pose_variances(), 0.0))
    except np.linalg.LinAlgError:
        stages["covariance_error"] = "J^T J is singular at the optimum: the parameters are not all determined"
    stages["pose_stddev"] = pose_sd
    stages["evaluations"] = lm.evaluations
    try:
        camera = Camera.from_vector(views.image_size, params.full(lm.g), model.lens)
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
