"""``zhangbench calibrate``: observations file or image folder in, summary and result file out."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from benchmarks.cli import main
from calib.cli import parse_board
from calib.observations import Observations, ViewObservation, write_observations
from calib.result import read_calibration
from scenes.camera import Camera
from scenes.errors import InputError
from synthetic import make_views


@pytest.fixture
def obs_file(tmp_path):
    views = make_views(6, noise_px=0.2, seed=41)
    obs = Observations(views.image_size, "synthetic", [
        ViewObservation(f"shot{i}", o, p) for i, (o, p) in enumerate(zip(views.object_points, views.image_points))])
    path = tmp_path / "obs.json"
    write_observations(path, obs)
    return path, views


@pytest.mark.parametrize("method", ["zhang", "opencv"])
def test_calibrate_file_prints_summary_and_writes_result(obs_file, tmp_path, capsys, method):
    path, views = obs_file
    out = tmp_path / "result.json"
    rc = main(["calibrate", str(path), "--method", method, "--radial", "2", "-o", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert f"calibration by {method}" in text
    assert "+-" in text and "k3 =" in text and "(fixed)" in text  # k3 and skew are fixed
    assert "RMS reprojection error" in text and "shot5" in text
    assert "converged" in text
    res = read_calibration(out)
    assert res.method == method
    assert res.model["radial"] == 2 and res.dist[4] == 0.0
    assert res.view_names == [f"shot{i}" for i in range(6)]
    assert json.loads(out.read_text())["format"] == "zhangbench.calibration/1"
    # 0.2 px noise on 6 views: fx is known to ~1 px; 10 px is a plumbing check, not an accuracy claim
    assert abs(res.camera.fx - views.camera.fx) < 10.0


def test_model_flags_reach_the_calibrator(obs_file, tmp_path, capsys):
    path, _ = obs_file
    out = tmp_path / "r.json"
    assert main(["calibrate", str(path), "--skew", "--no-tangential", "--fix-principal-point", "-o", str(out)]) == 0
    res = read_calibration(out)
    assert res.model == {"skew": True, "radial": 3, "tangential": False, "fix_aspect": False,
                         "fix_principal_point": True}
    assert res.camera.skew != 0.0 and res.dist[2] == res.dist[3] == 0.0
    assert (res.camera.cx, res.camera.cy) == (639.5, 479.5)
    assert main(["calibrate", str(path), "--fix-aspect", "-o", str(out)]) == 0
    assert read_calibration(out).camera.fx == pytest.approx(read_calibration(out).camera.fy, rel=1e-12)


def test_errors_are_one_line_exit_2(obs_file, tmp_path, capsys):
    path, _ = obs_file
    assert main(["calibrate", str(path), "--method", "opencv", "--skew"]) == 2
    err = capsys.readouterr().err
    assert "OpenCV cannot estimate skew" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert main(["calibrate", str(tmp_path / "missing.json")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path)]) == 2
    assert "--board" in capsys.readouterr().err
    assert main(["calibrate", str(path), "--board", "9x6:0.025"]) == 2
    assert "not a folder" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    obj = json.loads(path.read_text())
    obj["views"][2]["image_points"] = obj["views"][2]["image_points"][:3]
    obj["views"][2]["object_points"] = obj["views"][2]["object_points"][:3]
    bad.write_text(json.dumps(obj))
    assert main(["calibrate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "view 2" in err and "at least 4" in err


def test_parse_board():
    assert parse_board("9x6:0.025") == (9, 6, 0.025)
    for bad in ("9x6", "9*6:0.02", "1x6:0.02", "9x6:-1", ""):
        with pytest.raises(InputError, match="COLSxROWS:SQUARE_M|at least 2x2"):
            parse_board(bad)


@pytest.mark.parametrize("board", ["2x2:0.025", "2x6:0.025", "9x2:0.025"])
def test_board_too_small_for_the_detector_is_refused_before_any_image(tmp_path, capsys, board):
    """Issue 21 item 8: OpenCV's chessboard detectors need 3 x 3 inner corners; say so, before reading the images."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "a.png").write_bytes(b"not a png")  # never read: the board is refused first
    assert main(["calibrate", str(folder), "--board", board]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "at least 3x3 inner corners" in err and "sb" in err and "a.png" not in err, err


def test_calibrate_image_folder(tmp_path, capsys):
    """A folder of (numpy-rasterised) chessboard images: detection, then calibration."""
    from _synthetic_board import render_board
    from scenes.target import Chessboard

    cam = Camera((640, 480), 600.0, 600.0, 320.0, 240.0, 0.0, (-0.1, 0.02, 0.0, 0.0, 0.0))
    board = Chessboard(9, 6, 0.025)
    views = make_views(5, camera=cam, cols=9, rows=6, square_m=0.025, margin_px=70.0, tilt_deg=(20.0, 40.0), seed=3)
    folder = tmp_path / "shots"
    folder.mkdir()
    for i, (r, t) in enumerate(zip(views.rvecs, views.tvecs)):
        cv2.imwrite(str(folder / f"img{i}.png"), render_board(cam, board, r, t, ss=2))
    out = tmp_path / "res.json"
    rc = main(["calibrate", str(folder), "--board", "9x6:0.025", "--radial", "2", "--no-tangential", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = read_calibration(out)
    assert len(res.view_names) >= 4
    # corner detection is good to ~0.1 px; with 4-5 views fx is known to a few px: 3% is a
    # check that the folder path detects, orders and calibrates, not an accuracy claim
    assert res.camera.fx == pytest.approx(600.0, rel=0.03)
    assert res.rms < 0.5
