"""The sharp board drawn on the board as built (calib.photometric.coverage's ``shape``), and a board measured
from corners (benchmarks.board_residuals.MeasuredBoard) drawn for another camera's photographs."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.board_residuals import MeasuredBoard
from calib.photometric.coverage import ALL_NAMES, _board_polylines, sharp_board
from scenes.board_shape import BoardShape
from scenes.camera import Camera, project
from scenes.target import Chessboard
from tests.test_sharp_bound import _step

CAMERA = Camera((200, 150), 160.0, 161.0, 101.3, 74.2, 0.0, (-0.2, 0.05, 0.001, -0.0008, -0.01))
TARGET = Chessboard(5, 4, 0.02)
RVEC, TVEC = (-0.2, 0.3, -0.1), (-0.04, -0.035, 0.26)
LEVELS = (0.05, 0.85)
WINDOW = (0, 0, 200, 150)
#: A bow of 2 mm along x and -1 mm along y over a 0.08 m grid (mrcal's model): 0.7-1.4 px in these views.
BOWED = BoardShape(warp="mrcal", x_m=2e-3, y_m=-1e-3)


def test_the_design_shape_draws_the_design_board():
    a = sharp_board(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW)
    b = sharp_board(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, shape=BoardShape())
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_the_vertices_are_where_the_built_board_has_them():
    # every polyline vertex, drawn on the bowed board, is the projection of its built 3-D point (to rounding),
    # and 0.7 px or more from the design's somewhere (so the test sees the bow)
    uv, _, _, _ = _board_polylines(CAMERA, TARGET, RVEC, TVEC, None, 1.0, BOWED)
    flat, _, _, _ = _board_polylines(CAMERA, TARGET, RVEC, TVEC, None, 1.0, None)
    from calib.photometric.coverage import _rectangle_vertices, square_polygons_m

    dark, outline = square_polygons_m(TARGET)
    n = len(uv[0]) // 4
    polys = _rectangle_vertices(dark, np.full(len(dark), n)) + _rectangle_vertices(outline, [len(uv[-1]) // 4])
    built = BOWED.built_points_m(TARGET, np.concatenate(polys))
    want = project(built, np.array(RVEC), np.array(TVEC), CAMERA)
    got = np.concatenate(uv)
    assert np.abs(got - want).max() < 1e-9
    assert np.abs(got - np.concatenate(flat)).max() > 0.7


@pytest.mark.parametrize("name,h", [("fx", 1e-5), ("k1", 1e-7), ("rvec_x", 1e-7), ("rvec_y", 1e-7),
                                    ("rvec_z", 1e-7), ("tvec_z_m", 1e-8)])
def test_the_built_boards_derivative_is_the_derivative_of_its_area(name, h):
    # as tests/test_sharp_bound.py's design-board check (the same steps and tolerance: 2e-5 of the norm), on the
    # bowed board; the rotation's columns carry the heights' term z (d uv / d t) (dR / d rvec_i) e_3, whose
    # omission would err by ~ z / distance ~ 1e-2 of the norm
    _, jac, _ = sharp_board(CAMERA, TARGET, RVEC, TVEC, levels=LEVELS, window=WINDOW, shape=BOWED)
    a = jac[..., ALL_NAMES.index(name)]

    def ev(d):
        c, r, t = _step(CAMERA, RVEC, TVEC, name, d)
        return sharp_board(c, TARGET, r, t, levels=LEVELS, window=WINDOW, shape=BOWED)[0]

    fd = (ev(h) - ev(-h)) / (2 * h)
    assert np.linalg.norm(a) > 0
    assert np.linalg.norm(fd - a) <= 2e-5 * np.linalg.norm(a)


def test_a_measured_board_interpolates_its_corners():
    s = TARGET.square_m
    corners = np.array([(i * s, j * s) for j in range(3) for i in range(4)])
    offset = np.zeros((12, 2))
    height = np.zeros(12)
    offset[5] = (1e-4, -2e-4)  # corner (1, 1)
    height[5] = 3e-4
    keep = np.arange(12) != 11  # corner (3, 2) not measured: it keeps its design position
    board = MeasuredBoard(corners[keep], offset[keep], height[keep])
    pts = np.array([[s, s], [1.5 * s, s], [s, 1.5 * s], [-0.7 * s, s], [3 * s, 2 * s], [s, s]])
    got = board.built_points_m(TARGET, pts)
    want = np.array([[s + 1e-4, s - 2e-4, 3e-4], [1.5 * s + 5e-5, s - 1e-4, 1.5e-4], [s + 5e-5, 1.5 * s - 1e-4, 1.5e-4],
                     [-0.7 * s, s, 0.0], [3 * s, 2 * s, 0.0], [s + 1e-4, s - 2e-4, 3e-4]])
    assert np.allclose(got, want, atol=1e-15)
    assert np.allclose(board.built_points_m(TARGET, np.column_stack([pts, np.zeros(6)])), want, atol=1e-15)


def test_a_photometric_fit_refuses_a_shape_it_cannot_draw(tmp_path):
    from calib.errors import PhotometricError
    from calib.photometric.calibrate import _check_board_shape

    _check_board_shape(None, False)
    _check_board_shape(BOWED, True)
    _check_board_shape(BoardShape(), False)  # the design, on any board
    with pytest.raises(PhotometricError, match="board_shape needs photometric option board='sharp'"):
        _check_board_shape(BOWED, False)
    with pytest.raises(PhotometricError, match="must have is_design and built_points_m"):
        _check_board_shape({"warp": "mrcal"}, True)


def test_the_other_webcams_board_fits_this_webcams_pixels(tmp_path):
    """OpenCV's stereo pair photographed one board. Measured from the right webcam's refined corners (offsets and
    heights, benchmarks.board_residuals) and drawn for the left webcam's photographs, it takes their photometric
    fit's chi-square per degree of freedom from 1.303 to 1.173 over 1.18 M pixels of its 13 photographs (12, before
    SB's fallback flags found left05: 1.206 to 1.090, the left's own corners' board 1.085), where a board that is
    not the photographs' would raise it. The pixels are independent of the corners
    that measured the board (another camera). Deterministic (fixed photographs); the test asks for a decrease of
    at least 5 %, half the measured one, and for the design's chi-square as measured to 2 %. The same board
    takes zhang's RMS on the left's refined corners from 0.164 to 0.090 px."""
    from benchmarks.board_residuals import board_error
    from calib.calibrators.registry import check_model
    from calib.cli import image_set
    from calib.detection.folders import detect_folder
    import dataclasses

    from calib.photometric.calibrate import PhotometricOptions, calibrate_photometric_sharp
    from tests.test_halves import _real_folder

    right = board_error(detect_folder(_real_folder("right", tmp_path), "9x6:0.025", "refine", progress=False))
    left = _real_folder("left", tmp_path)
    obs = detect_folder(left, "9x6:0.025", "sb", progress=False)
    images = image_set(str(left), "9x6:0.025", obs)
    chi2 = {}
    for label, shape in (("design", None), ("right's board", MeasuredBoard.from_error(right))):
        # the all-pixel model (pixels "auto" keeps the corners' discs on these photographs: README)
        r = calibrate_photometric_sharp(obs, check_model({}), dataclasses.replace(images, board_shape=shape),
                                        PhotometricOptions(pixels="all"))
        chi2[label] = r.stages["photometric"]["chi2_dof"]
        if shape is not None:
            assert "drawn on the board as built (MeasuredBoard)" in r.stages["photometric"]["board_model"]
    assert abs(chi2["design"] - 1.303) < 0.02 * 1.303, chi2
    assert chi2["right's board"] < 0.95 * chi2["design"], chi2
    # and the left's refined corners, given to zhang on the right's board (object points with its heights):
    # RMS 0.164 -> 0.090 px measured; asked: under 0.7 times the design's
    from benchmarks.board_residuals import built_observations
    from calib.calibrators.registry import calibrate_observations

    refined = detect_folder(left, "9x6:0.025", "refine", progress=False)
    flat = calibrate_observations("zhang", refined).rms
    built = calibrate_observations("zhang", built_observations(refined, MeasuredBoard.from_error(right))).rms
    assert built < 0.7 * flat, (built, flat)


def test_a_board_measured_through_other_views_corrects_these(tmp_path, capsys):
    # two independent sets of 12 views of one printed board whose columns are off their pitch by 0.1 mm RMS
    # (tests/test_board_residuals.py), 0.05 px of noise: the board measured from the second set, given to
    # zhang as the first set's built object points, takes its RMS from the board's error down to about the
    # noise's (measured 0.114 -> 0.077 px; the same views of a perfect board: 0.070). The measured board
    # carries its own noise, each corner averaged over ~12 views: sqrt(1 + 1/12) = 1.04 times the noise's RMS
    # expected, 1.15 allowed; halves --board-from runs it
    from benchmarks.board_residuals import board_error, built_observations
    from benchmarks.halves import main
    from calib.calibrators.registry import calibrate_observations
    from calib.observations import write_observations
    from tests.test_board_residuals import _obs

    a, b = _obs(0.05, True, seed=4), _obs(0.05, True, seed=9)
    board = MeasuredBoard.from_error(board_error(b))
    assert board.square_m == pytest.approx(0.025)
    built = built_observations(a, board)
    assert all(v.object_points.shape[1] == 3 for v in built.views)
    flat, corrected = calibrate_observations("zhang", a), calibrate_observations("zhang", built)
    noise = 0.05 * np.sqrt(2.0)
    assert corrected.rms < 1.15 * noise and flat.rms > 1.4 * noise, (corrected.rms, flat.rms)
    pa, pb = tmp_path / "a.json", tmp_path / "b.json"
    write_observations(pa, a)
    write_observations(pb, b)
    assert main([str(pa), "--board-from", str(pb)]) == 0
    assert "halves differ by" in capsys.readouterr().out
