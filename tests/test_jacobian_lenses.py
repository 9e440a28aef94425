"""Image Jacobians (renderer.jacobian) of every lens of the table against central differences of renders."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from scenes.camera import Camera
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Chessboard

J = pytest.importorskip("renderer.jacobian", reason="needs Mitsuba's llvm variant")

_K = dict(image_size=(160, 120), fx=75.0, fy=76.0, cx=81.3, cy=58.7, skew=0.4)
_RATIONAL = (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004)  # benchmarks/model_mismatch.py's wide lens
CAMERAS = {
    "rational": Camera(**_K, dist=_RATIONAL, model="rational"),
    "thin_prism": Camera(**_K, dist=_RATIONAL + (0.0015, -0.0004, -0.0011, 0.0003), model="thin_prism"),
    "fisheye": Camera(**_K, dist=(-0.013, -0.0054, 0.0012, -0.0005), model="fisheye"),  # scenes/library/fisheye.toml's
}
TARGET = Chessboard(4, 3, 0.02, model="bilinear", texels_per_square=8)
# the board off the axis and near: its corners 15-45 degrees from the axis, where each lens term moves them
RVEC = np.array([0.2, -0.3, 0.1])
TVEC = np.array([-0.01, -0.02, 0.12])
RENDER = RenderSpec(spp=16)
LIGHT = LightingSpec()


_VIEWS: dict = {}


def _view(lens: str):
    """The camera of ``lens`` and its view's Jacobian, rendered once per lens."""
    if lens not in _VIEWS:
        cam = CAMERAS[lens]
        _VIEWS[lens] = cam, J.render_view_jacobian(cam, TARGET, RVEC, TVEC, render=RENDER, lighting=LIGHT, seed=3)
    return _VIEWS[lens]


@pytest.mark.parametrize("lens", sorted(CAMERAS))
def test_image_is_the_linear_render(lens):
    # the differentiable path changes no value: the AD render is the primal render bit for bit
    cam, vj = _view(lens)
    assert vj.names == J.all_params(cam)
    np.testing.assert_array_equal(vj.image, J.render_view_linear(cam, TARGET, RVEC, TVEC, render=RENDER,
                                                                 lighting=LIGHT, seed=3))
    assert np.count_nonzero(vj.coverage == 1) > 2000


_COLUMNS = ("fx", "cy", "skew", "k1", "k2", "p1", "k3", "k4", "k6", "s1", "s4", "rvec_y", "tvec_z_m")


@pytest.mark.parametrize("lens,name", [(lens, n) for lens in sorted(CAMERAS) for n in _COLUMNS
                                       if n in J.all_params(CAMERAS[lens])])
def test_column_matches_central_differences(lens, name):
    # tests/test_jacobian.py's check and tolerance (the board's image moves <= 0.005 px: truncation
    # ~ motion / texel ~1 %, float32 round-off of the rays < 0.5 %; outline pixels left out), per lens
    cam, vj = _view(lens)
    mask = binary_erosion(vj.coverage == 1, iterations=2)
    h = J.fd_step(cam, TARGET, RVEC, TVEC, name)
    imgs = []
    for sign in (1, -1):
        c, r, t = J.apply_step(cam, RVEC, TVEC, name, sign * h)
        imgs.append(J.render_view_linear(c, TARGET, r, t, render=RENDER, lighting=LIGHT, seed=3))
    fd = ((imgs[0] - imgs[1]) / (2 * h))[mask]
    ad = vj.column(name)[mask]
    assert np.linalg.norm(fd) > 0
    rel = np.linalg.norm(ad - fd) / np.linalg.norm(fd)
    corr = np.corrcoef(ad, fd)[0, 1]
    assert rel <= 0.02, f"{cam.model} {name}: relative error {rel:.4f}"
    assert corr >= 0.99, f"{cam.model} {name}: correlation {corr:.5f}"
