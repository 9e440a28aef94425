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
from calib.photometric.region import corner_spacing_px, near_corners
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


def test_discs_scaled_to_each_corners_spacing():
    """``radius_squares``: each disc's radius a fraction of its corner's mean distance to its grid neighbours."""
    rvec = np.array([0.8, -0.5, 0.05])  # slanted: the spacings differ across the board
    uv = project(BOARD.object_points(), rvec, TVEC, CAM)
    g = uv.reshape(BOARD.rows, BOARD.cols, 2)
    want = []
    for r in range(BOARD.rows):
        for c in range(BOARD.cols):
            nb = [g[r + dr, c + dc] for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0))
                  if 0 <= r + dr < BOARD.rows and 0 <= c + dc < BOARD.cols]
            want.append(np.mean([np.linalg.norm(g[r, c] - q) for q in nb]))
    spacing = corner_spacing_px(uv, BOARD.cols, BOARD.rows)
    np.testing.assert_allclose(spacing, want, rtol=1e-12)
    assert spacing.min() < 0.85 * spacing.max(), spacing  # and so do the discs
    window = (0, 0, 320, 240)
    vv, uu = np.mgrid[0:240, 0:320]
    disc = np.zeros(uu.shape, bool)
    for (u, v), d in zip(uv, spacing):
        disc |= np.hypot(uu - u, vv - v) <= 0.25 * d
    np.testing.assert_array_equal(near_corners(CAM, BOARD, rvec, TVEC, window, radius_squares=0.25), disc)
    # with both, each disc's radius is the smaller: 3 px caps the discs of 0.25 * 11.7-14.4 px only where it is smaller
    both = np.zeros(uu.shape, bool)
    for (u, v), d in zip(uv, spacing):
        both |= np.hypot(uu - u, vv - v) <= min(3.2, 0.25 * d)
    np.testing.assert_array_equal(near_corners(CAM, BOARD, rvec, TVEC, window, radius_px=3.2, radius_squares=0.25), both)
    assert both.sum() < disc.sum() and not np.array_equal(both, _discs(window, uv, 3.2))
    with pytest.raises(ValueError, match="give radius_px, radius_squares or both"):
        near_corners(CAM, BOARD, rvec, TVEC, window)
    with pytest.raises(ValueError, match="radius_squares must be in"):
        near_corners(CAM, BOARD, rvec, TVEC, window, radius_squares=0.5)


def test_corners_and_edges_fits_agree_where_the_model_is_right(linear_code_folder):  # noqa: F811
    """Four views from the independent renderer (linear codes, its own noise): the corners' discs and the edges
    give fits within 4 standard deviations of their difference (they use disjoint pixels, so their errors are
    independent), each within 4 of its standard deviations of the truth, on disjoint pixel sets whose sizes
    add up to the whole fit's within 5 % (the masks are remade at each fit's own estimate). Measured: the
    differences 0.2-1.2 of their standard deviations, the errors at most 1.6 (cx, corners), pixels 6120 +
    35717 against 41848."""
    folder, spec, truth = linear_code_folder
    # the corners are 12-14 px apart here: discs of 3 px, about the webcam's 8 px at its 35 px spacing
    fits = {px: _fit(folder, spec, "auto", pixels=px, corner_radius_px=3.0, corner_radius_squares=None)
            for px in ("all", "corners", "edges")}
    n = {px: f.stages["photometric"]["pixels"] for px, f in fits.items()}
    assert abs(n["corners"] + n["edges"] - n["all"]) < 0.05 * n["all"] and n["corners"] < 0.3 * n["all"], n
    c, e = fits["corners"], fits["edges"]
    assert c.stages["photometric"]["pixel_region"] == {"pixels": "corners", "radius_px": 3.0, "radius_squares": None}
    for p in ("fx", "fy", "cx", "cy"):
        d = getattr(c.camera, p) - getattr(e.camera, p)
        assert abs(d) < 4 * math.hypot(c.stddev[p], e.stddev[p]), (p, d, c.stddev[p], e.stddev[p])
        for f in (c, e):
            assert abs(getattr(f.camera, p) - getattr(truth.camera, p)) < 4 * f.stddev[p], (p, f.stages["photometric"]["pixel_region"])


@pytest.mark.parametrize("bad, match", [({"pixels": "middle"}, "pixels must be one of"),
                                        ({"pixels": "corners", "corner_radius_px": 0.0}, "corner_radius_px must be"),
                                        ({"pixels": "edges", "corner_radius_px": float("nan")}, "corner_radius_px must be"),
                                        ({"corner_radius_squares": 0.5}, "corner_radius_squares must be None or in"),
                                        ({"pixels": "auto", "corner_radius_squares": "wide"}, "corner_radius_squares must be"),
                                        ({"corner_radius_px": None, "corner_radius_squares": None}, "both None")])
def test_bad_pixel_options_are_refused_before_any_work(linear_code_folder, bad, match):  # noqa: F811
    folder, spec, _ = linear_code_folder
    with pytest.raises(PhotometricError, match=match):
        _fit(folder, spec, "auto", **bad)


@pytest.fixture(scope="module")
def user_folders(tmp_path_factory):
    """4 views at 400 x 300 of the default spec's camera and poses from the independent renderer (16 x 16 samples per
    pixel, its sensor's noise and sRGB codes), of the whole board and of one trimmed through its outer squares as
    OpenCV's webcam board is: (spec, {"whole": folder, "trimmed": folder}, truth camera), folders of images only."""
    import dataclasses

    from benchmarks.independent_render import render_independent
    from calib.photometric.trim import TrimmedChessboard
    from scenes.spec import load_spec
    from scenes.truth import read_ground_truth

    spec = load_spec().with_overrides(views=4, size=(400, 300), seed=23)
    t = spec.target
    trimmed = TrimmedChessboard.of(dataclasses.replace(t, border_m=0.15 * t.square_m),
                                   (0.55 * t.square_m, t.square_m, 0.5 * t.square_m, t.square_m))
    out = {}
    for name, board in (("whole", t), ("trimmed", trimmed)):
        ds = tmp_path_factory.mktemp(f"user_{name}") / "ds"
        render_independent(dataclasses.replace(spec, target=board), ds, side=16, progress=False, exr=False)
        out[name] = ds / "images"
        truth = read_ground_truth(ds / "ground_truth.json").camera
    return spec, out, truth


def _user_fit(folder, spec, outer_squares):
    """``pixels = "auto"`` on a folder of images (no spec: the edge test runs), the sensor's noise and sRGB codes given."""
    from calib.calibrators.registry import ImageSet
    from calib.detection.pixel_variance import sensor_variance
    from tests.test_photometric import _detect

    obs = _detect(folder, spec.target)
    images = ImageSet({n: folder / f"{n}.png" for n in obs.names}, spec.target, None)
    opts = PhotometricOptions(board="sharp", variance=sensor_variance(spec.sensor), tone="none",
                              outer_squares=outer_squares)
    assert opts.pixels == "auto"  # the default
    return calibrate_photometric(obs, DEFAULT_MODEL, images, opts)


def test_auto_pixels_keep_the_corners_where_the_edges_are_drawn_wrong(user_folders):
    """The trimmed board with its outer squares taken as whole: the model draws the rim's edges wrong and the inner
    corners right. The all-pixel estimate lies far outside the corners' confidence region, and the corners' fit is
    kept, within 4 of its standard deviations of the truth. Where the model is right (the widths measured; the whole
    board) the all-pixel fit is kept.

    Measured: whole squares on the trimmed board, chi-square 3127 on 9 degrees of freedom (5.6 expected were both
    right), the corners' fit 0.5-1.5 stds from the truth, the refuted fit's fx 3.2 px low; measured widths 14.2
    (p = 0.12, 5.4 expected), the whole board 18.3 (p = 0.03, 5.9 expected): above their means by 2.6-3 times,
    the independent renderer's own error at the edges (its fits' errors are 0.3-1.7 stds), inside the threshold.
    """
    spec, folders, truth = user_folders
    wrong = _user_fit(folders["trimmed"], spec, "whole")
    st = wrong.stages["photometric"]
    test = st["edge_test"]
    assert test["refuted"] and test["used"] == "corners" and test["dof"] == 9 and test["chi2"] > 100, test
    assert st["pixel_region"] == {"pixels": "auto", "used": "corners", "radius_px": 8.0, "radius_squares": 0.25}
    assert "pixels: corners" in wrong.message
    errs = {p: (getattr(wrong.camera, p) - getattr(truth, p)) / wrong.stddev[p] for p in ("fx", "fy", "cx", "cy")}
    assert all(abs(e) < 4 for e in errs.values()), errs
    assert abs(st["all_pixels"]["fx"] - truth.fx) > 4 * wrong.stddev["fx"], (st["all_pixels"]["fx"], truth.fx)
    for folder, outer in ((folders["trimmed"], "measured"), (folders["whole"], "measured")):
        right = _user_fit(folder, spec, outer)
        test = right.stages["photometric"]["edge_test"]
        assert not test["refuted"] and test["used"] == "all" and test["expected"] < test["dof"], test
        assert right.stages["photometric"]["pixel_region"]["used"] == "all"


def test_auto_pixels_are_all_on_a_dataset(linear_code_folder):  # noqa: F811
    """A dataset's renders (its sensor known): the model draws its board as the renderer did, no edge test is run."""
    from calib.calibrators.registry import ImageSet
    from tests.test_photometric import _detect

    folder, spec, _ = linear_code_folder
    obs = _detect(folder, spec.target)
    images = ImageSet({n: folder / f"{n}.png" for n in obs.names}, spec.target, spec.sensor)
    res = calibrate_photometric(obs, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", tone="none"))
    st = res.stages["photometric"]
    assert st["edge_test"]["used"] == "all" and "not tested: a dataset" in st["edge_test"]["reason"]
    assert st["pixel_region"] == {"pixels": "auto", "used": "all", "radius_px": 8.0, "radius_squares": 0.25}


@pytest.mark.parametrize("pixels", ["corners", "edges"])
def test_corner_discs_need_a_chessboard(pixels):
    """A ChArUco board's corners are not an X-junction grid the discs are made for: refused before any work (no
    observations are read)."""
    from calib.calibrators.registry import ImageSet
    from scenes.target import Charuco

    images = ImageSet({}, Charuco(5, 4, 0.04, 0.03, "DICT_5X5_100"), None)
    with pytest.raises(PhotometricError, match=f"pixels='{pixels}' needs a chessboard's inner corners, the target is a Charuco"):
        calibrate_photometric(None, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", pixels=pixels))
