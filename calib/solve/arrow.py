"""The arrow matrix of a bundle problem: globals ``g`` shared by all views, ``m`` parameters per view.

``J^T J`` (or any information matrix of that shape) has the blocks::

    [ U      W_1 .. W_V ]     U   (n_g x n_g)   the globals (intrinsics, ...)
    [ W_1^T  V_1        ]     W_v (n_g x m)     their coupling with view v
    [  :          .     ]     V_v (m x m)       view v's own parameters (a pose: m = 6)
    [ W_V^T         V_V ]

and eliminating the views (the Schur complement
``S = U - sum_v W_v V_v^-1 W_v^T``) solves it in ``O(V)``. One solver for
every user: the Levenberg-Marquardt steps of :mod:`calib.zhang.lm` and
:mod:`calib.photometric.lm` (:func:`prepare`, :func:`scaled_step`), the
covariance (:func:`arrow_inverse`: :mod:`calib.covariance`, the photometric
fit), the bound's and the lessons' marginal information
(:func:`schur_complement`: :mod:`calib.uncertainty.bound`,
:mod:`benchmarks.lessons.observability`). The derivation and the damping:
:mod:`calib.zhang.lm`. Pure numpy, the lowest room of :mod:`calib`.

Shapes: ``U`` (n_g, n_g), ``W`` (V, n_g, m), ``Vb`` (V, m, m), right-hand sides
``ga`` (n_g,) and ``gb`` (V, m).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Prepared:
    """The Jacobi-scaled normal equations of one point, ready for steps with any damping."""

    sg: np.ndarray  # (n_g,) scale factors diag(J^T J)^-1/2 of the intrinsics
    sp: np.ndarray  # (V, m) and of the views' parameters
    Us: np.ndarray  # (n_g, n_g) scaled U
    Vs: np.ndarray  # (V, m, m) scaled V_v
    B: np.ndarray  # (V, m, n_g + 1): [W_v^T, J_pv^T e], scaled
    Ws_flat: np.ndarray  # (n_g, m V): the scaled W_v side by side
    gas: np.ndarray  # (n_g,) scaled J_g^T e
    gbs: np.ndarray  # (V, m) scaled J_p^T e


def prepare(U, W, Vb, ga, gb) -> Prepared:
    """Jacobi scaling (:mod:`calib.zhang.lm`'s docstring) and the parts of the Schur solve that do not depend on lambda.

    Raises
    ------
    numpy.linalg.LinAlgError
        If a parameter changes no residual (a zero diagonal entry).
    """
    # Jacobi scaling: with s = diag(J^T J)^-1/2 the scaled matrix has a unit diagonal, which keeps
    # the solve accurate when parameters differ by orders of magnitude in scale (pixels, metres,
    # distortion coefficients); Marquardt's lambda diag(J^T J) becomes lambda I.
    sg, sp, Us, Ws, Vs = jacobi_scaled(U, W, Vb)
    V, ng, m = len(Vs), len(Us), Vs.shape[-1]
    gbs = gb * sp
    B = np.empty((V, m, ng + 1))
    B[:, :, :ng] = Ws.transpose(0, 2, 1)
    B[:, :, ng] = gbs
    return Prepared(sg, sp, Us, Vs, B, Ws.transpose(1, 0, 2).reshape(ng, m * V), ga * sg, gbs)


def scaled_step(prep: Prepared, lam: float):
    """The damped step in scaled units, ``(dg / sg, dp / sp)``, by the Schur complement.

    ``S = Us + lam I - sum_v W_v V_v*^-1 W_v^T``: one batched solve per view gives both
    ``V_v*^-1 W_v^T`` and ``V_v*^-1 J_pv^T e``, and the sum over views is one matrix product.
    """
    V, ng, m = len(prep.Vs), len(prep.Us), prep.Vs.shape[-1]
    im = np.arange(m)
    Vd = prep.Vs.copy()
    Vd[:, im, im] += lam
    X = np.linalg.solve(Vd, prep.B)  # (V, m, n_g + 1)
    SR = prep.Ws_flat @ X.reshape(m * V, ng + 1)
    S = prep.Us - SR[:, :ng]
    ig = np.arange(ng)
    S[ig, ig] += lam
    dgs = np.linalg.solve(S, prep.gas - SR[:, ng])
    dps = X[:, :, ng] - X[:, :, :ng] @ dgs
    return dgs, dps


def jacobi_scaled(U, W, Vb):
    """Jacobi scale factors and the scaled blocks (copies): ``s_i = (J^T J)_ii^-1/2``."""
    dU = U.diagonal()
    dV = Vb.diagonal(0, 1, 2)
    if not (dU.min() > 0 and dV.min() > 0):
        raise np.linalg.LinAlgError("a parameter does not change any residual (zero Jacobian column)")
    sg = 1.0 / np.sqrt(dU)
    sp = 1.0 / np.sqrt(dV)  # (V, m)
    Us = U * sg[:, None] * sg[None, :]
    Ws = W * sg[None, :, None] * sp[:, None, :]
    Vs = Vb * sp[:, :, None] * sp[:, None, :]
    return sg, sp, Us, Ws, Vs


def arrow_inverse(U, W, Vb):
    """``(J^T J)^-1`` of the arrow matrix, factored: its global block, the pose gains and the pose blocks' inverses.

    With ``S = U - sum_v W_v V_v^-1 W_v^T`` (the undamped Schur complement)
    and ``G_v = V_v^-1 W_v^T``, the inverse is::

        [ C          -C G_v^T                    ]     C = S^-1
        [ -G_v C     delta_vw V_v^-1 + G_v C G_w^T ]

    Multiply ``C`` and ``V_v^-1`` by ``sigma^2`` for the covariance
    (:class:`calib.covariance.ParameterCovariance`). Computed on the
    Jacobi-scaled (unit-diagonal) matrix, then unscaled.

    Returns
    -------
    C : (n_g, n_g) ndarray
    G : (V, m, n_g) ndarray
    V_inv : (V, m, m) ndarray

    Raises
    ------
    numpy.linalg.LinAlgError
        A singular block or Schur complement.
    """
    sg, sp, Us, Ws, Vs = jacobi_scaled(U, W, Vb)
    Vinv = np.linalg.inv(Vs)  # (V, 6, 6), scaled
    Y = Vinv @ Ws.transpose(0, 2, 1)  # (V, 6, n_g): V_v^-1 W_v^T, scaled
    S = Us - np.einsum("vki,vkj->ij", Ws.transpose(0, 2, 1), Y)
    C_s = np.linalg.inv(S)
    if not (np.all(np.isfinite(C_s)) and np.all(np.isfinite(Vinv))):
        raise np.linalg.LinAlgError("J^T J is singular")
    C = C_s * sg[:, None] * sg[None, :]
    G = Y * sp[:, :, None] / sg[None, None, :]
    V_inv = Vinv * sp[:, :, None] * sp[:, None, :]
    return C, G, V_inv


def predicted_decrease(prep: Prepared, dgs: np.ndarray, dps: np.ndarray, lam: float) -> float:
    """The decrease of ``F`` the damped model predicts for a scaled step: ``d^T (J^T e) + lam d^T D d``."""
    return float(dgs @ prep.gas + np.sum(dps * prep.gbs) + lam * (dgs @ dgs + np.sum(dps * dps)))


def schur_complement(U, W, Vb, ga=None, gb=None, *, pinv: bool = False):
    """The globals' marginal information ``S = U - sum_v W_v V_v^-1 W_v^T`` (unscaled).

    Parameters
    ----------
    U : (n_g, n_g), W : (V, n_g, m), Vb : (V, m, m) ndarray
    ga : (n_g,), gb : (V, m) ndarray, optional
        A right-hand side to reduce with it: ``r = ga - sum_v W_v V_v^-1 gb_v``.
    pinv : bool
        Invert the view blocks by the pseudo-inverse (a view block may be
        singular: the lessons' degenerate views), instead of solving.

    Returns
    -------
    S : (n_g, n_g) ndarray
    r : (n_g,) ndarray
        Only when ``ga`` is given.

    Raises
    ------
    numpy.linalg.LinAlgError
        A singular view block (without ``pinv``).
    """
    U, W, Vb = (np.asarray(a, float) for a in (U, W, Vb))
    Wt = W.transpose(0, 2, 1)  # (V, m, n_g)
    X = np.linalg.pinv(Vb) @ Wt if pinv else np.linalg.solve(Vb, Wt)  # V_v^-1 W_v^T
    S = U - np.sum(W @ X, axis=0)
    if ga is None:
        return S
    gb = np.asarray(gb, float)
    y = (np.linalg.pinv(Vb) @ gb[..., None] if pinv else np.linalg.solve(Vb, gb[..., None]))[..., 0]
    return S, np.asarray(ga, float) - np.einsum("vgm,vm->g", W, y)
