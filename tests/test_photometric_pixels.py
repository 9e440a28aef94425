"""The photometric fit on part of the board's pixels: the inner corners' discs, or the edges between them.

``PhotometricOptions.pixels`` (calib/photometric/calibrate.py) with
:func:`calib.photometric.region.near_corners`. The two parts are disjoint, so on
images that the model draws right their fits differ by their noise only; a
difference far beyond it (OpenCV's left webcam: fx 1.5 px, 19 of its standard
deviations, README) is an error of the images that the corners and the edges
do not share.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.photometric import PhotometricOptions, calibrate_photometric
from calib.photometric.calibrate import PhotometricError
from calib.photometric.region import near_corners
from calib.result import DEFAULT_MODEL
from scenes.camera import Camera, project
from scenes.target import Chessboard
from tests.test_tone import _fit, linear_code_folder  # noqa: F401 (the fixture)

CAM = Camera((320, 240), 300.0, 300.0, 160.0, 120.0, 0.0, (-0.1, 0.0, 0.0, 0.0, 0.0))
BOARD = Chessboard(5, 4, 0.02)
RVEC, TVEC = np.array([0.2, -0.1, 0.05]), np.array([-0.04, -0.03, 0.35])


def _discs(window, uv, radius):
    vv, uu = np.mgrid[window[1]:window[3], window[0]:window[2]]
    want = np.zeros(uu.shape, bool)
    for u, v in uv:
        want |= np.hypot(uu - u, vv - v) <= radius
    return want


def test_near_corners_is_the_discs_about_the_projected_corners():
    uv = project(BOARD.object_points(), RVEC, TVEC, CAM)
    window = (10, 5, 300, 230)
    got = near_corners(CAM, BOARD, RVEC, TVEC, window, 4.5)
    assert got.shape == (225, 290) and got.sum() > 20 * math.pi * 4.5**2 * 0.8
    np.testing.assert_array_equal(got, _discs(window, uv, 4.5))
    # a window away from every corner holds none of them, and a corner at the window's edge is cut, not shifted
    assert not near_corners(CAM, BOARD, RVEC, TVEC, (0, 0, 5, 5), 4.5).any()
    u, v = uv[0]
    w = (int(u), int(v), int(u) + 20, int(v) + 20)
    np.testing.assert_array_equal(near_corners(CAM, BOARD, RVEC, TVEC, w, 4.5), _discs(w, uv, 4.5))


def test_corners_and_edges_fits_agree_where_the_model_is_right(linear_code_folder):  # noqa: F811
    """Four views from the independent renderer (linear codes, its own noise): the corners' discs and the edges
    give fits within 4 standard deviations of their difference (they use disjoint pixels, so their errors are
    independent), each within 4 of its standard deviations of the truth, on disjoint pixel sets whose sizes
    add up to the whole fit's within 5 % (the masks are remade at each fit's own estimate). Measured: the
    differences 0.2-1.2 of their standard deviations, the errors at most 1.6 (cx, corners), pixels 6120 +
    35717 against 41848."""
    folder, spec, truth = linear_code_folder
    # the corners are 12-14 px apart here: discs of 3 px, about the webcam's 8 px at its 35 px spacing
    fits = {px: _fit(folder, spec, "auto", pixels=px, corner_radius_px=3.0) for px in ("all", "corners", "edges")}
    n = {px: f.stages["photometric"]["pixels"] for px, f in fits.items()}
    assert abs(n["corners"] + n["edges"] - n["all"]) < 0.05 * n["all"] and n["corners"] < 0.3 * n["all"], n
    c, e = fits["corners"], fits["edges"]
    assert c.stages["photometric"]["pixel_region"] == {"pixels": "corners", "corner_radius_px": 3.0}
    for p in ("fx", "fy", "cx", "cy"):
        d = getattr(c.camera, p) - getattr(e.camera, p)
        assert abs(d) < 4 * math.hypot(c.stddev[p], e.stddev[p]), (p, d, c.stddev[p], e.stddev[p])
        for f in (c, e):
            assert abs(getattr(f.camera, p) - getattr(truth.camera, p)) < 4 * f.stddev[p], (p, f.stages["photometric"]["pixel_region"])


@pytest.mark.parametrize("bad, match", [({"pixels": "middle"}, "pixels must be one of"),
                                        ({"pixels": "corners", "corner_radius_px": 0.0}, "corner_radius_px must be"),
                                        ({"pixels": "edges", "corner_radius_px": float("nan")}, "corner_radius_px must be")])
def test_bad_pixel_options_are_refused_before_any_work(linear_code_folder, bad, match):  # noqa: F811
    folder, spec, _ = linear_code_folder
    with pytest.raises(PhotometricError, match=match):
        _fit(folder, spec, "auto", **bad)
