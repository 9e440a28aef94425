"""The covariance of every parameter of a calibration: the intrinsics and all the poses, in factored form.

At the least-squares optimum of the reprojection error, with i.i.d. pixel
noise of standard deviation ``sigma`` on every corner coordinate, the
parameters ``x = (g, p_1 .. p_V)`` (the free intrinsics and each view's
``rvec, t``) have the covariance (Hartley & Zisserman 2004, Section 5.2)::

    Cov(x) = sigma^2 (J^T J)^-1

``J^T J`` is an arrow matrix (:mod:`calib.zhang.lm`: the intrinsic block
``U``, per view the 6 x 6 blocks ``V_v`` and the couplings ``W_v``), and so
is the structure of its inverse: with ``S = U - sum_v W_v V_v^-1 W_v^T`` and
``G_v = V_v^-1 W_v^T`` (6 x n_g)::

    Cov(g, g)     = sigma^2 S^-1                                = C
    Cov(g, p_v)   = -C G_v^T
    Cov(p_v, p_w) = delta_vw sigma^2 V_v^-1 + G_v C G_w^T

so the whole covariance, ``(n_g + 6 V)^2`` numbers, is held exactly in
``O(V)`` numbers: ``C``, the ``P_v = sigma^2 V_v^-1`` and the ``G_v``. Here
it is stored over the full intrinsic vector of the lens model, ``params``
(:attr:`scenes.lenses.LensModel.param_names`; for brown_conrady
:data:`scenes.conventions.PARAM_NAMES`, ``fx fy cx cy skew k1 k2 p1 p2 k3``; rows of fixed parameters are zero; a
tied ``fx = a fy`` gives the matching correlated rows): with the model's
``full = base + A g``, ``C_full = A C A^T`` and ``G_full,v = G_v A^+`` for a
left inverse ``A^+`` of ``A``.

The covariance of any linear function ``y = A_g dg + sum_v A_v dp_v`` of the
parameters (:meth:`ParameterCovariance.propagate`) is then::

    Cov(y) = b C b^T + sum_v A_v P_v A_v^T,        b = A_g - sum_v A_v G_v

``sigma`` is estimated from the residuals: ``sigma^2 = F / (2 N - n_free)``
(the unbiased estimate, as OpenCV's ``calibrateCameraExtended``; ``n_free``
counts the intrinsics *and* the 6 V pose parameters), or as mrcal does
(``sigma`` = the standard deviation of all residual coordinates, no
degrees-of-freedom correction) for mrcal's results.

:func:`calib.uncertainty.parameters.covariance_at` computes it for any result at its own parameters
(OpenCV's and mrcal's), with the Jacobians of :mod:`calib.zhang.problem`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from calib.errors import CovarianceFileError  # noqa: F401 (defined with every error class)
from calib.solve.arrow import arrow_inverse
from scenes import lenses
from scenes.conventions import PARAM_NAMES
from scenes.errors import InputError
from scenes.io import integer, number, numbers

#: How sigma is estimated from the residuals. ``"whitened"``: ``unbiased`` on residuals whitened by each
#: point's covariance (:mod:`calib.zhang.weights`), so ``sigma_px`` is a unitless scale (1 when they are right).
SIGMA_RULES = ("unbiased", "mrcal", "whitened")


@dataclasses.dataclass
class ParameterCovariance:
    """The covariance of the intrinsics and of every view's pose, factored (module docstring).

    Attributes
    ----------
    sigma_px : float
        The noise standard deviation it was scaled with, pixels.
    dof : int
        ``2 N - n_free``: residual degrees of freedom.
    sigma_rule : str
        How ``sigma_px`` was estimated (:data:`SIGMA_RULES`).
    intrinsics : (n, n) ndarray
        ``C_full``: covariance of the intrinsics, order ``params``
        (pixels^2 for ``fx fy cx cy skew``; zero rows for fixed parameters).
    poses : (V, 6, 6) ndarray
        ``P_v``: covariance of view ``v``'s ``(rvec, t)`` given the intrinsics (rad, board units).
    pose_gain : (V, 6, n) ndarray
        ``G_v``: how the pose estimate of view ``v`` moves with the intrinsics.
    params : tuple of str
        The names of the full intrinsic vector (a lens model's ``param_names``; default brown_conrady's).
    observed_px : (M, 2) ndarray or None
        The observed corners it was computed from, all views (where the
        uncertainty is low: plots draw them, like mrcal's).
    """

    sigma_px: float
    dof: int
    intrinsics: np.ndarray
    poses: np.ndarray
    pose_gain: np.ndarray
    sigma_rule: str = "unbiased"
    observed_px: np.ndarray | None = None
    params: tuple = PARAM_NAMES

    @property
    def n_views(self) -> int:
        return len(self.poses)

    # -- construction ------------------------------------------------------------------------------
    @classmethod
    def from_normal_blocks(cls, U: np.ndarray, W: np.ndarray, Vb: np.ndarray, A: np.ndarray, sigma_px: float,
                           dof: int, sigma_rule: str = "unbiased", observed_px=None,
                           params: tuple = PARAM_NAMES) -> "ParameterCovariance":
        """From the blocks of ``J^T J`` over the free parameters at the optimum.

        Parameters
        ----------
        U : (n_g, n_g), W : (V, n_g, 6), Vb : (V, 6, 6) ndarray
            ``J^T J``'s intrinsic block, couplings and pose blocks (:class:`calib.zhang.lm.NormalBlocks`).
        A : (n, n_g) ndarray
            The model's map from free to full intrinsics (``full = base + A g``).
        sigma_px : float
        dof : int
        sigma_rule : str
        observed_px : (M, 2) array_like, optional
        params : tuple of str
            The names of the full vector (``n`` of them).

        Raises
        ------
        numpy.linalg.LinAlgError
            ``J^T J`` is singular (a parameter the views do not determine).
        """
        C, G, Vinv = arrow_inverse(U, W, Vb)
        C = 0.5 * (C + C.T)  # inv() leaves round-off asymmetry (measured up to 2e-9 of the correlations)
        Vinv = 0.5 * (Vinv + Vinv.transpose(0, 2, 1))
        s2 = float(sigma_px) ** 2
        A = np.asarray(A, float)
        sel = _selection(A)
        n = len(params)
        if sel is not None:  # every free parameter is one entry of the full vector: scatter, no products
            C_full = np.zeros((n, n))
            C_full[np.ix_(sel, sel)] = C
            G_full = np.zeros(G.shape[:2] + (n,))
            G_full[:, :, sel] = G
        else:  # e.g. a tied aspect ratio: C_full = A C A^T, G_full = G A^+ with a left inverse A^+
            C_full = A @ C @ A.T
            G_full = G @ np.linalg.solve(A.T @ A, A.T)
        return cls(
            sigma_px=float(sigma_px),
            dof=int(dof),
            intrinsics=s2 * C_full,
            poses=s2 * Vinv,
            pose_gain=G_full,
            sigma_rule=sigma_rule,
            observed_px=None if observed_px is None else np.asarray(observed_px, float).reshape(-1, 2),
            params=tuple(params),
        )

    # -- the blocks ----------------------------------------------------------------------------------
    def pose(self, v: int) -> np.ndarray:
        """(6, 6) covariance of view ``v``'s ``(rvec, t)``."""
        G = self.pose_gain[v]
        return self.poses[v] + G @ self.intrinsics @ G.T

    def pose_variances(self) -> np.ndarray:
        """(V, 6) variances of every view's ``(rvec, t)``: the diagonals of :meth:`pose`, all views at once."""
        GC = self.pose_gain @ self.intrinsics  # (V, 6, n)
        return np.diagonal(self.poses, axis1=1, axis2=2) + np.einsum("vij,vij->vi", GC, self.pose_gain)

    def dense(self) -> np.ndarray:
        """The full ``(n + 6 V)^2`` covariance, intrinsics first, then each view's ``(rvec, t)``.

        For small problems and tests; :meth:`propagate` never forms it.
        """
        V, n = self.n_views, len(self.params)
        Gs = self.pose_gain.reshape(6 * V, n)
        out = np.empty((n + 6 * V, n + 6 * V))
        out[:n, :n] = self.intrinsics
        out[:n, n:] = -self.intrinsics @ Gs.T
        out[n:, :n] = out[:n, n:].T
        out[n:, n:] = Gs @ self.intrinsics @ Gs.T
        for v in range(V):
            out[n + 6 * v:n + 6 + 6 * v, n + 6 * v:n + 6 + 6 * v] += self.poses[v]
        return out

    def stddev(self) -> dict[str, float]:
        """Standard deviations of the intrinsics that are free (non-zero variance), by name."""
        d = np.diag(self.intrinsics)
        return {n: float(math.sqrt(max(d[i], 0.0))) for i, n in enumerate(self.params) if d[i] > 0}

    def propagate(self, A_intrinsics: np.ndarray, A_poses: np.ndarray) -> np.ndarray:
        """Covariance of ``y = A_intrinsics d(intrinsics) + sum_v A_poses[v] d(pose_v)``.

        Parameters
        ----------
        A_intrinsics : (..., k, n) ndarray
        A_poses : (..., k, V, 6) ndarray

        Returns
        -------
        cov : (..., k, k) ndarray
            ``b C b^T + sum_v A_v P_v A_v^T`` with ``b = A_g - sum_v A_v G_v`` (module docstring).
        """
        A_g = np.asarray(A_intrinsics, float)
        A_p = np.asarray(A_poses, float)
        shape, (k, V) = A_g.shape, A_p.shape[-3:-1]
        # the sums over (v, i) as matrix products over the flattened V * 6 axis, rows (..., k)
        A_flat = A_p.reshape(-1, V * 6)
        b = A_g.reshape(-1, shape[-1]) - A_flat @ self.pose_gain.reshape(V * 6, -1)
        bC = (b @ self.intrinsics).reshape(-1, k, shape[-1])
        out = np.einsum("nki,nli->nkl", bC, b.reshape(-1, k, shape[-1]))  # b C b^T
        AP = (A_flat.reshape(-1, V, 6).transpose(1, 0, 2) @ self.poses).transpose(1, 0, 2)  # A_v P_v, per view
        out += np.einsum("nkj,nlj->nkl", AP.reshape(-1, k, V * 6), A_flat.reshape(-1, k, V * 6))  # sum_v A_v P_v A_v^T
        return out.reshape(shape[:-1] + (k,))

    # -- files -----------------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "sigma_px": float(self.sigma_px),
            "sigma_rule": self.sigma_rule,
            "dof": int(self.dof),
            "params": list(self.params),
            "intrinsics": np.asarray(self.intrinsics, float).tolist(),
            "poses": np.asarray(self.poses, float).tolist(),
            "pose_gain": np.asarray(self.pose_gain, float).tolist(),
            **({} if self.observed_px is None else
               {"observed_px": np.round(np.asarray(self.observed_px, float), 4).tolist()}),
        }

    @classmethod
    def from_json(cls, obj: Any, n_views: int, where: str = "covariance") -> "ParameterCovariance":
        """Read a stored covariance; ``n_views`` is the result's number of views.

        Raises
        ------
        CovarianceFileError
            A missing field, an array of the wrong shape or a number of the wrong type or
            range, or a covariance block that is not symmetric positive semi-definite
            (:func:`check_covariance`), naming it.
        """
        if not isinstance(obj, dict):
            raise CovarianceFileError(f"{where} must be an object, got {type(obj).__name__}")
        for key in ("sigma_px", "dof", "intrinsics", "poses", "pose_gain"):
            if key not in obj:
                raise CovarianceFileError(f"{where}: missing field {key!r}")
        params = obj.get("params", list(PARAM_NAMES))
        known = [list(m.param_names) for m in lenses.LENSES.values()]
        if not isinstance(params, list) or params not in known:
            raise CovarianceFileError(f"{where}.params must be the parameter names of a lens model, one of {known}, "
                                      f"got {params!r:.200}")
        n = len(params)
        arrays = {key: numbers(obj[key], f"{where}.{key}", shape, error=CovarianceFileError)
                  for key, shape in (("intrinsics", (n, n)), ("poses", (n_views, 6, 6)),
                                     ("pose_gain", (n_views, 6, n)))}
        check_covariance(arrays["intrinsics"], f"{where}.intrinsics", params)
        for v, P in enumerate(arrays["poses"]):
            check_covariance(P, f"{where}.poses[{v}]", POSE_NAMES)
        # Symmetric to round-off (checked): use the symmetric part. Every P_v and C PSD make the whole
        # covariance PSD (its Schur complement in the pose blocks is block-diagonal P).
        arrays["intrinsics"] = 0.5 * (arrays["intrinsics"] + arrays["intrinsics"].T)
        arrays["poses"] = 0.5 * (arrays["poses"] + arrays["poses"].transpose(0, 2, 1))
        sigma = number(obj["sigma_px"], f"{where}.sigma_px", lo=0.0, error=CovarianceFileError)
        dof = integer(obj["dof"], f"{where}.dof", lo=1, error=CovarianceFileError)
        rule = obj.get("sigma_rule", "unbiased")
        if rule not in SIGMA_RULES:
            raise CovarianceFileError(f"{where}.sigma_rule must be one of {list(SIGMA_RULES)}, got {rule!r:.40}")
        observed = None
        if obj.get("observed_px") is not None:
            observed = numbers(obj["observed_px"], f"{where}.observed_px", (None, 2), error=CovarianceFileError)
        return cls(sigma, dof, arrays["intrinsics"], arrays["poses"], arrays["pose_gain"], rule, observed, tuple(params))


#: The names of a pose's parameters, in the order of :attr:`ParameterCovariance.poses`.
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")

#: A stored covariance is symmetric positive semi-definite to round-off: checked on its correlation
#: matrix R = D^-1/2 C D^-1/2 (unitless, so fx's px^2 and k3's tiny variance weigh alike), asymmetry
#: |R - R^T| and negative eigenvalues of (R + R^T)/2 at most this. Why 1e-6: we write the symmetric
#: part of sigma^2 (J^T J)^-1 in full precision (repr), so what we write is symmetric to ~1e-16; files of
#: older versions carried inv()'s round-off, measured at up to 2e-9 (OpenCV's calib1 with skew, cond(R)
#: 3e4); a rank-deficient covariance (fix_aspect: fx and fy correlated exactly) has eigenvalues of
#: +-1e-16. A hand-edited or corrupted matrix is off by the size of its entries (a negated block: -1;
#: one entry made +1000: hundreds).
PSD_TOLERANCE = 1e-6


def check_covariance(C: np.ndarray, where: str, names) -> None:
    """Refuse a covariance block that is not symmetric positive semi-definite to round-off (:data:`PSD_TOLERANCE`).

    Parameters
    ----------
    C : (n, n) ndarray
        A covariance, any units; rows and columns of fixed parameters are all zero.
    where : str
        Names the block in the message (file and key).
    names : sequence of str
        The parameters' names, for the message.

    Raises
    ------
    CovarianceFileError
        A negative variance, a fixed parameter (zero variance) with a non-zero covariance, an
        asymmetry or a negative eigenvalue beyond round-off; the message names the entries.
    """
    d = np.diag(C)
    if np.any(d < 0):
        i = int(np.argmin(d))
        raise CovarianceFileError(f"{where}: the variance of {names[i]} is negative ({d[i]:.4g}); a covariance "
                                  "has none (not positive semi-definite)")
    free = d > 0
    off = np.abs(C[~free]).max(initial=0.0)
    if off > 0:
        i = int(np.argmax(np.abs(C[~free]).max(axis=1)))
        raise CovarianceFileError(f"{where}: {names[int(np.flatnonzero(~free)[i])]} has variance 0 but a non-zero "
                                  "covariance with another parameter (not positive semi-definite)")
    s = np.sqrt(d[free])
    R = C[np.ix_(free, free)] / np.outer(s, s)
    idx = np.flatnonzero(free)
    asym = np.abs(R - R.T)
    if asym.max(initial=0.0) > PSD_TOLERANCE:
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        a, b = names[idx[i]], names[idx[j]]
        raise CovarianceFileError(
            f"{where} is not symmetric: [{a}, {b}] = {C[idx[i], idx[j]]:.6g} but [{b}, {a}] = {C[idx[j], idx[i]]:.6g}")
    if R.size:
        lam = np.linalg.eigvalsh(0.5 * (R + R.T))
        if lam[0] < -PSD_TOLERANCE:
            raise CovarianceFileError(
                f"{where} is not positive semi-definite: its correlation matrix has the eigenvalue {lam[0]:.4g} "
                f"(a covariance has none below 0; |correlation| <= 1 fails too: the largest is "
                f"{np.abs(R - np.diag(np.diag(R))).max(initial=0.0):.4g})")


def _selection(A: np.ndarray):
    """The rows of the full vector that the columns of ``A`` select, when ``A`` is a selection matrix; else None."""
    if A.shape[1] and np.all(np.count_nonzero(A, axis=0) == 1) and np.all(A.max(axis=0) == 1.0):
        return np.argmax(A, axis=0)
    return None
