"""The OpenCV reference calibrator: the same call as :func:`calib.zhang.calibrate`, made by ``cv2``.

``cv2.calibrateCameraExtended`` with the flags equivalent to our model options:

============================  ===================================================
ours                          OpenCV
============================  ===================================================
``radial=3``                  (default; 5 coefficients k1 k2 p1 p2 k3)
``radial=2`` / ``1`` / ``0``  ``CALIB_FIX_K3`` / ``+ CALIB_FIX_K2`` / ``+ CALIB_FIX_K1``
``tangential=False``          ``CALIB_ZERO_TANGENT_DIST``
``fix_aspect``                ``CALIB_FIX_ASPECT_RATIO``, ratio from the initial camera matrix
``fix_principal_point``       ``CALIB_FIX_PRINCIPAL_POINT`` (at ``((w-1)/2, (h-1)/2)``
                              unless another point is given, then with
                              ``CALIB_USE_INTRINSIC_GUESS`` from ``cv2.initCameraMatrix2D``)
``skew=True``                 refused (:data:`SUPPORTS`): OpenCV's pinhole model has no skew
``lens="rational"``           ``CALIB_RATIONAL_MODEL`` (8 coefficients); ``radial < 6``
                              fixes ``k6``, ``k5``, ... (``CALIB_FIX_K6`` ...)
``lens="thin_prism"``         ``CALIB_RATIONAL_MODEL | CALIB_THIN_PRISM_MODEL`` (12)
``lens="fisheye"``            ``cv2.fisheye.calibrate`` (``CALIB_RECOMPUTE_EXTRINSIC``,
                              ``CALIB_FIX_SKEW`` unless ``skew``; ``radial < 4``
                              fixes ``k4``, ...); skew is ``alpha fx``; no ``fix_aspect``
============================  ===================================================

The standard deviations are OpenCV's (``stdDeviationsIntrinsics``):
``sigma^2 = sum e^2 / (2 N - n_free)`` times the diagonal of ``(J^T J)^-1``
over all free parameters, extrinsics included; :mod:`calib.zhang.pipeline`
computes the same quantity. OpenCV does not report its iteration count.

OpenCV does not return its covariance matrix (only the diagonal, and only per
block), so ``result.covariance`` is computed at OpenCV's solution with our own
Jacobians (:func:`calib.uncertainty.parameters.covariance_of_views`: the same
``sigma^2 (J^T J)^-1`` over intrinsics and poses, the same ``sigma``); its
diagonal is OpenCV's ``stdDeviationsIntrinsics`` squared, to the precision of
OpenCV's stopping point.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from calib.uncertainty.parameters import covariance_of_views
from calib.model import ALL_LENSES, Model, ModelError, Supports
from calib.result import CalibrationResult
from calib.errors import CalibrationError
from calib.zhang.inputs import pack_views
from calib.zhang.jacobians import project_views
from scenes import lenses
from scenes.camera import Camera
from scenes.errors import InputError

#: OpenCV's default termination: 30 iterations or a step below machine epsilon.
DEFAULT_CRITERIA = (3, 30, float(np.finfo(float).eps))  # cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS

#: For the rational and thin-prism models and the fisheye: 30 iterations stop OpenCV far from its
#: minimum (measured: RMS 0.1470 px instead of 0.1379 px on 27 views with 0.1 px noise), so the
#: reference runs until its step is below machine epsilon, at most this many iterations.
RICH_CRITERIA = (3, 1000, float(np.finfo(float).eps))

#: ``cv2.fisheye.calibrate``: its relative parameter change reaches 1e-12 within 100 iterations
#: (at machine epsilon it never stops and runs all 1000: 27 s for 27 views).
FISHEYE_CRITERIA = (3, 100, 1e-12)

#: What OpenCV can estimate (:class:`calib.model.Supports`): everything but skew.
SUPPORTS = Supports(
    skew="OpenCV cannot estimate skew (its camera matrix is [fx 0 cx; 0 fy cy; 0 0 1]); "
         "use method 'zhang' for a model with skew, or skew=False",
    lenses=ALL_LENSES,
    lens_rules=(("fisheye", "skew", None),  # cv2.fisheye estimates alpha = skew / fx
                ("fisheye", "fix_aspect", "cv2.fisheye.calibrate has no fixed aspect ratio")),
)


def flags_for(*, radial: int = 3, tangential: bool = True, fix_aspect: bool = False,
              fix_principal_point: bool = False, use_intrinsic_guess: bool = False, lens: str = "brown_conrady") -> int:
    """The ``cv2.CALIB_*`` flags of a model (a pinhole-family lens; :func:`fisheye_flags_for` for the fisheye)."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    flags = 0
    if lens in ("rational", "thin_prism"):
        flags |= cv2.CALIB_RATIONAL_MODEL
    if lens == "thin_prism":
        flags |= cv2.CALIB_THIN_PRISM_MODEL
    fix_k = (cv2.CALIB_FIX_K1, cv2.CALIB_FIX_K2, cv2.CALIB_FIX_K3, cv2.CALIB_FIX_K4, cv2.CALIB_FIX_K5,
             cv2.CALIB_FIX_K6)
    for i in range(radial, len(lenses.get(lens).radial)):
        flags |= fix_k[i]
    if not tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    if fix_aspect:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if fix_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    if use_intrinsic_guess:
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    return flags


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
    criteria=None,
    view_names: Sequence[str] | None = None,
) -> CalibrationResult:
    """Calibrate with ``cv2.calibrateCameraExtended``; arguments as :func:`calib.zhang.calibrate`.

    Parameters
    ----------
    criteria : (int, int, float), optional
        OpenCV's termination criteria ``(type, max_count, epsilon)``; default
        :data:`DEFAULT_CRITERIA` (OpenCV's own default) for brown_conrady,
        :data:`RICH_CRITERIA` for the other lens models.

    Returns
    -------
    CalibrationResult
        ``method = "opencv"``; ``iterations`` is 0 (OpenCV does not say) and
        ``converged`` is True when the result is finite.

    Raises
    ------
    CalibrationError
        ``skew=True`` (OpenCV cannot estimate skew), bad options, or the same
        bad-input checks as :func:`calib.zhang.calibrate`; an OpenCV error is
        turned into one line naming the OpenCV function.
    """
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    try:
        model = Model(skew=skew, radial=radial, tangential=tangential, fix_aspect=fix_aspect,
                      fix_principal_point=fix_principal_point, lens=lens)
    except ModelError as exc:
        raise CalibrationError("bad_option", str(exc).replace("model.", "", 1)) from None
    if SUPPORTS.problem(model, "OpenCV") is not None:
        raise CalibrationError("bad_option", SUPPORTS.problem(model, "OpenCV"))
    if model.lens == "fisheye":
        return calibrate_fisheye(object_points, image_points, image_size, model, principal_point=principal_point,
                                 criteria=criteria, view_names=view_names)
    if not (np.isfinite(aspect_ratio) and aspect_ratio > 0):
        raise CalibrationError("bad_option", f"aspect_ratio must be a positive number (fx / fy), got {aspect_ratio!r}")
    views = _planar(pack_views(object_points, image_points, image_size, view_names))
    obj, img = _cv_points(views, cv2.__version__)
    size = tuple(views.image_size)
    K0 = np.diag([float(aspect_ratio), 1.0, 1.0])
    guess = False
    if fix_principal_point and principal_point is not None:
        pp = np.asarray(principal_point, float).reshape(2)
        K0 = cv2.initCameraMatrix2D(obj, img, size, float(aspect_ratio) if fix_aspect else 0.0)
        K0[0, 2], K0[1, 2] = pp
        guess = True
    flags = flags_for(radial=model.radial, tangential=model.tangential, fix_aspect=fix_aspect,
                      fix_principal_point=fix_principal_point, use_intrinsic_guess=guess, lens=model.lens)
    crit = tuple(criteria) if criteria is not None else (DEFAULT_CRITERIA if model.lens == "brown_conrady"
                                                          else RICH_CRITERIA)
    try:
        rms, K, dist, rvecs, tvecs, sd_int, _sd_ext, per_view = cv2.calibrateCameraExtended(
            obj, img, size, K0, np.zeros(model.lens_model.n_coeffs), flags=flags, criteria=crit
        )
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
        raise CalibrationError("degenerate_views", f"cv2.calibrateCameraExtended failed: {msg}") from None
    dist = np.asarray(dist, float).ravel()[:model.lens_model.n_coeffs]
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist)) and np.isfinite(rms)):
        raise CalibrationError("degenerate_views", "cv2.calibrateCameraExtended returned non-finite parameters")
    stddev = _stddev(sd_int, model, fix_aspect, aspect_ratio)
    try:
        camera = Camera(size, K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0.0, tuple(dist), model.lens)
    except InputError as exc:
        raise CalibrationError("degenerate_views", f"OpenCV's result is not a valid camera ({exc})") from None
    rvecs = [np.asarray(r, float).reshape(3) for r in rvecs]
    tvecs = [np.asarray(t, float).reshape(3) for t in tvecs]
    try:
        covariance = covariance_of_views(views, model, camera, rvecs, tvecs,
                                         aspect_ratio=float(K[0, 0] / K[1, 1]), principal_point=(K[0, 2], K[1, 2]))
    except np.linalg.LinAlgError:
        covariance = None
    return CalibrationResult(
        method="opencv",
        model=model,
        camera=camera,
        rms=float(rms),
        view_names=list(views.names),
        rvecs=rvecs,
        tvecs=tvecs,
        per_view_rms=np.asarray(per_view, float).ravel(),
        stddev=stddev,
        iterations=0,
        converged=True,
        message=f"cv2.calibrateCameraExtended, criteria {crit} (OpenCV does not report iterations)",
        cost_history=[],
        stages={"flags": flags, "K_initial": np.asarray(K0, float)},
        covariance=covariance,
    )


def fisheye_flags_for(model: Model, use_intrinsic_guess: bool = False) -> int:
    """The ``cv2.fisheye.CALIB_*`` flags of a fisheye model."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
    if not model.skew:
        flags |= cv2.fisheye.CALIB_FIX_SKEW
    fix_k = (cv2.fisheye.CALIB_FIX_K1, cv2.fisheye.CALIB_FIX_K2, cv2.fisheye.CALIB_FIX_K3, cv2.fisheye.CALIB_FIX_K4)
    for i in range(model.radial, 4):
        flags |= fix_k[i]
    if model.fix_principal_point:
        flags |= cv2.fisheye.CALIB_FIX_PRINCIPAL_POINT
    if use_intrinsic_guess:
        flags |= cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    return flags


def _planar(views):
    """``views``, refused when their object points have a built board's heights (OpenCV would take z = 0)."""
    if views.board_z is not None:
        i = int(np.flatnonzero(np.any(views.board_z != 0, axis=1))[0])
        raise CalibrationError("non_planar", f"view {i} ({views.names[i]!r}): object points off z = 0 (a built "
                               "board's heights); OpenCV's planar calibration here takes z = 0, so it would "
                               "calibrate the board as flat: calibrate a built board with zhang")
    return views


def _cv_points(views, cv2_version: str) -> tuple[list, list]:
    """The views' (N, 3) board points and (N, 2) pixels as the lists OpenCV takes, in the dtype it accepts."""
    # OpenCV 4.x accepts only float32 points (its collectCalibrationData asserts CV_32FC3 / CV_32FC2);
    # OpenCV 5 takes float64, which we keep there so that it sees the same numbers as calib.zhang.
    dtype = np.float64 if int(cv2_version.split(".")[0]) >= 5 else np.float32
    obj = [np.concatenate([views.board_xy[i, :n], np.zeros((n, 1))], axis=1).astype(dtype)
           for i, n in enumerate(views.counts)]
    img = [np.ascontiguousarray(views.uv_px[i, :n], dtype=dtype) for i, n in enumerate(views.counts)]
    return obj, img


def _stddev(sd_int, model: Model, fix_aspect: bool, aspect_ratio: float) -> dict:
    """OpenCV's ``stdDeviationsIntrinsics`` by our parameter names (the free ones; ``fx = a fy`` with a fixed aspect)."""
    sd = np.asarray(sd_int, float).ravel()
    free = model.free_parameters()
    cv_order = tuple(n for n in model.param_names if n != "skew")  # stdDeviationsIntrinsics: ours without skew
    stddev = {name: float(sd[i]) for i, name in enumerate(cv_order) if name in free}
    if fix_aspect:
        stddev["fx"] = float(aspect_ratio) * stddev["fy"]
    return {n: stddev[n] for n in model.param_names if n in stddev}


def calibrate_fisheye(object_points, image_points, image_size, model: Model, *, principal_point=None, criteria=None,
                      view_names=None) -> CalibrationResult:
    """``cv2.fisheye.calibrate`` on the same observations; the result in our conventions (skew = alpha fx).

    ``cv2.fisheye.calibrate`` starts from ``f = max(w, h) / pi`` at the image
    centre (or the given principal point with ``CALIB_USE_INTRINSIC_GUESS``).
    It does not report standard deviations; those, and ``result.covariance``,
    come from our Jacobians at its solution (`calib.uncertainty.parameters.covariance_of_views`).
    """
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    views = _planar(pack_views(object_points, image_points, image_size, view_names))
    obj = [np.concatenate([views.board_xy[i, :n], np.zeros((n, 1))], axis=1).reshape(-1, 1, 3).astype(np.float64)
           for i, n in enumerate(views.counts)]
    img = [np.ascontiguousarray(views.uv_px[i, :n], dtype=np.float64).reshape(-1, 1, 2)
           for i, n in enumerate(views.counts)]
    size = tuple(views.image_size)
    w, h = size
    K0 = np.zeros((3, 3))
    guess = model.fix_principal_point
    if guess:
        pp = (0.5 * (w - 1), 0.5 * (h - 1)) if principal_point is None else tuple(map(float, principal_point))
        f0 = max(w, h) / np.pi  # cv2.fisheye's own initial focal length
        K0 = np.array([[f0, 0.0, pp[0]], [0.0, f0, pp[1]], [0.0, 0.0, 1.0]])
    flags = fisheye_flags_for(model, use_intrinsic_guess=guess)
    crit = tuple(criteria) if criteria is not None else FISHEYE_CRITERIA
    try:
        rms, K, dist, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, size, K0, np.zeros(4), flags=flags,
                                                          criteria=crit)
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
        raise CalibrationError("degenerate_views", f"cv2.fisheye.calibrate failed: {msg}") from None
    dist = np.asarray(dist, float).ravel()
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist)) and np.isfinite(rms)):
        raise CalibrationError("degenerate_views", "cv2.fisheye.calibrate returned non-finite parameters")
    try:
        camera = Camera(size, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], tuple(dist), "fisheye")
    except InputError as exc:
        raise CalibrationError("degenerate_views", f"OpenCV's result is not a valid camera ({exc})") from None
    rvecs = [np.asarray(r, float).reshape(3) for r in rvecs]
    tvecs = [np.asarray(t, float).reshape(3) for t in tvecs]
    uv = project_views(views.board_xy, camera.to_vector(), np.array(rvecs), np.array(tvecs), lens=camera.lens)
    e = (uv.transpose(0, 2, 1) - views.uv_px) * views.mask[..., None]
    per_view = np.sqrt(np.sum(e * e, axis=(1, 2)) / views.counts)
    rms_ours = float(np.sqrt(np.sum(e * e) / views.n_points))  # OpenCV's fisheye "rms" is per coordinate
    try:
        covariance = covariance_of_views(views, model, camera, rvecs, tvecs, principal_point=(K[0, 2], K[1, 2]))
        stddev = {n: v for n, v in covariance.stddev().items() if n in model.free_parameters()}
    except np.linalg.LinAlgError:
        covariance, stddev = None, {}
    return CalibrationResult(
        method="opencv",
        model=model,
        camera=camera,
        rms=rms_ours,
        view_names=list(views.names),
        rvecs=rvecs,
        tvecs=tvecs,
        per_view_rms=per_view,
        stddev=stddev,
        iterations=0,
        converged=True,
        message=f"cv2.fisheye.calibrate, criteria {crit}, its rms {float(rms):.6g} (OpenCV does not report iterations)",
        cost_history=[],
        stages={"flags": flags, "K_initial": K0},
        covariance=covariance,
    )
