"""Levenberg-Marquardt over shared globals and per-view blocks, by the Schur complement over the views.

The problem (weighted least squares, residuals ``e = observed - predicted``
already multiplied by ``1 / sigma`` per pixel, so ``F`` is a chi-square)::

    F(g, p_1..p_V) = sum_v |e_v(g, p_v)|^2

``g``: the ``n_g`` free intrinsics and distortion, shared; ``p_v``: the ``m``
parameters of view ``v`` (its pose and its photometric nuisances). A view's
pixels depend on ``g`` and its own ``p_v`` only, so ``J^T J`` is an arrow
matrix of ``U = sum_v J_g^T J_g`` (n_g x n_g), ``W_v = J_g^T J_pv`` (n_g x m)
and ``V_v = J_pv^T J_pv`` (m x m). The damped step
``(J^T J + lambda D) d = J^T e`` with Marquardt's ``D = diag(J^T J)``, after
Jacobi scaling, eliminates the views::

    S = U* - sum_v W_v V_v*^-1 W_v^T,   r = J_g^T e - sum_v W_v V_v*^-1 J_pv^T e
    S d_g = r,   d_pv = V_v*^-1 (J_pv^T e - W_v^T d_g)

(``*``: damped), one batched ``m x m`` solve per view: an iteration is
O(V), not O(V^3). The new point is ``x + d``.

Damping follows Nielsen's rule (Madsen, Nielsen & Tingleff 2004): gain ratio
``rho = (F - F_new) / (d^T g + lambda d^T D d)``; accepted (``F_new < F``):
``lambda *= max(1/3, 1 - (2 rho - 1)^3)``; refused: ``lambda *= nu``, ``nu *= 2``.

Stopping rule. ``F`` is in units of the noise variance, so the predicted
decrease of an undamped step is its squared length in standard deviations
(Mahalanobis): the fit stops when the predicted decrease of the step is below
``stop_decrease`` (default ``1e-2``: a step of at most 0.1 standard
deviation in the metric of the normal equations, whose effect on the error
variance is under 1 %). Each Jacobian costs a differentiable render of every
view, so iterations are kept few: ``max_iter`` (default 20) Jacobians at most
(not converged, but returned as such, when they run out).

Weights. The pixel variance depends on the predicted intensity, so the
weights are recomputed at every accepted point (``reweight``); a trial
point's cost is compared with the current one under the same weights.

Divergence (raised as :class:`~calib.errors.DivergenceError`,
nothing returned): a non-finite cost or Jacobian at an accepted point, or no
step lowering the cost (``lambda > 1e12``) while the predicted decrease is
still large.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from calib.errors import DivergenceError
from calib.solve.arrow import arrow_inverse, predicted_decrease, prepare, scaled_step

LAMBDA0 = 1e-4
LAMBDA_MAX = 1e12


@dataclasses.dataclass
class Blocks:
    """The normal-equation blocks at one point (see the module docstring).

    Attributes
    ----------
    cost : float
        ``F`` (chi-square).
    U : (n_g, n_g) ndarray
    W : (V, n_g, m) ndarray
    Vb : (V, m, m) ndarray
    ga : (n_g,) ndarray
        ``J_g^T e``.
    gb : (V, m) ndarray
        ``J_pv^T e``.
    """

    cost: float
    U: np.ndarray
    W: np.ndarray
    Vb: np.ndarray
    ga: np.ndarray
    gb: np.ndarray

    def finite(self) -> bool:
        return bool(np.isfinite(self.cost) and all(np.all(np.isfinite(a)) for a in (self.U, self.W, self.Vb, self.ga, self.gb)))


@dataclasses.dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`: the point, its blocks, and how the loop stopped."""

    g: np.ndarray
    P: np.ndarray
    blocks: Blocks
    iterations: int
    converged: bool
    message: str
    cost_history: list
    interrupted: bool = False


def damped_step(b: Blocks, lam: float):
    """Solve the damped normal equations by the Schur complement (:func:`calib.solve.arrow.scaled_step`).

    Returns
    -------
    dg : (n_g,) ndarray
    dP : (V, m) ndarray
    predicted : float
        Predicted decrease of ``F``: ``d^T (J^T e) + lambda d^T D d``.
    """
    prep = prepare(b.U, b.W, b.Vb, b.ga, b.gb)
    dgs, dPs = scaled_step(prep, lam)
    return dgs * prep.sg, dPs * prep.sp, predicted_decrease(prep, dgs, dPs, lam)


def covariance(b: Blocks):
    """Covariance of the globals, ``(U - sum W V^-1 W^T)^-1``, and the per-view diagonal variances.

    With residuals in units of their standard deviations this is the inverse
    Fisher information of the model at the point (no rescaling);
    :func:`calib.solve.arrow.arrow_inverse`.

    Returns
    -------
    C_g : (n_g, n_g) ndarray
    C_p_diag : (V, m) ndarray
    """
    C_g, Y, Vinv = arrow_inverse(b.U, b.W, b.Vb)  # Y = V_v^-1 W_v^T, (V, m, n_g)
    C_p = np.diagonal(Vinv, axis1=1, axis2=2) + np.einsum("vmg,gh,vmh->vm", Y, C_g, Y)
    return C_g, C_p


def levenberg_marquardt(
    linearise: Callable[[np.ndarray, np.ndarray], Blocks],
    g0: np.ndarray,
    P0: np.ndarray,
    *,
    reweight: Callable[[], Blocks] | None = None,
    max_iter: int = 20,
    stop_decrease: float = 1e-2,
    stop_relative: float = 0.0,
    valid: Callable[[np.ndarray, np.ndarray], str | None] | None = None,
    interrupt: Callable[[], bool] | None = None,
    progress=None,
) -> LMResult:
    """Minimise ``F`` from ``(g0, P0)``.

    Parameters
    ----------
    linearise : callable ``(g, P) -> Blocks``
        The cost and the normal-equation blocks at a point (one Jacobian
        render of every view), with the current weights. A trial point is
        linearised at once: accepted, its Jacobian is the next one, so an
        iteration costs one render of the Jacobians and no separate cost render.
    reweight : callable ``() -> Blocks``, optional
        Called after a step is accepted: the blocks of the point last
        linearised, with the weights recomputed there (iteratively reweighted
        least squares: the variance depends on the predicted intensity).
    g0 : (n_g,) ndarray
    P0 : (V, m) ndarray
    stop_relative : float
        Also stop when the predicted decrease is at most this fraction of the cost (for a pass whose
        weights are not the noise's, where ``stop_decrease`` has no unit: 0, off, by default).
    valid : callable ``(g, P) -> None or reason``, optional
        A trial point for which this returns a reason is refused without rendering.
    interrupt : callable ``() -> bool``, optional
        Asked after a refused trial point once a step has been accepted: True
        returns at once, ``interrupted`` (e.g. the caller must make its pixel
        mask again at the current point before going on). A point refused
        before any accepted step only raises the damping.
    progress : tqdm-like, optional
        Ticked once per Jacobian (trial point), its postfix the chi-square, the step's predicted
        decrease and the damping.

    Raises
    ------
    DivergenceError
        See the module docstring.
    """
    g = np.asarray(g0, float).copy()
    P = np.asarray(P0, float).copy()
    b = linearise(g, P)
    if not b.finite():
        raise DivergenceError("photometric fit: the cost or its Jacobian is not finite at the initial estimate")
    if reweight is not None:
        b = reweight()
    history = [b.cost]
    lam, nu = LAMBDA0, 2.0
    it = 0
    evaluations = 1
    while True:
        try:
            dg, dP, pred = damped_step(b, lam)
        except np.linalg.LinAlgError as exc:
            raise DivergenceError(f"photometric fit: the normal equations are singular at iteration {it} ({exc})") from None
        if not np.isfinite(pred):
            raise DivergenceError(f"photometric fit: the step is not finite at iteration {it}")
        if pred <= stop_decrease and lam <= 1e-2:
            return LMResult(g, P, b, it, True, f"predicted decrease {pred:.3g} <= {stop_decrease:g} (chi-square units)", history)
        if pred <= stop_relative * b.cost and lam <= 1e-2:
            return LMResult(g, P, b, it, True, f"predicted decrease {pred:.3g} <= {stop_relative:g} of the cost", history)
        if evaluations > max_iter:
            return LMResult(g, P, b, it, False, f"{max_iter} Jacobians without meeting the stopping rule "
                            f"(last predicted decrease {pred:.3g})", history)
        g_new, P_new = g + dg, P + dP
        reason = valid(g_new, P_new) if valid is not None else None
        trial = None
        if reason is None:
            trial = linearise(g_new, P_new)
            evaluations += 1
            if progress is not None:  # one tick per Jacobian (the unit of cost): chi-square, step, damping
                progress.update(1)
                progress.set_postfix(chi2=f"{min(b.cost, trial.cost):.6g}", step_decrease=f"{pred:.3g}",
                                     lam=f"{lam:.2g}", refresh=False)
        elif interrupt is not None and it > 0 and interrupt():
            # Only after a step was accepted: at the starting point the caller's remedy (make the
            # mask again here) would change nothing, and the same step would be refused again;
            # there the step is refused like any other and the damping shortens it.
            return LMResult(g, P, b, it, False, f"interrupted: {reason}", history, interrupted=True)
        if trial is not None and trial.finite() and trial.cost < b.cost:
            rho = (b.cost - trial.cost) / pred if pred > 0 else 1.0
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            g, P, b = g_new, P_new, trial
            if reweight is not None:
                b = reweight()
            it += 1
            history.append(b.cost)
            continue
        if trial is not None and trial.finite() and pred <= stop_decrease:
            # The model predicts less than the tolerance and the cost does not go down: done.
            return LMResult(g, P, b, it, True, f"no step lowers the cost and the predicted decrease {pred:.3g} "
                            f"<= {stop_decrease:g}", history)
        lam *= nu
        nu *= 2.0
        if lam > LAMBDA_MAX:
            why = f" (last trial point: {reason})" if reason else ""
            raise DivergenceError(
                f"photometric fit diverged at iteration {it}: no step lowers the cost (chi-square {b.cost:.6g}) "
                f"although the model predicts a decrease of {pred:.3g}{why}"
            )
