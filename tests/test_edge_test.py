"""The edge test of the all-pixel photometric fit against the corners' discs' (calib/photometric/edge_test.py).

Pure numpy: draws of the two estimates from the joint law the test assumes
(the corners' estimate is the efficient one plus independent noise of
covariance ``C_corners - C_all``), and the degenerate cases.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, chi2

from calib.photometric.edge_test import ALPHA, edge_test

NAMES = ("fx", "fy", "cx", "cy", "k1")


def _covariances(rng, n=5):
    """``C_all``, ``C_corners`` and their difference, the edges removing 30-80 % of each direction's variance."""
    A = rng.normal(size=(n, n))
    C_c = A @ A.T + 0.1 * np.eye(n)
    L = np.linalg.cholesky(C_c)
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    share = rng.uniform(0.3, 0.8, n)
    extra = L @ Q @ np.diag(share) @ Q.T @ L.T
    return C_c - extra, C_c, extra


def test_law_and_level_under_consistency():
    """2000 draws where both fits are consistent: chi2's mean is ``expected`` = the sum of the shares (within 4 of its
    standard errors, ``sqrt(2 sum share^2 / n)``), below the dof, and the refusals at a 5 % level are no more than a
    binomial at 5 % allows at 1e-4 (the test's size is at most its level)."""
    rng = np.random.default_rng(7)
    C_all, C_c, extra = _covariances(rng)
    share = np.linalg.eigvals(np.linalg.solve(C_c, extra)).real
    La, Le = np.linalg.cholesky(C_all), np.linalg.cholesky(extra)
    truth = np.array([500.0, 500.0, 320.0, 240.0, -0.1])
    n, stats, refused = 2000, [], 0
    for _ in range(n):
        xa = truth + La @ rng.normal(size=5)
        xc = xa + Le @ rng.normal(size=5)
        t = edge_test(xa, C_all, xc, C_c, NAMES, alpha=0.05)
        assert t.dof == 5 and t.params == NAMES
        stats.append(t.chi2)
        refused += t.refuted
    stats = np.array(stats)
    assert t.expected == pytest.approx(share.sum(), rel=1e-9) and t.expected < 5
    assert abs(stats.mean() - share.sum()) < 4 * np.sqrt(2 * np.sum(share**2) / n), (stats.mean(), share.sum())
    assert refused <= binom.isf(1e-4, n, 0.05), refused
    # the p-value is chi-square's tail on the dof
    t = edge_test(xa, C_all, xc, C_c, NAMES)
    assert t.p_value == pytest.approx(chi2.sf(t.chi2, 5), rel=1e-9) and t.alpha == ALPHA


def test_a_shift_beyond_the_noise_refutes_the_edges():
    rng = np.random.default_rng(8)
    C_all, C_c, extra = _covariances(rng)
    xa = np.array([500.0, 500.0, 320.0, 240.0, -0.1])
    shift = np.zeros(5)
    shift[3] = 6 * np.sqrt(C_c[3, 3])  # cy moved by 6 of the corners' standard deviations
    t = edge_test(xa, C_all, xa + shift, C_c, NAMES)
    assert t.refuted and t.p_value < ALPHA and t.z["cy"] == pytest.approx(6.0)
    assert "cy" in t.reason and "the edges carry an error" in t.reason
    assert not edge_test(xa, C_all, xa + shift / 6, C_c, NAMES).refuted  # one standard deviation: inside


def test_fixed_parameters_are_left_out():
    rng = np.random.default_rng(9)
    C_all, C_c, _ = _covariances(rng)
    for C in (C_all, C_c):  # k1 fixed: zero row and column
        C[4, :] = C[:, 4] = 0.0
    xa = np.array([500.0, 500.0, 320.0, 240.0, 0.0])
    t = edge_test(xa, C_all, xa + 0.01, C_c, NAMES)
    assert t.params == NAMES[:4] and t.dof == 4 and set(t.z) == set(NAMES[:4])


def test_bad_input():
    C = np.eye(5)
    with pytest.raises(ValueError, match="do not match 5 parameters"):
        edge_test(np.zeros(4), C, np.zeros(5), C, NAMES)
    with pytest.raises(ValueError, match="alpha must be"):
        edge_test(np.zeros(5), C, np.zeros(5), 2 * C, NAMES, alpha=1.5)
    nan = edge_test(np.full(5, np.nan), C, np.zeros(5), 2 * C, NAMES)
    assert nan.dof == 0 and not nan.refuted
    bad = np.eye(5)
    bad[0, 1] = bad[1, 0] = 2.0  # positive diagonal, not positive definite
    t = edge_test(np.zeros(5), 0.5 * C, np.zeros(5), bad, NAMES)
    assert t.dof == 0 and not t.refuted and "not positive definite" in t.reason
