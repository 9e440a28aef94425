"""The refining detector (calib.detection.corner_refine): accuracy, covariance honesty, blur, JPEG, files and weights.

Images are rasterised in numpy (tests/_synthetic_board.py: the exact sharp
board averaged over 4 x 4 sub-pixel samples, a box filter like the renderer's)
and passed through the renderer's own sensor simulation
(:func:`renderer.noise.simulate`: shot and read noise, sRGB, 8 bits) with the
default sensor, so the noise is the default spec's.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from benchmarks.independent_render import levels_of, render_linear
from calib.detection.corner_refine import NPARAM, _edge_pixels, _model, _Windows, grid_curvatures, refine_corners
from calib.detection.detect import detect_image
from calib.observations import Observations, ObservationsError, ViewObservation
from renderer.noise import simulate
from scenes.camera import Camera, project
from scenes.spec import SensorSpec, load_spec
from scenes.target import Chessboard
from scenes.truth import make_ground_truth
from tests._synthetic_board import render_board
from tests.synthetic import make_views

CAMERA = Camera((640, 480), 500.0, 500.0, 320.4, 238.85, 0.0, (-0.25, 0.08, 6e-4, -4e-4, -0.01))
BOARD = Chessboard(9, 6, 0.025)
SENSOR = SensorSpec()


@pytest.fixture(scope="module")
def scenes():
    """Three views: (linear image in [0, 1], true corners (N, 2) px)."""
    views = make_views(3, camera=CAMERA, cols=9, rows=6, square_m=0.025, tilt_deg=(15.0, 40.0), margin_px=30.0, seed=5)
    out = []
    for r, t in zip(views.rvecs, views.tvecs):
        lin = render_board(CAMERA, BOARD, r, t, ss=4, background=0.3, bits=16).astype(np.float64) / 65535.0
        uv = project(BOARD.object_points(), r, t, CAMERA)
        out.append((lin, np.asarray(uv, float)))
    return out


def _image(lin, seed):
    return simulate(lin, SENSOR, np.random.default_rng(seed))


def _grid(img):
    return detect_image(img, BOARD, "sb").reshape(BOARD.rows, BOARD.cols, 2)


def test_refined_corners_beat_sb_and_reach_the_target(scenes):
    """<= 0.03 px RMS from the truth (issue 19's target) at the default noise, and well below SB's error.

    The noise alone moves a corner by the fit's predicted standard deviation
    (about 0.002-0.005 px here); the rest is the model's approximation of the
    pixel's area (2 x 2 cells), well inside 0.03 px.
    """
    err_sb, err_ref, sd = [], [], []
    for i, (lin, truth) in enumerate(scenes):
        img = _image(lin, i)
        grid = _grid(img)
        rc = refine_corners(img, grid, SENSOR)
        assert rc.ok.all()
        err_sb.append(grid.reshape(-1, 2) - truth)
        err_ref.append(rc.uv_px - truth)
        sd.append(np.sqrt(rc.covariance_px2[:, [0, 1], [0, 1]]))
    rms = lambda e: float(np.sqrt(np.mean(np.sum(np.concatenate(e) ** 2, axis=1))))  # noqa: E731
    assert rms(err_ref) <= 0.03
    assert rms(err_ref) < 0.5 * rms(err_sb)
    assert float(np.median(np.concatenate(sd))) < 0.01  # the fit's own precision, px


def test_covariance_matches_the_spread_over_noise_draws(scenes):
    """The reported 2 x 2 covariances against the scatter of the corners over 30 noise draws of one image.

    Pooled over 54 corners x 2 coordinates x 29 degrees of freedom, the ratio
    of empirical to predicted variance has a relative standard error of about
    sqrt(2 / (29 * 108)) = 0.025 if the corners were independent; neighbouring
    windows share pixels, so the bounds 0.7-1.4 leave room for that
    correlation and still catch a covariance off by the sqrt(2) of a wrong
    noise model (e.g. forgetting shot noise or the sRGB slope).
    """
    lin, _ = scenes[0]
    grid = _grid(_image(lin, 100))
    uv, cov = [], []
    for k in range(30):
        rc = refine_corners(_image(lin, 1000 + k), grid, SENSOR)
        uv.append(rc.uv_px)
        cov.append(rc.covariance_px2)
    uv, cov = np.array(uv), np.array(cov)
    d = uv - uv.mean(axis=0)
    emp = np.einsum("tni,tnj->nij", d, d) / (len(uv) - 1)
    pred = cov.mean(axis=0)
    ratio = np.trace(emp, axis1=1, axis2=2).sum() / np.trace(pred, axis1=1, axis2=2).sum()
    assert 0.7 < ratio < 1.4, ratio
    # The whole matrix: errors whitened by each corner's predicted covariance have unit covariance
    # (same bounds on the diagonal; the off-diagonal mean is 0 +- 0.025, bounded at 0.15).
    z = np.linalg.solve(np.linalg.cholesky(pred)[None], d[..., None])[..., 0] * np.sqrt(len(uv) / (len(uv) - 1))
    zz = np.einsum("tni,tnj->ij", z, z) / z.shape[0] / z.shape[1]
    assert 0.7 < zz[0, 0] < 1.4 and 0.7 < zz[1, 1] < 1.4, zz
    assert abs(zz[0, 1]) < 0.15, zz


def test_estimated_noise_matches_the_sensor(scenes):
    """With no sensor given, a + b y fitted to the flat pixels' residuals: near the default sensor's.

    The default sensor has b = 1 / full_well = 1e-4 and a = (5 e)^2 / F^2 = 2.5e-7;
    about 10^4 flat pixels estimate b to a few percent; a is small against b y (and
    absorbs the sRGB quantisation left over), so only b is checked, within 20 %.
    """
    lin, _ = scenes[1]
    img = _image(lin, 7)
    rc = refine_corners(img, _grid(img), None)
    assert rc.noise.source.startswith("fitted")
    assert abs(rc.noise.gain / 1e-4 - 1.0) < 0.2, rc.noise


def test_blurred_image_fits_its_psf(scenes):
    """A Gaussian blur of sigma 1 px (applied to the linear image) is found as the PSF (within 0.1 px: the fit's
    sigma is determined to ~0.01 px; the margin covers the 2 x 2 cells' own box), and the corners stay <= 0.03 px."""
    lin, truth = scenes[2]
    blurred = cv2.GaussianBlur(lin, (0, 0), 1.0)
    img = _image(blurred, 3)
    rc = refine_corners(img, _grid(img), SENSOR)
    assert rc.ok.all()
    assert abs(float(np.median(rc.sigma_px)) - 1.0) < 0.1
    assert np.sqrt(np.mean(np.sum((rc.uv_px - truth) ** 2, axis=1))) <= 0.03


def test_jpeg(scenes):
    """JPEG at quality 75 (blocking, ringing): the noise model is estimated; corners within 0.05 px and better than SB."""
    lin, truth = scenes[0]
    ok, buf = cv2.imencode(".jpg", _image(lin, 11), [cv2.IMWRITE_JPEG_QUALITY, 75])
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    grid = _grid(img)
    rc = refine_corners(img, grid, None)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))  # noqa: E731
    assert rc.ok.mean() > 0.9
    assert rms((rc.uv_px - truth)[rc.ok]) <= 0.05
    assert rms((rc.uv_px - truth)[rc.ok]) < rms((grid.reshape(-1, 2) - truth)[rc.ok])


def test_bad_grid_is_refused():
    with pytest.raises(Exception, match="grid of at least 2 x 2"):
        refine_corners(np.zeros((50, 50), np.uint8), np.zeros((1, 5, 2)))


# ------------------------------------------------------------------ observations files with covariances


def _obs(cov):
    uv = np.array([[10.0, 10.0], [20.0, 10.0], [10.0, 20.0], [20.0, 20.0]])
    return Observations((64, 48), "refine:sb", [ViewObservation("a", np.zeros((4, 3)), uv, cov)])


def test_covariances_round_trip():
    cov = np.tile(np.array([[2e-6, 3e-7], [3e-7, 1e-6]]), (4, 1, 1))
    back = Observations.from_json(json.loads(json.dumps(_obs(cov).to_json())))
    np.testing.assert_array_equal(back.views[0].covariances, cov)
    assert back.has_covariances
    plain = Observations.from_json(json.loads(json.dumps(_obs(None).to_json())))
    assert plain.views[0].covariances is None and not plain.has_covariances


@pytest.mark.parametrize("bad, msg", [
    ([[[1, 0], [0, 1]]] * 3, "list of 4 2x2"),
    ([[[1, 0], [0, -1]]] * 4, "not positive definite"),
    ([[[1, 0.5], [0, 1]]] * 4, "not symmetric"),
    ([[[1, 0], [0, True]]] * 4, "2x2 matrix of numbers"),
])
def test_bad_covariances_are_refused(bad, msg):
    obj = _obs(None).to_json()
    obj["views"][0]["covariances"] = bad
    with pytest.raises(ObservationsError, match=msg):
        Observations.from_json(obj, "obs.json")


def test_jacobian_matches_central_differences():
    """The model's analytic Jacobian (9 parameters, bent lines included) against central differences.

    At a step of 1e-6 the central difference's truncation error is ~1e-12 x the
    third derivative (<= ~1e3 here: curvature terms carry t^2 ~ 36) and its rounding
    error ~1e-16 / 1e-6 = 1e-10, so 1e-7 absolute is a wide bound that still
    catches any wrong term (the entries are 0.1-15).
    """
    off = np.arange(-6, 7)
    ou, ov = np.meshgrid(off, off)
    n, npx = 3, ou.size
    win = _Windows(np.tile(ou.ravel() + 0.2, (n, 1)).astype(float), np.tile(ov.ravel() - 0.1, (n, 1)).astype(float),
                   np.zeros((n, npx)), np.zeros((n, npx)), np.ones((n, npx), bool))
    p = np.array([[0.1, -0.2, 0.3, 1.9, 0.2, 0.5, 0.4, 0.02, -0.03]] * n)
    p += np.random.default_rng(0).normal(0.0, 0.01, p.shape)
    _, J = _model(p, win, jac=True)
    assert J.shape == (n, npx, NPARAM)
    for j in range(NPARAM):
        e = np.zeros(NPARAM)
        e[j] = 1e-6
        numeric = (_model(p + e, win, jac=False)[0] - _model(p - e, win, jac=False)[0]) / 2e-6
        np.testing.assert_allclose(J[..., j], numeric, rtol=0, atol=1e-7, err_msg=f"parameter {j}")


def test_noise_free_exact_board_error_is_small_and_unbiased():
    """Noise-free linear renders of the default spec's exact board (its lens, 800 x 600, the independent
    renderer, 16 x 16 samples on edge pixels): the refined corners against the truth.

    Without noise the error is the model's own plus the renderer's stratification
    (measured: 0.0026 px RMS, mean <= 0.0003 px). The straight-line model this one
    replaced left 0.0096 px RMS and a mean of -0.0065 px in u on these views (the
    lens bending the lines inside the window is not point-symmetric, so its bias
    does not average out); 0.005 px RMS and 0.002 px of mean per axis separate
    the two with a margin of 2 and 3 either way.
    """
    spec = load_spec().with_overrides(views=2, size=(800, 600), seed=19)
    truth = make_ground_truth(spec)
    rows, cols = spec.target.rows, spec.target.cols
    levels = levels_of(spec)
    err = []
    for v in truth.views:
        lin = render_linear(spec.camera, spec.target, v.rvec, v.tvec, levels, side=16) / max(levels)
        uv = np.asarray(v.image_points, float)
        rc = refine_corners(lin, (uv + 0.3).reshape(rows, cols, 2), None)
        assert rc.ok.all()
        err.append(rc.uv_px - uv)
    e = np.concatenate(err)
    assert float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) <= 0.005
    assert np.all(np.abs(e.mean(axis=0)) <= 0.002), e.mean(axis=0)


def test_grid_curvatures_recover_the_lines_parabolas():
    """Corners placed on each line's parabola (the model's own frame: offset = -kappa t^2 / 2 along the normal)
    give back that kappa, with the model's sign, at the middle and the end corners (exact up to rounding)."""
    a = np.array([0.3, 0.3 + np.pi / 2 + 0.2])  # normal angles of line 1 (rows) and line 2 (columns)
    kappa = np.array([0.004, -0.007])
    n = np.stack([np.cos(a), np.sin(a)], axis=1)
    tau = np.stack([-np.sin(a), np.cos(a)], axis=1)
    t = np.array([-30.0, 0.0, 30.0, 61.0])  # uneven spacing, as under perspective
    # rows along line 1 through a corner, columns along line 2: grid[r, c] = c0 + P1(t_c) + P2(t_r), with the
    # other line's offset only at the centre row/column checked below
    P1 = t[:, None] * tau[0] - 0.5 * kappa[0] * t[:, None] ** 2 * n[0]
    P2 = t[:, None] * tau[1] - 0.5 * kappa[1] * t[:, None] ** 2 * n[1]
    grid = np.array([[np.array([100.0, 200.0]) + P1[c] + P2[r] for c in range(4)] for r in range(4)])
    angles = np.tile(a, (16, 1))
    k, known = grid_curvatures(grid, angles, np.ones((4, 4), bool))
    assert known.all()
    # Along row r the points are P1(t_c) + const: line 1's curvature everywhere on it (end corners included);
    # along each column, line 2's.
    np.testing.assert_allclose(k[:, 0], kappa[0], rtol=1e-9)
    np.testing.assert_allclose(k[:, 1], kappa[1], rtol=1e-9)
    # A corner whose neighbour failed is not known (its curvature stays fitted)
    usable = np.ones((4, 4), bool)
    usable[0, 1] = False
    _, known = grid_curvatures(grid, angles, usable)
    assert not known[[0, 1, 2, 3], 0].any() and known[4:, 0].all()  # row 0 (every triple holds column 1), rows 1-3
    assert not known[1, 1] and known[0, 1] and known[2, 1]  # column 1 (its triple holds (0, 1)); columns 0, 2


def test_curvature_from_the_grid_halves_the_corner_variance(scenes):
    """The corners' scatter over 20 noise draws of one image, pooled over 54 corners x 2 coordinates.

    With each line's curvature fitted per corner, the curvature trades against
    the corner's offset along the normal (the window's mean t^2 / 2 makes them
    correlated) and the corner's variance was ~2.1 x larger (measured on this
    image, per coordinate: 7.5e-6 px^2 fitted, 3.5e-6 px^2 with the curvature
    from the grid). The pooled variance over 19 x 108 degrees of freedom has a
    relative error of ~3 % (neighbouring windows share pixels: say 5 %), so the
    bound 5.1e-6 px^2, the two values' geometric mean (37 % from each), is many
    errors from either.
    """
    lin, _ = scenes[1]
    grid = _grid(_image(lin, 200))
    uv = np.array([refine_corners(_image(lin, 2000 + k), grid, SENSOR).uv_px for k in range(20)])
    d = uv - uv.mean(axis=0)
    var = float(np.sum(d**2) / ((len(uv) - 1) * d.shape[1] * 2))
    assert var < 5.1e-6, var


def test_flat_pixels_shortcut_matches_the_full_integral():
    """The model evaluates the sub-pixel integral only near the lines; everywhere else it says ``m +- h``.
    Against the integral at every pixel: a far pixel's erfs are within 1 - erf(5 / sqrt 2) = 6e-7 of +-1, so the
    values agree within 2 x 6e-7 x |h| (bound 2e-6 x |h|), and the Jacobian's columns there are at most
    |h| sqrt(2 / pi) exp(-12.5) / se x (a distance or t^2 ~ 100) ~ 3e-4 x |h| x 1e-2 / se (bound 1e-5 |h| / se)."""
    off = np.arange(-12, 13)
    ou, ov = np.meshgrid(off, off)
    n, npx = 4, ou.size
    win = _Windows(np.tile(ou.ravel() + 0.3, (n, 1)).astype(float), np.tile(ov.ravel() - 0.2, (n, 1)).astype(float),
                   np.zeros((n, npx)), np.zeros((n, npx)), np.ones((n, npx), bool))
    p = np.array([[0.1, -0.2, 0.3, 1.9, 0.01, 0.5, 0.4, 0.003, -0.004]] * n)
    p[:, 4] = [0.0, 0.01, 0.25, 1.0]  # sharp to blurred
    val, J = _model(p, win, jac=True)
    se = np.sqrt(p[:, 4] + 1.0 / 108.0)
    ni, pi = np.nonzero(win.mask)
    prod, Je = _edge_pixels(p[ni], win.du0[ni, pi], win.dv0[ni, pi], se[ni], True)
    full = (p[ni, 5] + p[ni, 6] * prod).reshape(n, npx)
    assert np.abs(val - full).max() <= 2e-6 * 0.4
    np.testing.assert_allclose(J.reshape(-1, NPARAM), Je, rtol=0, atol=1e-5 * 0.4 / se.min())
