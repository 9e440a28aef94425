"""Image Jacobians by Dr.Jit AD against central finite differences of renders with the same samples."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from scenes.camera import Camera
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Chessboard

J = pytest.importorskip("renderer.jacobian", reason="needs Mitsuba's llvm variant")

# skew and all five distortion coefficients non-zero
CAMERA = Camera((160, 120), 150.0, 152.0, 81.3, 58.7, 0.8, (-0.2, 0.05, 0.001, -0.0015, -0.01))
TARGET = Chessboard(4, 3, 0.02, model="bilinear", texels_per_square=8)
RVEC = np.array([0.2, -0.3, 0.1])
TVEC = np.array([-0.03, -0.02, 0.25])
RENDER = RenderSpec(spp=16)
LIGHT = LightingSpec()


@pytest.fixture(scope="module")
def view():
    return J.render_view_jacobian(CAMERA, TARGET, RVEC, TVEC, render=RENDER, lighting=LIGHT, seed=3)


def test_image_matches_linear_render(view):
    img = J.render_view_linear(CAMERA, TARGET, RVEC, TVEC, render=RENDER, lighting=LIGHT, seed=3)
    assert view.image.shape == (120, 160) and view.jacobian.shape == (120, 160, 16)
    np.testing.assert_array_equal(view.image, img)
    assert 0.8 < view.image.max() <= TARGET.light + 1e-6


@pytest.mark.parametrize("name", J.ALL_PARAMS)
def test_column_matches_central_differences(view, name):
    # Pixels within 2 px of the board outline are left out: the outline is a geometric
    # silhouette whose derivative AD does not see (coverage < 1 there), and finite
    # differences of a sample crossing it jump by the full contrast.
    mask = binary_erosion(view.coverage == 1, iterations=2)
    # Step: the board's image moves <= 0.005 px (J.fd_step): truncation error ~ motion / texel
    # (texels ~1.5 px here: ~1 %) and float32 round-off of the rays ~1e-5 px / 0.005 px (< 0.5 %).
    h = J.fd_step(CAMERA, TARGET, RVEC, TVEC, name)
    imgs = []
    for sign in (1, -1):
        cam, r, t = J.apply_step(CAMERA, RVEC, TVEC, name, sign * h)
        imgs.append(J.render_view_linear(cam, TARGET, r, t, render=RENDER, lighting=LIGHT, seed=3))
    fd = ((imgs[0] - imgs[1]) / (2 * h))[mask]
    ad = view.column(name)[mask]
    assert np.linalg.norm(fd) > 0
    rel = np.linalg.norm(ad - fd) / np.linalg.norm(fd)
    corr = np.corrcoef(ad, fd)[0, 1]
    assert rel <= 0.02, f"{name}: relative error {rel:.4f}"
    assert corr >= 0.99, f"{name}: correlation {corr:.5f}"


def test_sample_jitter_is_independent():
    # The jitter of a pixel's samples within their cells must be independent uniforms: then the
    # mean jitter of a pixel's 256 samples has std sqrt(1/12/256) = 0.018 cell (estimated here from
    # 4000 pixels to about 1 %). TEA with 4 rounds gives 0.060: a fixed-seed model render is then
    # off like a random sub-pixel shift of each pixel, which moved the photometric fit's k1, k2
    # by half the bound's standard deviation. Neighbouring pixels' means must be uncorrelated too
    # (|r| < 0.05; its standard error is 0.016).
    mi, dr = J.mi, J.dr
    spp, npix = 256, 4000
    side = 16
    gidx = dr.arange(mi.UInt32, npix * spp)
    j = gidx % spp
    for sampler in ("stratified", "multijitter"):
        xi_x, xi_y = J._jitter(gidx, j, mi.UInt32(12345), spp, sampler)
        jj = np.arange(npix * spp) % spp
        for xi, cell in ((np.array(xi_x), jj % side), (np.array(xi_y), jj // side)):
            off = (xi.astype(np.float64) * side - cell).reshape(npix, spp)
            assert np.all((off > -1e-5) & (off < 1.0 + 1e-5))  # float32: a jitter near 1 rounds to the edge
            mean = off.mean(axis=1) - 0.5
            assert np.std(mean) == pytest.approx(np.sqrt(1.0 / 12.0 / spp), rel=0.15)
            assert abs(np.corrcoef(mean[:-1], mean[1:])[0, 1]) < 0.05
