"""Stage 5 (Zhang, MSR-TR-98-71, Sections 3.2-3.3): maximum-likelihood refinement by Levenberg-Marquardt.

The problem
-----------
Minimise the reprojection error over the intrinsics and every view's pose
(Zhang's eq. (10), with the distortion of his Section 3.3: his "complete
maximum likelihood estimation")::

    F(g, p_1..p_V) = sum_v sum_j |m_vj - proj(g, p_v, M_vj)|^2        (pixels^2)

``g`` are the free intrinsic parameters (``n_g`` of them, at most 10) and
``p_v = (rvec_v, t_v)`` the 6 pose parameters of view ``v`` (Zhang
parametrises rotations by Rodrigues vectors, as here). The problem itself,
its residuals and the blocks below, is
:class:`calib.zhang.problem.ReprojectionProblem`; :func:`levenberg_marquardt`
is handed it and knows nothing else about cameras.

The normal equations and their block structure
----------------------------------------------
With residuals ``e`` and Jacobian ``J = [J_g | J_p1 .. J_pV]``, a view's
residuals depend only on ``g`` and its own ``p_v``, so ``J^T J`` is an arrow
matrix::

    [ U      W_1 .. W_V ]     U   = sum_v J_g,v^T J_g,v        (n_g x n_g)
    [ W_1^T  V_1        ]     W_v = J_g,v^T J_p,v              (n_g x 6)
    [  :          .     ]     V_v = J_p,v^T J_p,v              (6 x 6)
    [ W_V^T         V_V ]

The damped step ``(J^T J + lambda diag(J^T J)) d = J^T e`` (Marquardt's
scaling) is solved, after Jacobi scaling of every parameter by
``diag(J^T J)^-1/2`` (for accuracy: the parameters' scales differ by orders
of magnitude), by eliminating the poses, the Schur complement::

    S   = U* - sum_v W_v V_v*^-1 W_v^T,     r = J_g^T e - sum_v W_v V_v*^-1 J_pv^T e
    S d_g = r,       d_pv = V_v*^-1 (J_pv^T e - W_v^T d_g)

(``*`` = damped). One batched solve with every view's 6 x 6 block gives both
``V_v*^-1 W_v^T`` and ``V_v*^-1 J_pv^T e``, so an iteration costs O(V) and not
O(V^3); the scaling and everything else that does not depend on ``lambda`` is
computed once per Jacobian, not once per trial ``lambda``. The new point is ``x - d``.

Damping
-------
``lambda`` starts at ``lambda0`` and follows Nielsen's rule (Madsen, Nielsen &
Tingleff, "Methods for non-linear least squares problems", 2004): with the
gain ratio ``rho = (F - F_new) / (d^T g + lambda d^T D d)`` (actual over
predicted decrease), an accepted step (``F_new < F``) sets
``lambda <- lambda max(1/3, 1 - (2 rho - 1)^3)`` and ``nu <- 2``; a refused
one sets ``lambda <- nu lambda``, ``nu <- 2 nu`` and the step is solved again
with the same Jacobian (a trial whose damped system cannot be solved counts as
refused). Past ``lambda = 1e16`` no step lowers the cost.

Stopping rules (checked in this order; ``F`` the cost, ``x`` all parameters)
---------------------------------------------------------------------------
1. gradient: ``max_i |J_i^T e| / (|J_i| |e|) <= gtol`` (the residual is
   orthogonal to every column of J; MINPACK's gtol), or ``F = 0``;
2. cost, in three forms. (a) After an accepted step,
   ``F_old - F_new <= ftol * F_old``. (b) Before a step with little damping
   (``lambda <= 1e-3``) is evaluated, its predicted decrease
   ``d^T g + lambda d^T D d <= ftol * F`` (the step is not taken, saving an
   evaluation); a refused step (any damping) whose predicted decrease was
   ``<= ftol * F`` counts the same: no more damped trials are made (the
   change is lost in the rounding of ``F``). (c) When the last two decreases shrink by
   ``r = dF_k / dF_(k-1) <= 1/2``, the decreases still to come, if they keep
   shrinking at least that fast (linear or faster convergence), sum to at
   most ``dF_k r / (1 - r)``; that being ``<= ftol * F`` stops one iteration
   earlier. Near the optimum a decrease is the squared step in units of the
   parameters' standard deviations times ``F / dof``, so the default
   ``ftol = 1e-15`` stops when the step is about ``sqrt(1e-15 dof)``
   standard deviations: far below any uncertainty, near the rounding of the
   cost (needed: on OpenCV's calib1 corners, whose k2 is poorly determined,
   ``ftol = 1e-12`` leaves k2 1.7e-6 from the optimum);
3. step: ``|d| <= xtol * (xtol + |x|)`` (accepted or, when no step lowers the
   cost, the smallest tried step);
4. ``max_iter`` iterations: *not* converged. An iteration is one accepted
   step and the refused trials (more damping, same Jacobian) before it; every
   trial evaluates the residuals and the Jacobian at its point, so a run makes
   ``LMResult.evaluations >= iterations + 1`` evaluations;
5. ``lambda > 1e16`` with none of 1-3: *not* converged.

The result says which rule stopped it (``message``) and whether that counts as
converged.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from calib.solve.arrow import arrow_inverse, prepare, scaled_step  # noqa: F401 (arrow_inverse: its old home)

LAMBDA0 = 1e-7
LAMBDA_MIN = 1e-15
LAMBDA_MAX = 1e16


@dataclasses.dataclass
class NormalBlocks:
    """The blocks of ``J^T J`` and ``J^T e`` at one point (module docstring).

    Attributes
    ----------
    U : (n_g, n_g) ndarray
        ``sum_v J_g,v^T J_g,v``.
    W : (V, n_g, 6) ndarray
        ``J_g,v^T J_p,v``.
    Vb : (V, 6, 6) ndarray
        ``J_p,v^T J_p,v``.
    ga : (n_g,) ndarray
        ``J_g^T e``.
    gb : (V, 6) ndarray
        ``J_p,v^T e_v``.
    """

    U: np.ndarray
    W: np.ndarray
    Vb: np.ndarray
    ga: np.ndarray
    gb: np.ndarray


class Problem(Protocol):
    """What :func:`levenberg_marquardt` is handed (e.g. :class:`calib.zhang.problem.ReprojectionProblem`)."""

    def evaluate(self, g: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, NormalBlocks]:
        """Residuals ``e`` (V, M), pixels, and the :class:`NormalBlocks` at ``(g, poses)``."""


@dataclasses.dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    g : (n_g,) ndarray
        Free global (intrinsic) parameters.
    poses : (V, 6) ndarray
        ``(rvec, t)`` per view.
    cost : float
        Final ``F``, pixels^2.
    residuals : (V, M) ndarray
        Final residuals (0 at padding).
    iterations : int
        Iterations: each ends with an accepted step, or with the stopping rule
        that ended the run (the damping trials of a refused step are part of
        their iteration, not iterations of their own).
    evaluations : int
        Evaluations of the residuals and Jacobian, the initial one included
        (one per trial step, accepted or refused).
    converged : bool
    message : str
    cost_history : list of float
        ``F`` at the start and after every iteration.
    blocks : NormalBlocks or None
        At the final point (None if the start was not finite).
    """

    g: np.ndarray
    poses: np.ndarray
    cost: float
    residuals: np.ndarray
    iterations: int
    evaluations: int
    converged: bool
    message: str
    cost_history: list
    blocks: NormalBlocks | None = None


def levenberg_marquardt(
    problem: Problem,
    g0: np.ndarray,
    poses0: np.ndarray,
    *,
    max_iter: int = 100,
    ftol: float = 1e-15,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    lambda0: float = LAMBDA0,
) -> LMResult:
    """Levenberg-Marquardt with the Schur complement over per-view pose blocks.

    Parameters
    ----------
    problem : Problem
        ``problem.evaluate(g, poses)`` -> ``(e, blocks)``: residuals ``e``
        (V, M) in pixels and the :class:`NormalBlocks` at that point (the
        problem may accumulate them over chunks of views, so the Jacobians
        never need to exist all at once).
    g0 : (n_g,) ndarray
    poses0 : (V, 6) ndarray
    max_iter, ftol, xtol, gtol
        See the stopping rules in the module docstring.
    lambda0 : float
        Initial damping.

    Returns
    -------
    LMResult
    """
    g = np.asarray(g0, float).copy()
    P = np.asarray(poses0, float).copy()
    lam, nu = float(lambda0), 2.0
    e, blocks = problem.evaluate(g, P)
    evaluations = 1
    F = float(np.dot(e.ravel(), e.ravel()))
    history = [F]
    if not np.isfinite(F):
        return LMResult(g, P, F, e, 0, evaluations, False, "the initial estimate gives non-finite residuals",
                        history, None)
    iterations = 0
    converged, message = False, ""
    dF_prev = 0.0
    while True:
        # Rule 1: gradient (cosine of the residual and each Jacobian column).
        if F == 0.0:
            converged, message = True, "zero residuals"
            break
        prep, cosine = _gradient_cosine(blocks, F)
        if cosine <= gtol:
            converged, message = True, f"gradient: max |J_i^T e| / (|J_i| |e|) = {cosine:.3g} <= gtol = {gtol:g}"
            break
        if iterations >= max_iter:
            converged, message = False, f"did not converge in max_iter = {max_iter} iterations"
            break
        iterations += 1
        x_norm = np.sqrt(np.dot(g, g) + np.dot(P.ravel(), P.ravel()))
        x_tol = xtol * (xtol + x_norm)
        trial = _damped_trials(problem, prep, g, P, F, lam, nu, x_tol, ftol)
        lam, nu, evaluations = trial.lam, trial.nu, evaluations + trial.evaluations
        if not trial.accepted:
            converged, message = _refused(trial, F, ftol, lam, x_tol)
            history.append(F)
            break
        dF = F - trial.F
        F_old = F
        g, P, e, blocks, F = trial.g, trial.P, trial.e, trial.blocks, trial.F
        history.append(F)
        if dF <= ftol * F_old:
            converged, message = True, f"cost: F_old - F_new = {dF:.3g} <= ftol * F_old = {ftol * F_old:.3g}"
            break
        # Rule 2, extrapolated: decreases shrinking geometrically by r leave at most dF r / (1 - r).
        ratio = dF / dF_prev if dF_prev > 0 else 1.0
        if ratio <= 0.5 and dF * ratio / (1.0 - ratio) <= ftol * F:
            converged, message = True, (
                f"cost: decreases shrink by {ratio:.2g} per iteration, the remaining decrease "
                f"{dF * ratio / (1.0 - ratio):.3g} <= ftol * F = {ftol * F:.3g}"
            )
            break
        dF_prev = dF
        if trial.step_norm <= x_tol:
            converged, message = True, f"step: |dx| = {trial.step_norm:.3g} <= xtol (xtol + |x|) = {x_tol:.3g}"
            break
    return LMResult(g, P, F, e, iterations, evaluations, converged, message, history, blocks)


def _gradient_cosine(blocks: NormalBlocks, F: float):
    """The scaled normal equations (None with a zero Jacobian column) and rule 1's ``max |J_i^T e| / (|J_i| |e|)``."""
    U, W, Vb, ga, gb = blocks.U, blocks.W, blocks.Vb, blocks.ga, blocks.gb
    try:
        prep = prepare(U, W, Vb, ga, gb)
        # |J_i^T e| / |J_i| is the scaled gradient
        return prep, max(np.abs(prep.gas).max(), np.abs(prep.gbs).max()) / np.sqrt(F)
    except np.linalg.LinAlgError:  # a zero Jacobian column: no step can be solved for
        dU = np.diag(U)
        dV = np.diagonal(Vb, axis1=1, axis2=2)
        return None, max(np.max(np.abs(ga) / np.sqrt(np.maximum(dU, 1e-300))),
                         np.max(np.abs(gb) / np.sqrt(np.maximum(dV, 1e-300)))) / np.sqrt(F)


@dataclasses.dataclass
class _Trial:
    """How one iteration's damped trials ended: the damping after them and, if accepted, the new point."""

    accepted: bool
    lam: float
    nu: float
    evaluations: int
    step_norm: float
    predicted: float
    g: np.ndarray | None = None
    P: np.ndarray | None = None
    e: np.ndarray | None = None
    blocks: NormalBlocks | None = None
    F: float = np.inf


def _damped_trials(problem, prep, g, P, F, lam, nu, x_tol, ftol) -> _Trial:
    """One iteration's trial steps with more and more damping (same Jacobian), until one lowers F (module docstring)."""
    evaluations = 0
    step_norm, predicted = np.inf, np.inf
    while lam <= LAMBDA_MAX:
        try:
            if prep is None:
                raise np.linalg.LinAlgError("a parameter does not change any residual")
            dgs, dps = scaled_step(prep, lam)
            dg, dp = dgs * prep.sg, dps * prep.sp
            dps = dps.ravel()
            norm = np.sqrt(np.dot(dg, dg) + np.dot(dp.ravel(), dp.ravel()))
            # Predicted decrease of the linear model: 2 d^T g - d^T J^T J d = d^T g + lambda d^T D d
            # (in scaled units D = I).
            pred = np.dot(dgs, prep.gas) + np.dot(dps, prep.gbs.ravel()) + lam * (np.dot(dgs, dgs) + np.dot(dps, dps))
            if not (np.isfinite(norm) and np.isfinite(pred)):
                raise np.linalg.LinAlgError("non-finite step")
        except np.linalg.LinAlgError:
            lam, nu = lam * nu, 2.0 * nu
            continue
        step_norm, predicted = norm, pred
        if 0.0 <= predicted <= ftol * F and lam <= 1e-3:
            break  # rule 2, predicted: the (nearly Gauss-Newton) step cannot lower F by more than ftol F
        g_new, P_new = g - dg, P - dp
        # The Jacobian is evaluated with the trial residuals: steps are nearly always accepted.
        e_new, blocks_new = problem.evaluate(g_new, P_new)
        evaluations += 1
        F_new = float(np.dot(e_new.ravel(), e_new.ravel()))
        if np.isfinite(F_new) and F_new < F:
            rho = (F - F_new) / predicted if predicted > 0 else 1.0
            # Nielsen's update: less damping after a step the linear model predicted well.
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), LAMBDA_MIN)
            return _Trial(True, lam, 2.0, evaluations, step_norm, predicted, g_new, P_new, e_new, blocks_new, F_new)
        if step_norm <= x_tol or 0.0 <= predicted <= ftol * F:
            break
        lam, nu = lam * nu, 2.0 * nu
    return _Trial(False, lam, nu, evaluations, step_norm, predicted)


def _refused(trial: _Trial, F: float, ftol: float, lam: float, x_tol: float) -> tuple[bool, str]:
    """``(converged, message)`` when no trial step of an iteration lowered the cost (rules 2, 3 and 5)."""
    predicted = trial.predicted
    if 0.0 <= predicted <= ftol * F and lam <= 1e-3:
        return True, f"cost: predicted decrease {predicted:.3g} <= ftol * F = {ftol * F:.3g}"
    if 0.0 <= predicted <= ftol * F:
        return True, (f"cost: a step predicted to lower F by only {predicted:.3g} <= ftol * F = {ftol * F:.3g} "
                      "does not lower it: the cost is at its minimum to rounding")
    if lam <= LAMBDA_MAX:
        return True, f"step: no step lowers the cost and |dx| = {trial.step_norm:.3g} <= xtol (xtol + |x|) = {x_tol:.3g}"
    return False, "no step lowers the cost (lambda > 1e16) and the gradient is not zero"
