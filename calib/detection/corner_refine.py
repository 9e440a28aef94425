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
in numpy), and the corner's 2 x 2 covariance is the ``(cu, cv)`` block of
``(J^T W J)^-1`` at the optimum, pixels^2.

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
    (``sigma_psf^2 >= 0``: a bound, held by projected steps).
    """
    k = SUBSAMPLES
    sub = (np.arange(k) + 0.5) / k - 0.5
    su, sv = np.meshgrid(sub, sub)
    su, sv = su.ravel(), sv.ravel()  # (S,)
    du = win.du0[:, :, None] + su - p[:, 0, None, None]  # (N, P, S)
    dv = win.dv0[:, :, None] + sv - p[:, 1, None, None]
    c1, s1 = np.cos(p[:, 2])[:, None, None], np.sin(p[:, 2])[:, None, None]
    c2, s2 = np.cos(p[:, 3])[:, None, None], np.sin(p[:, 3])[:, None, None]
    k1, k2 = p[:, 7, None, None], p[:, 8, None, None]
    se = np.sqrt(p[:, 4, None, None] + 1.0 / (12.0 * k * k))
    t1 = -s1 * du + c1 * dv  # coordinate along line k, pixels
    t2 = -s2 * du + c2 * dv
    d1 = c1 * du + s1 * dv + 0.5 * k1 * t1 * t1  # distance to the bent line (a parabola), pixels
    d2 = c2 * du + s2 * dv + 0.5 * k2 * t2 * t2
    z1, z2 = d1 / (_SQRT2 * se), d2 / (_SQRT2 * se)
    e1, e2 = _erf(z1), _erf(z2)
    m, hh = p[:, 5, None], p[:, 6, None]
    val = m + hh * np.mean(e1 * e2, axis=2)
    if not jac:
        return val, None
    g1 = math.sqrt(2.0 / math.pi) / se * np.exp(-z1 * z1)  # d erf(d / (sqrt2 se)) / d d
    g2 = math.sqrt(2.0 / math.pi) / se * np.exp(-z2 * z2)
    a = g1 * e2  # d(e1 e2) / d d1
    b = e1 * g2  # d(e1 e2) / d d2
    J = np.empty(val.shape + (NPARAM,))
    hm = hh[:, :, None]
    # d d_k / d cu = -c_k + kappa_k t_k s_k;  d d_k / d cv = -s_k - kappa_k t_k c_k;  d d_k / d a_k = t_k (1 - kappa_k (d_k - kappa_k t_k^2 / 2))
    J[..., 0] = np.mean(hm * (a * (-c1 + k1 * t1 * s1) + b * (-c2 + k2 * t2 * s2)), axis=2)
    J[..., 1] = np.mean(hm * (a * (-s1 - k1 * t1 * c1) + b * (-s2 - k2 * t2 * c2)), axis=2)
    J[..., 2] = np.mean(hm * a * t1 * (1.0 - k1 * (d1 - 0.5 * k1 * t1 * t1)), axis=2)
    J[..., 3] = np.mean(hm * b * t2 * (1.0 - k2 * (d2 - 0.5 * k2 * t2 * t2)), axis=2)
    J[..., 4] = np.mean(hm * (a * d1 + b * d2) * (-0.5 / (se * se)), axis=2)  # d se / d sigma^2 = 1 / (2 se)
    J[..., 5] = 1.0
    J[..., 6] = np.mean(e1 * e2, axis=2)
    J[..., 7] = np.mean(hm * a * 0.5 * t1 * t1, axis=2)
    J[..., 8] = np.mean(hm * b * 0.5 * t2 * t2, axis=2)
    return val, J


def _erf(x: np.ndarray) -> np.ndarray:
    from scipy.special import erf  # noqa: PLC0415  (scipy is a dependency; imported where used)

    return erf(x)


def _initial_levels(p: np.ndarray, win: _Windows) -> None:
    """Set ``m, h`` (columns 5, 6 of ``p``) by linear least squares given the geometry."""
    p[:, 5], p[:, 6] = 0.0, 1.0
    _, J = _model(p, win, jac=True)
    basis = J[..., 6]
    for i in range(len(p)):
        msk = win.mask[i]
        A = np.stack([np.ones(msk.sum()), basis[i, msk]], axis=1)
        p[i, 5:7] = np.linalg.lstsq(A, win.y[i, msk], rcond=None)[0]


def _lm(p: np.ndarray, win: _Windows, weights: np.ndarray, max_iterations: int = MAX_ITERATIONS):
    """Levenberg-Marquardt on every corner at once; returns ``(p, J^T W J)`` at the optimum.

    Each corner has its own damping; a corner stops when its accepted step
    moves the corner by less than :data:`XTOL_PX` (or no damping helps), and
    only the corners still running are evaluated.
    """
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
        step = _damped_step(A, g, D, lam[active], at_bound=p[active, 4] <= 0.0)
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


def _damped_step(A, g, D, lam, at_bound):
    """LM steps ``(A + lam diag(A)) step = g``; where sigma_psf^2 sits on its bound 0 and the step would
    leave it, the step is taken with sigma_psf^2 held (projected Gauss-Newton), so it does not stall there."""
    M = A + lam[:, None, None] * D[:, :, None] * np.eye(NPARAM)
    step = np.linalg.solve(M, g[..., None])[..., 0]
    hold = at_bound & (step[:, 4] < 0.0)
    if hold.any():
        Mh, gh = M[hold].copy(), g[hold].copy()
        Mh[:, 4, :], Mh[:, :, 4], gh[:, 4] = 0.0, 0.0, 0.0
        Mh[:, 4, 4] = 1.0
        step[hold] = np.linalg.solve(Mh, gh[..., None])[..., 0]
    return step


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
    return _finish(p, A, uv0, radii, win, weights, noise)


def _finish(p, A, uv0, radii, win, weights, noise) -> RefinedCorners:
    """Covariances and the checks that decide which corners were refined."""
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
