"""The refining detector: each corner fitted by a model of a blurred sharp X-junction, with its covariance.

Model (per corner, in the image's linear intensities)
------------------------------------------------------
Near an inner corner the board is four squares bounded by two straight lines
through the corner: a homography maps lines to lines, so without lens
distortion the sharp board inside those four squares is exactly an
X-junction. Distortion bends each line: over a 12 px window the default
lens's bend moves the corner of a straight-line fit by ~0.009 px RMS, so each line
is a parabola in its own frame (its curvature ``kappa_k``, 1/pixels, fitted).
With ``c = (cu, cv)`` the corner (pixels, :mod:`scenes.conventions`), ``a1,
a2`` the angles of the two lines' normals at ``c``, and ``x`` a point of the
image plane::

    t_k(x) = -sin(a_k) (u - cu) + cos(a_k) (v - cv)                         coordinate along line k, pixels
    d_k(x) = cos(a_k) (u - cu) + sin(a_k) (v - cv) + kappa_k t_k^2 / 2      signed distance to line k, pixels
    I(x)   = m + h * erf(d_1 / (sqrt(2) s)) * erf(d_2 / (sqrt(2) s))

``m = (black + white) / 2`` and ``h = (white - black) / 2`` are the fitted
black and white levels (either sign: which squares are dark is not assumed),
and each erf is a sharp edge convolved with a Gaussian PSF of sigma ``s``
(fitted). The product of the two blurred edges is the blurred junction when
the lines are perpendicular; for oblique lines it is the junction blurred by
a Gaussian whose covariance is diagonal in the lines' frame (a slightly
anisotropic PSF). With the lines straight every version is point-symmetric about ``c``, as
the true junction is, so the mismatch moves no corner; the bent lines are not
point-symmetric, which is why their curvature is fitted rather than ignored.

A pixel's value is ``I`` integrated over its area (a box filter, the
renderer's and a sensor's): the mean of ``I`` over ``K x K`` sub-pixel
points, each standing for a ``1/K``-wide cell whose own box is folded into the
Gaussian (``s^2 = sigma_psf^2 + 1 / (12 K^2)``, the box's variance; :data:`SUBSAMPLES`).
Pixels are used inside a disc around the corner that stays within the four
squares (:func:`window_radii`). The image is first decoded to linear
intensities (8/16-bit codes are sRGB, :func:`calib.detection.linear_images.decode`).

Weights and covariance
----------------------
Each pixel is weighted by the inverse of its variance, ``var = a + b y`` (read
noise, shot noise; ``y`` the model's linear value) plus the quantisation of
its code (:mod:`calib.detection.pixel_variance`): from the dataset's sensor spec
when it is known, otherwise ``a, b`` are fitted to the residuals of the flat
pixels (far from both lines) of an unweighted first pass over all corners of
the image. The 9 parameters ``(cu, cv, a1, a2, sigma_psf^2, m, h, kappa1, kappa2)`` are
fitted by Levenberg-Marquardt per corner (all corners of an image at once,
in numpy).

Curvature
---------
Fitted per corner, a line's curvature trades against the corner's offset
along its normal (``kappa t^2 / 2`` has a non-zero mean over the window), which
inflated the corner's variance 2.1-2.4 times. But line 1 through a corner is
the image of the board row through it, which passes through every corner of
that row (line 2: the column), so once all corners are refined each line's
curvature is the parabola through the three nearest corners of its row
(column) (:func:`grid_curvatures`; a corner's own error moves it by ~1e-5 /
px, its corner by ~2e-4 px). The curvatures are then held at those values
and the other parameters moved to their optimum given them, to first order
from the fit's ``J^T W J`` (:func:`_conditional_optimum`; a full second fit
gives the same corners within 3e-5 px RMS). A corner whose row or column
lacks three refined corners keeps its fitted curvature. The corner's 2 x 2
covariance is the ``(cu, cv)`` block of ``(J^T W J)^-1`` over the parameters
not held, at the optimum, pixels^2 (the grid's curvatures taken as known).

A corner whose fit fails (moves more than :data:`MAX_SHIFT_PX` from its start,
loses its contrast, or blurs beyond its window) is left out of the view with
the others kept; a view left with fewer than half its corners fails.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.detection.linear_images import LinearImage, decode
from calib.errors import DetectionError
from calib.detection.pixel_variance import AffineVariance, fit_affine_variance, sensor_variance
from scenes.errors import InputError

#: Sub-pixel points per pixel side for the pixel-area integral. A 1/K-wide box taken as a Gaussian is not
#: one: on noise-free exact-board renders (3 views of the default spec, 32 x 32 samples a pixel) K = 2 leaves 0.007 px
#: RMS of corner error, K = 3 0.004 px, K = 4 0.003 px. 3, not 4: a sharp image supersampled on a grid of
#: 4 x 4 points a pixel (tests/_synthetic_board.py) is a staircase in the corner's position with the same
#: steps as a K = 4 model, the fit's cost then has a flat bottom and walls, and the covariance from its
#: curvature overstates the scatter twice over (tests/test_refine.py's covariance test: 0.51, at K = 3 0.90).
SUBSAMPLES = 3
#: Largest window radius, pixels (information grows with the edges' length; 12 px of edge is plenty).
MAX_RADIUS_PX = 12.0
#: Smallest usable window radius, pixels: below it a corner has too few pixels for 9 parameters.
MIN_RADIUS_PX = 2.0
#: A refined corner farther than this from its start is a failed fit (start detectors are within ~0.5 px).
MAX_SHIFT_PX = 2.0
#: Levenberg-Marquardt iterations and stopping rule: stop when every corner's step is below XTOL_PX.
MAX_ITERATIONS = 10
XTOL_PX = 1e-4
#: Parameters per corner: (cu, cv, a1, a2, sigma_psf^2, m, h, kappa1, kappa2).
NPARAM = 9

_SQRT2 = math.sqrt(2.0)


@dataclasses.dataclass
class RefinedCorners:
    """Refined corners of one image.

    Attributes
    ----------
    ok : (N,) bool ndarray
        Which of the start corners were refined (the others failed; see the module docstring).
    uv_px : (N, 2) ndarray, pixels
        Refined corners (the start corner where ``ok`` is false).
    covariance_px2 : (N, 2, 2) ndarray, pixels^2
        Covariance of each refined corner (NaN where ``ok`` is false).
    sigma_px : (N,) ndarray
        Fitted PSF sigma, pixels.
    noise : AffineVariance
        The pixel variance model used for the weights.
    """

    ok: np.ndarray
    uv_px: np.ndarray
    covariance_px2: np.ndarray
    sigma_px: np.ndarray
    noise: AffineVariance


def window_radii(grid_px: np.ndarray) -> np.ndarray:
    """Radius of each corner's disc of pixels, pixels: inside the corner's four squares.

    The far edges of a square with sides ``s1, s2`` along the lines, at an
    angle ``theta``, lie ``s * |sin theta|`` from the corner; the disc keeps
    two pixels (blur and the pixel's own extent) away from them.

    Parameters
    ----------
    grid_px : (rows, cols, 2) ndarray, pixels: the corners in board order.

    Returns
    -------
    (rows * cols,) ndarray, pixels, clipped to [MIN_RADIUS_PX, MAX_RADIUS_PX].
    """
    g = np.asarray(grid_px, float)
    ex = _neighbour_step(g, axis=1)
    ey = _neighbour_step(g, axis=0)
    sx, sy = np.linalg.norm(ex, axis=-1), np.linalg.norm(ey, axis=-1)
    sin = np.abs(ex[..., 0] * ey[..., 1] - ex[..., 1] * ey[..., 0]) / np.maximum(sx * sy, 1e-12)
    r = np.minimum(sx, sy) * sin - 2.0
    return np.clip(r, MIN_RADIUS_PX, MAX_RADIUS_PX).ravel()


def _neighbour_step(g: np.ndarray, axis: int) -> np.ndarray:
    """(rows, cols, 2): each corner's shortest step to a neighbour along ``axis`` (oriented along +axis)."""
    d = np.diff(g, axis=axis)
    fwd = np.concatenate([d, d.take([-1], axis=axis)], axis=axis)
    bwd = np.concatenate([d.take([0], axis=axis), d], axis=axis)
    shorter = np.linalg.norm(fwd, axis=-1) <= np.linalg.norm(bwd, axis=-1)
    return np.where(shorter[..., None], fwd, bwd)


def _initial_angles(grid_px: np.ndarray) -> np.ndarray:
    """(N, 2) normal angles of the two lines (board x and y directions) through each corner, radians."""
    g = np.asarray(grid_px, float)
    ex = _neighbour_step(g, 1).reshape(-1, 2)
    ey = _neighbour_step(g, 0).reshape(-1, 2)
    # The line along ex has normal perpendicular to ex.
    a1 = np.arctan2(ex[:, 0], -ex[:, 1])
    a2 = np.arctan2(ey[:, 0], -ey[:, 1])
    return np.stack([a1, a2], axis=1)


@dataclasses.dataclass
class _Windows:
    """Pixels of every corner's disc, padded to one length: (N, P) arrays."""

    du0: np.ndarray  # pixel centre minus start corner, u, pixels
    dv0: np.ndarray
    y: np.ndarray  # observed linear value
    qvar: np.ndarray  # quantisation variance, linear^2
    mask: np.ndarray  # bool, real pixel


def _windows(img: LinearImage, uv0: np.ndarray, radii: np.ndarray) -> _Windows:
    h, w = img.y.shape
    rmax = int(math.ceil(float(radii.max())))
    off = np.arange(-rmax, rmax + 1)
    ou, ov = np.meshgrid(off, off)
    keep = ou**2 + ov**2 <= (rmax + 1.0) ** 2  # the disc of the largest radius (any start offset)
    ou, ov = ou[keep], ov[keep]
    base = np.rint(uv0).astype(int)
    pu = base[:, :1] + ou[None, :]
    pv = base[:, 1:] + ov[None, :]
    du0 = pu - uv0[:, :1]
    dv0 = pv - uv0[:, 1:]
    inside = (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    mask = inside & (du0**2 + dv0**2 <= radii[:, None] ** 2)
    pu_c, pv_c = np.clip(pu, 0, w - 1), np.clip(pv, 0, h - 1)
    y = img.y[pv_c, pu_c]
    q = img.quantisation_variance()
    qvar = q[pv_c, pu_c] if np.ndim(q) else np.full(y.shape, float(q))
    return _Windows(du0.astype(float), dv0.astype(float), y, qvar, mask)


def _model(p: np.ndarray, win: _Windows, jac: bool):
    """Pixel values (N, P) of the model and, with ``jac``, their Jacobian (N, P, NPARAM).

    ``p`` is (N, NPARAM): ``(cu - cu0, cv - cv0, a1, a2, sigma_psf^2, m, h, kappa1, kappa2)``
    (``sigma_psf^2 >= 0``: a bound, held by projected steps). The sub-pixel
    integral is evaluated only at the pixels within :data:`FLAT_MARGIN_SE` blur
    sigmas (plus a pixel) of a line; farther, both erfs are +-1 to
    within 1e-6 and the pixel is ``m +- h`` (its Jacobian: 1 and +-1 for ``m, h``,
    0 for the rest).
    """
    se = np.sqrt(p[:, 4] + 1.0 / (12.0 * SUBSAMPLES * SUBSAMPLES))  # (N,)
    d1, d2 = _distances(p, win.du0 - p[:, :1], win.dv0 - p[:, 1:2])
    sign = np.where(d1 >= 0.0, 1.0, -1.0) * np.where(d2 >= 0.0, 1.0, -1.0)
    margin = (FLAT_MARGIN_SE * se + 1.0)[:, None]
    ni, pi = np.nonzero(win.mask & ((np.abs(d1) <= margin) | (np.abs(d2) <= margin)))
    m, hh = p[:, 5, None], p[:, 6, None]
    val = m + hh * sign
    prod, Je = _edge_pixels(p[ni], win.du0[ni, pi], win.dv0[ni, pi], se[ni], jac)
    val[ni, pi] = p[ni, 5] + p[ni, 6] * prod
    if not jac:
        return val, None
    J = np.zeros(val.shape + (NPARAM,))
    J[..., 5] = 1.0
    J[..., 6] = sign
    J[ni, pi] = Je
    return val, J


#: Pixels farther than this many blur sigmas plus 1 px from both lines are flat: erf(5 / sqrt 2) = 1 - 6e-7 (the 1 px:
#: a sub-cell centre is within sqrt(2) / 3 = 0.47 px of its pixel's centre, and a line's bend over it < 0.1 px).
FLAT_MARGIN_SE = 5.0


def _distances(p: np.ndarray, du: np.ndarray, dv: np.ndarray):
    """Signed distances (pixels) of points ``(du, dv)`` (offsets from each corner, (N, ...)) to its two bent lines."""
    shape = (len(p),) + (1,) * (du.ndim - 1)
    c1, s1 = np.cos(p[:, 2]).reshape(shape), np.sin(p[:, 2]).reshape(shape)
    c2, s2 = np.cos(p[:, 3]).reshape(shape), np.sin(p[:, 3]).reshape(shape)
    t1, t2 = -s1 * du + c1 * dv, -s2 * du + c2 * dv
    return (c1 * du + s1 * dv + 0.5 * p[:, 7].reshape(shape) * t1 * t1,
            c2 * du + s2 * dv + 0.5 * p[:, 8].reshape(shape) * t2 * t2)


def _edge_pixels(p: np.ndarray, du0: np.ndarray, dv0: np.ndarray, se: np.ndarray, jac: bool):
    """The sub-pixel mean of ``e1 e2`` at K pixels (each with its corner's parameters ``p``, (K, NPARAM)),
    and with ``jac`` the pixels' Jacobian (K, NPARAM); ``du0, dv0`` (K,): pixel centre minus start corner."""
    k = SUBSAMPLES
    sub = (np.arange(k) + 0.5) / k - 0.5
    su, sv = np.meshgrid(sub, sub)
    du = du0[:, None] + su.ravel() - p[:, 0, None]  # (K, S)
    dv = dv0[:, None] + sv.ravel() - p[:, 1, None]
    c1, s1 = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    c2, s2 = np.cos(p[:, 3])[:, None], np.sin(p[:, 3])[:, None]
    k1, k2 = p[:, 7, None], p[:, 8, None]
    se = se[:, None]
    t1 = -s1 * du + c1 * dv  # coordinate along line k, pixels
    t2 = -s2 * du + c2 * dv
    d1 = c1 * du + s1 * dv + 0.5 * k1 * t1 * t1  # distance to the bent line (a parabola), pixels
    d2 = c2 * du + s2 * dv + 0.5 * k2 * t2 * t2
    z1, z2 = d1 / (_SQRT2 * se), d2 / (_SQRT2 * se)
    e1, e2 = _erf(z1), _erf(z2)
    prod = np.mean(e1 * e2, axis=1)
    if not jac:
        return prod, None
    g1 = math.sqrt(2.0 / math.pi) / se * np.exp(-z1 * z1)  # d erf(d / (sqrt2 se)) / d d
    g2 = math.sqrt(2.0 / math.pi) / se * np.exp(-z2 * z2)
    hm = p[:, 6, None]
    a = hm * g1 * e2  # h d(e1 e2) / d d1
    b = hm * e1 * g2  # h d(e1 e2) / d d2
    J = np.empty((len(p), NPARAM))
    # d d_k / d cu = -c_k + kappa_k t_k s_k;  d d_k / d cv = -s_k - kappa_k t_k c_k;  d d_k / d a_k = t_k (1 - kappa_k (d_k - kappa_k t_k^2 / 2))
    J[:, 0] = np.mean(a * (-c1 + k1 * t1 * s1) + b * (-c2 + k2 * t2 * s2), axis=1)
    J[:, 1] = np.mean(a * (-s1 - k1 * t1 * c1) + b * (-s2 - k2 * t2 * c2), axis=1)
    J[:, 2] = np.mean(a * t1 * (1.0 - k1 * (d1 - 0.5 * k1 * t1 * t1)), axis=1)
    J[:, 3] = np.mean(b * t2 * (1.0 - k2 * (d2 - 0.5 * k2 * t2 * t2)), axis=1)
    J[:, 4] = np.mean((a * d1 + b * d2) * (-0.5 / (se * se)), axis=1)  # d se / d sigma^2 = 1 / (2 se)
    J[:, 5] = 1.0
    J[:, 6] = prod
    J[:, 7] = np.mean(a * 0.5 * t1 * t1, axis=1)
    J[:, 8] = np.mean(b * 0.5 * t2 * t2, axis=1)
    return prod, J


def _erf(x: np.ndarray) -> np.ndarray:
    from scipy.special import erf  # noqa: PLC0415  (scipy is a dependency; imported where used)

    return erf(x)


def _initial_levels(p: np.ndarray, win: _Windows) -> None:
    """Set ``m, h`` (columns 5, 6 of ``p``) by linear least squares given the geometry."""
    p[:, 5], p[:, 6] = 0.0, 1.0
    basis, _ = _model(p, win, jac=False)  # m = 0, h = 1: the mean of e1 e2
    for i in range(len(p)):
        msk = win.mask[i]
        A = np.stack([np.ones(msk.sum()), basis[i, msk]], axis=1)
        p[i, 5:7] = np.linalg.lstsq(A, win.y[i, msk], rcond=None)[0]


def _lm(p: np.ndarray, win: _Windows, weights: np.ndarray, max_iterations: int = MAX_ITERATIONS,
        held: np.ndarray | None = None):
    """Levenberg-Marquardt on every corner at once; returns ``(p, J^T W J)`` at the optimum.

    Each corner has its own damping; a corner stops when its accepted step
    moves the corner by less than :data:`XTOL_PX` (or no damping helps), and
    only the corners still running are evaluated. ``held`` (N, NPARAM) bool:
    parameters kept at their values in ``p``.
    """
    if held is None:
        held = np.zeros(p.shape, bool)
    p = p.copy()
    lam = np.full(len(p), 1e-3)
    wm = np.where(win.mask, weights, 0.0)
    val, J = _model(p, win, jac=True)
    r = win.y - val
    cost = np.sum(wm * r * r, axis=1)
    active = np.arange(len(p))
    for _ in range(max_iterations):
        Ja, wa, ra = J[active], wm[active], r[active]
        JW = Ja * wa[..., None]
        A = np.matmul(JW.transpose(0, 2, 1), Ja)
        g = np.matmul(JW.transpose(0, 2, 1), ra[..., None])[..., 0]
        D = np.einsum("nii->ni", A) + 1e-30
        step = _damped_step(A, g, D, lam[active], at_bound=p[active, 4] <= 0.0, held=held[active])
        trial = p[active] + step
        trial[:, 4] = np.maximum(trial[:, 4], 0.0)
        val_t, J_t = _model(trial, _subset(win, active), jac=True)
        r_t = win.y[active] - val_t
        cost_t = np.sum(wa * r_t * r_t, axis=1)
        better = cost_t <= cost[active]
        up = active[better]
        p[up], J[up], r[up], cost[up] = trial[better], J_t[better], r_t[better], cost_t[better]
        lam[active] = np.where(better, lam[active] * 0.3, lam[active] * 10.0)
        done = (better & (np.hypot(step[:, 0], step[:, 1]) < XTOL_PX)) | (lam[active] >= 1e10)
        active = active[~done]
        if not len(active):
            break
    JW = J * wm[..., None]
    return p, np.matmul(JW.transpose(0, 2, 1), J)


def _subset(win: _Windows, idx: np.ndarray) -> _Windows:
    return _Windows(win.du0[idx], win.dv0[idx], win.y[idx], win.qvar[idx], win.mask[idx])


def _damped_step(A, g, D, lam, at_bound, held=None):
    """LM steps ``(A + lam diag(A)) step = g``; where sigma_psf^2 sits on its bound 0 and the step would
    leave it, the step is taken with sigma_psf^2 held (projected Gauss-Newton), so it does not stall there.
    ``held`` (N, NPARAM) bool: parameters that never move (their rows and columns taken out of the system)."""
    M = A + lam[:, None, None] * D[:, :, None] * np.eye(NPARAM)
    hold = np.zeros(g.shape, bool) if held is None else held.copy()
    step = _held_solve(M, g, hold)
    bound = at_bound & (step[:, 4] < 0.0)
    if bound.any():
        hold[bound, 4] = True
        step[bound] = _held_solve(M[bound], g[bound], hold[bound])
    return step


def _held_solve(M, g, hold):
    """Solve ``M step = g`` per corner with the ``hold`` (N, NPARAM) entries of ``step`` fixed at 0."""
    if not hold.any():
        return np.linalg.solve(M, g[..., None])[..., 0]
    keep = ~hold
    Mh = np.where(keep[:, :, None] & keep[:, None, :], M, 0.0) + hold[:, :, None] * np.eye(NPARAM)
    return np.linalg.solve(Mh, np.where(keep, g, 0.0)[..., None])[..., 0]


def _flat_noise(p: np.ndarray, win: _Windows) -> AffineVariance:
    """``a + b y`` fitted to the residuals of pixels far from both lines (pooled over the image's corners)."""
    val, _ = _model(p, win, jac=False)
    k = SUBSAMPLES
    se = np.sqrt(p[:, 4] + 1.0 / (12.0 * k * k))[:, None]
    du, dv = win.du0 - p[:, :1], win.dv0 - p[:, 1:2]
    d1 = np.cos(p[:, 2:3]) * du + np.sin(p[:, 2:3]) * dv
    d2 = np.cos(p[:, 3:4]) * du + np.sin(p[:, 3:4]) * dv
    margin = 3.0 * se + 1.0  # 3 sigma of blur plus the pixel's half diagonal and some
    flat = win.mask & (np.abs(d1) > margin) & (np.abs(d2) > margin)
    resid = win.y - val
    return fit_affine_variance(val.ravel(), resid.ravel(), win.qvar.ravel(), flat.ravel())


def refine_corners(image: np.ndarray, grid_px: np.ndarray, sensor=None) -> RefinedCorners:
    """Refine a detected corner grid of one image (see the module docstring for the model).

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        As stored (8/16-bit codes, taken as sRGB; floats, taken as linear).
    grid_px : (rows, cols, 2) ndarray, pixels
        Start corners in board order (any detector's).
    sensor : scenes.spec.SensorSpec or None
        The sensor, for the pixel variance; None: estimated from the residuals.

    Returns
    -------
    RefinedCorners
    """
    grid = np.asarray(grid_px, float)
    if grid.ndim != 3 or grid.shape[2] != 2 or min(grid.shape[:2]) < 2:
        raise DetectionError(f"refine needs a (rows, cols, 2) grid of at least 2 x 2 corners, got shape {list(grid.shape)}")
    img = decode(image)
    uv0 = grid.reshape(-1, 2)
    radii = window_radii(grid)
    win = _windows(img, uv0, radii)
    p = np.zeros((len(uv0), NPARAM))
    p[:, 2:4] = _initial_angles(grid)
    p[:, 4] = 0.25  # sigma_psf = 0.5 px
    _initial_levels(p, win)
    if sensor is not None:
        noise = sensor_variance(sensor)
    else:
        p, _ = _lm(p, win, np.ones_like(win.y), max_iterations=4)  # near enough for the residuals' noise
        try:
            noise = _flat_noise(p, win)
        except InputError:  # too few flat pixels: one variance for all, from every residual
            val, _ = _model(p, win, jac=False)
            r2 = np.sum(np.where(win.mask, (win.y - val) ** 2, 0.0)) / max(int(win.mask.sum()) - NPARAM * len(p), 1)
            noise = AffineVariance(max(float(r2), 1e-12), 0.0, "fitted to residuals (one variance)")
    val, _ = _model(p, win, jac=False)
    weights = 1.0 / (noise(np.clip(val, 0.0, None)) + win.qvar)
    p, A = _lm(p, win, weights)
    first = _finish(p, A, uv0, radii, win, weights, noise)
    # Second pass: each line's curvature from the refined grid (a parabola through three corners of its row or
    # column), held, so the corner is not traded against it (see the module docstring, "Curvature").
    kappa, known = grid_curvatures(first.uv_px.reshape(grid.shape), p[:, 2:4], first.ok.reshape(grid.shape[:2]))
    held = np.zeros(p.shape, bool)
    held[:, 7:9] = known
    p2 = _conditional_optimum(p, A, np.where(known, kappa, p[:, 7:9]), held)
    return _finish(p2, A, uv0, radii, win, weights, noise, held)


def _conditional_optimum(p: np.ndarray, A: np.ndarray, kappa: np.ndarray, held: np.ndarray) -> np.ndarray:
    """The optimum of the other parameters with the curvatures moved to ``kappa`` (N, 2), to first order.

    At the fit's optimum the gradient is zero, so moving the held parameters by
    ``dk`` moves the free ones by ``-A_ff^-1 A_fk dk`` (Gauss-Newton from there,
    with ``A = J^T W J`` of the fit; no new model evaluation). The curvature
    moves by about its own standard error (~1e-4 / px), the corner by ~0.003 px,
    where the Jacobian changes by ~0.3 %: the linearisation's error is ~1e-5 px.
    """
    out = p.copy()
    dk = np.zeros(p.shape)
    dk[:, 7:9] = np.where(held[:, 7:9], kappa - p[:, 7:9], 0.0)
    out[:, 7:9] += dk[:, 7:9]
    fixed = held.copy()
    fixed[:, 4] |= p[:, 4] <= 0.0  # sigma_psf^2 on its bound stays there, as in the fit's projected steps
    with np.errstate(all="ignore"):
        rhs = -np.matmul(A, dk[..., None])[..., 0]
        step = _held_solve(A, rhs, fixed)
    out += np.where(np.isfinite(step) & ~fixed, step, 0.0)
    out[:, 4] = np.maximum(out[:, 4], 0.0)
    return out


def grid_curvatures(grid_px: np.ndarray, angles: np.ndarray, usable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each corner's two lines' curvatures from its neighbours in the grid, 1/pixels.

    Line 1 of a corner runs along its grid row (board x), line 2 along its column
    (board y); the sharp board's edge there is the image of that row's (column's)
    board line, which passes through every corner of it. In the frame of the
    corner's fitted line (normal angle ``a_k``, :func:`_model`'s ``t_k`` and
    normal offset) the parabola ``offset = beta + alpha t + gamma t^2`` through
    the three nearest corners of the row (centred on the corner; the end
    corners use the first or last three) gives ``kappa_k = -2 gamma``.

    Parameters
    ----------
    grid_px : (rows, cols, 2) ndarray, pixels
        Refined corners in board order.
    angles : (rows * cols, 2) ndarray, radians
        The lines' normal angles ``(a1, a2)`` at each corner.
    usable : (rows, cols) bool ndarray
        Corners whose position may be used.

    Returns
    -------
    kappa : (rows * cols, 2) ndarray, 1/pixels
    known : (rows * cols, 2) bool ndarray
        Whether the three corners exist and are usable (where false, ``kappa`` is 0).
    """
    g = np.asarray(grid_px, float)
    rows, cols = g.shape[:2]
    kappa = np.zeros((rows * cols, 2))
    known = np.zeros((rows * cols, 2), bool)
    r_idx, c_idx = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    for k, (n_along, along) in enumerate(((cols, c_idx), (rows, r_idx))):
        if n_along < 3:
            continue
        start = np.clip(along - 1, 0, n_along - 3).ravel()
        trip = start[:, None] + np.arange(3)  # (N, 3) indices along the line
        rr = np.broadcast_to(r_idx.ravel()[:, None], trip.shape) if k == 0 else trip
        cc = trip if k == 0 else np.broadcast_to(c_idx.ravel()[:, None], trip.shape)
        d = g[rr, cc] - g.reshape(-1, 2)[:, None, :]  # (N, 3, 2) from the corner, pixels
        a = angles[:, k, None]
        t = -np.sin(a) * d[..., 0] + np.cos(a) * d[..., 1]
        off = np.cos(a) * d[..., 0] + np.sin(a) * d[..., 1]
        V = np.stack([np.ones_like(t), t, t * t], axis=-1)  # (N, 3, 3)
        ok = usable[rr, cc].all(axis=1) & (np.abs(np.linalg.det(V)) > 1e-9)
        if ok.any():
            coef = np.linalg.solve(V[ok], off[ok][..., None])[..., 0]
            kappa[ok, k] = -2.0 * coef[:, 2]
        known[:, k] = ok
    return kappa, known


def _finish(p, A, uv0, radii, win, weights, noise, held=None) -> RefinedCorners:
    """Covariances (of the parameters not ``held``) and the checks that decide which corners were refined."""
    if held is not None and held.any():  # held parameters are known: their rows and columns out, (cu, cv) given them
        keep = ~held
        A = np.where(keep[:, :, None] & keep[:, None, :], A, 0.0) + held[:, :, None] * np.eye(NPARAM)
    with np.errstate(all="ignore"):
        cov = np.full((len(p), 2, 2), np.nan)
        good_a = np.all(np.isfinite(A), axis=(1, 2))
        cond = np.linalg.cond(np.where(good_a[:, None, None], A, np.eye(NPARAM)))
        good_a &= cond < 1e14
        cov[good_a] = np.linalg.inv(A[good_a])[:, :2, :2]
    sigma = np.sqrt(np.maximum(p[:, 4], 0.0))
    shift = np.hypot(p[:, 0], p[:, 1])
    noise_sd = np.sqrt(1.0 / np.nanmedian(np.where(win.mask, weights, np.nan), axis=1))
    ok = (
        good_a
        & (shift <= MAX_SHIFT_PX)
        & (sigma < 0.5 * radii)
        & (np.abs(p[:, 6]) > 5.0 * noise_sd)  # contrast well above the noise
        & np.all(np.isfinite(cov.reshape(len(p), -1)), axis=1)
    )
    uv = uv0 + np.where(ok[:, None], p[:, :2], 0.0)
    cov[~ok] = np.nan
    return RefinedCorners(ok, uv, cov, sigma, noise)
