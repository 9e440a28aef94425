"""Weighted points: each corner's 2 x 2 covariance turns its residual into a whitened one.

With a point's covariance ``C = L L^T`` (Cholesky, pixels^2), its whitened
residual and Jacobian rows are ``L^-1 e`` and ``L^-1 J``: the least-squares
cost becomes ``sum e^T C^-1 e`` (the maximum-likelihood cost of Gaussian
corner errors of that covariance), and every formula of the unweighted problem
holds on the whitened rows, the covariance of the result included
(``sigma^2 (J^T C^-1 J)^-1`` with ``sigma^2 = chi^2 / dof``, unitless: 1 when
the corner covariances are right; :mod:`calib.zhang.pipeline`).
Nothing else in the calibrator knows about weights.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from calib.errors import CalibrationError
from calib.zhang.inputs import PackedViews


def with_covariances(views: PackedViews, covariances: Sequence[np.ndarray] | None) -> PackedViews:
    """``views`` with the whitening ``L^-1`` of each point's covariance (``views.whiten``, (V, N, 2, 2)).

    Parameters
    ----------
    views : PackedViews
    covariances : list of (N_i, 2, 2) array_like, pixels^2, or None
        One per view, in the order of its points; None: unweighted (``views`` as is).

    Raises
    ------
    CalibrationError
        ``bad_shape`` (not one per point) or ``not_finite`` (not symmetric positive definite), naming the view.
    """
    if covariances is None:
        return views
    V, N = views.mask.shape
    if len(covariances) != V:
        raise CalibrationError("mismatched_lengths", f"{len(covariances)} views of covariances for {V} views")
    whiten = np.broadcast_to(np.eye(2), (V, N, 2, 2)).copy()
    for i, (c, n) in enumerate(zip(covariances, views.counts)):
        c = np.asarray(c, float)
        if c.shape != (n, 2, 2):
            raise CalibrationError("bad_shape", f"view {i} ({views.names[i]!r}): covariances must be ({n}, 2, 2), got "
                                   f"{list(c.shape)}")
        try:
            L = np.linalg.cholesky(0.5 * (c + c.transpose(0, 2, 1)))
        except np.linalg.LinAlgError:
            raise CalibrationError("not_finite", f"view {i} ({views.names[i]!r}): a point covariance is not positive "
                                   "definite") from None
        whiten[i, :n] = np.linalg.inv(L)
    if not np.all(np.isfinite(whiten)):
        raise CalibrationError("not_finite", "a point covariance is not finite")
    return dataclasses.replace(views, whiten=whiten)


def whiten_rows(rows: np.ndarray, whiten: np.ndarray) -> np.ndarray:
    """Apply each point's ``L^-1`` to component-major rows.

    Parameters
    ----------
    rows : (V, K, 2 N) ndarray
        Per view, K rows over the residuals ``[u_1 .. u_N, v_1 .. v_N]`` (Jacobian columns and the residual).
    whiten : (V, N, 2, 2) ndarray

    Returns
    -------
    (V, K, 2 N) ndarray: ``u' = w00 u + w01 v``, ``v' = w10 u + w11 v`` per point.
    """
    N = whiten.shape[1]
    u, v = rows[..., :N], rows[..., N:]
    w = whiten[:, None]  # (V, 1, N, 2, 2)
    return np.concatenate([w[..., 0, 0] * u + w[..., 0, 1] * v, w[..., 1, 0] * u + w[..., 1, 1] * v], axis=-1)


def unwhiten_residuals(e: np.ndarray, whiten: np.ndarray) -> np.ndarray:
    """(V, 2 N) whitened residuals back to pixels (``e = L e'``)."""
    L = np.linalg.inv(whiten)
    return whiten_rows(e[:, None], L)[:, 0]
