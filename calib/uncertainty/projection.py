"""How uncertain a calibration is where it is used: the covariance of the projection of a point seen at a pixel.

The parameters of a calibration are uncertain (their covariance,
:mod:`calib.covariance`); what a user sees is how uncertain the *projection*
of a point is. A point is not fixed in the camera frame, though: a camera
frame rotated a little, with every board pose rotated back, explains the
observations as well, so the intrinsics alone (the point fixed in the
camera frame, ``method="intrinsics"``) overstate the uncertainty wherever
the principal point trades against a rotation. mrcal 2.x's ``mean-pcam``
(mrcal's ``projection_uncertainty``, "mean-frames" in its tests; the default
here) fixes the point in each *board's* frame instead::

    p_cam                 the point: distance_m along the ray of pixel uv (unit ray), or the ray at infinity
    p_b,v = T_v^-1 p_cam  in view v's board frame, with the estimated pose T_v = (R_v, t_v)
    p'    = (1/V) sum_v T_v p_b,v      carried back by every view's pose and averaged
    q     = project(p', intrinsics)

then differentiates ``q`` with respect to the intrinsics and every pose, at
the estimate (where ``p' = p_cam``), and propagates the full covariance::

    Cov(q) = A Cov(x) A^T,   A = [dq/d intrinsics | dq/dp' dp'/d pose_1 | .. | dq/dp' dp'/d pose_V]
    dp'/d rvec_v = (1/V) dR_v/d rvec p_b,v,    dp'/d t_v = (1/V) I

At infinity (``distance_m=None``) only the rotations act on the direction:
``p_b,v = R_v^T d`` and ``dp'/d t_v = 0``. The covariance is
:meth:`calib.covariance.ParameterCovariance.propagate`, never the dense
matrix; the worst-direction standard deviation is the square root of the
larger eigenvalue of ``Cov(q)`` (mrcal's ``worst_direction_stdev``).

Units: pixels; ``distance_m`` in the unit of the board points (metres by the
project's conventions, :mod:`scenes.conventions`).
"""

from __future__ import annotations

import numpy as np

from calib.zhang.jacobians import rodrigues_jacobian
from scenes.camera import pixel_rays_3d, project_jacobians
from scenes.errors import InputError
from scenes.grid import pixel_grid  # noqa: F401 (re-exported: the CLI's grid)
from calib.errors import UncertaintyError  # noqa: F401 (defined with every error class)

#: The ways a point is held fixed while the parameters vary.
METHODS = ("mean-pcam", "intrinsics")


def worst_direction_stdev(cov: np.ndarray) -> np.ndarray:
    """(..., 2, 2) covariances -> (...) square root of the larger eigenvalue (pixels)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    return np.sqrt(np.maximum(0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b), 0.0))


def projection_jacobians(camera, p_cam: np.ndarray):
    """Projection of camera-frame points and its derivatives: :func:`scenes.camera.project_jacobians`.

    Returns
    -------
    q : (N, 2) ndarray, pixels
    dq_dp : (N, 2, 3) ndarray
    dq_dintrinsics : (N, 2, 5 + n) ndarray
        Order ``camera.param_names`` (:data:`scenes.conventions.PARAM_NAMES` for brown_conrady).
    """
    return project_jacobians(np.asarray(p_cam, float), camera)


def projection_covariance(result, uv_px, *, distance_m: float | None = None, method: str = "mean-pcam") -> np.ndarray:
    """(N, 2, 2) covariance of the projection of the point seen at each pixel (see the module docstring).

    NaN where the pixel has no ray in the result's model (outside the lens's one-to-one region).
    """
    if method not in METHODS:
        raise UncertaintyError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    cov_x = getattr(result, "covariance", None)
    if cov_x is None:
        raise UncertaintyError(
            f"the {result.method} result has no parameter covariance (intrinsics and poses), so its projection "
            "uncertainty cannot be computed; calibrate with zhang, or compute one with calib.uncertainty.parameters.covariance_at")
    if distance_m is not None and not (np.isfinite(distance_m) and distance_m > 0):
        raise UncertaintyError(f"distance_m must be a positive distance (or None for infinity), got {distance_m!r}")
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    camera = result.camera
    rays, ok = pixel_rays_3d(uv, camera)  # unit rays (a fisheye's beyond 90 degrees too)
    if camera.lens.family == "pinhole":
        ok &= rays[:, 2] > 0
    out = np.full((len(uv), 2, 2), np.nan)
    if not np.any(ok):
        return out
    d = rays[ok]
    p = d if distance_m is None else d * float(distance_m)
    _, dq_dp, dq_di = projection_jacobians(camera, p)
    if method == "mean-pcam" and distance_m is None:
        out[ok] = _mean_pcam_at_infinity(result, cov_x, d, dq_dp, dq_di)
        return out
    V = cov_x.n_views
    A_pose = np.zeros((len(p), 2, V, 6))
    if method == "mean-pcam":
        A_pose = _mean_pcam_pose_jacobian(result, p, dq_dp, distance_m is None)
    out[ok] = cov_x.propagate(dq_di, A_pose)
    return out


def _mean_pcam_at_infinity(result, cov_x, d: np.ndarray, dq_dp: np.ndarray, dq_di: np.ndarray) -> np.ndarray:
    """mean-pcam at infinity, (N, 2, 2): the sums over the views done once for the whole grid.

    ``dR_v[k] R_v^T`` is skew-symmetric, ``[w_v,k]_x``, so the direction's
    derivative is ``dp'/d rvec_v[k] = w_v,k x d / V = -[d]_x w_v,k / V``, and with
    ``Om_v = [w_v,0 w_v,1 w_v,2]`` and ``E_n = dq/dp' [d_n]_x`` (rows ``dq_i/dp' x d_n``)
    the propagation of :meth:`calib.covariance.ParameterCovariance.propagate` becomes::

        b_n   = dq/di_n + E_n H / V,            H = sum_v Om_v G_v[:3]         (3, n_i)
        Cov_n = b_n C b_n^T + E_n Q E_n^T / V^2,  Q = sum_v Om_v P_v[:3, :3] Om_v^T   (3, 3)

    (the translations do not move a direction). ``H`` and ``Q`` are formed once,
    so the cost per grid point no longer grows with the number of views; the
    same numbers as the general path to round-off (``tests/test_uncertainty_projection.py``).
    """
    R, dR = rodrigues_jacobian(np.asarray(result.rvecs, float).reshape(-1, 3))
    V = len(R)
    M = dR @ R.transpose(0, 2, 1)[:, None]  # (V, 3, 3, 3): [w_v,k]_x
    Om = np.stack([M[..., 2, 1], M[..., 0, 2], M[..., 1, 0]], axis=-1).transpose(0, 2, 1)  # (V, 3, 3): columns w_v,k
    H = np.einsum("vjk,vki->ji", Om, cov_x.pose_gain[:, :3, :])
    Q = np.einsum("vjk,vkl,vml->jm", Om, cov_x.poses[:, :3, :3], Om)
    E = np.cross(dq_dp, d[:, None, :])  # (N, 2, 3): E[n, i] = dq_i/dp' x d_n = (dq_i/dp')^T [d_n]_x
    b = dq_di + (E @ H) / V
    out = np.einsum("nki,ij,nlj->nkl", b, cov_x.intrinsics, b)
    out += np.einsum("nki,ij,nlj->nkl", E, Q, E) / (V * V)
    return out


def _mean_pcam_pose_jacobian(result, p: np.ndarray, dq_dp: np.ndarray, at_infinity: bool) -> np.ndarray:
    """``dq / d pose_v`` of mean-pcam (module docstring), (N, 2, V, 6): every view's ``(rvec, t)``.

    With ``p_b,v = R_v^T (p - t_v)`` (``R_v^T d`` at infinity),
    ``dp'/d rvec_v[k] = dR_v[k] R_v^T (p - t_v) / V``: the (3, 3) matrices
    ``M_v,k = dR_v[k] R_v^T`` are formed once per view, and every product is
    one matrix multiplication over all points (no (N, V, 3) board-frame points).
    """
    R, dR = rodrigues_jacobian(np.asarray(result.rvecs, float).reshape(-1, 3))
    V, n = len(R), len(p)
    # M[v, k] = dR_v[k] R_v^T for the rotation columns k < 3; zero for the translations (k >= 3), so that
    # one product gives A in its final (N, 2, V * 6) layout
    M = np.zeros((V, 6, 3, 3))
    M[:, :3] = dR @ R.transpose(0, 2, 1)[:, None]
    Mp = (p @ M.reshape(V * 18, 3).T).reshape(n, V * 6, 3)  # [n, (v, k), j] = (M_v,k p_n)_j
    if not at_infinity:
        t = np.asarray(result.tvecs, float).reshape(-1, 3)
        Mp -= np.einsum("vkjl,vl->vkj", M, t).reshape(1, V * 6, 3)
    A = (dq_dp @ Mp.transpose(0, 2, 1)).reshape(n, 2, V, 6)
    A /= V
    if not at_infinity:
        A[..., 3:] = dq_dp[:, :, None, :] / V  # dp'/d t_v = I / V
    return A


def projection_stdev(result, uv_px, *, distance_m: float | None = None, method: str = "mean-pcam"):
    """Worst-direction standard deviation of the projection of the point seen at each pixel.

    Parameters
    ----------
    result : CalibrationResult
        With a ``covariance`` (:class:`calib.covariance.ParameterCovariance`): every
        result of :func:`calib.zhang.calibrate`, or one filled by
        :func:`calib.uncertainty.parameters.covariance_at`.
    uv_px : (N, 2) array_like, pixels
    distance_m : float or None
        Distance of the point from the camera centre along the pixel's ray, in
        the unit of the board points (metres); None: at infinity.
    method : str
        ``"mean-pcam"`` (mrcal 2.x's: the point fixed in every board frame,
        the default) or ``"intrinsics"`` (the point fixed in the camera frame:
        only the intrinsics vary).

    Returns
    -------
    stdev_px : (N,) ndarray, pixels
        ``sqrt`` of the larger eigenvalue of each covariance; NaN where the
        pixel has no ray in the model.
    cov_px2 : (N, 2, 2) ndarray, pixels^2

    Raises
    ------
    UncertaintyError
        The result has no covariance, an unknown method, or a bad distance.
    """
    cov = projection_covariance(result, uv_px, distance_m=distance_m, method=method)
    return worst_direction_stdev(cov), cov


def rms_stdev(cov: np.ndarray) -> float:
    """``sqrt(mean trace(Cov))`` over the finite covariances: the predicted RMS length of the projection error, pixels."""
    tr = np.trace(cov, axis1=-2, axis2=-1)
    tr = tr[np.isfinite(tr)]
    return float(np.sqrt(np.mean(tr))) if tr.size else float("nan")
