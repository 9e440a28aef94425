"""[optics]: the PSF and vignetting sampled in the sensor, measured on rendered edges and squares.

The PSF moves each film sample by a Gaussian of the local sigma before its ray is
made (renderer.sensor.film_response), so a pixel integrates the board over its
area convolved with that Gaussian: a straight edge's pixel values are

    p(d) = E_{a, b ~ U(-1/2, 1/2)} Phi((d + a cos(theta) + b sin(theta)) / sigma)

with d the signed distance (px) of the pixel centre from the edge and theta the
edge normal's angle to the u axis (the pixel box projected on the normal); its
variance is sigma^2 + 1/12 px^2. The test fits that model to rendered edges, near
the principal point and near the corners, and finds the sigma the spec asks for.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.special import ndtr

from scenes.camera import Camera
from scenes.rotation import rvec_to_matrix
from scenes.spec import LightingSpec, OpticsSpec, RenderSpec
from scenes.target import Chessboard

# No distortion: the board's edges are straight lines in the image, d is exact.
CAMERA = Camera((320, 240), 300.0, 300.0, 159.5, 119.5, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0))
SQUARE_M = 0.04
TARGET = Chessboard(9, 7, SQUARE_M)  # 10 x 8 squares of 40 px at 0.3 m: the board covers the whole image
THETA = np.radians(4.0)  # in-plane turn: the edges cross pixels at every sub-pixel phase
RVEC = np.array([0.0, 0.0, THETA])
Z_M = 0.3
TVEC_M = np.array([-4.0 * SQUARE_M, -3.5 * SQUARE_M, Z_M])
PX_PER_M = CAMERA.fx / Z_M
SPP = 256
#: Pixels used: within this distance (px) of a vertical edge and farther than KEEP_OFF_PX from any other.
EDGE_WINDOW_PX = 7.0
KEEP_OFF_PX = 9.0
#: Patches (pixel centre, radius px): the principal point and two opposite corners.
PATCHES = {"centre": ((159.5, 119.5), 40.0), "top-left": ((22.0, 22.0), 22.0), "bottom-right": ((297.0, 217.0), 22.0)}


def render_linear(optics: OpticsSpec, seed: int = 3, render: RenderSpec | None = None) -> np.ndarray:
    from renderer.scene import BoardScene

    render = render or RenderSpec(spp=SPP)
    scene = BoardScene(CAMERA, TARGET, LightingSpec("emissive", 1.0), render, optics=optics)
    return scene.render_view(RVEC, TVEC_M, seed).mean(axis=2)


def pixel_board_xy() -> np.ndarray:
    """(H, W, 2) board coordinates (m) of every pixel centre (frontal board: an exact inverse)."""
    w, h = CAMERA.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xc = np.stack([(u - CAMERA.cx) / PX_PER_M, (v - CAMERA.cy) / PX_PER_M, np.full_like(u, Z_M)], axis=-1)
    return ((xc - TVEC_M) @ rvec_to_matrix(RVEC))[..., :2]  # R^T (X_c - t), row vectors


def edge_samples(image: np.ndarray, centre, radius_px: float):
    """Signed distances d (px) to the nearest vertical square edge and the normalised edge values (0 dark, 1 light)."""
    xy = pixel_board_xy()
    w, h = CAMERA.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    k = np.rint(xy[..., 0] / SQUARE_M)
    d = (xy[..., 0] - k * SQUARE_M) * PX_PER_M
    j = np.floor(xy[..., 1] / SQUARE_M)
    off = np.abs(xy[..., 1] - np.rint(xy[..., 1] / SQUARE_M) * SQUARE_M) * PX_PER_M
    inside = (k >= 0) & (k <= TARGET.cols - 1) & (j >= 0) & (j <= TARGET.rows - 1)
    keep = inside & (np.abs(d) < EDGE_WINDOW_PX) & (off > KEEP_OFF_PX)
    keep &= np.hypot(u - centre[0], v - centre[1]) < radius_px
    left_dark = ((k - 1 + j) % 2 == 0)  # square (i, j) is dark iff i + j is even (scenes.target.Chessboard)
    p = (image - TARGET.dark) / (TARGET.light - TARGET.dark)
    p = np.where(left_dark, p, 1.0 - p)
    return d[keep], p[keep], (u[keep], v[keep])


def box_gauss_esf(d: np.ndarray, sigma_px: np.ndarray, n: int = 24) -> np.ndarray:
    """The model above, by an n x n midpoint rule over the pixel box (sigma > 0 per sample)."""
    a = (np.arange(n) + 0.5) / n - 0.5
    shift = (a[:, None] * np.cos(THETA) + a[None, :] * np.sin(THETA)).ravel()
    return ndtr((d[:, None] + shift[None, :]) / np.asarray(sigma_px)[:, None]).mean(axis=1)


def local_sigma(optics: OpticsSpec, u, v) -> np.ndarray:
    w, h = CAMERA.image_size
    rho2 = ((u - CAMERA.cx) ** 2 + (v - CAMERA.cy) ** 2) / ((w * w + h * h) / 4.0)
    return optics.psf_sigma_px + (optics.psf_sigma_corner_px - optics.psf_sigma_px) * rho2


def fit_sigma_scale(d, p, sigma_px):
    """Least-squares scale kappa of the per-pixel sigma and edge offset d0: p ~ model(d - d0, kappa sigma); with its std."""
    def residual(x):
        return box_gauss_esf(d - x[1], x[0] * sigma_px) - p

    fit = least_squares(residual, [1.0, 0.0], x_scale=[0.1, 0.1])
    dof = max(len(d) - 2, 1)
    cov = np.linalg.inv(fit.jac.T @ fit.jac) * (fit.fun @ fit.fun) / dof
    return fit.x, np.sqrt(np.diag(cov)), fit.fun


def gaussian_width(d, p, sigma_px=None):
    """Fitted width of a plain Gaussian edge (erf) to the samples: its square is the edge-spread variance.

    With ``sigma_px`` (per sample) the fitted quantity is the scale ``lam`` of
    ``sqrt(sigma_px^2 + 1/12)`` (a patch's sigma varies with rho^2), else the width in px.
    """
    base = np.ones(len(d)) if sigma_px is None else np.sqrt(np.asarray(sigma_px) ** 2 + 1.0 / 12.0)
    fit = least_squares(lambda x: ndtr((d - x[1]) / (x[0] * base)) - p, [1.0, 0.0], bounds=([0.05, -2], [10, 2]))
    return float(fit.x[0])


def test_psf_edge_spread_grows_as_the_psf_says(variant_llvm):
    """Rendered edges have the PSF's sigma: 1 px at the principal point, 2 px at rho = 1 (growing with rho^2).

    Fitting the exact box-plus-Gaussian model with the spec's per-pixel sigma scaled
    by kappa gives kappa = 1 within 3 % near the centre and at two corners. Why 3 %:
    the fit's own standard error from the Monte-Carlo noise (256 stratified spp) is
    0.2-0.4 % (checked below; seeds 1 and 2 gave kappa 0.996-1.007 for
    sigma 1-2 px); 3 % is over 7 of those standard errors, and a PSF 10 % off fails. A
    plain Gaussian fitted to the same edges has variance psf^2 + 1/12 to within 5 %
    (box-plus-Gaussian is not exactly Gaussian; its variance is).
    """
    optics = OpticsSpec(1.0, 2.0)
    image = render_linear(optics)
    for name, (centre, radius) in PATCHES.items():
        d, p, (u, v) = edge_samples(image, centre, radius)
        assert len(d) > 150, f"{name}: only {len(d)} edge pixels"
        sigma = local_sigma(optics, u, v)
        (kappa, d0), (kappa_std, _), res = fit_sigma_scale(d, p, sigma)
        print(f"{name}: {len(d)} px, sigma {sigma.mean():.3f} px, kappa {kappa:.4f} +- {kappa_std:.4f}, d0 {d0:+.4f} px, "
              f"rms residual {np.sqrt(np.mean(res ** 2)):.4f}")
        assert kappa_std < 0.006, name
        assert abs(kappa - 1.0) < 0.03, f"{name}: edge spread is {kappa:.3f} x the PSF's"
        assert abs(d0) < 0.05, f"{name}: the PSF moved the edge by {d0:.3f} px"
        lam = gaussian_width(d, p, sigma)
        print(f"{name}: plain-Gaussian ESF variance / (psf^2 + 1/12) = {lam ** 2:.4f}")
        assert abs(lam ** 2 - 1.0) < 0.05, f"{name}: ESF variance is {lam ** 2:.3f} x psf^2 + 1/12"


def test_psf_beside_a_thin_lens_in_focus(variant_llvm):
    """With a thin lens focused on the (frontal) board the lens adds no blur, so the edge spread is the PSF's
    alone: this checks the PSF's hashed sample (the lens takes the sampler's aperture sample; its independence
    from the lens sample is test_psf_sample_is_uniform's). Same 3 % bound as above."""
    optics = OpticsSpec(1.5, 1.5)
    image = render_linear(optics, render=RenderSpec(spp=SPP, aperture_radius_m=0.004, focus_distance_m=Z_M))
    d, p, (u, v) = edge_samples(image, *PATCHES["centre"])
    (kappa, d0), (kappa_std, _), _ = fit_sigma_scale(d, p, local_sigma(optics, u, v))
    print(f"thin lens + psf: kappa {kappa:.4f} +- {kappa_std:.4f}")
    assert kappa_std < 0.006 and abs(kappa - 1.0) < 0.03 and abs(d0) < 0.05


def test_no_psf_is_the_pixel_box_alone(variant_llvm):
    """Without [optics] the same fit finds the pixel box alone: a Gaussian sigma under 0.1 px on top of it,
    and a plain-Gaussian variance of about 1/12 px^2 (the measurement's zero)."""
    image = render_linear(OpticsSpec())
    d, p, _ = edge_samples(image, *PATCHES["centre"])
    (kappa, _), _, _ = fit_sigma_scale(d, p, np.full(len(d), 0.1))
    assert abs(kappa) * 0.1 < 0.1
    width = gaussian_width(d, p)
    assert abs(width ** 2 - 1.0 / 12.0) < 0.02, width ** 2


def test_vignetting_is_the_relative_illumination(variant_llvm):
    """A light square's pixels, away from edges, render light x (1 + a2 rho^2 + a4 rho^4 + a6 rho^6).

    Tolerance 2e-3: the weight varies by < 1e-4 across one pixel, the emissive board
    has no Monte-Carlo noise inside a square, float32 round-off is ~1e-7.
    """
    from scenes.spec import relative_illumination

    optics = OpticsSpec(vignetting=(-0.3, 0.05, -0.02))
    image = render_linear(optics)
    xy = pixel_board_xy()
    frac = np.abs(xy / SQUARE_M - np.rint(xy / SQUARE_M)) * SQUARE_M * PX_PER_M
    away = (frac > 2.0).all(axis=-1)
    w, h = CAMERA.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rho2 = ((u - CAMERA.cx) ** 2 + (v - CAMERA.cy) ** 2) / ((w * w + h * h) / 4.0)
    expect_light = TARGET.light * relative_illumination(rho2, optics.vignetting)
    light = away & (image > 0.5 * expect_light)
    assert light.sum() > 5000
    ratio = image[light] / expect_light[light]
    assert np.max(np.abs(ratio - 1.0)) < 2e-3, np.max(np.abs(ratio - 1.0))
    assert rho2[light].max() > 0.8  # the corners were measured too


def test_film_response_is_the_identity_without_optics(variant_llvm):
    """A spec without [optics] builds the sensor with neither PSF nor vignetting (the kernel is the old one)."""
    from renderer.scene import BoardScene

    scene = BoardScene(CAMERA, TARGET, LightingSpec("emissive", 1.0), RenderSpec(spp=4))
    sensor = scene.scene.sensors()[0]
    assert not sensor.has_psf and not sensor.has_vignetting and not sensor.m_needs_sample_3


@pytest.mark.parametrize("thin_lens", [False, True])
def test_psf_sample_is_uniform(variant_llvm, thin_lens):
    """The PSF's 2-D sample is uniform on [0, 1)^2 (the aperture sample, or its TEA hash beside a thin lens):
    mean 1/2 and variance 1/12 per axis within 5 standard errors of 10^5 draws, and uncorrelated with the lens sample."""
    import drjit as dr
    from renderer.sensor import psf_sample_of

    mi = variant_llvm
    rng = np.random.default_rng(5)
    n = 100_000
    pos = mi.Point2f(*(rng.random((2, n)).astype(np.float32)))
    ap = mi.Point2f(*(rng.random((2, n)).astype(np.float32)))
    q = psf_sample_of(pos, ap, thin_lens)
    dr.eval(q)
    x, y = np.array(q.x), np.array(q.y)
    for c in (x, y):
        assert abs(c.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)
        assert abs(c.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / n)
    if thin_lens:
        assert abs(np.corrcoef(x, np.array(ap.x))[0, 1]) < 5 / np.sqrt(n)
