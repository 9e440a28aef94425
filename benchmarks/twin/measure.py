"""Image statistics of a chessboard photograph, measured where the calibration says the squares are.

Every measurement uses the calibrated camera and the view's calibrated pose
to find the board in the image (:func:`scenes.camera.project`, distortion
included), works on linear values (the stored codes through the inverse sRGB
curve, ``y`` in [0, 1]) and is made per view; the twin takes the medians.

- **Levels**: the pixels inside each inner square (the square shrunk to its
  central 50 %, so that no edge blur reaches them); a square's level is the
  median of its pixels; the squares split into the two colours of the board
  by the parity of their index (the darker parity is the dark squares).
  ``black``/``white`` are the medians of the squares' levels, in codes.
- **Noise**: in each square a plane ``c0 + c1 u + c2 v`` is fitted to the
  linear pixel values (the lighting's slow change), and the residual variance
  (over ``n - 3`` degrees of freedom) minus the quantisation's ``1/12`` code^2,
  carried to linear units by the sRGB slope, is paired with the square's mean
  ``y``. ``var(y) = a + b y`` is fitted over all squares of a view by least
  squares: ``b`` is the shot noise (1 / full well), ``a`` the read noise
  (``(read_e / full_well)^2``).
- **Edge blur**: along every grid segment between two neighbouring inner
  corners (the boundary of a dark and a light square), the pixels whose
  foot on the projected segment lies in its middle 40 % and whose distance
  ``d`` from it is under ``min(0.3 segment, 6 px)``; ``y(d) = m + h erf((d - d0) / (sqrt 2 s))``
  is fitted (scipy's least squares). ``s^2`` is the edge-spread variance,
  which includes the pixel's own 1/12 px^2, so the optics' PSF sigma is
  ``sqrt(s^2 - 1/12)``. ``psf(rho) = s0 + (s1 - s0) rho^2`` (the spec's model;
  ``rho`` = distance from the principal point over the half diagonal) is
  fitted over the segments; ``centre`` and ``corner`` are its values at 0 and 1.
- **Light falloff**: the light squares' levels against ``rho``: ``y = c_v (1 +
  a2 rho^2 + a4 rho^4)`` with one scale ``c_v`` per view and ``a2, a4`` shared
  (fitted by :func:`fit_falloff` over all views), read as vignetting. A lamp
  that moves with the camera gives the same shape; one fixed in the room would
  not be shared by the views and shows as the fit's residual.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import least_squares
from scipy.special import erf

from renderer.noise import srgb_slope
from scenes.camera import Camera, project


def srgb_decode(code: np.ndarray, full: float = 255.0) -> np.ndarray:
    """Linear ``y`` in [0, 1] of sRGB codes (IEC 61966-2-1)."""
    v = np.clip(np.asarray(code, dtype=np.float64) / full, 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def srgb_encode(y: np.ndarray, full: float = 255.0) -> np.ndarray:
    """sRGB codes of linear ``y``."""
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
    return full * np.where(y <= 0.0031308, 12.92 * y, 1.055 * y ** (1 / 2.4) - 0.055)


@dataclass
class SquareSamples:
    """The inner squares of one view: level, mean linear value, noise variance, centre.

    Attributes
    ----------
    level_code : (S,) ndarray, codes
    mean_y, var_y : (S,) ndarray, linear
    centre_px : (S, 2) ndarray
    dark : (S,) bool ndarray
    """

    level_code: np.ndarray
    mean_y: np.ndarray
    var_y: np.ndarray
    centre_px: np.ndarray
    dark: np.ndarray
    n_px: np.ndarray | None = None  # (S,) pixels measured in each square


def _quad_pixels(quad_px: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(K, 2) integer pixel centres (u, v) inside the convex quadrilateral ``quad_px`` (4, 2)."""
    lo = np.maximum(np.floor(quad_px.min(axis=0)).astype(int), 0)
    hi = np.minimum(np.ceil(quad_px.max(axis=0)).astype(int), (shape[1] - 1, shape[0] - 1))
    if np.any(hi < lo):
        return np.zeros((0, 2), dtype=int)
    u, v = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    p = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    a, b = quad_px, np.roll(quad_px, -1, axis=0)
    cross = (b[:, 0] - a[:, 0])[None] * (p[:, 1:2] - a[:, 1][None]) - (b[:, 1] - a[:, 1])[None] * (p[:, 0:1] - a[:, 0][None])
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return p[inside].astype(int)


def square_samples(code: np.ndarray, camera: Camera, rvec, tvec, cols: int, rows: int, square_m: float,
                   full: float = 255.0) -> SquareSamples:
    """Levels and noise of the (cols - 1) x (rows - 1) inner squares of one view (see the module's method)."""
    rows_out = []
    for j in range(rows - 1):
        for i in range(cols - 1):
            x0, y0 = (i + 0.25) * square_m, (j + 0.25) * square_m
            x1, y1 = (i + 0.75) * square_m, (j + 0.75) * square_m
            quad = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
            q = project(quad, np.asarray(rvec, float), np.asarray(tvec, float), camera)
            pix = _quad_pixels(q, code.shape)
            if len(pix) < 12:
                continue
            c = code[pix[:, 1], pix[:, 0]].astype(np.float64)
            y = srgb_decode(c, full)
            A = np.column_stack([np.ones(len(pix)), pix - pix.mean(axis=0)])
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            resid = y - A @ coef
            my = float(np.mean(y))
            slope = full * float(srgb_slope(np.array([my]))[0])
            var = float(np.sum(resid**2) / (len(pix) - 3)) - 1.0 / (12.0 * slope**2)
            rows_out.append((float(np.median(c)), my, var, q.mean(axis=0), (i + j) % 2, len(pix)))
    if not rows_out:
        z = np.zeros(0)
        return SquareSamples(z, z, z, np.zeros((0, 2)), np.zeros(0, bool), z)
    level, my, var, centre, parity, n_px = (np.array(x) for x in zip(*rows_out))
    dark_parity = 0 if np.median(level[parity == 0]) < np.median(level[parity == 1]) else 1
    return SquareSamples(level, my, var, np.asarray(centre, float).reshape(-1, 2), parity == dark_parity, n_px)


def fit_noise(mean_y: np.ndarray, var_y: np.ndarray) -> tuple[float, float]:
    """``(a, b)`` of ``var(y) = a + b y`` by least squares, both held at >= 0."""
    if len(mean_y) < 2 or np.ptp(mean_y) <= 0:
        return max(float(np.mean(var_y)) if len(var_y) else 0.0, 0.0), 0.0
    b, a = np.polyfit(mean_y, var_y, 1)
    if b < 0:
        return max(float(np.mean(var_y)), 0.0), 0.0
    if a < 0:
        return 0.0, float(np.sum(mean_y * var_y) / np.sum(mean_y**2))
    return float(a), float(b)


def rho_of(uv_px: np.ndarray, camera: Camera) -> np.ndarray:
    """Distance from the principal point over the half diagonal (the spec's ``rho``)."""
    w, h = camera.image_size
    half_diag = 0.5 * math.hypot(w, h)
    return np.hypot(uv_px[..., 0] - camera.cx, uv_px[..., 1] - camera.cy) / half_diag


def _fit_edge(d: np.ndarray, y: np.ndarray) -> float | None:
    """The Gaussian sigma (px) of an erf fitted to an edge profile ``y(d)``; None when the fit fails."""
    if len(d) < 15 or np.ptp(y) <= 0:
        return None
    sign = 1.0 if np.mean(y[d > 0]) > np.mean(y[d < 0]) else -1.0
    m0, h0 = 0.5 * (y.max() + y.min()), 0.5 * sign * np.ptp(y)

    def resid(p):
        return p[0] + p[1] * erf((d - p[2]) / (math.sqrt(2.0) * p[3])) - y

    try:
        fit = least_squares(resid, [m0, h0, 0.0, 1.0], bounds=([-1, -2, -2, 0.05], [2, 2, 2, 10]))
    except ValueError:
        return None
    if not fit.success or abs(fit.x[1]) < 0.25 * abs(h0) or fit.x[3] > 0.45 * np.max(np.abs(d)):
        return None
    return float(fit.x[3])


def edge_sigmas(code: np.ndarray, camera: Camera, rvec, tvec, cols: int, rows: int, square_m: float,
                full: float = 255.0) -> tuple[np.ndarray, np.ndarray]:
    """Edge-spread sigmas (px, pixel area included) and ``rho`` of the segments between inner corners of one view."""
    grid = np.array([[i * square_m, j * square_m, 0.0] for j in range(rows) for i in range(cols)])
    q = project(grid, np.asarray(rvec, float), np.asarray(tvec, float), camera).reshape(rows, cols, 2)
    y_img = srgb_decode(code, full)
    sig, rho = [], []
    segments = [(q[j, i], q[j, i + 1]) for j in range(1, rows - 1) for i in range(cols - 1)]
    segments += [(q[j, i], q[j + 1, i]) for j in range(rows - 1) for i in range(1, cols - 1)]
    for a, b in segments:
        length = float(np.hypot(*(b - a)))
        if length < 8:
            continue
        t_hat = (b - a) / length
        n_hat = np.array([-t_hat[1], t_hat[0]])
        half = min(0.3 * length, 6.0)
        box = np.array([a + 0.3 * (b - a) + half * n_hat, a + 0.7 * (b - a) + half * n_hat,
                        a + 0.7 * (b - a) - half * n_hat, a + 0.3 * (b - a) - half * n_hat])
        pix = _quad_pixels(box, code.shape)
        if len(pix) < 15:
            continue
        d = (pix - a) @ n_hat
        s = _fit_edge(d, y_img[pix[:, 1], pix[:, 0]])
        if s is not None:
            sig.append(s)
            rho.append(float(rho_of(0.5 * (a + b), camera)))
    return np.array(sig), np.array(rho)


def fit_psf(sigma_px: np.ndarray, rho: np.ndarray) -> tuple[float, float]:
    """``(psf at the centre, psf at rho = 1)`` in px: ``s0 + (s1 - s0) rho^2`` fitted to the optics' part of the sigmas."""
    psf = np.sqrt(np.maximum(np.asarray(sigma_px) ** 2 - 1.0 / 12.0, 0.0))
    if len(psf) < 3:
        return (float(np.median(psf)) if len(psf) else 0.0,) * 2
    r2 = np.asarray(rho) ** 2
    # a robust straight line: drop the fits beyond 3 scaled MADs of the first one, then refit
    A = np.column_stack([1 - r2, r2])
    coef, *_ = np.linalg.lstsq(A, psf, rcond=None)
    r = psf - A @ coef
    keep = np.abs(r) <= 3 * 1.4826 * np.median(np.abs(r)) + 1e-9
    if np.ptp(r2[keep]) < 0.05:
        s = float(np.median(psf[keep]))
        return s, s
    coef, *_ = np.linalg.lstsq(A[keep], psf[keep], rcond=None)
    return max(float(coef[0]), 0.0), max(float(coef[1]), 0.0)


def fit_falloff(levels_y: list[np.ndarray], rhos: list[np.ndarray]) -> tuple[float, float, np.ndarray]:
    """``(a2, a4, c_v)``: the light squares' linear levels ``y = c_v (1 + a2 rho^2 + a4 rho^4)`` over all views."""
    views = [(np.asarray(y), np.asarray(r)) for y, r in zip(levels_y, rhos) if len(y) >= 3]
    if not views:
        return 0.0, 0.0, np.zeros(0)
    spread = np.concatenate([r for _, r in views])
    with_a4 = np.ptp(spread**2) > 0.2

    def resid(p):
        a2, a4 = p[0], (p[1] if with_a4 else 0.0)
        c = p[2:] if with_a4 else p[1:]
        return np.concatenate([np.log(y) - np.log(cv * np.maximum(1 + a2 * r**2 + a4 * r**4, 1e-3))
                               for (y, r), cv in zip(views, c)])

    c0 = [float(np.median(y)) for y, _ in views]
    p0 = ([0.0, 0.0] if with_a4 else [0.0]) + c0
    fit = least_squares(resid, p0, bounds=([-1.5, -1.5][: 2 if with_a4 else 1] + [1e-4] * len(c0),
                                           [1.0, 1.0][: 2 if with_a4 else 1] + [2.0] * len(c0)))
    a2 = float(fit.x[0])
    a4 = float(fit.x[1]) if with_a4 else 0.0
    return a2, a4, np.asarray(fit.x[2:] if with_a4 else fit.x[1:])


def _plane_residual_var(patch: np.ndarray) -> float:
    """Residual variance of a plane fitted to a 2-D patch (``n - 3`` degrees of freedom), as :func:`square_samples`."""
    v, u = np.mgrid[: patch.shape[0], : patch.shape[1]]
    A = np.column_stack([np.ones(patch.size), u.ravel() - u.mean(), v.ravel() - v.mean()])
    coef, *_ = np.linalg.lstsq(A, patch.ravel(), rcond=None)
    r = patch.ravel() - A @ coef
    return float(np.sum(r**2) / (patch.size - 3))


def jpeg_noise_gain(levels_y: tuple[float, float], a: float, b: float, quality: int, patch_px: int = 16,
                    seed: int = 0, iterations: int = 4) -> float:
    """The factor to multiply ``a`` and ``b`` by so that noise measured after JPEG at ``quality`` is ``a + b y``.

    JPEG removes part of the noise before it is measured, and the more the
    smaller the region it is measured over (its coarse quantisation keeps the
    low frequencies): flat 96 x 96 patches at the two levels get noise
    ``s (a + b y)``, are sRGB-encoded, JPEG-coded
    (:func:`renderer.pipeline.jpeg_bytes`), decoded and measured as
    :func:`square_samples` does, by plane fits over ``patch_px`` squares (the
    photographs' median square interior) at offsets that do not line up with
    JPEG's 8 x 8 blocks; ``s`` is iterated until the measurement gives back
    the mean of ``a + b y`` at the levels.
    """
    import cv2  # noqa: PLC0415 (measured cost: OpenCV's import; only for JPEG images)

    from renderer.pipeline import jpeg_bytes  # noqa: PLC0415 (renderer.pipeline imports colour-science)

    rng = np.random.default_rng(seed)
    ys = np.asarray(levels_y, float)
    want = float(np.mean(a + b * ys))
    if not want > 0:
        return 1.0
    p = int(np.clip(patch_px, 6, 40))
    s = 1.0
    for _ in range(iterations):
        got = []
        for y in ys:
            patch = y + rng.normal(0.0, math.sqrt(s * (a + b * y)), size=(96, 96))
            code = np.rint(srgb_encode(patch)).astype(np.uint8)
            back = cv2.imdecode(np.frombuffer(jpeg_bytes(code, int(quality)), np.uint8), cv2.IMREAD_GRAYSCALE)
            lin = srgb_decode(back.astype(float))
            slope = 255.0 * float(srgb_slope(np.array([y]))[0])
            starts = range(3, 96 - p - 3, max(p // 2 + 1, 5))
            var = np.mean([_plane_residual_var(lin[i:i + p, j:j + p]) for i in starts for j in starts])
            got.append(float(var) - 1.0 / (12.0 * slope**2))
        measured = max(float(np.mean(got)), 1e-12)
        s *= want / measured
        s = float(np.clip(s, 0.2, 50.0))
    return s
