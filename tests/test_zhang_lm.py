"""calib/zhang/lm.py directly: Levenberg-Marquardt on small bundle-shaped problems, one test per stopping rule.

The toy problem has the arrow structure of a calibration (globals ``g``
shared by every view, 6 parameters per view) but no camera: per view ``v``
and point ``j``::

    e_vj = a_vj . p_v + g_1 b_vj + h(g_0 c_vj) - y_vj,      h(x) = x (linear) or exp(x)

so its least-squares solution is known independently (``numpy.linalg.lstsq``
on the stacked dense Jacobian when ``h`` is linear).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.zhang.lm import LAMBDA_MAX, NormalBlocks, levenberg_marquardt

V, M = 4, 30


class Toy:
    """The module docstring's problem; ``evaluate`` returns (e (V, M), NormalBlocks) of ``J = de/dx``."""

    def __init__(self, rng, nonlinear: bool, noise: float = 0.1, dead_global: bool = False):
        self.a = rng.normal(size=(V, M, 6))
        self.b = rng.normal(size=(V, M))
        self.c = rng.uniform(-1, 1, size=(V, M))
        self.nonlinear = nonlinear
        self.dead = dead_global  # g_1 multiplies nothing: a zero Jacobian column
        self.g_true = np.array([0.7, -1.3])
        self.p_true = rng.normal(size=(V, 6))
        self.y = self._model(self.g_true, self.p_true) + noise * rng.normal(size=(V, M))

    def _h(self, x):
        return (np.exp(x), np.exp(x)) if self.nonlinear else (x, np.ones_like(x))

    def _model(self, g, P):
        h, _ = self._h(g[0] * self.c)
        return np.einsum("vjk,vk->vj", self.a, P) + (0.0 if self.dead else g[1] * self.b) + h

    def jacobian(self, g):
        _, dh = self._h(g[0] * self.c)
        J_g = np.stack([dh * self.c, np.zeros_like(self.b) if self.dead else self.b], axis=-1)  # (V, M, 2)
        return J_g, self.a

    def evaluate(self, g, P):
        e = self._model(g, P) - self.y
        J_g, J_p = self.jacobian(g)
        blocks = NormalBlocks(U=np.einsum("vji,vjk->ik", J_g, J_g), W=np.einsum("vji,vjk->vik", J_g, J_p),
                              Vb=np.einsum("vji,vjk->vik", J_p, J_p), ga=np.einsum("vji,vj->i", J_g, e),
                              gb=np.einsum("vji,vj->vi", J_p, e))
        return e, blocks

    def dense_lstsq(self):
        """The linear problem's least-squares solution from the stacked dense Jacobian (independent of lm)."""
        J = np.zeros((V * M, 2 + 6 * V))
        for v in range(V):
            J[v * M:(v + 1) * M, 0] = self.c[v]
            J[v * M:(v + 1) * M, 1] = self.b[v]
            J[v * M:(v + 1) * M, 2 + 6 * v:8 + 6 * v] = self.a[v]
        x = np.linalg.lstsq(J, self.y.reshape(-1), rcond=None)[0]
        return x[:2], x[2:].reshape(V, 6)


def test_reaches_the_dense_least_squares_solution(rng):
    toy = Toy(rng, nonlinear=False)
    res = levenberg_marquardt(toy, np.zeros(2), np.zeros((V, 6)))
    g, P = toy.dense_lstsq()
    # a linear problem: the optimum is one linear solve; both are backward stable on a
    # well-conditioned J (cond ~ 10), so they agree to ~1e-13; 1e-9 is the margin
    assert res.converged, res.message
    np.testing.assert_allclose(res.g, g, atol=1e-9)
    np.testing.assert_allclose(res.poses, P, atol=1e-9)
    assert res.evaluations >= res.iterations + 1
    assert res.cost_history[0] > res.cost_history[-1] == pytest.approx(res.cost)
    assert all(b <= a for a, b in zip(res.cost_history, res.cost_history[1:]))  # never accepts an increase


def test_nonlinear_problem_converges_by_a_stated_rule(rng):
    toy = Toy(rng, nonlinear=True, noise=0.05)
    res = levenberg_marquardt(toy, np.array([0.0, 0.0]), np.zeros((V, 6)))
    assert res.converged and res.message.split(":")[0] in ("gradient", "cost", "step"), res.message
    # at the optimum the gradient J^T e is orthogonal to every column (the defining property)
    _, blocks = toy.evaluate(res.g, res.poses)
    assert np.abs(blocks.ga).max() < 1e-6 * np.sqrt(res.cost) * np.sqrt(np.diag(blocks.U)).max()


def test_zero_residuals_stop_at_once(rng):
    toy = Toy(rng, nonlinear=True, noise=0.0)
    res = levenberg_marquardt(toy, toy.g_true, toy.p_true)
    assert res.converged and res.message == "zero residuals" and res.iterations == 0


def test_gradient_rule_at_the_optimum(rng):
    toy = Toy(rng, nonlinear=False)
    g, P = toy.dense_lstsq()
    res = levenberg_marquardt(toy, g, P, gtol=1e-8)
    assert res.converged and res.message.startswith("gradient:") and res.iterations == 0, res.message


def test_cost_rule(rng):
    # ftol = 0.5: the second accepted step of Gauss-Newton on a nearly linear problem lowers F by far less
    toy = Toy(rng, nonlinear=True, noise=0.05)
    res = levenberg_marquardt(toy, np.zeros(2), np.zeros((V, 6)), ftol=0.5, gtol=0.0, xtol=0.0)
    assert res.converged and res.message.startswith("cost:"), res.message


def test_step_rule(rng):
    toy = Toy(rng, nonlinear=True, noise=0.05)
    res = levenberg_marquardt(toy, np.zeros(2), np.zeros((V, 6)), ftol=0.0, gtol=0.0, xtol=1e-2)
    assert res.converged and res.message.startswith("step:"), res.message


def test_max_iter_is_not_convergence(rng):
    toy = Toy(rng, nonlinear=True, noise=0.05)
    res = levenberg_marquardt(toy, np.array([3.0, 0.0]), np.zeros((V, 6)), max_iter=1, ftol=0.0, gtol=0.0, xtol=0.0)
    assert not res.converged and res.message == "did not converge in max_iter = 1 iterations"
    assert res.iterations == 1


def test_non_finite_start_is_refused(rng):
    toy = Toy(rng, nonlinear=True)
    with np.errstate(over="ignore"):
        res = levenberg_marquardt(toy, np.array([1000.0, 0.0]), np.zeros((V, 6)))  # exp(1000) overflows
    assert not res.converged and res.message == "the initial estimate gives non-finite residuals"
    assert res.iterations == 0 and res.blocks is None


def test_a_parameter_that_changes_nothing_is_not_convergence(rng):
    # a zero Jacobian column: no damped system can be solved, lambda runs past its limit
    toy = Toy(rng, nonlinear=False, dead_global=True)
    res = levenberg_marquardt(toy, np.zeros(2), np.zeros((V, 6)))
    assert not res.converged
    assert LAMBDA_MAX == 1e16 and res.message == "no step lowers the cost (lambda > 1e16) and the gradient is not zero"
