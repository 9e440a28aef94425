"""Stage 5's problem (Zhang, MSR-TR-98-71, Sections 3.2-3.3): the reprojection error and its normal equations.

Zhang's maximum-likelihood estimate minimises (his eq. (10), with the
distortion of his Section 3.3)::

    F(g, p_1..p_V) = sum_v sum_j |m_vj - proj(g, p_v, M_vj)|^2        (pixels^2)

over the free intrinsics ``g`` (:class:`ParameterMap`) and each view's pose
``p_v = (rvec_v, t_v)``. :class:`ReprojectionProblem` is that function: for
a point ``(g, p)`` it returns the residuals and the per-view blocks of the
normal equations (:class:`calib.zhang.lm.NormalBlocks`), which is all that
:func:`calib.zhang.lm.levenberg_marquardt` needs. The Jacobians are
:mod:`calib.zhang.jacobians`.

How it is fast (nothing here changes the numbers)
-------------------------------------------------
- Residuals and Jacobians are *component-major*, ``(V, 2 N)``: all ``u`` of
  a view, then all ``v``, so every derivative is one contiguous row.
- The views are evaluated in chunks of about :data:`CHUNK_POINTS` points, so
  a chunk's Jacobians stay in cache; only the small blocks are kept.
- Each chunk length has one Jacobian buffer, filled again at every
  evaluation; its constant entries are written once
  (:func:`calib.zhang.jacobians.jacobian_buffer`) and its last row holds the
  residuals, so one product of the buffer with itself gives ``J^T J``,
  ``J^T e`` (and ``e^T e``) of a view at once.
- When every free parameter is one entry of the full intrinsic vector (no
  tied aspect ratio), only those Jacobian rows are built; otherwise all of
  the lens model's, mapped to the free parameters by ``A``.
"""

from __future__ import annotations

import functools

import numpy as np

from calib.model import Model
from calib.zhang.inputs import PackedViews
from calib.zhang.jacobians import fill_jacobian, jacobian_buffer
from calib.zhang.lm import NormalBlocks
from calib.zhang.weights import whiten_rows

#: Points per chunk of views in the Jacobian evaluation (keeps a chunk's Jacobians in cache).
CHUNK_POINTS = 2800


class ParameterMap:
    """The free intrinsic parameters of a model and how they fill the full intrinsic vector.

    ``full = base + A @ free`` with ``full`` in the order of the lens model's
    :attr:`~scenes.lenses.LensModel.param_names` (:data:`scenes.conventions.PARAM_NAMES`
    for brown_conrady); the Jacobian of the free parameters is ``J_full @ A``.

    Parameters
    ----------
    model : Model
    aspect_ratio : float
        ``fx / fy`` when ``model.fix_aspect``.
    principal_point : (2,) array_like, pixels
        ``(cx, cy)`` when ``model.fix_principal_point``.

    Attributes
    ----------
    lens : LensModel
    A : (n_full, n_g) ndarray, read-only
    names : list of str
        The free parameters, in the order of ``free``.
    base : (n_full,) ndarray
        The fixed values (the principal point, when fixed; else zeros).
    selection : list of int or None
        When every free parameter is one entry of the full vector (``A`` a
        selection matrix), their indices in it; otherwise None.
    aspect_ratio : float or None
        ``fx / fy`` when it is held, else None.
    principal_point : (float, float) or None
        ``(cx, cy)`` when it is held, else None.
    """

    def __init__(self, model: Model, *, aspect_ratio: float = 1.0, principal_point=None) -> None:
        model = Model.from_dict(model)
        self.lens = model.lens_model
        A, names, selection = _model_matrix(model, float(aspect_ratio))
        self.A = A
        self.names = list(names)
        self.base = np.zeros(len(self.lens.param_names))
        self.aspect_ratio = float(aspect_ratio) if model.fix_aspect else None
        self.principal_point = None
        if model.fix_principal_point:
            self.principal_point = tuple(float(c) for c in principal_point)
            self.base[self.lens.index("cx")], self.base[self.lens.index("cy")] = self.principal_point
        self.selection = None if selection is None else list(selection)

    @property
    def n_full(self) -> int:
        """Length of the full intrinsic vector."""
        return len(self.lens.param_names)

    def full(self, free: np.ndarray) -> np.ndarray:
        """(n_g,) free -> (n_full,) full intrinsics."""
        if self.selection is not None:
            full = self.base.copy()
            full[self.selection] = free
            return full
        return self.base + self.A @ free

    def free(self, full: np.ndarray) -> np.ndarray:
        """Least-squares projection of a full vector onto the model (e.g. ``fy`` from ``fx, fy`` with a fixed aspect)."""
        if self.selection is not None:
            return (np.asarray(full, float) - self.base)[self.selection]
        return np.linalg.lstsq(self.A, full - self.base, rcond=None)[0]


@functools.lru_cache(maxsize=128)
def _model_matrix(model: Model, aspect_ratio: float):
    """``A``, the free parameters' names and (for a plain selection) their indices, of a model (see :class:`ParameterMap`)."""
    full_names = model.param_names
    idx = {n: i for i, n in enumerate(full_names)}
    names = list(model.free_parameters())
    A = np.zeros((len(full_names), len(names)))
    for j, name in enumerate(names):
        A[idx[name], j] = 1.0
        if name == "fy" and model.fix_aspect:
            A[idx["fx"], j] = aspect_ratio  # fx = aspect_ratio * fy
    A.setflags(write=False)
    selection = None
    if np.all(np.sum(A != 0, axis=0) == 1) and np.all(A[A != 0] == 1.0):
        selection = tuple(int(np.flatnonzero(A[:, j])[0]) for j in range(A.shape[1]))
    return A, tuple(names), selection


class ReprojectionProblem:
    """Zhang's maximum-likelihood problem on packed views: residuals and normal-equation blocks.

    Parameters
    ----------
    views : PackedViews
    params : ParameterMap

    Attributes
    ----------
    n_global : int
        Free intrinsic parameters ``n_g``.
    n_views : int
    n_free : int
        All free parameters, ``n_g + 6 V``.
    mask_uv : (V, 2 N) ndarray
        1 for a real residual, 0 for padding (component-major, like the residuals).
    """

    def __init__(self, views: PackedViews, params: ParameterMap) -> None:
        self.params = params
        V, N = views.mask.shape
        self.n_views, self.n_global = V, len(params.names)
        self.n_free = self.n_global + 6 * V
        # Component-major observations (V, 2 N) and board points (V, 2, N).
        self._obs = views.uv_px.transpose(0, 2, 1).reshape(V, 2 * N)
        self._board_T = np.ascontiguousarray(views.board_xy.transpose(0, 2, 1))
        self._board_z = views.board_z  # a built board's heights (V, N), or None: flat
        self.mask_uv = np.concatenate([views.mask, views.mask], axis=1)
        self._padded = not np.all(views.mask == 1.0)
        self._whiten = views.whiten  # weighted points: residual and Jacobian rows whitened (calib.zhang.weights)
        self._AT = np.ascontiguousarray(params.A.T)
        self._lens = params.lens
        self._n_full = params.n_full
        self._rows = params.selection if params.selection is not None else list(range(self._n_full))
        chunk = max(1, CHUNK_POINTS // N)
        self._bounds = [(i, min(i + chunk, V)) for i in range(0, V, chunk)]
        self._buffers = {b - a: jacobian_buffer(b - a, N, self._rows, extra_rows=1) for a, b in self._bounds}

    def evaluate(self, g: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, NormalBlocks]:
        """Residuals and the blocks of ``J^T J`` and ``J^T e`` at ``(g, poses)``.

        Parameters
        ----------
        g : (n_g,) ndarray
            Free intrinsics.
        poses : (V, 6) ndarray
            ``(rvec, t)`` per view.

        Returns
        -------
        e : (V, 2 N) ndarray, pixels
            Projection minus observation, component-major, 0 at padding.
        blocks : NormalBlocks
        """
        full = self.params.full(g)
        V, ng = self.n_views, self.n_global
        if len(self._bounds) == 1:
            e, G = self._chunk(full, poses, 0, V)
            return e.copy(), NormalBlocks(G[:, :ng, :ng].sum(axis=0), G[:, :ng, ng:-1], G[:, ng:-1, ng:-1],
                                          G[:, :ng, -1].sum(axis=0), G[:, ng:-1, -1])
        e = np.empty((V, self._obs.shape[1]))
        U = np.zeros((ng, ng))
        ga = np.zeros(ng)
        W = np.empty((V, ng, 6))
        Vb = np.empty((V, 6, 6))
        gb = np.empty((V, 6))
        for a, b in self._bounds:
            e[a:b], G = self._chunk(full, poses, a, b)
            U += G[:, :ng, :ng].sum(axis=0)
            W[a:b] = G[:, :ng, ng:-1]
            Vb[a:b] = G[:, ng:-1, ng:-1]
            ga += G[:, :ng, -1].sum(axis=0)
            gb[a:b] = G[:, ng:-1, -1]
        return e, NormalBlocks(U, W, Vb, ga, gb)

    def _chunk(self, full, poses, a, b):
        """Residuals (n, 2 N) and per-view Gram matrices of ``[J_g; J_p; e]`` for views ``a .. b-1``."""
        buf = self._buffers[b - a]
        z = None if self._board_z is None else self._board_z[a:b]
        uv = fill_jacobian(self._board_T[a:b], full, poses[a:b, :3], poses[a:b, 3:], self._rows, buf, self._lens, z)
        np.subtract(uv.reshape(b - a, -1), self._obs[a:b], out=buf[:, -1])
        nf = self._n_full
        J = buf if self.params.selection is not None else np.concatenate([self._AT @ buf[:, :nf], buf[:, nf:]], axis=1)
        if self._whiten is not None:  # a new array: the buffer keeps the raw rows
            J = whiten_rows(J, self._whiten[a:b])
        # per view, the Gram matrix of [J_g; J_p; e] holds U_v, W_v, V_v, J_g^T e and J_p^T e at once
        if self._padded:  # J^T diag(mask) J (a copy: the buffer's constant rows must stay unmasked)
            Jm = J * self.mask_uv[a:b, None, :]
            return Jm[:, -1], Jm @ J.transpose(0, 2, 1)
        return J[:, -1], J @ J.transpose(0, 2, 1)
