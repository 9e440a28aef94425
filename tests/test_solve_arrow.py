"""calib/solve/arrow.py against dense linear algebra on the same arrow matrix.

The arrow matrices are random ``J^T J`` of a bundle-shaped Jacobian (globals
shared by every view, ``m`` parameters per view) with columns of very
different scales, as in a calibration. Tolerances: the scaled matrices have
condition numbers of a few thousand (printed by the fixture's check), so a
backward-stable solve agrees with the dense one to ``cond * eps ~ 1e-12``
relative; 1e-9 leaves three orders of margin and still fails on any wrong
block (a wrong sign or a missing term is an O(1) error).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.solve.arrow import arrow_inverse, predicted_decrease, prepare, scaled_step, schur_complement

RTOL = 1e-9


def _arrow(rng, n_g=5, V=4, m=6, rows=40):
    """``(H, g, blocks)``: a dense ``J^T J``, ``J^T e`` and their arrow blocks (U, W, Vb, ga, gb)."""
    scales_g = 10.0 ** rng.uniform(-3, 3, n_g)  # pixels vs distortion coefficients
    J_g = rng.normal(size=(V, rows, n_g)) * scales_g
    J_p = rng.normal(size=(V, rows, m)) * 10.0 ** rng.uniform(-1, 1, (V, 1, m))
    e = rng.normal(size=(V, rows))
    n = n_g + V * m
    J = np.zeros((V * rows, n))
    for v in range(V):
        J[v * rows:(v + 1) * rows, :n_g] = J_g[v]
        J[v * rows:(v + 1) * rows, n_g + v * m:n_g + (v + 1) * m] = J_p[v]
    H, g = J.T @ J, J.T @ e.reshape(-1)
    U = np.einsum("vri,vrj->ij", J_g, J_g)
    W = np.einsum("vri,vrj->vij", J_g, J_p)
    Vb = np.einsum("vri,vrj->vij", J_p, J_p)
    ga = np.einsum("vri,vr->i", J_g, e)
    gb = np.einsum("vri,vr->vi", J_p, e)
    return H, g, (U, W, Vb, ga, gb)


def _close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert np.max(np.abs(a - b)) <= RTOL * np.max(np.abs(b)), np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_blocks_are_the_dense_matrix(rng):
    H, g, (U, W, Vb, ga, gb) = _arrow(rng)
    _close(H[:5, :5], U)
    _close(H[:5, 5 + 6:5 + 12], W[1])
    _close(H[5 + 12:5 + 18, 5 + 12:5 + 18], Vb[2])
    d = np.sqrt(np.diag(H))
    assert np.linalg.cond(H / np.outer(d, d)) < 1e5  # the RTOL argument above


@pytest.mark.parametrize("m", [6, 3])
@pytest.mark.parametrize("lam", [0.0, 1e-3, 10.0])
def test_damped_step_is_the_dense_solve(rng, m, lam):
    """Marquardt's step ``(H + lam diag(H)) d = g``, solved by the Schur complement in scaled units."""
    H, g, blocks = _arrow(rng, m=m)
    prep = prepare(*blocks)
    dgs, dps = scaled_step(prep, lam)
    dense = np.linalg.solve(H + lam * np.diag(np.diag(H)), g)
    _close(np.concatenate([dgs * prep.sg, (dps * prep.sp).ravel()]), dense)
    # the predicted decrease d^T g + lam d^T D d, D = diag(H)
    want = dense @ g + lam * dense @ (np.diag(H) * dense)
    assert predicted_decrease(prep, dgs, dps, lam) == pytest.approx(want, rel=RTOL)


def test_arrow_inverse_is_the_dense_inverse(rng):
    H, _, (U, W, Vb, _, _) = _arrow(rng)
    C, G, V_inv = arrow_inverse(U, W, Vb)
    Hi = np.linalg.inv(H)
    n_g = len(U)
    _close(C, Hi[:n_g, :n_g])
    for v in range(len(Vb)):
        sl = slice(n_g + 6 * v, n_g + 6 * v + 6)
        _close(-G[v] @ C, Hi[sl, :n_g])  # Cov(p_v, g) = -G_v C
        _close(V_inv[v] + G[v] @ C @ G[v].T, Hi[sl, sl])  # Cov(p_v, p_v)
        _close(V_inv[v], np.linalg.inv(Vb[v]))
    w = slice(n_g + 6, n_g + 12)
    _close(G[0] @ C @ G[1].T, Hi[n_g:n_g + 6, w])  # across views: G_v C G_w^T


@pytest.mark.parametrize("pinv", [False, True])
def test_schur_complement_is_the_marginal_information(rng, pinv):
    """``S^-1`` is the globals' block of ``H^-1``; ``S^-1 r`` the globals of the full solve."""
    H, g, (U, W, Vb, ga, gb) = _arrow(rng)
    S, r = schur_complement(U, W, Vb, ga, gb, pinv=pinv)
    n_g = len(U)
    _close(np.linalg.inv(S), np.linalg.inv(H)[:n_g, :n_g])
    _close(np.linalg.solve(S, r), np.linalg.solve(H, g)[:n_g])
    _close(schur_complement(U, W, Vb, pinv=pinv), S)


def test_a_parameter_that_changes_nothing_is_refused(rng):
    _, _, (U, W, Vb, ga, gb) = _arrow(rng)
    U, W = U.copy(), W.copy()
    U[2, :] = U[:, 2] = 0.0
    W[:, 2, :] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        prepare(U, W, Vb, ga, gb)
    with pytest.raises(np.linalg.LinAlgError):
        arrow_inverse(U, W, Vb)
