"""Corner detection (calib/detection/detect.py) on chessboards rasterised in numpy (tests/_synthetic_board.py).

Accuracy tolerances: on these noise-free, box-filtered 640 x 480 images both
OpenCV detectors land within ~0.05 px RMS (max ~0.12 px) of the true corners
(observed). The tests allow 0.15 px RMS, 0.3 px max and 0.05 px mean bias:
loose enough for the detectors' own error, tight enough to catch every bug
that matters here: a half-pixel convention slip (0.5 px bias), a wrong order
(errors of whole squares, tens of pixels), a corner off by one.
"""

from __future__ import annotations

import math
import os
import sys

import cv2
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from _synthetic_board import render_board  # noqa: E402

from calib.detection import detect as D  # noqa: E402
from scenes.camera import Camera, project  # noqa: E402
from scenes.errors import InputError  # noqa: E402
from scenes.poses import pose_from_angles  # noqa: E402
from scenes.rotation import rotation_angle_deg, rvec_to_matrix  # noqa: E402
from scenes.spec import rng_for  # noqa: E402
from scenes.target import Chessboard  # noqa: E402
from scenes.truth import GroundTruth, ViewTruth, write_ground_truth  # noqa: E402

CAM = Camera((640, 480), 520.0, 520.0, 322.3, 238.6, 0.0, (-0.2, 0.05, 0.0005, -0.0003, 0.0))
BOARD = Chessboard(9, 6, 0.025)


def _pose(target, inplane_deg, tilt_deg=25.0, azimuth_deg=40.0, centre=(0.01, -0.005, 0.42)):
    return pose_from_angles(target, math.radians(tilt_deg), math.radians(azimuth_deg), math.radians(inplane_deg), np.array(centre))


def _errors(uv, rvec, tvec, target=BOARD, cam=CAM):
    e = uv - project(target.object_points(), rvec, tvec, cam)
    return e.mean(axis=0), math.sqrt(float(np.mean(np.sum(e**2, axis=1)))), float(np.abs(e).max())


@pytest.fixture(scope="module")
def upright():
    rvec, tvec = _pose(BOARD, 10.0)
    return rvec, tvec, render_board(CAM, BOARD, rvec, tvec)


@pytest.fixture(scope="module")
def upside_down():
    # In-plane 190 degrees: the board is seen upside down.
    rvec, tvec = _pose(BOARD, 190.0, azimuth_deg=-60.0)
    return rvec, tvec, render_board(CAM, BOARD, rvec, tvec)


@pytest.mark.parametrize("detector", ["sb", "classic"])
@pytest.mark.parametrize("case", ["upright", "upside_down"])
def test_corners_are_accurate_and_in_object_point_order(detector, case, request):
    rvec, tvec, img = request.getfixturevalue(case)
    uv = D.detect_image(img, BOARD, detector)
    assert uv.shape == (BOARD.n_points, 2)
    bias, rms, worst = _errors(uv, rvec, tvec)
    assert np.all(np.abs(bias) < 0.05), bias
    assert rms < 0.15 and worst < 0.3, (rms, worst)


@pytest.mark.parametrize("detector", ["sb", "classic"])
def test_upside_down_board_is_not_a_half_turn_pose_error(detector, upside_down):
    # The property that matters downstream: the pose computed from the detected
    # corners is the true pose, not the true pose turned by 180 degrees.
    rvec, tvec, img = upside_down
    uv = D.detect_image(img, BOARD, detector)
    ok, r_est, t_est = cv2.solvePnP(BOARD.object_points(), uv, CAM.K, CAM.dist_array, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    # 0.1 px corner errors move a pose by ~0.05 degree here; a wrong order by 180.
    assert rotation_angle_deg(rvec_to_matrix(r_est.ravel()), rvec_to_matrix(rvec)) < 0.5
    np.testing.assert_allclose(t_est.ravel(), tvec, atol=2e-3)  # metres; the board is 0.42 m away


def test_order_check_repairs_reversed_and_mirrored_grids(upright):
    rvec, tvec, img = upright
    truth = project(BOARD.object_points(), rvec, tvec, CAM)
    _, gray = D._to_gray(img)
    grid = truth.reshape(BOARD.rows, BOARD.cols, 2)
    variants = {
        "as is": grid,
        "half turn": grid[::-1, ::-1],
        "rows reversed (mirror)": grid[::-1, :],
        "columns reversed (mirror)": grid[:, ::-1],
    }
    for name, g in variants.items():
        out = D.order_corners(g.reshape(-1, 2), gray, BOARD.cols, BOARD.rows)
        np.testing.assert_array_equal(out, truth, err_msg=name)


def test_sb_needs_the_order_check(upright):
    # findChessboardCornersSB starts its grid at the far end on these images: without
    # the colour check every corner would be misassigned (so the check is exercised).
    rvec, tvec, img = upright
    gray8, _ = D._to_gray(img)
    raw = D._opencv_corners(gray8, BOARD.cols, BOARD.rows, "sb")
    truth = project(BOARD.object_points(), rvec, tvec, CAM)
    half_turn = truth.reshape(BOARD.rows, BOARD.cols, 2)[::-1, ::-1].reshape(-1, 2)
    assert np.abs(raw - half_turn).max() < 0.3 or np.abs(raw - truth).max() < 0.3
    ordered = D.detect_image(img, BOARD, "sb")
    assert np.abs(ordered - truth).max() < 0.3


@pytest.mark.parametrize("cols, rows", [(8, 6), (7, 7)])
def test_half_turn_symmetric_board_fails_with_a_reason(cols, rows):
    # cols + rows even: the same pattern after a half turn (7 x 7 also tries quarter turns).
    board = Chessboard(cols, rows, 0.025)
    rvec, tvec = _pose(board, 10.0)
    img = render_board(CAM, board, rvec, tvec)
    with pytest.raises(D.DetectionError, match=rf"{cols}x{rows} board \(cols \+ rows even\) looks the same after a half turn"):
        D.detect_image(img, board, "sb")
    # Users' own images need no absolute orientation: the order is then OpenCV's, still a valid grid.
    uv = D.detect_image(img, board, "sb", require_orientation=False)
    truth = project(board.object_points(), rvec, tvec, CAM)
    half = truth.reshape(rows, cols, 2)[::-1, ::-1].reshape(-1, 2)
    assert min(np.abs(uv - truth).max(), np.abs(uv - half).max()) < 0.3


def test_order_follows_the_colours_and_needs_contrast(upright):
    # Inverting the image (dark <-> light) makes the half-turned order the one that
    # matches the layout: the choice really comes from the colours. A board without
    # contrast is refused instead of guessed.
    rvec, tvec, img = upright
    truth = project(BOARD.object_points(), rvec, tvec, CAM)
    half = truth.reshape(BOARD.rows, BOARD.cols, 2)[::-1, ::-1].reshape(-1, 2)
    inverted = D._to_gray(255 - img)[1]
    np.testing.assert_array_equal(D.order_corners(truth, inverted, BOARD.cols, BOARD.rows), half)
    flat_gray = D._to_gray(np.full_like(img, 128))[1]
    with pytest.raises(D.DetectionError, match="ambiguous: the square colours do not single out"):
        D.order_corners(truth, flat_gray, BOARD.cols, BOARD.rows)


def test_no_board_is_a_detection_error():
    img = np.full((480, 640), 90, np.uint8)
    for det in ("sb", "classic"):
        with pytest.raises(D.DetectionError, match="found no 9x6 chessboard"):
            D.detect_image(img, BOARD, det)
    with pytest.raises(InputError, match="detector must be one of"):
        D.detect_image(img, BOARD, "oracle")


def test_16_bit_and_colour_images(upright):
    rvec, tvec, img8 = upright
    img16 = render_board(CAM, BOARD, rvec, tvec, bits=16)
    bgr = np.repeat(img8[:, :, None], 3, axis=2)
    for img in (img16, bgr, img8.astype(np.float32) / 255.0):
        uv = D.detect_image(img, BOARD, "sb")
        assert _errors(uv, rvec, tvec)[1] < 0.15


def test_noisy_image_still_detected_with_bounded_error(upright):
    # 2% of full scale Gaussian pixel noise (SNR ~40 on the 0.8 contrast): the
    # corner error grows but stays well under a pixel (observed ~0.1 px RMS).
    rvec, tvec, _ = upright
    img = render_board(CAM, BOARD, rvec, tvec, noise_sigma=0.02, rng=rng_for(5, "test_detect", "pixels"))
    for det in ("sb", "classic"):
        _, rms, _ = _errors(D.detect_image(img, BOARD, det), rvec, tvec)
        assert rms < 0.3, (det, rms)


# --------------------------------------------------------------------------
# Oracle
# --------------------------------------------------------------------------


def _truth(n_views=4, inplanes=(0.0, 30.0, 190.0, -20.0)):
    views = []
    for i in range(n_views):
        rvec, tvec = _pose(BOARD, inplanes[i % len(inplanes)], azimuth_deg=40.0 + 70.0 * i)
        uv = project(BOARD.object_points(), rvec, tvec, CAM)
        views.append(ViewTruth(f"view_{i:03d}", rvec, tvec, BOARD.object_points(), uv, np.ones(len(uv), bool)))
    return GroundTruth(CAM, BOARD, views)


def test_oracle_noise_has_the_requested_sigma_and_is_seeded():
    gt = _truth()
    obs = D.oracle_observations(gt, 0.5, rng_for(7, "oracle"))
    assert obs.detector == "oracle(sigma=0.5px)"
    assert obs.image_size == CAM.image_size and obs.names == [v.name for v in gt.views]
    e = np.concatenate([o.image_points - v.image_points for o, v in zip(obs.views, gt.views)])
    # 432 coordinates: the sample std of N(0, 0.5) is within 0.5 * (1 +- 4 / sqrt(2 * 432)) ~ 0.5 +- 0.07
    # (4 standard errors), and the mean within 4 * 0.5 / sqrt(432) ~ 0.1 px.
    assert abs(e.std() - 0.5) < 0.07 and abs(e.mean()) < 0.1
    again = D.oracle_observations(gt, 0.5, rng_for(7, "oracle"))
    for a, b in zip(obs.views, again.views):
        np.testing.assert_array_equal(a.image_points, b.image_points)
    other = D.oracle_observations(gt, 0.5, rng_for(8, "oracle"))
    assert not np.array_equal(other.views[0].image_points, obs.views[0].image_points)
    # Common random numbers: sigma only scales the same draws.
    double = D.oracle_observations(gt, 1.0, rng_for(7, "oracle"))
    e2 = np.concatenate([o.image_points - v.image_points for o, v in zip(double.views, gt.views)])
    np.testing.assert_allclose(e2, 2 * e, atol=1e-9)


def test_oracle_zero_sigma_is_the_truth_and_keeps_only_visible_corners():
    gt = _truth(2)
    gt.views[1].visible[:5] = False
    obs = D.oracle_observations(gt, 0.0, rng_for(0, "oracle"))
    np.testing.assert_array_equal(obs.views[0].image_points, gt.views[0].image_points)
    assert len(obs.views[1].image_points) == BOARD.n_points - 5
    np.testing.assert_array_equal(obs.views[1].object_points, gt.views[1].object_points[5:])
    with pytest.raises(InputError, match="sigma_px"):
        D.oracle_observations(gt, -1.0, rng_for(0, "oracle"))


@pytest.mark.parametrize("detector", ["sb", "classic"])
def test_chessboard_detectors_refuse_a_board_under_3x3(detector, upright):
    """Issue 21 item 8: a 2 x N board is refused with the reason, not passed on to OpenCV's assertion."""
    img = upright[2]
    for cols, rows in ((2, 2), (2, 5), (5, 2)):
        with pytest.raises(InputError, match=rf"{cols}x{rows} chessboard.*{detector}.*at least 3x3"):
            D.detect_image(img, Chessboard(cols, rows, 0.025), detector)
        with pytest.raises(InputError, match=rf"{cols}x{rows} chessboard.*{detector}.*at least 3x3"):
            D.resolve_detector(Chessboard(cols, rows, 0.025), detector)


def test_oracle_drops_a_view_with_no_visible_corner_and_says_so(tmp_path):
    """Issue 21 item 17: a view without one visible corner is dropped, not kept empty (and counted as seen)."""
    gt = _truth(3)
    gt.views[1].visible[:] = False
    obs = D.oracle_observations(gt, 0.2, rng_for(4, "oracle"))
    assert obs.names == ["view_000", "view_002"] and obs.total_views == 3
    assert [n for n, _ in obs.dropped] == ["view_001"] and "0 of the 54" in obs.dropped[0][1]
    full = D.oracle_observations(_truth(3), 0.2, rng_for(4, "oracle"))  # the views before it are unchanged
    np.testing.assert_array_equal(obs.views[0].image_points, full.views[0].image_points)
    write_ground_truth(tmp_path / "ground_truth.json", gt)
    with pytest.warns(D.DetectionWarning, match="view_001.*dropped.*0 of the 54"):
        det = D.detect_dataset(tmp_path, "oracle", sigma_px=0.2, seed=4)
    assert det.names == ["view_000", "view_002"] and det.total_views == 3 and det.to_json()["dropped"][0]["name"] == "view_001"


# --------------------------------------------------------------------------
# Datasets and folders
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A 4-view dataset folder (one view upside down, one image without a board)."""
    root = tmp_path_factory.mktemp("dataset")
    gt = _truth(4)
    write_ground_truth(root / "ground_truth.json", gt)
    (root / "images").mkdir()
    for i, v in enumerate(gt.views):
        img = render_board(CAM, BOARD, v.rvec, v.tvec) if i != 3 else np.full((480, 640), 200, np.uint8)
        cv2.imwrite(str(root / "images" / f"{v.name}.png"), img)
    return root, gt


@pytest.mark.parametrize("detector", ["sb", "classic"])
def test_detect_dataset_drops_failed_views_with_a_warning(dataset, detector):
    root, gt = dataset
    with pytest.warns(D.DetectionWarning, match="view_003.*dropped.*found no 9x6 chessboard"):
        obs = D.detect_dataset(root, detector)
    assert obs.names == ["view_000", "view_001", "view_002"]
    assert obs.detector == detector and obs.image_size == CAM.image_size and obs.total_views == 4
    assert [n for n, _ in obs.dropped] == ["view_003"]
    assert obs.to_json()["dropped"][0]["name"] == "view_003"
    for o, v in zip(obs.views, gt.views):
        np.testing.assert_array_equal(o.object_points, BOARD.object_points())
        assert np.abs(o.image_points - v.image_points).max() < 0.3


def test_detect_dataset_oracle_needs_no_images(tmp_path):
    gt = _truth(3)
    write_ground_truth(tmp_path / "ground_truth.json", gt)  # no images/ at all
    obs = D.detect_dataset(tmp_path, "oracle", sigma_px=0.25, seed=3)
    assert obs.detector == "oracle(sigma=0.25px)" and len(obs.views) == 3
    ref = D.oracle_observations(gt, 0.25, rng_for(3, "oracle"))
    for a, b in zip(obs.views, ref.views):
        np.testing.assert_array_equal(a.image_points, b.image_points)


def test_detect_dataset_bad_inputs_name_the_file(tmp_path, dataset):
    root, gt = dataset
    with pytest.raises(InputError, match="dataset folder not found"):
        D.detect_dataset(tmp_path / "nope")
    with pytest.raises(InputError, match="ground_truth.json"):
        D.detect_dataset(tmp_path)
    with pytest.raises(InputError, match="detector must be one of"):
        D.detect_dataset(root, "magic")
    with pytest.raises(InputError, match="--sigma applies to the oracle"):
        D.detect_dataset(root, "sb", sigma_px=0.5)
    bad = tmp_path / "bad"
    (bad / "images").mkdir(parents=True)
    write_ground_truth(bad / "ground_truth.json", gt)
    (bad / "images" / "view_000.png").write_bytes(b"not a png at all")
    with pytest.raises(InputError, match=r"view_000\.png: cannot read the image"):
        D.detect_dataset(bad, "sb")
    cv2.imwrite(str(bad / "images" / "view_000.png"), np.zeros((100, 120), np.uint8))
    with pytest.raises(InputError, match=r"view_000\.png: image is 120x100 but the dataset's camera is 640x480"):
        D.detect_dataset(bad, "sb")
    (bad / "images" / "view_000.png").unlink()
    with pytest.raises(InputError, match=r"image not found: .*view_000\.png"):
        D.detect_dataset(bad, "sb")


def test_detect_image_folder(tmp_path, dataset):
    root, gt = dataset
    folder = tmp_path / "mine"
    folder.mkdir()
    for v in gt.views[:3]:
        img = cv2.imread(str(root / "images" / f"{v.name}.png"), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(folder / f"shot_{v.name}.jpg" if v.name == "view_001" else folder / f"shot_{v.name}.png"), img)
    (folder / "notes.txt").write_text("ignored")
    obs = D.detect_image_folder(folder, 9, 6, 0.025, "sb")
    assert obs.image_size == (640, 480) and obs.names == ["shot_view_000", "shot_view_001", "shot_view_002"]
    np.testing.assert_allclose(obs.views[0].object_points, BOARD.object_points())
    # JPEG compression moves corners a little; the order must still be right.
    for o, v in zip(obs.views, gt.views):
        assert np.abs(o.image_points - v.image_points).max() < 0.5
    cv2.imwrite(str(folder / "zz_small.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(InputError, match=r"zz_small\.png: image is 320x240 but shot_view_000\.png is 640x480"):
        D.detect_image_folder(folder, 9, 6, 0.025)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        D.detect_image_folder(empty, 9, 6, 0.025)
    with pytest.raises(InputError, match="target.cols"):
        D.detect_image_folder(folder, 1, 6, 0.025)


def test_sb_falls_back_to_other_flag_sets(upright, monkeypatch):
    """SB tries its flag sets in order until one finds the board, and names them all when none does."""
    _, _, img = upright
    real = cv2.findChessboardCornersSB
    wanted = sum(getattr(cv2, "CALIB_CB_" + p) for p in D.SB_FLAG_SETS[2].split("|"))
    tried = []

    def only_the_third(image, size, flags=0):
        tried.append(flags)
        return real(image, size, flags=flags) if flags == wanted else (False, None)

    monkeypatch.setattr(cv2, "findChessboardCornersSB", only_the_third)
    uv = D.detect_image(img, BOARD, "sb")
    assert len(tried) == 3 and tried[-1] == wanted and len(set(tried)) == 3
    assert tried[0] == cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY  # the default first: its corners unchanged
    rvec, tvec, _ = upright
    assert _errors(uv, rvec, tvec)[1] < 0.15  # the fallback's corners, in object-point order
    tried.clear()
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda image, size, flags=0: (tried.append(flags), (False, None))[1])
    with pytest.raises(D.DetectionError, match=r"found no 9x6 chessboard \(tried 5 flag sets: EXHAUSTIVE\|ACCURACY, "):
        D.detect_image(img, BOARD, "sb")
    assert len(tried) == len(D.SB_FLAG_SETS)


def _webcam_folder():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / ".cache" / "opencv-samples"
    files = sorted(folder.glob("left[01][0-9].jpg"))
    if len(files) < 13:
        pytest.skip(f"OpenCV's sample photographs left01..14.jpg are not in {folder} (.ci/setup downloads them from "
                    "Debian's opencv-doc)")
    return files


def test_sb_finds_the_webcam_view_its_default_flags_miss():
    """OpenCV's left webcam photograph left05.jpg: SB's default flags find no board; a fallback set does.

    The view is an ordinary one: zhang on SB's corners of all 13 views gives it an RMS of 0.275 px, the
    others 0.17-0.31 px (measured), so the test asks for under 0.5 px (a wrong or misordered grid misfits by
    whole squares)."""
    from calib.detection.folders import detect_folder
    from calib.zhang import calibrate

    files = _webcam_folder()
    gray = cv2.imread(str(files[0].parent / "left05.jpg"), cv2.IMREAD_GRAYSCALE)
    assert not cv2.findChessboardCornersSB(gray, (9, 6), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)[0]
    obs = detect_folder(files[0].parent, "9x6:0.025", "sb", progress=False)
    names = [v.name for v in obs.views]
    assert "left05" in names and len(names) == 13
    res = calibrate([v.object_points for v in obs.views], [v.image_points for v in obs.views], obs.image_size,
                    view_names=names)
    assert res.per_view_rms[names.index("left05")] < 0.5


def test_sb_finds_every_board_of_a_larger_image():
    """The same 13 photographs upsampled to 1280 x 960 (a camera of more pixels, softer edges in pixels).

    SB's default flags find the board in 7 of them (measured); with the fallback flag sets all 13 are found,
    and each grid is the native one's, scaled: measured 0.13-0.44 px RMS apart (two SB detections, each
    scattered by 0.2-0.3 px); the test allows 1 px, where a misordered or shifted grid is off by a square (20 px and more)."""
    files = _webcam_folder()
    default = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    missed = 0
    for f in files:
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        big = cv2.resize(gray, (1280, 960), interpolation=cv2.INTER_CUBIC)
        missed += not cv2.findChessboardCornersSB(big, (9, 6), flags=default)[0]
        uv_big = D.detect_image(big, BOARD, "sb")
        uv = D.detect_image(gray, BOARD, "sb")
        # pixel centres at integers: a native pixel's centre u sits at 2 u + 0.5 in the upsampled image
        err = np.sqrt(np.mean(np.sum(((uv_big - 0.5) / 2 - uv) ** 2, axis=1)))
        assert err < 1.0, f.name
    assert missed >= 3  # what the fallback is for (6 of 13 measured)
