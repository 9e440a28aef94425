"""Do the board's edges tell the same camera as its corners? The photometric fit's edge test.

The fit of all the board's pixels (``PhotometricOptions.pixels = "all"``) is the
efficient estimate when the model draws the images right. The fit of the inner
corners' discs alone (``"corners"``) is consistent under more: an X-junction's
centre does not move when the dark squares grow or shrink (ink spread, a tone
curve acting on the blur, a PSF the model draws wrong), nor when the edges
between the corners bend. The test asks whether the all-pixel estimate lies
inside the corners' own confidence region:

    chi2 = d^T C_corners^-1 d,    d = x_corners - x_all,

over the free intrinsics, refuted when chi-square's tail on ``n`` degrees of
freedom (``n`` the parameters compared) is below ``alpha``.

Where both fits are consistent, ``Var(d) = C_corners - C_all`` (Hausman 1978:
the efficient estimate is uncorrelated with its difference from any other), so
``chi2`` is ``sum_i lambda_i z_i^2`` with ``z_i`` standard normal and ``lambda_i``
in [0, 1] the share of each direction's variance that the edges remove (the
eigenvalues of ``C_corners^-1 (C_corners - C_all)``). That is stochastically
smaller than chi-square on ``n``: the test's size is at most ``alpha``, and its
mean is ``sum_i lambda_i`` (:func:`edge_test` reports it as ``expected``). The
conservative form is chosen over Hausman's own ``d^T (C_corners - C_all)^-1 d``
(exactly chi-square on ``n``) because the covariances of real images are not
exact: on the independent renderer's images of a user's folder (16 x 16 samples
per pixel, 8-bit codes, the model right) Hausman's statistic is 22-28 on 9
degrees of freedom where its mean is 9, at the threshold; the one here is 14-18
(its mean 5.4-5.9), under the threshold of 27.9 at ``alpha = 1e-3``
(tests/test_photometric_pixels.py). On OpenCV's webcams it is 530 (right) and
762 (left).

Pure numpy (scipy for the chi-square's tail); no I/O.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: The test's level: the all-pixel fit is refuted when chi2's tail probability is below it.
ALPHA = 1e-3


@dataclasses.dataclass(frozen=True)
class EdgeTest:
    """The outcome of :func:`edge_test`.

    Attributes
    ----------
    chi2 : float
        ``d^T C_corners^-1 d`` over the compared parameters (nan when none).
    dof : int
        The parameters compared.
    expected : float
        Its mean where both fits are consistent, ``trace(C_corners^-1 (C_corners - C_all))`` (at most ``dof``).
    p_value : float
        Chi-square's tail on ``dof`` at ``chi2`` (nan when ``dof == 0``): at least the true tail probability.
    alpha : float
        The level.
    refuted : bool
        ``p_value < alpha``: the all-pixel estimate lies outside the corners' confidence region.
    params : tuple of str
        The compared parameters (the free intrinsics).
    z : dict
        Per parameter, ``d / sqrt(C_corners)`` (its own diagonal).
    reason : str
        One sentence: what was found.
    """

    chi2: float
    dof: int
    expected: float
    p_value: float
    alpha: float
    refuted: bool
    params: tuple
    z: dict
    reason: str

    def to_dict(self) -> dict:
        return {"chi2": self.chi2, "dof": self.dof, "expected": self.expected, "p_value": self.p_value,
                "alpha": self.alpha, "refuted": self.refuted, "params": list(self.params), "z": dict(self.z),
                "reason": self.reason}


def edge_test(x_all, C_all, x_corners, C_corners, names, alpha: float = ALPHA) -> EdgeTest:
    """Test the all-pixel photometric fit against the corners' discs' fit of the same views.

    Parameters
    ----------
    x_all, x_corners : (n,) array_like
        The two fits' intrinsic vectors, same order (pixels for ``fx fy cx cy``, unitless distortion).
    C_all, C_corners : (n, n) array_like
        Their covariances (rows and columns of fixed parameters zero).
    names : sequence of str
        The parameters' names, length ``n``.
    alpha : float
        The level (0 < alpha < 1).

    Returns
    -------
    EdgeTest
    """
    x_all, x_corners = np.asarray(x_all, float), np.asarray(x_corners, float)
    C_all, C_corners = np.asarray(C_all, float), np.asarray(C_corners, float)
    n = len(names)
    if x_all.shape != (n,) or x_corners.shape != (n,) or C_all.shape != (n, n) or C_corners.shape != (n, n):
        raise ValueError(f"edge_test: shapes {x_all.shape}, {x_corners.shape}, {C_all.shape}, {C_corners.shape} "
                         f"do not match {n} parameters")
    if not (0.0 < alpha < 1.0):
        raise ValueError(f"edge_test: alpha must be in (0, 1), got {alpha!r}")
    nan = float("nan")
    finite = all(np.isfinite(a).all() for a in (x_all, x_corners, C_all, C_corners))
    free = np.diag(C_corners) > 0 if finite else np.zeros(n, bool)
    params = tuple(nm for nm, f in zip(names, free) if f)
    if not params:
        return EdgeTest(nan, 0, nan, nan, alpha, False, params, {}, "no free parameter with a finite covariance to compare")
    d = (x_corners - x_all)[free]
    Cc = C_corners[np.ix_(free, free)]
    z = {nm: float(di / math.sqrt(v)) for nm, di, v in zip(params, d, np.diag(Cc))}
    try:
        L = np.linalg.cholesky(0.5 * (Cc + Cc.T))
    except np.linalg.LinAlgError:
        return EdgeTest(nan, 0, nan, nan, alpha, False, params, z, "the corners' covariance is not positive definite")
    w = np.linalg.solve(L, d)
    chi2 = float(w @ w)
    Li = np.linalg.solve(L, np.eye(len(params)))
    expected = float(np.trace(Li @ (Cc - C_all[np.ix_(free, free)]) @ Li.T))
    dof = len(params)
    from scipy.stats import chi2 as chi2_dist  # noqa: PLC0415 (a dependency; only its tail is needed)

    p = float(chi2_dist.sf(chi2, dof))
    refuted = p < alpha
    worst = max(z, key=lambda k: abs(z[k]))
    reason = (f"the all-pixel fit lies {'outside' if refuted else 'inside'} the corners' confidence region "
              f"(chi-square {chi2:.1f} on {dof} degrees of freedom, p <= {p:.2g}, {expected:.1f} expected where both are "
              f"right; the largest, {worst}, by {z[worst]:+.1f} of the corners' standard deviations)"
              + (": the edges carry an error the corners do not" if refuted else ""))
    return EdgeTest(chi2, dof, expected, p, alpha, refuted, params, z, reason)
