"""The sharp board through a Gaussian PSF (calib.photometric.coverage.sharp_board_psf) against a numerical convolution."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib.photometric.coverage import (ALL_NAMES, PSF_SUBSAMPLES, _accumulate, _board_polylines, _radiance,
                                        _strided_filter, gaussian_kernel, psf_radius_px, sharp_board, sharp_board_psf)
from scenes.camera import Camera
from scenes.target import Chessboard

CAMERA = Camera((200, 150), 160.0, 161.0, 101.3, 74.2, 0.0, (-0.2, 0.05, 0.001, -0.0008, -0.01))
TARGET = Chessboard(5, 4, 0.02)
RVEC, TVEC = (0.25, -0.2, 0.05), (-0.045, -0.03, 0.24)
LEVELS = (0.05, 0.85)
CONTRAST = LEVELS[1] - LEVELS[0]
WINDOW = (60, 40, 130, 100)  # the squares' middle: corners, edges at every angle the view has


def reference(sigma_px: float, S: int = 16) -> np.ndarray:
    """``(I * G * box)`` at the window's pixels by brute force: exact areas of 1/S-pixel cells, a sampled Gaussian.

    The same structure as the model at ``S = 16`` instead of 2: its own error falls as ``1 / S^2``
    (the model's docstring), so it is ``(2 / 16)^2 = 1/64`` of the model's, and the Gaussian
    sampled at ``sigma S >= 4.8`` cells is exact to ``exp(-2 pi^2 (sigma S)^2)``.
    """
    u0, v0, u1, v1 = WINDOW
    W, H = u1 - u0, v1 - v0
    rp = int(np.ceil(6 * sigma_px)) + 1
    uv, J, nd, _ = _board_polylines(CAMERA, TARGET, RVEC, TVEC, (), 1.0)
    origin = np.array([u0 - rp - 0.5, v0 - rp - 0.5])
    uvs = [S * (q - origin) - 0.5 for q in uv]
    img, _, _ = _radiance(uvs, [np.zeros((len(q), 2, 0)) for q in uv], nd, (0, 0, (W + 2 * rp) * S, (H + 2 * rp) * S),
                          LEVELS, 0.0, 0)
    x = np.arange(-rp * S, rp * S + 1) / S
    g = np.exp(-0.5 * (x / sigma_px) ** 2)
    taps = np.convolve(np.ones(S), g / g.sum())
    return _strided_filter(_strided_filter(img / S**2, taps, S, W, 1), taps, S, H, 0)


def test_zero_variance_is_the_pixel_area_board():
    # the kernel is the identity at sigma = 0 and the sub-pixel areas sum to the pixel's: rounding only
    a = sharp_board(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW)
    b = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=0.0)
    assert np.abs(a[0] - b[0]).max() < 1e-12
    assert np.abs(a[1] - b[1]).max() < 1e-12 * np.abs(a[1]).max()


@pytest.mark.parametrize("var", [0.0, 0.3, 2.5])
def test_sparse_jacobian_blur_is_the_dense_filter(var):
    # the Jacobian's blur runs over the sub-pixels the edges cross only (_sparse_blur); the dense
    # separable filter of the whole sub-pixel array (what the image's blur does) must give the same
    # numbers, rounding only, also where the window cuts the board (its edge pixels)
    s = PSF_SUBSAMPLES
    for window in (WINDOW, (0, 0, 200, 150), (95, 70, 180, 140)):
        u0, v0, u1, v1 = window
        W, H = u1 - u0, v1 - v0
        rp = psf_radius_px(np.sqrt(var))
        taps = np.convolve(np.ones(s), gaussian_kernel(var * s * s, rp * s)[0])
        uv, J, nd, params = _board_polylines(CAMERA, TARGET, RVEC, TVEC, None, 1.0)
        origin = np.array([u0 - rp - 0.5, v0 - rp - 0.5])
        w = np.r_[np.full(nd, LEVELS[0] - LEVELS[1]), np.full(len(uv) - nd, LEVELS[1])] / s**2
        _, dense = _accumulate([s * (q - origin) - 0.5 for q in uv], [s * j for j in J],
                               (0, 0, (W + 2 * rp) * s, (H + 2 * rp) * s), len(params), weights=w)
        ref = _strided_filter(_strided_filter(dense, taps, s, H, axis=0), taps, s, W, axis=1)
        jac = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=window, var_px2=var)[1]
        assert jac.shape == ref.shape
        assert np.abs(jac - ref).max() < 1e-12 * np.abs(ref).max()


# The largest error over the window, as a fraction of the contrast (the values stated in
# coverage.py, measured 0.0326, 0.0170, 0.0056, 0.0013): the tolerances are those plus 10 %,
# so a change of the model that made it worse fails. The reference's own error is 1/64 of these.
@pytest.mark.parametrize("sigma, worst", [(0.3, 0.036), (0.5, 0.019), (1.0, 0.0062), (2.0, 0.0015)])
def test_error_against_a_high_resolution_convolution(sigma, worst):
    model = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=sigma**2, params=())[0]
    ref = reference(sigma)
    err = np.abs(model - ref) / CONTRAST
    assert err.max() < worst
    # the error is at the corners: over the pixels a blurred edge reaches, its RMS is a few times smaller
    edge = np.abs(ref - sharp_board(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW)[0]) > 1e-3
    assert np.sqrt(np.mean(err[edge] ** 2)) < 0.5 * worst


@pytest.mark.parametrize("sigma", [0.6, 1.3])
def test_fitted_sigma_of_the_reference_is_the_true_one(sigma):
    """The model's shape error moves the best-fitting sigma only a little (what a fit's sigma would carry).

    Gauss-Newton on the variance alone (levels and geometry exact) against the reference image.
    Measured: 0.6 px -> +0.25 %, 1.3 px -> +0.05 % (and 0.3 px -> +0.9 %, 1 px -> +0.09 %, 2 px -> +0.02 %);
    bound 1 %; the tolerance of the render's PSF recovery in tests/test_photometric_psf.py is wider.
    """
    ref = reference(sigma)
    var = 0.25
    for _ in range(6):
        im, _, dv = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=var, params=())
        var += float(np.sum(dv * (ref - im)) / np.sum(dv * dv))
    assert abs(np.sqrt(var) / sigma - 1) < 0.01


@pytest.mark.parametrize("name", ["fx", "cy", "k1", "rvec_y", "tvec_z_m"])
def test_jacobian_is_the_derivative(name):
    # central differences of the model (h small enough that the O(h^2) error is < 1e-4 of the column; the
    # model is piecewise smooth: a vertex crossing a pixel line changes its derivative's formula, not its value)
    var = 0.8
    params = ("fx", "cy", "k1", "rvec_y", "tvec_z_m")
    _, jac, dvar = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=var, params=params)
    k = ALL_NAMES.index(name)
    h = {"fx": 1e-3, "cy": 1e-3, "k1": 1e-5, "rvec_y": 1e-6, "tvec_z_m": 1e-6}[name]

    def at(delta):
        cam, r, t = CAMERA, np.array(RVEC, float), np.array(TVEC, float)
        if k < 5:
            cam = dataclasses.replace(cam, **{name: getattr(cam, name) + delta})
        elif k < 10:
            d = list(cam.dist)
            d[k - 5] += delta
            cam = dataclasses.replace(cam, dist=tuple(d))
        else:
            (r if k < 13 else t)[(k - 10) % 3] += delta
        return sharp_board_psf(cam, TARGET, r, t, levels=LEVELS, window=WINDOW, var_px2=var, params=())[0]

    fd = (at(h) - at(-h)) / (2 * h)
    col = jac[..., params.index(name)]
    assert np.abs(fd - col).max() < 2e-3 * np.abs(col).max()


def test_variance_derivative_is_analytic_and_smooth_through_zero():
    # d image / d sigma^2 against central differences, at sigma^2 = 0 (where log(sigma) would have no derivative)
    # and at 0.8 px^2; the model is analytic in the variance (the kernel's transform is exp(-t w^2 / 2))
    for var in (0.0, 0.8):
        _, _, dv = sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=var, params=())
        h = 1e-4
        f = [sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=var + d, params=())[0]
             for d in (h, -h)]
        fd = (f[0] - f[1]) / (2 * h)
        assert np.abs(dv).max() > 0.05 * CONTRAST  # not a vanishing column at 0
        assert np.abs(fd - dv).max() < 1e-5 * np.abs(dv).max() + 1e-9


def test_bad_variance_is_refused():
    with pytest.raises(ValueError, match="PSF variance"):
        sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=-1.0)
    with pytest.raises(ValueError, match="PSF variance"):
        sharp_board_psf(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, var_px2=float("nan"))
