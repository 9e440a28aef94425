"""The board's own error through a calibration (benchmarks.board_residuals): synthetic boards and a real stereo pair."""

from __future__ import annotations

import numpy as np

from benchmarks.board_residuals import board_error, field_agreement, main
from calib.observations import Observations, ViewObservation, write_observations
from scenes.camera import Camera, project
from tests.synthetic import make_views

CAM = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
COLS, ROWS = 9, 6


def _column_error_m(obj):
    """A printer's error: each column of corners moved in x by its own amount (0.1 mm RMS), no shift, turn or scale."""
    col = np.round(obj[:, 0] / 0.025).astype(int)
    f = np.array([-1.2, -0.2, 0.7, 0.9, 0.2, -0.5, -1.1, 0.0, 1.2])  # mm
    c = np.arange(COLS)
    f = f - f.mean() - np.polyfit(c, f, 1)[0] * (c - c.mean())  # no shift, no stretch of the grid
    d = np.zeros((len(obj), 3))
    d[:, 0] = f[col] * 1e-4  # 0.1 mm per unit
    return d


def _obs(noise_px, board_error: bool, seed=4, n=12):
    v = make_views(n, camera=CAM, cols=COLS, rows=ROWS, noise_px=0.0, seed=seed, margin_px=10.0)
    rng = np.random.default_rng(seed + 100)
    views = []
    for i, (o, r, t) in enumerate(zip(v.object_points, v.rvecs, v.tvecs)):
        built = o + (_column_error_m(o) if board_error else 0.0)
        uv = project(built, r, t, CAM) + rng.normal(0.0, noise_px, (len(o), 2))
        views.append(ViewObservation(f"v{i:02d}", o, uv))
    return Observations(CAM.image_size, "oracle", views)


def test_a_printed_boards_error_is_found_and_noise_is_not_taken_for_it():
    """0.1 mm column errors under 0.05 px noise: the field follows them (correlation > 0.95 in x); no error: noise only.

    The noise's share is measured as it would be on real data (each corner's scatter over its views); without a
    board error the means' RMS is that share (ratio 0.85-1.15 allows the fit absorbing a little of the noise and
    the spread of 54 corners' variance estimates, 1/sqrt(54 * 11) each).
    """
    f = board_error(_obs(0.05, True))
    true = _column_error_m(f["corners_m"])
    assert np.corrcoef(f["mean_m"][:, 0], true[:, 0])[0, 1] > 0.95
    assert abs(f["board_rms_m"] - np.sqrt(np.mean(true[:, 0] ** 2))) < 0.25 * np.sqrt(np.mean(true[:, 0] ** 2))
    clean = board_error(_obs(0.05, False))
    assert 0.85 < clean["mean_rms_m"] / clean["noise_rms_m"] < 1.15, clean
    assert clean["board_rms_m"] < 0.3 * f["board_rms_m"]
    # two cameras' views of one board give one field; of two boards (one without the error), not
    other = board_error(_obs(0.05, True, seed=9))
    assert field_agreement(f, other)["corr_x"] > 0.9
    assert field_agreement(f, clean)["corr_x"] < 0.5


def test_a_corners_height_is_found_from_its_views():
    """A board bowed by 0.2 mm (heights -0.2 mm at the middle row, 0 at the top and bottom): the per-corner heights
    follow it (correlation > 0.9) and take most of what the means leave (0.05 px noise)."""
    v = make_views(12, camera=CAM, cols=COLS, rows=ROWS, noise_px=0.0, seed=6, margin_px=10.0, tilt_deg=(25.0, 50.0))
    rng = np.random.default_rng(8)
    views = []
    for i, (o, r, t) in enumerate(zip(v.object_points, v.rvecs, v.tvecs)):
        yv = 2.0 * o[:, 1] / o[:, 1].max() - 1.0
        built = o.copy()
        built[:, 2] = -0.2e-3 * (1.0 - yv**2)
        views.append(ViewObservation(f"v{i:02d}", o, project(built, r, t, CAM) + rng.normal(0.0, 0.05, (len(o), 2))))
    f = board_error(Observations(CAM.image_size, "oracle", views))
    yv = 2.0 * f["corners_m"][:, 1] / f["corners_m"][:, 1].max() - 1.0
    true = -0.2e-3 * (1.0 - yv**2)
    assert np.corrcoef(f["height_m"], true)[0, 1] > 0.9
    assert f["shape_left_rms_m"] < 0.8 * f["inplane_left_rms_m"]


def test_cli_prints_and_plots(tmp_path, capsys):
    path = tmp_path / "obs.json"
    write_observations(path, _obs(0.05, True))
    assert main([str(path), str(path), "--plot", str(tmp_path / "f.png")]) == 0
    out = capsys.readouterr().out
    assert "the board" in out and "correlation x 1.000" in out and (tmp_path / "f.png").stat().st_size > 1000
    assert main([str(path), "--plot", str(tmp_path / "f.jpg")]) == 2
    assert "name it .png" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.json")]) == 2
    # the figure's folder is checked before any calibration runs
    assert main([str(path), "--plot", str(tmp_path / "no" / "f.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_opencv_stereo_pair_sees_one_board_error(tmp_path):
    """OpenCV's two webcams photographed one board: their fields agree (measured: correlation 0.97 and 0.97, RMS
    difference 0.024 mm), and the board's error, 0.081 and 0.089 mm RMS beyond the noise's 0.022, is most of the
    refined corners' residual (0.11-0.12 mm RMS on the board; the columns of corners move by up to 0.1 mm).
    This is why the photographs calibrate to 0.17 px RMS on refined corners, and a render of the camera to 0.04."""
    from calib.detection.folders import detect_folder
    from tests.test_halves import _real_folder

    fields = [board_error(detect_folder(_real_folder(c, tmp_path), "9x6:0.025", "refine", progress=False))
              for c in ("left", "right")]
    g = field_agreement(*fields)
    assert g["corr_x"] > 0.9 and g["corr_y"] > 0.9, g
    for f in fields:
        assert f["board_rms_m"] > 2.5 * f["noise_rms_m"], f
    # and the board is not flat: a height per corner (measured 0.079 and 0.084 mm RMS, a bow about the board's
    # x axis) takes the residual left after the means from 0.075 to 0.062 mm and 0.077 to 0.058 (one more
    # number per corner from 24-26 would take 2-4 % of it), and both cameras find the same heights (0.96)
    assert g["corr_height"] > 0.8, g
    for f in fields:
        assert f["shape_left_rms_m"] < 0.9 * f["inplane_left_rms_m"], f


def test_the_webcam_boards_error_alone_makes_the_halves_disagree(tmp_path):
    """Corners made from the left webcam's fitted camera and poses, 0.02 px of noise: with the measured board field
    the 8 splits' halves disagree by 0.28 px (the photographs: 0.24), without it by 0.02 (measured). The test asks
    for 5 times: the board's error is enough to make the photographs' halves disagree as they do (README: moving
    the corners by the other camera's measurement of it helps one camera's halves, not the other's)."""
    from benchmarks.halves import halves_difference
    from calib.detection.folders import detect_folder
    from tests.test_halves import _real_folder

    obs = detect_folder(_real_folder("left", tmp_path), "9x6:0.025", "refine", progress=False)
    f = board_error(obs)
    z = f["result"]
    field = {tuple(c): m for c, m in zip(f["corners_m"], f["mean_m"])}
    rng = np.random.default_rng(0)
    scores = []
    for scale in (0.0, 1.0):
        views = []
        for v in obs.views:
            i = z.view_names.index(v.name)
            built = v.object_points.copy()
            built[:, :2] += scale * np.array([field[(float(p[0]), float(p[1]))] for p in np.round(v.object_points[:, :2], 7)])
            uv = project(built, z.rvecs[i], z.tvecs[i], z.camera) + rng.normal(0.0, 0.02, (len(built), 2))
            views.append(ViewObservation(v.name, v.object_points, uv))
        sim = Observations(obs.image_size, "simulated", views)
        scores.append(np.mean([halves_difference(sim, split=k)["common_rms_px"] for k in range(8)]))
    assert scores[1] > 5 * scores[0] and scores[1] > 0.15, scores
