"""The image-level Cramér–Rao lower bound of a calibration dataset, in numpy over image Jacobians.

Model of the data: pixel ``p`` of view ``v`` is Gaussian with mean
``mu_vp(theta) = black_v + (white_v - black_v) * L_vp(intrinsics, pose_v)``
(``L`` the noise-free linear render, :mod:`renderer.jacobian`) and variance
``sigma_vp^2`` (:func:`renderer.noise.linear_variance`, radiance units), all
pixels independent. The Fisher information is ``sum_v J_v^T W_v J_v`` with
``W_v = diag(1 / sigma^2)``: the block structure of the calibration's normal
equations, the free intrinsics shared by all views, each view's 6 pose
parameters (and its nuisances) its own::

    [ sum_v A_v   B_1  B_2 ... ]      A_v = Ji^T W Ji, B_v = Ji^T W Jp, C_v = Jp^T W Jp
    [ B_1^T       C_1          ]
    [ B_2^T            C_2     ]

The intrinsics' marginal information is the Schur complement
``S = sum_v (A_v - B_v C_v^-1 B_v^T)`` and the bound on their covariance
``S^-1``: no unbiased estimator of them has a smaller (co)variance, whatever it
does with the pose and the nuisances, which it must estimate as well.

Nuisances (``nuisances=("black", "white")``): per-view black and white levels
at their true values ``black = 0``, ``white = 1``, so ``d mu / d black = 1 - L``,
``d mu / d white = L``; a calibrator that fits them (the photometric one) is
compared with the bound that includes them.

Model flags (:data:`calib.result.DEFAULT_MODEL`) choose the free intrinsics as
the calibrators do, for the true camera's lens (:data:`scenes.lenses.LENSES`: every
name and column is that lens's ``param_names``): ``skew`` false holds the skew,
``radial = N`` frees the lens's first N radial terms, ``tangential`` false holds p1, p2, ``fix_principal_point`` holds cx, cy,
``fix_aspect`` ties ``fx = (fx/fy)_true fy`` (fy is free, its column is
``J_fy + (fx/fy) J_fx``, and fx is not reported).

The projection-field bound: for the true ray of each point of
:func:`benchmarks.score.pixel_grid`, the covariance of its projection is
``G Sigma G^T`` (``G = d uv / d intrinsics``, analytic); ``field_rms_px`` is the
RMS over the grid of ``sqrt(trace)``: the expected error length of the score's
``proj_rms_px`` for an efficient unbiased estimator.

Caveats, stated where they matter: the Jacobians are Monte-Carlo estimates
(``spp`` samples per pixel), and ``J^T W J`` of a noisy ``J`` overestimates the
information by ``E[dJ^T W dJ]`` (the bound comes out slightly optimistic; it
shrinks like 1/spp); the variance model is first order (no clipping at 0 or at
the full well; :func:`renderer.noise.linear_variance`).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from calib.errors import BoundError  # noqa: F401 (defined with every error class)
from calib.model import Model
from calib.result import DEFAULT_MODEL
from calib.solve.arrow import schur_complement
from scenes.camera import Camera, project_jacobians
from scenes.errors import InputError
from scenes.grid import true_rays


POSE_PARAMS = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")
NUISANCES = ("black", "white")


def free_intrinsics(model: Mapping | None) -> tuple[str, ...]:
    """The intrinsics a calibrator with these model flags estimates, in the lens's ``param_names`` order.

    :meth:`calib.model.Model.free_parameters` (the one rule; ``fx`` follows ``fy`` with ``fix_aspect``).
    """
    return Model.from_dict(model or {}).free_parameters()


def _columns(jac, names: Sequence[str], free: Sequence[str], aspect: float | None) -> np.ndarray:
    """(N, len(free) + 6) design columns of one view: the free intrinsics then the pose."""
    names = list(names)
    missing = [p for p in list(free) + list(POSE_PARAMS) if p not in names]
    if aspect is not None and "fx" not in names:
        missing.append("fx")
    if missing:
        raise BoundError(f"the Jacobian lacks the column(s) {missing}")
    J = jac.reshape(-1, jac.shape[-1])
    cols = []
    for p in free:
        c = J[:, names.index(p)]
        if p == "fy" and aspect is not None:
            c = c + aspect * J[:, names.index("fx")]
        cols.append(c)
    cols += [J[:, names.index(p)] for p in POSE_PARAMS]
    return np.stack(cols, axis=1)


def fisher_information(jacobians: Sequence, variance_images: Sequence[np.ndarray], model: Mapping | None = None, *,
                       nuisances: Sequence[str] = (), aspect: float | None = None, masks: Sequence | None = None,
                       residuals: Sequence | None = None):
    """The Fisher information of a dataset, reduced to the free intrinsics.

    Parameters
    ----------
    jacobians : sequence of renderer.jacobian.ViewJacobian
        One per view (``image`` (H_w, W_w), ``jacobian`` (H_w, W_w, P), ``names``),
        with the free intrinsics and all six pose parameters among ``names``.
    variance_images : sequence of (H_w, W_w) ndarray
        Per-pixel variance of each view's pixel values in the units of ``image``
        (:func:`renderer.noise.linear_variance`); must be positive.
    model : dict, optional
        Model flags (:func:`free_intrinsics`).
    nuisances : subset of ("black", "white")
        Per-view photometric levels estimated with the geometry.
    aspect : float, optional
        The true ``fx / fy``; needed with ``fix_aspect``.
    masks : sequence of (H_w, W_w) bool ndarray, optional
        Pixels to use (e.g. ``coverage == 1``); default all.
    residuals : sequence of (H_w, W_w) ndarray, optional
        A misfit of the pixel values per view (units of ``image``), e.g. a
        render's Monte-Carlo error: its reduced gradient is returned too.

    Returns
    -------
    info : dict
        ``"names"`` (free intrinsics), ``"information"`` (P, P) Schur complement
        ``S``, ``"per_view"`` list of each view's (P, P) contribution, and with
        ``residuals`` ``"gradient"`` (P,): ``sum_v (X_g^T W e - B C^-1 X_p^T W e)``,
        so that ``S^-1 gradient`` is the first-order shift of a maximum-likelihood
        estimate of the intrinsics that the misfit ``e`` causes (poses and nuisances refitted).
    """
    m = {**DEFAULT_MODEL, **(model or {})}
    free = free_intrinsics(m)
    bad = [n for n in nuisances if n not in NUISANCES]
    if bad:
        raise BoundError(f"unknown nuisance(s) {bad}; known: {', '.join(NUISANCES)}")
    if m["fix_aspect"] and aspect is None:
        raise BoundError("fix_aspect needs the true aspect fx / fy")
    if len(jacobians) != len(variance_images) or not jacobians:
        raise BoundError(f"need one variance image per Jacobian, got {len(jacobians)} and {len(variance_images)}")
    if residuals is not None and len(residuals) != len(jacobians):
        raise BoundError(f"need one residual image per Jacobian, got {len(jacobians)} and {len(residuals)}")
    P = len(free)
    S = np.zeros((P, P))
    grad = np.zeros(P)
    per_view = []
    for k, (vj, var) in enumerate(zip(jacobians, variance_images)):
        var = np.asarray(var, dtype=np.float64)
        if var.shape != vj.image.shape:
            raise BoundError(f"view {k}: variance image {var.shape} does not match the Jacobian's {vj.image.shape}")
        X = _columns(np.asarray(vj.jacobian, np.float64), vj.names, free, aspect if m["fix_aspect"] else None)
        L = np.asarray(vj.image, np.float64).reshape(-1)
        extra = [{"black": 1.0 - L, "white": L}[n] for n in nuisances]
        if extra:
            X = np.concatenate([X, np.stack(extra, 1)], axis=1)
        w = 1.0 / var.reshape(-1)
        keep = np.isfinite(w) & (w > 0)
        if masks is not None:
            keep &= np.asarray(masks[k], bool).reshape(-1)
        X = X[keep]
        F = (X * w[keep, None]).T @ X
        A, B, C = F[:P, :P], F[:P, P:], F[P:, P:]
        try:
            contrib = schur_complement(A, B[None], C[None])  # this view's pose (and nuisances) eliminated
            if residuals is not None:
                e = np.asarray(residuals[k], np.float64)
                if e.shape != vj.image.shape:
                    raise BoundError(f"view {k}: residual image {e.shape} does not match the Jacobian's {vj.image.shape}")
                b = X.T @ (w[keep] * e.reshape(-1)[keep])
                grad += schur_complement(A, B[None], C[None], b[:P], b[P:][None])[1]
        except np.linalg.LinAlgError:
            raise BoundError(f"view {k}: the pose (and nuisances) are not determined by its pixels") from None
        per_view.append(contrib)
        S += contrib
    out = {"names": free, "information": S, "per_view": per_view}
    if residuals is not None:
        out["gradient"] = grad
    return out


def projection_gradients(camera: Camera, names: Sequence[str], cols: int = 64, aspect_tied: bool = False):
    """``d uv / d intrinsics`` of the true rays of the score's pixel grid, analytic.

    Returns
    -------
    G : (M, 2, len(names)) ndarray over the valid grid points
    """
    _, X, ok = true_rays(camera, cols)
    _, _, d_i = project_jacobians(X[ok], camera)  # the project's one d uv / d intrinsics
    full = camera.param_names
    G = np.zeros((len(d_i), 2, len(names)))
    for j, n in enumerate(names):
        G[:, :, j] = d_i[:, :, full.index(n)]
        if n == "fy" and aspect_tied:  # fx = (fx / fy) fy
            G[:, 0, j] += camera.fx / camera.fy * d_i[:, 0, full.index("fx")]
    return G


def crlb(jacobians: Sequence, variance_images: Sequence[np.ndarray], model: Mapping | None = None, *,
         camera: Camera, nuisances: Sequence[str] = (), masks: Sequence | None = None, field_cols: int = 64,
         residuals: Sequence | None = None) -> dict:
    """The bound on each free intrinsic's standard deviation and on the projection field.

    Parameters
    ----------
    jacobians, variance_images, model, nuisances, masks, residuals
        As for :func:`fisher_information`.
    camera : scenes.camera.Camera
        The true camera (the field's rays; the aspect with ``fix_aspect``).
    field_cols : int
        The score's grid (:func:`benchmarks.score.pixel_grid`).

    Returns
    -------
    dict
        ``"crlb_std"`` {name: std} (free intrinsics only; pixels or dimensionless),
        ``"field_rms_px"``, ``"covariance"`` (P, P), ``"names"``, ``"information"``;
        with ``residuals`` also ``"shift_std"`` {name: shift / std}, the shift of
        an efficient estimate that the misfit causes, in units of the bound's
        standard deviation (:func:`fisher_information`).
    """
    m = {**DEFAULT_MODEL, **(model or {})}
    info = fisher_information(jacobians, variance_images, m, nuisances=nuisances,
                              aspect=camera.fx / camera.fy, masks=masks, residuals=residuals)
    S, names = info["information"], info["names"]
    # Scale to unit diagonal before inverting: the columns' units differ by ~1e6.
    d = np.sqrt(np.diag(S))
    if not np.all(d > 0):
        zero = [n for n, v in zip(names, d) if not v > 0]
        raise BoundError(f"the images carry no information on {zero}")
    Sn = S / np.outer(d, d)
    cond = np.linalg.cond(Sn)
    if not np.isfinite(cond) or cond > 1e14:
        raise BoundError(f"the Fisher information is singular (condition {cond:.3g}): the views do not determine "
                         f"all of {list(names)}")
    cov = np.linalg.inv(Sn) / np.outer(d, d)
    cov = 0.5 * (cov + cov.T)
    std = {n: float(math.sqrt(cov[i, i])) for i, n in enumerate(names)}
    G = projection_gradients(camera, names, field_cols, aspect_tied=bool(m["fix_aspect"]))
    per_point = np.einsum("mij,jk,mik->m", G, cov, G)
    field = float(np.sqrt(np.mean(per_point))) if per_point.size else math.nan
    out = {"crlb_std": std, "field_rms_px": field, "covariance": cov, "names": names, "information": S}
    if residuals is not None:
        shift = cov @ info["gradient"]
        out["shift_std"] = {n: float(shift[i] / math.sqrt(cov[i, i])) for i, n in enumerate(names)}
    return out
