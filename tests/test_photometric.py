"""The photometric calibrator (calib.photometric): recovery, a user's folder, dropped views, divergence, registry.

Renders are small (240 x 180, three views) and the model short (k1 only, no
tangential terms) so the suite stays quick; tolerances come from the noise
the normal equations see, as each test says.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from calib.photometric import DivergenceError, PhotometricError, PhotometricOptions, calibrate_photometric
from calib.detection import linear_images as pimages
from calib.photometric import lm as plm
from calib.photometric import region
from calib.detection.pixel_variance import AffineVariance, sensor_variance
from scenes.camera import Camera
from scenes.target import Chessboard

MODEL = {"skew": False, "radial": 1, "tangential": False, "fix_aspect": False, "fix_principal_point": False}
POSES = [
    {"rvec": [0.45, -0.15, -0.05], "tvec": [0.03, 0.05, 0.42]},
    {"rvec": [0.05, 0.40, 0.08], "tvec": [0.10, -0.05, 0.55]},
    {"rvec": [-0.40, 0.15, 0.25], "tvec": [-0.14, -0.09, 0.36]},
]


def _spec(noise: bool, bits: int, spp: int):
    from scenes.spec import load_spec, parse_spec

    d = load_spec().to_dict()
    d["camera"] = Camera((240, 180), 187.5, 187.5, 119.7, 89.3, 0.0, (-0.2, 0.0, 0.0, 0.0, 0.0)).to_json()
    d["target"].update(model="bilinear", texels_per_square=8)
    d["poses"] = {"list": POSES}
    d["render"]["spp"] = spp
    d["sensor"].update(noise=noise, bits=bits)
    return parse_spec(d)


@pytest.fixture(scope="module")
def noisy_dataset(tmp_path_factory, variant_llvm):
    from renderer.dataset import render_dataset

    out = tmp_path_factory.mktemp("phot") / "ds"
    render_dataset(_spec(True, 8, 256), out, progress=False)
    return out


@pytest.fixture(scope="module")
def clean_dataset(tmp_path_factory, variant_llvm):
    from renderer.dataset import render_dataset

    out = tmp_path_factory.mktemp("phot_clean") / "ds"
    render_dataset(_spec(False, 16, 64), out, progress=False)
    return out


def _truth(ds):
    from scenes.truth import read_ground_truth

    return read_ground_truth(ds / "ground_truth.json")


def _detect(folder, target):
    import warnings

    from calib.detection.detect import detect_image_folder

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return detect_image_folder(folder, target.cols, target.rows, target.square_m)


# ------------------------------------------------------------------ pure numpy parts


def test_srgb_decode_inverts_encode_and_quantisation_matches_the_renderer_noise_model():
    from renderer import noise
    from scenes.spec import SensorSpec

    y = np.linspace(0.0, 1.0, 1001)
    assert np.allclose(pimages.srgb_decode(pimages.srgb_encode(y)), y, atol=1e-12)
    # Our variance in y units (shot + read from the sensor, quantisation at the codes) equals the
    # renderer's in radiance units times exposure^2: one sensor model, two derivations.
    sensor = SensorSpec()
    L = np.linspace(0.05, 0.85, 50)
    y = sensor.exposure * L
    codes = np.rint(pimages.srgb_encode(y) * 255).astype(np.uint8)
    img = pimages.decode(codes[None, :])
    ours = sensor_variance(sensor)(y) + img.quantisation_variance()[0]
    theirs = noise.linear_variance(L[None, :], sensor)[0] * sensor.exposure**2
    # quantisation is evaluated at the rounded code here, at the exact value there: within 2 %
    assert np.allclose(ours, theirs, rtol=0.02)


def test_mask_keeps_only_pixels_inside_the_squares_by_the_margin():
    cam = Camera((240, 180), 187.5, 187.5, 119.7, 89.3, 0.0, (-0.2, 0.0, 0.0, 0.0, 0.0))
    tgt = Chessboard(9, 6, 0.025)
    rvec, tvec = np.array(POSES[0]["rvec"]), np.array(POSES[0]["tvec"])
    win = region.board_window(cam, tgt, rvec, tvec, pad_px=3.0)
    mask = region.board_mask(cam, tgt, rvec, tvec, win, margin_px=2.0)
    u0, v0, u1, v1 = win
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.stack([uu[mask], vv[mask]], 1).astype(float)
    poly = region.outline_px(cam, tgt, rvec, tvec)
    d = region._distance_to_polyline(uv, poly)
    assert mask.sum() > 2000 and d.min() >= 2.0
    # and every kept pixel centre sees a point of the squares (board frame)
    xy, ok = region.board_xy_of_pixels(cam, rvec, tvec, uv)
    x0, y0, x1, y1 = tgt.squares_outline_m()
    assert ok.all() and np.all((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1))
    # the outline's own pixels are out
    assert not np.any(region.board_mask(cam, tgt, rvec, tvec, win, margin_px=1e6))


def test_mask_in_the_image_is_the_back_projected_one():
    # board_mask decides in the image (the projected outline's coverage, distances only near it); the
    # definition, every pixel centre back-projected to the board and its distance to the outline, must
    # give the same pixels: random poses and lenses, margins from the footprint to tens of pixels
    rng = np.random.default_rng(7)
    tgt = Chessboard(9, 6, 0.025)
    checked = 0
    for _ in range(12):
        cam = Camera((320, 240), 250.0, 251.0, 159.2, 120.4, 0.0, (rng.uniform(-0.4, 0.2), 0.05, 0.001, -0.002, 0.0))
        rvec = rng.normal(0.0, 0.4, 3)
        tvec = np.r_[-0.1 + rng.normal(0.0, 0.05, 2), rng.uniform(0.3, 0.7)]
        try:
            win = region.board_window(cam, tgt, rvec, tvec, pad_px=3.0)
        except PhotometricError:
            continue
        margin = float(rng.uniform(region.FOOTPRINT_PX, 25.0))
        u0, v0, u1, v1 = win
        vv, uu = np.mgrid[v0:v1, u0:u1]
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
        xy, ok = region.board_xy_of_pixels(cam, rvec, tvec, uv)
        x0, y0, x1, y1 = tgt.squares_outline_m()
        inside = ok & (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
        d = region._distance_to_polyline(uv, region.outline_px(cam, tgt, rvec, tvec))
        want = (inside & (d >= margin)).reshape(v1 - v0, u1 - u0)
        got = region.board_mask(cam, tgt, rvec, tvec, win, margin)
        assert np.array_equal(got, want)
        checked += int(want.sum() > 0)
    assert checked >= 8
    with pytest.raises(ValueError, match="footprint"):
        region.board_mask(cam, tgt, rvec, tvec, win, 0.5)


def test_lm_raises_when_the_cost_becomes_non_finite():
    # A least-squares problem whose model returns NaN away from its start: the loop must say so.
    def blocks(g, P):
        e = np.array([1.0 - g[0], 2.0 - P[0, 0]])
        cost = float(e @ e) if g[0] == 0.0 else np.nan  # finite only at the start
        return plm.Blocks(cost, np.eye(1), np.zeros((1, 1, 1)), np.eye(1)[None], np.array([e[0]]), np.array([[e[1]]]))

    with pytest.raises(DivergenceError, match="no step lowers the cost"):
        plm.levenberg_marquardt(blocks, np.zeros(1), np.zeros((1, 1)))

    def nan_at_start(g, P):
        b = blocks(g, P)
        b.cost = np.nan
        return b

    with pytest.raises(DivergenceError, match="not finite at the initial estimate"):
        plm.levenberg_marquardt(nan_at_start, np.zeros(1), np.zeros((1, 1)))


def test_lm_damps_a_too_long_first_step_instead_of_giving_up():
    # valid() refuses points more than 0.5 from where the pass started (the photometric fit's
    # "the board left its mask"), the optimum is 4 away. The undamped first step (length 4) is
    # refused; the damping must shorten it until one is accepted, and only then may the pass end
    # "interrupted" (the caller makes its mask again there). Before, the refusal of the first step
    # ended the pass at its start, so the caller remade the same mask, got the same step refused,
    # and gave up after max_passes ("the board still moves").
    def blocks(g, P):
        e = np.array([4.0 - g[0], -P[0, 0]])
        return plm.Blocks(float(e @ e), np.eye(1), np.zeros((1, 1, 1)), np.eye(1)[None], np.array([e[0]]), np.array([[e[1]]]))

    def valid(g, P):
        return None if abs(g[0]) <= 0.5 else "moved too far"

    res = plm.levenberg_marquardt(blocks, np.zeros(1), np.zeros((1, 1)), valid=valid, interrupt=lambda: True)
    assert res.interrupted and res.iterations >= 1
    assert 0.0 < res.g[0] <= 0.5


# ------------------------------------------------------------------ the calibrator


def test_registry_line_and_images_required(tmp_path):
    from calib.observations import Observations, ViewObservation
    from calib.calibrators.registry import METHODS, RegistryError, calibrate_observations, needs_images

    assert METHODS["photometric"].call == "calib.photometric:calibrate_photometric"
    assert needs_images("photometric") and not needs_images("zhang")
    obs = Observations((240, 180), "x", [ViewObservation("a", np.zeros((4, 3)), np.zeros((4, 2)))])
    with pytest.raises(RegistryError, match="fits the images"):
        calibrate_observations("photometric", obs, {})


def test_recovers_the_truth_on_noise_free_renders_from_a_perturbed_start(clean_dataset):
    """Noise off, 16-bit: the only residual is the rendering error (data and model at 64 spp).

    The noise model is set to that residual's level (its RMS, measured as the
    fit's chi-square), so the reported standard deviations are those the
    rendering error implies; the truth must lie within 5 of them (rendering
    error is not exactly white, hence 5 and not 3), and the start is tens of
    them away.
    """
    from calib.calibrators.registry import ImageSet
    from calib.result import CalibrationResult

    truth = _truth(clean_dataset)
    spec = _spec(False, 16, 256)
    obs = _detect(clean_dataset / "images", spec.target)
    cam = truth.camera
    start_cam = dataclasses.replace(cam, fx=cam.fx * 1.004, fy=cam.fy * 0.997, cx=cam.cx + 0.4, cy=cam.cy - 0.3,
                                    dist=(cam.dist[0] + 0.01, 0.0, 0.0, 0.0, 0.0))
    names = [v.name for v in truth.views]
    start = CalibrationResult("start", MODEL, start_cam, 0.0, names,
                              [np.asarray(v.rvec) + 1e-3 for v in truth.views],
                              [np.asarray(v.tvec) * 1.002 for v in truth.views], np.zeros(len(names)))
    images = ImageSet({n: clean_dataset / "images" / f"{n}.png" for n in names}, spec.target, None)
    sigma = 3e-3  # linear units: about the residual RMS of these renders at 64 spp (checked below through chi2)
    opts = PhotometricOptions(initial=start, variance=AffineVariance(sigma**2, 0.0), spp=64, coarse_spp=0,
                              pixels="all")  # a folder without its spec: pixels "auto" would test the edges too
    res = calibrate_photometric(obs, MODEL, images, opts)
    assert res.converged
    chi2 = res.stages["photometric"]["chi2_dof"]
    assert 0.05 < chi2 < 20, chi2  # sigma is the right order of magnitude for the residual
    scale = np.sqrt(chi2)
    for name in ("fx", "fy", "cx", "cy", "k1"):
        est = getattr(res.camera, name) if name != "k1" else res.camera.dist[0]
        true = getattr(cam, name) if name != "k1" else cam.dist[0]
        first = getattr(start_cam, name) if name != "k1" else start_cam.dist[0]
        sd = res.stddev[name] * scale
        assert abs(est - true) < 5 * sd, (name, est, true, sd)
        assert abs(first - true) > 10 * sd  # the start was far


def test_image_folder_without_spec_drops_a_view_without_board(noisy_dataset, tmp_path, capsys):
    """A user's folder (no spec: the noise model is fitted), one image without a board."""
    import cv2

    from benchmarks.cli import main
    from calib.result import read_calibration

    folder = tmp_path / "shots"
    folder.mkdir()
    for p in sorted((noisy_dataset / "images").glob("*.png")):
        shutil.copy(p, folder / p.name)
    cv2.imwrite(str(folder / "blank.png"), np.full((180, 240), 128, np.uint8))
    out = tmp_path / "result.json"
    rc = main(["calibrate", str(folder), "--board", "9x6:0.025", "--method", "photometric", "--radial", "1",
               "--no-tangential", "-o", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    res = read_calibration(out)
    assert res.method == "photometric" and "blank" not in res.view_names and len(res.view_names) == 3
    assert "dropped 1 view(s): blank: findChessboardCornersSB found no 9x6 chessboard" in res.message
    assert "noise model: fitted to residuals" in res.message
    # With the fitted noise model chi2/dof is about 1 by construction; the truth must be within
    # 5 reported standard deviations (the fitted model and the rendering error make 3 too tight).
    truth = _truth(noisy_dataset).camera
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(res.camera, name) - getattr(truth, name)) < 5 * res.stddev[name], name
    assert json.loads(out.read_text())["stddev"]["fx"] > 0


def test_dataset_folder_uses_its_sensor_model_and_a_diverging_fit_writes_nothing(noisy_dataset, tmp_path, monkeypatch,
                                                                                  capsys):
    from benchmarks.cli import main
    from calib.photometric import model as pmodel

    def broken(self, full, pose, rows):
        R = self.render(full, pose)
        return R, np.full((len(R), len(rows) + 6), np.nan), None  # no PSF nuisance (the bilinear board)

    monkeypatch.setattr(pmodel.ViewModel, "render_jacobian", broken)
    out = tmp_path / "result.json"
    rc = main(["calibrate", str(noisy_dataset), "--method", "photometric", "--radial", "1", "--no-tangential",
               "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "not finite at the initial estimate" in err
    assert not out.exists()


@pytest.fixture(scope="module")
def clean_exact_dataset(tmp_path_factory, variant_llvm):
    """The clean dataset's views with the default sharp (``exact``) board, 256 spp, 16 bit, no noise."""
    from renderer.dataset import render_dataset
    from scenes.spec import parse_spec

    d = _spec(False, 16, 256).to_dict()
    d["target"].pop("model", None)
    d["target"].pop("texels_per_square", None)
    out = tmp_path_factory.mktemp("phot_exact") / "ds"
    render_dataset(parse_spec(d), out, progress=False)
    return out


def test_sharp_board_model_fits_an_exact_board_render(clean_exact_dataset):
    """``board = "sharp"`` (the analytic pixel-area board) on renders of the sharp board, noise-free.

    The bilinear model on such renders is biased by about 0.5 px in cx (README,
    photometric_efficiency); the sharp one is the renderer's board, so only the
    renders' own Monte-Carlo error (256 spp, chi-square x 1e-6 ~ 3e-6 linear^2
    here) moves it: measured 0.04 px in cx, 0.01 px elsewhere, 3e-5 in k1. The
    tolerances (0.1 px, 0.02 % of f, 1e-4 in k1) are well above that and well
    below the bilinear model's bias and the start's error.
    """
    from calib.calibrators.registry import ImageSet
    from calib.result import CalibrationResult
    from scenes.spec import parse_spec

    truth = _truth(clean_exact_dataset)
    d = _spec(False, 16, 256).to_dict()
    d["target"].pop("model", None)
    d["target"].pop("texels_per_square", None)
    target = parse_spec(d).target
    assert target.model == "exact"
    obs = _detect(clean_exact_dataset / "images", target)
    cam = truth.camera
    start_cam = dataclasses.replace(cam, fx=cam.fx * 1.004, fy=cam.fy * 0.997, cx=cam.cx + 0.4, cy=cam.cy - 0.3,
                                    dist=(cam.dist[0] + 0.01, 0.0, 0.0, 0.0, 0.0))
    names = [v.name for v in truth.views]
    start = CalibrationResult("start", MODEL, start_cam, 0.0, names,
                              [np.asarray(v.rvec) + 1e-3 for v in truth.views],
                              [np.asarray(v.tvec) * 1.002 for v in truth.views], np.zeros(len(names)))
    images = ImageSet({n: clean_exact_dataset / "images" / f"{n}.png" for n in names}, target, None)
    opts = PhotometricOptions(initial=start, variance=AffineVariance(1e-6, 0.0), board="sharp", pixels="all")
    res = calibrate_photometric(obs, MODEL, images, opts)
    assert res.converged and res.stages["photometric"]["board_model"].startswith("sharp")
    assert abs(res.camera.cx - cam.cx) < 0.1 and abs(res.camera.cy - cam.cy) < 0.1
    assert abs(res.camera.fx / cam.fx - 1) < 2e-4 and abs(res.camera.fy / cam.fy - 1) < 2e-4
    assert abs(res.camera.dist[0] - cam.dist[0]) < 1e-4
    # the result's parameter covariance (its views' levels and PSF marginalised out) gives the reported stds and
    # every pose's; its projection uncertainty is then what benchmarks.halves predicts from
    sd = res.covariance.stddev()
    assert all(np.isclose(sd[p], res.stddev[p], rtol=1e-9) for p in res.stddev)
    assert res.covariance.n_views == len(res.view_names) and res.covariance.sigma_rule == "whitened"
    pose_sd = np.sqrt(res.covariance.pose_variances())
    assert np.allclose(pose_sd, res.stages["photometric"]["pose_stddev"][:, :6], rtol=1e-6)


def test_unknown_board_model_is_refused():
    from calib.photometric.calibrate import _model_target

    with pytest.raises(PhotometricError, match="board must be one of"):
        _model_target(Chessboard(4, 3, 0.02), "smooth")


def test_distance_beyond_is_the_exact_distance_test():
    # the coarse-then-exact test of the mask must give the exact test's answer, point for point
    rng = np.random.default_rng(1)
    t = np.linspace(0, 2 * np.pi, 401)
    poly = np.c_[300 + 200 * np.cos(t) + 5 * np.sin(7 * t), 240 + 150 * np.sin(t)]
    p = rng.uniform(50, 550, (20000, 2))
    for thr in (0.5, 2.0, 3.7):
        assert np.array_equal(region.distance_beyond(p, poly, thr), region._distance_to_polyline(p, poly) >= thr)
