"""Zhang's maximum-likelihood stage with the board's bow: mrcal's two ``calobject_warp`` parameters.

A real board is not flat. mrcal models its bow as (``scenes.board_shape``)::

    z(X, Y) = w_x (1 - u^2) + w_y (1 - v^2),     u, v in [-1, 1] across the point grid

(``u = 2 (X - X_min) / (X_max - X_min) - 1`` over all views' board points, so
over a chessboard's inner corners, as ``mrcal.ref_calibration_object``), in the
board frame's +z. :class:`WarpedProblem` is
:class:`calib.zhang.problem.ReprojectionProblem` with the board points at
``(X, Y, z)`` and ``w = (w_x, w_y)`` (metres) appended to the global block: the
same residuals, the normal equations' arrow shape unchanged (``w`` is shared by
every view, like the intrinsics), so :func:`calib.zhang.lm.levenberg_marquardt`
minimises it as it is.

Jacobians (analytic; ``tests/test_zhang_board_warp.py`` checks them against
central differences). A point ``P = (X, Y, z)`` of view ``v`` is, in the camera,
``X_c = R P + t = X r_1 + Y r_2 + z r_3 + t``: :func:`calib.zhang.jacobians.project_views`
with the heights as its ``board_z`` gives ``d uv / d intrinsics`` and ``d uv / d (rvec, t)``
(the rotation's through all three columns of ``R``), and::

    d uv / d w_x    = (d uv / d X_c) r_3 (1 - u^2),    d uv / d w_y likewise with (1 - v^2)

(``d uv / d X_c`` is the ``d / dt`` rows). A built board's own heights
(:class:`calib.zhang.inputs.PackedViews` ``board_z``) are added to the bow's.

The result's ``covariance`` holds the intrinsics' covariance with the warp
marginalised (the intrinsic block of ``sigma^2 (J^T J)^-1`` over every
parameter, warp included) and the poses' own blocks; the poses' coupling
through the warp is not stored (:class:`calib.covariance.ParameterCovariance`
has no place for two more global parameters), so the projection uncertainty
of a warp fit leaves the warp's share of the poses' correlation out.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.covariance import ParameterCovariance
from calib.solve.arrow import arrow_inverse
from calib.zhang.inputs import PackedViews
from calib.zhang.jacobians import project_views
from scenes.rotation import rvec_to_matrix
from calib.zhang.lm import NormalBlocks, levenberg_marquardt
from calib.zhang.problem import ParameterMap

#: Names of the two warp parameters (metres), in the order of the global block's tail.
WARP_NAMES = ("board_warp_x_m", "board_warp_y_m")


def warp_basis(board_xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(V, N, 2) ndarray: ``(1 - u^2, 1 - v^2)`` of every board point (module docstring; 0 at padding)."""
    real = mask > 0
    pts = board_xy[real]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    uv = 2.0 * (board_xy - lo) / span - 1.0
    return np.where(real[..., None], 1.0 - uv * uv, 0.0)


class WarpedProblem:
    """The reprojection problem of a bowed board: global parameters ``(free intrinsics, w_x, w_y)``.

    Parameters
    ----------
    views : PackedViews
    params : ParameterMap

    Attributes
    ----------
    n_global : int
        ``n_g + 2``.
    n_views, n_free : int
    """

    def __init__(self, views: PackedViews, params: ParameterMap) -> None:
        self.params = params
        V, N = views.mask.shape
        self.n_views, self.n_global = V, len(params.names) + 2
        self.n_free = self.n_global + 6 * V
        self._xy = views.board_xy
        self._basis = warp_basis(views.board_xy, views.mask)
        self._z0 = views.board_z
        self._obs = views.uv_px.transpose(0, 2, 1).reshape(V, 2 * N)  # component-major, as ReprojectionProblem
        self.mask_uv = np.concatenate([views.mask, views.mask], axis=1)
        self._rows = params.selection if params.selection is not None else list(range(params.n_full))

    def jacobian(self, g: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Projections and Jacobians at ``(g, poses)``.

        Returns
        -------
        uv_px : (V, 2 N) ndarray, component-major
        J_global : (V, n_g + 2, 2 N) ndarray
            ``d uv / d (free intrinsics, w_x, w_y)``.
        J_pose : (V, 6, 2 N) ndarray
            ``d uv / d (rvec, t)`` of the point's own view.
        """
        V, N = self._xy.shape[:2]
        ng = self.n_global - 2
        full = self.params.full(np.asarray(g[:ng], float))
        R = rvec_to_matrix(poses[:, :3]).reshape(V, 3, 3)
        z = self._basis @ np.asarray(g[ng:], float)  # (V, N) heights, metres
        if self._z0 is not None:  # a built board's own heights, the bow on top
            z = z + self._z0
        # the points at (X, Y, z): project_views' board_z (its rotation derivative included)
        uv, J_i, J_p = project_views(self._xy, full, poses[:, :3], poses[:, 3:], jacobian=True, rows=self._rows,
                                     lens=self.params.lens, board_z=z)
        J_i, J_p = J_i.reshape(V, -1, 2 * N), J_p.reshape(V, 6, 2 * N)  # component-major already
        if self.params.selection is None:
            J_i = np.einsum("kg,vkm->vgm", self.params.A, J_i)
        d_dz = np.einsum("vj,vjm->vm", R[:, :, 2], J_p[:, 3:6])  # d uv / d z = (d uv / d X_c) r_3
        B = np.concatenate([self._basis, self._basis], axis=1)  # (V, 2 N, 2)
        J_w = d_dz[:, None, :] * B.transpose(0, 2, 1)
        return uv.reshape(V, 2 * N), np.concatenate([J_i, J_w], axis=1), J_p

    def evaluate(self, g: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, NormalBlocks]:
        """Residuals (V, 2 N) and the blocks of ``J^T J``, ``J^T e`` (:class:`calib.zhang.lm.Problem`)."""
        uv, Jg, Jp = self.jacobian(g, poses)
        m = self.mask_uv
        e = (uv - self._obs) * m
        Jg, Jp = Jg * m[:, None, :], Jp * m[:, None, :]
        U = np.einsum("vam,vbm->ab", Jg, Jg)
        W = np.einsum("vam,vbm->vab", Jg, Jp)
        Vb = np.einsum("vam,vbm->vab", Jp, Jp)
        return e, NormalBlocks(U, W, Vb, np.einsum("vam,vm->a", Jg, e), np.einsum("vam,vm->va", Jp, e))


def refine_with_warp(views: PackedViews, params: ParameterMap, g0: np.ndarray, poses0: np.ndarray, **lm_options):
    """Stage 5 with the warp: Levenberg-Marquardt from the flat estimate and ``w = 0``.

    Returns
    -------
    lm : calib.zhang.lm.LMResult
        Over the intrinsics and poses only (``g`` and ``blocks`` restricted to the intrinsics), ready for
        :func:`calib.zhang.pipeline._result`.
    warp : dict
        ``board_warp_m`` (2,), ``board_warp_stddev_m`` (2,), ``board_warp_covariance_m2`` (2, 2) and
        ``intrinsics_covariance_free`` (the free intrinsics' marginal covariance, (n_g, n_g), px^2),
        plus ``blocks_full`` (the normal blocks over every parameter).
    """
    problem = WarpedProblem(views, params)
    lm = levenberg_marquardt(problem, np.concatenate([g0, np.zeros(2)]), poses0, **lm_options)
    ng = len(params.names)
    blocks = lm.blocks
    short = None if blocks is None else NormalBlocks(blocks.U[:ng, :ng], blocks.W[:, :ng], blocks.Vb,
                                                     blocks.ga[:ng], blocks.gb)
    warp = {"board_warp_m": lm.g[ng:].copy(), "blocks_full": blocks, "n_free": problem.n_free}
    return dataclasses.replace(lm, g=lm.g[:ng].copy(), blocks=short), warp


def marginal_covariance(warp: dict, params: ParameterMap, sigma_px: float, dof: int, observed_px) -> tuple:
    """The covariance with the warp marginalised (module docstring) and the warp's own.

    Returns
    -------
    covariance : ParameterCovariance
    warp_cov_m2 : (2, 2) ndarray
    """
    b = warp["blocks_full"]
    ng = len(params.names)
    C, G, Vinv = arrow_inverse(b.U, b.W, b.Vb)
    s2 = float(sigma_px) ** 2
    A = params.A
    C_full = A @ C[:ng, :ng] @ A.T
    G_full = G[:, :, :ng] @ np.linalg.pinv(A)
    cov = ParameterCovariance(sigma_px=float(sigma_px), dof=int(dof), intrinsics=s2 * C_full, poses=s2 * Vinv,
                              pose_gain=G_full, observed_px=observed_px, params=params.lens.param_names)
    return cov, s2 * C[ng:, ng:]


def intrinsic_stddev(cov: ParameterCovariance, params: ParameterMap, fix_aspect: bool) -> dict:
    """Standard deviations of the estimated intrinsics (as :func:`calib.zhang.pipeline._result` reports them)."""
    sd = cov.stddev()
    return {n: sd.get(n, 0.0) for n in params.lens.param_names if n in params.names or (n == "fx" and fix_aspect)}
