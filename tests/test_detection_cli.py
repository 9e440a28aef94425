"""``zhangbench detect`` (calib/detection/cli.py), on numpy-rasterised datasets and one small Mitsuba render."""

from __future__ import annotations

import json
import math
import os
import sys

import cv2
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from _synthetic_board import render_board  # noqa: E402

from benchmarks.cli import main  # noqa: E402
from calib.detection.detect import oracle_observations  # noqa: E402
from calib.observations import read_observations  # noqa: E402
from scenes.camera import Camera, project  # noqa: E402
from scenes.poses import pose_from_angles  # noqa: E402
from scenes.spec import rng_for  # noqa: E402
from scenes.target import Chessboard  # noqa: E402
from scenes.truth import GroundTruth, ViewTruth, read_ground_truth, write_ground_truth  # noqa: E402

CAM = Camera((640, 480), 520.0, 520.0, 322.3, 238.6, 0.0, (-0.2, 0.05, 0.0005, -0.0003, 0.0))
BOARD = Chessboard(9, 6, 0.025)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """3 views (the second upside down) and a 4th image with no board in it."""
    root = tmp_path_factory.mktemp("ds")
    views = []
    for i, inplane in enumerate((5.0, 185.0, -25.0, 0.0)):
        rvec, tvec = pose_from_angles(BOARD, math.radians(25), math.radians(40 + 80 * i), math.radians(inplane),
                                      np.array([0.01, -0.005, 0.42]))
        uv = project(BOARD.object_points(), rvec, tvec, CAM)
        views.append(ViewTruth(f"view_{i:03d}", rvec, tvec, BOARD.object_points(), uv, np.ones(len(uv), bool)))
    gt = GroundTruth(CAM, BOARD, views)
    write_ground_truth(root / "ground_truth.json", gt)
    (root / "images").mkdir()
    for i, v in enumerate(views):
        img = render_board(CAM, BOARD, v.rvec, v.tvec) if i < 3 else np.full((480, 640), 128, np.uint8)
        cv2.imwrite(str(root / "images" / f"{v.name}.png"), img)
    return root, gt


@pytest.mark.parametrize("detector", ["sb", "classic"])
def test_detect_writes_observations_and_reports(dataset, detector, capsys):
    root, gt = dataset
    assert main(["detect", str(root), "--detector", detector]) == 0
    out, err = capsys.readouterr()
    path = root / f"observations_{detector}.json"
    assert f"detected 3 / 4 views ({detector}, 162 corners)" in out and str(path) in out
    assert "view 'view_003' dropped: findChessboardCorners" in err
    assert "detect (" in err  # the progress bar
    obs = read_observations(path)
    assert obs.detector == detector and obs.names == ["view_000", "view_001", "view_002"]
    # Noise-free rasterised images: OpenCV's corners are within ~0.1 px (see tests/test_detection_detect.py);
    # a wrong order would be off by whole squares.
    for o in obs.views:
        assert np.abs(o.image_points - gt.view(o.name).image_points).max() < 0.3
    assert json.loads(path.read_text())["dropped"][0]["name"] == "view_003"


def test_detect_oracle_needs_no_images_and_honours_seed_and_output(tmp_path, dataset, capsys):
    _, gt = dataset
    write_ground_truth(tmp_path / "ground_truth.json", gt)
    out_file = tmp_path / "sub" / "obs.json"
    assert main(["detect", str(tmp_path), "--detector", "oracle", "--sigma", "0.3", "--seed", "11", "-o", str(out_file), "--quiet"]) == 0
    assert "detected 4 / 4 views (oracle(sigma=0.3px), 216 corners)" in capsys.readouterr().out
    obs = read_observations(out_file)
    ref = oracle_observations(gt, 0.3, rng_for(11, "oracle"))
    for a, b in zip(obs.views, ref.views):
        np.testing.assert_array_equal(a.image_points, b.image_points)


def test_detect_bad_input_is_one_line_and_exit_2(tmp_path, dataset, capsys):
    root, _ = dataset
    assert main(["detect", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "dataset folder not found" in err
    assert main(["detect", str(root), "--detector", "sb", "--sigma", "0.5"]) == 2
    assert "--sigma applies to --detector oracle only" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["detect", str(root), "--detector", "oracle", "--sigma", "-1"])
    assert exc.value.code == 2
    assert "--sigma must be a finite number >= 0" in capsys.readouterr().err
    broken = tmp_path / "broken"
    (broken / "images").mkdir(parents=True)
    write_ground_truth(broken / "ground_truth.json", read_ground_truth(root))
    (broken / "images" / "view_000.png").write_text("garbage")
    assert main(["detect", str(broken)]) == 2
    assert "view_000.png: cannot read the image" in capsys.readouterr().err


def test_detect_on_a_mitsuba_render(tmp_path, variant_llvm, capsys):
    # A small real render (640 x 480, 9 spp, sensor noise, 8 bit): both detectors
    # must find every view, in the right order, close to the truth. Observed:
    # sb ~0.06 px RMS (max 0.15), classic ~0.11 px RMS (max 0.26). Allowed: 0.2 px
    # RMS, 0.5 px max, 0.05 px mean bias -- a half-pixel convention slip between
    # renderer and detector (0.5 px bias) or a misordered grid fails.
    from renderer.dataset import render_dataset
    from scenes.spec import load_spec

    spec = load_spec().with_overrides(views=3, size=(640, 480), spp=9)
    render_dataset(spec, tmp_path / "ds", progress=False, exr=False)
    gt = read_ground_truth(tmp_path / "ds")
    for detector in ("sb", "classic"):
        assert main(["detect", str(tmp_path / "ds"), "--detector", detector, "--quiet"]) == 0
        obs = read_observations(tmp_path / "ds" / f"observations_{detector}.json")
        assert len(obs.views) == 3, capsys.readouterr().err
        e = np.concatenate([o.image_points - gt.view(o.name).image_points for o in obs.views])
        assert np.all(np.abs(e.mean(axis=0)) < 0.05), (detector, e.mean(axis=0))
        assert math.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.2 and np.abs(e).max() < 0.5, detector
