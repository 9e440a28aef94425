"""Folders of images everywhere (``detect IMAGES/ --board``, ``calibrate IMAGES/ --detector``), weighted
calibration (``--weights``) and mrgingham's refusal of non-square boards."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from benchmarks.cli import main
from calib.observations import read_observations
from calib.calibrators.registry import calibrate_observations
from calib.observations import Observations, ViewObservation
from calib.zhang import calibrate
from scenes.camera import Camera, project
from scenes.poses import pose_from_angles
from scenes.target import Chessboard
from tests._synthetic_board import render_board
from tests.synthetic import make_views

CAM = Camera((640, 480), 520.0, 520.0, 322.3, 238.6, 0.0, (-0.2, 0.05, 0.0005, -0.0003, 0.0))
BOARD = Chessboard(9, 6, 0.025)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """A user's folder: 4 JPEG photographs of the board (no ground truth, no spec)."""
    root = tmp_path_factory.mktemp("photos")
    rng = np.random.default_rng(3)
    for i in range(4):
        rvec, tvec = pose_from_angles(BOARD, math.radians(25), math.radians(40 + 80 * i), math.radians(10 * i - 15),
                                      np.array([0.01, -0.005, 0.42]))
        img = render_board(CAM, BOARD, rvec, tvec, noise_sigma=0.01, rng=rng)
        cv2.imwrite(str(root / f"photo{i}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return root


def test_detect_image_folder_with_refine(photos, tmp_path, capsys):
    out = tmp_path / "obs.json"
    assert main(["detect", str(photos), "--board", "9x6:0.025", "--detector", "refine", "-o", str(out)]) == 0
    assert "detected 4 / 4 views (refine:sb" in capsys.readouterr().out
    obs = read_observations(out)
    assert obs.detector == "refine:sb" and obs.has_covariances
    assert obs.names == [f"photo{i}" for i in range(4)]
    c = obs.views[0].covariances
    assert c.shape == (len(obs.views[0].image_points), 2, 2) and np.all(c[:, 0, 0] > 0)


def test_calibrate_image_folder_takes_detector_and_weights(photos, capsys):
    assert main(["calibrate", str(photos), "--board", "9x6:0.025", "--detector", "classic"]) in (0, 1)
    assert "calibration by zhang" in capsys.readouterr().out
    assert main(["calibrate", str(photos), "--board", "9x6:0.025", "--detector", "refine", "--weights", "none"]) in (0, 1)


@pytest.mark.parametrize("args, msg", [
    (["detect", "{photos}", "-o", "{tmp}/o.json"], "give --board"),
    (["detect", "{photos}", "--board", "9x6:0.025", "--detector", "mrgingham", "-o", "{tmp}/o.json"],
     "finds only square N x N boards"),
    (["detect", "{photos}", "--board", "9x6:0.025", "--detector", "oracle", "-o", "{tmp}/o.json"], "ground truth"),
    (["detect", "{photos}", "--board", "9x6:0.025", "--detector", "refine:nosuch", "-o", "{tmp}/o.json"], "START"),
])
def test_bad_folder_inputs_one_line_exit_2(photos, tmp_path, capsys, args, msg):
    argv = [a.format(photos=photos, tmp=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "o.json").exists()


def test_mixed_sizes_and_unreadable_files_exit_2(photos, tmp_path, capsys):
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for p in sorted(photos.iterdir())[:2]:
        (mixed / p.name).write_bytes(p.read_bytes())
    cv2.imwrite(str(mixed / "small.png"), np.zeros((100, 120), np.uint8))
    assert main(["detect", str(mixed), "--board", "9x6:0.025", "-o", str(tmp_path / "o.json"), "--quiet"]) == 2
    assert "all images of one camera must have the same size" in capsys.readouterr().err
    (mixed / "small.png").unlink()
    (mixed / "broken.jpg").write_bytes(b"not a jpeg")
    assert main(["detect", str(mixed), "--board", "9x6:0.025", "-o", str(tmp_path / "o.json"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.jpg" in err[0] and "cannot read" in err[0]
    assert not (tmp_path / "o.json").exists()


# ------------------------------------------------------------------ weighted calibration


def _heteroscedastic(seed, views):
    """Oracle corners with per-point covariances that differ by 100x in variance (and are anisotropic)."""
    rng = np.random.default_rng(seed)
    img, covs = [], []
    for uv in views.image_points:
        s = np.where(rng.random(len(uv)) < 0.5, 0.05, 0.5)  # px: half the corners 10x noisier
        ang = rng.uniform(0, np.pi, len(uv))
        R = np.stack([np.stack([np.cos(ang), -np.sin(ang)], -1), np.stack([np.sin(ang), np.cos(ang)], -1)], -2)
        D = np.stack([s, 0.5 * s], -1)
        C = R @ (D[..., None] ** 2 * np.eye(2)) @ R.transpose(0, 2, 1)
        L = np.linalg.cholesky(C)
        img.append(uv + (L @ rng.normal(size=(len(uv), 2, 1)))[..., 0])
        covs.append(C)
    return img, covs


def test_weighted_zhang_is_efficient_and_its_covariance_follows():
    """Known per-corner covariances: the weighted fit beats the unweighted one, and predicts its own spread.

    With half the corners 10x noisier, weighting by C^-1 is the maximum-
    likelihood estimator; over 20 trials its mean squared fx error must be
    below the unweighted one's (the expected ratio is far below 1, ~0.1).
    The covariance of the weighted result (whitened residuals) must predict
    the fx spread: the ratio of the MSE to the mean predicted variance, over
    20 trials, is within 0.4-2.5 (a chi-square with 20 degrees of freedom
    lies in 0.4-1.7 with 99 % probability; the upper margin is for the small
    bias of a nonlinear fit). sigma (unitless) must be ~1: sqrt(chi2/dof)
    with dof ~ 1500 is 1 +- 0.02; bound at 0.9-1.1.
    """
    cam = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    views = make_views(8, camera=cam, cols=10, rows=7, seed=2, margin_px=10.0)
    err_w, err_u, var_w = [], [], []
    for t in range(20):
        img, covs = _heteroscedastic(t, views)
        rw = calibrate(views.object_points, img, cam.image_size, point_covariances=covs)
        ru = calibrate(views.object_points, img, cam.image_size)
        err_w.append(rw.camera.fx - cam.fx)
        err_u.append(ru.camera.fx - cam.fx)
        var_w.append(rw.stddev["fx"] ** 2)
        assert 0.9 < rw.covariance.sigma_px < 1.1 and rw.covariance.sigma_rule == "whitened"
    mse_w, mse_u = np.mean(np.square(err_w)), np.mean(np.square(err_u))
    assert mse_w < 0.5 * mse_u, (mse_w, mse_u)
    assert 0.4 < mse_w / np.mean(var_w) < 2.5


def test_weights_none_and_opencv_say_unweighted():
    cam = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    views = make_views(6, camera=cam, cols=10, rows=7, seed=4, margin_px=10.0)
    img, covs = _heteroscedastic(0, views)
    obs = Observations(cam.image_size, "test", [ViewObservation(f"v{i}", o, u, c) for i, (o, u, c) in
                                                 enumerate(zip(views.object_points, img, covs))])
    rw = calibrate_observations("zhang", obs, {})
    rn = calibrate_observations("zhang", obs, {}, weights="none")
    assert rw.covariance.sigma_rule == "whitened" and rn.covariance.sigma_rule == "unbiased"
    assert rw.camera.fx != rn.camera.fx
    ro = calibrate_observations("opencv", obs, {})
    assert "unweighted: OpenCV" in ro.message
    with pytest.raises(Exception, match="weights must be one of"):
        calibrate_observations("zhang", obs, {}, weights="yes")


# ------------------------------------------------------------------ mrgingham


def test_mrgingham_on_a_square_board():
    """mrgingham (Debian's program) on a 10 x 10 board: all 100 corners, in the board's order up to its symmetry,
    within 0.5 px of the truth (mrgingham's corners are ~0.2 px RMS on renders; an ordering error would be >= 1 square)."""
    from calib.detection.detect import detect_points_cov
    from calib.detection.mrgingham import is_available

    ok, why = is_available()
    if not ok:
        pytest.skip(f"mrgingham is not installed here ({why}); .ci/setup installs Debian's package")
    board = Chessboard(10, 10, 0.02)
    rvec, tvec = pose_from_angles(board, math.radians(20), math.radians(30), math.radians(5), np.array([0.0, 0.0, 0.4]))
    img = render_board(CAM, board, rvec, tvec)
    ids, uv, cov = detect_points_cov(img, board, "mrgingham", require_orientation=False)
    truth = project(board.object_points(), rvec, tvec, CAM)
    assert len(ids) == 100 and cov is None
    # the board is symmetric under quarter turns: compare with the nearest relabelling
    from calib.detection.detect import _candidate_orderings
    perm = np.arange(100).reshape(10, 10)[..., None].astype(float)
    err = min(np.abs(uv[c.reshape(-1).astype(int)] - truth).max() for _, c in _candidate_orderings(perm))
    assert err < 0.5


def test_mrgingham_refuses_other_boards():
    from calib.detection.detect import resolve_detector

    with pytest.raises(Exception, match="finds only square N x N boards, and this board has 9 x 6"):
        resolve_detector(BOARD, "mrgingham")


def test_mrcal_takes_the_weights():
    """mrcal gets 1 / sigma per point: with heteroscedastic corners its weighted solution moves off the unweighted
    one and lands near zhang's weighted one (same ML cost up to mrcal's isotropic weights: within 5 % of fx's spread)."""
    from calib.calibrators.mrcal.client import is_available

    ok, why = is_available()
    if not ok:
        pytest.skip(f"mrcal is unavailable here ({why})")
    cam = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    views = make_views(6, camera=cam, cols=10, rows=7, seed=4, margin_px=10.0)
    img, covs = _heteroscedastic(1, views)
    # isotropic covariances, so mrcal's one weight per point is the whole covariance
    covs = [np.eye(2) * (0.5 * np.trace(c, axis1=1, axis2=2))[:, None, None] for c in covs]
    obs = Observations(cam.image_size, "test", [ViewObservation(f"v{i}", o, u, c) for i, (o, u, c) in
                                                 enumerate(zip(views.object_points, img, covs))])
    mw = calibrate_observations("mrcal", obs, {})
    mn = calibrate_observations("mrcal", obs, {}, weights="none")
    zw = calibrate_observations("zhang", obs, {})
    spread = zw.stddev["fx"]
    assert abs(mw.camera.fx - mn.camera.fx) > 0.1 * spread
    assert abs(mw.camera.fx - zw.camera.fx) < 0.05 * spread
