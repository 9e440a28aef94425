"""benchmarks/halves.py: two calibrations from disjoint halves of the views, compared without a truth."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks.halves import halves_difference, split_halves
from calib.cli import image_set
from calib.detection.folders import detect_folder
from calib.observations import Observations, ViewObservation
from scenes.camera import Camera
from scenes.errors import InputError
from tests.synthetic import make_views

CAM = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))


def _obs(noise_px, n=10, seed=1):
    v = make_views(n, camera=CAM, cols=9, rows=6, noise_px=noise_px, seed=seed, margin_px=10.0)
    return Observations(CAM.image_size, "oracle", [ViewObservation(f"v{i:02d}", o, u) for i, (o, u) in
                                                  enumerate(zip(v.object_points, v.image_points))])


def test_split_is_disjoint_and_alternating():
    a, b = split_halves(_obs(0.0))
    assert a.names == ["v00", "v02", "v04", "v06", "v08"] and b.names == ["v01", "v03", "v05", "v07", "v09"]
    with pytest.raises(InputError, match="at least 3 views each"):
        split_halves(_obs(0.0, n=5))


def test_disagreement_grows_with_the_corner_noise():
    """Exact corners: both halves find the true camera (difference ~0, round-off). The same seed draws
    the same noise pattern, so 10x the noise is the same perturbation scaled by 10: in the linear regime
    of least squares the difference scales by 10 too (7-13 allows the nonlinearity at 0.2 px)."""
    exact = halves_difference(_obs(0.0))
    assert exact["observed_rms_px"] < 1e-6
    small = halves_difference(_obs(0.02, seed=3))
    large = halves_difference(_obs(0.2, seed=3))
    assert small["observed_rms_px"] > 1e-3
    assert 7 < large["observed_rms_px"] / small["observed_rms_px"] < 13


def test_noise_predicts_the_score_when_the_model_is_right():
    """Corners with 0.2 px of Gaussian noise and the true model: over 20 draws the RMS score where both halves saw
    corners is what the halves' covariances predict (measured 0.470 against 0.474 px).

    One draw's score is a chi-square of a few degrees of freedom (the fitted rotation and the intrinsics'
    few modes), so single draws scatter by 2-3x; over 20 the mean square's relative standard error is 0.24
    (measured), 0.12 in the RMS: 0.65-1.35 is about 3 of them. The test fails if the prediction leaves the
    fitted rotation's directions in (the ratio is then 0.14) or uses one half's covariance only (1.40).
    """
    obs, pred = [], []
    for seed in range(20):
        d = halves_difference(_obs(0.2, seed=seed))
        obs.append(d["common_rms_px"])
        pred.append(d["common_predicted_px"])
    ratio = np.sqrt(np.mean(np.square(obs)) / np.mean(np.square(pred)))
    assert 0.65 < ratio < 1.35, ratio


def test_a_method_that_fits_the_images_needs_them(tmp_path, capsys):
    # photometric_sharp on an observations file: one error line naming what to give, exit 2 (nothing run);
    # --images of a folder with no spec and no --board: the board is asked for
    from benchmarks.halves import main
    from calib.observations import write_observations

    path = write_observations(tmp_path / "obs.json", _obs(0.0))
    assert main([str(path), "--method", "photometric_sharp"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fits the images themselves" in err[0]
    assert main([str(path), "--method", "photometric_sharp", "--images", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--board" in err[0]


def test_pixel_options_are_checked_before_any_work(tmp_path, capsys):
    # --pixels / --corner-radius: only with a photometric method, the radius only with --pixels, a bad radius
    # refused by the calibrator's own check; each one error line (argparse's usage error: exit 2)
    from benchmarks.halves import main
    from calib.observations import write_observations

    path = write_observations(tmp_path / "obs.json", _obs(0.0))
    with pytest.raises(SystemExit) as exc:
        main([str(path), "--pixels", "corners"])
    assert exc.value.code == 2 and "options of --method photometric" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([str(path), "--method", "photometric_sharp", "--corner-radius", "3"])
    assert exc.value.code == 2 and "give --pixels" in capsys.readouterr().err
    assert main([str(path), "--method", "photometric_sharp", "--pixels", "edges"]) == 2
    assert "fits the images" in capsys.readouterr().err


def test_common_corners_are_where_both_halves_saw_corners():
    """A corner counts only if its cell (one corner spacing wide) also holds a corner of the other half:
    half a sees only the left of the image, so b's corners on the right are left out, and so is a
    corner of a whose cell b never reached."""
    from benchmarks.halves import common_corners

    grid = np.stack(np.meshgrid(np.arange(10.0, 640.0, 20.0), np.arange(10.0, 480.0, 20.0)), -1).reshape(-1, 2)
    left = grid[grid[:, 0] < 300]
    lone = np.array([[5.0, 475.0]])  # a's only corner in the bottom-left cell, which b does not reach
    b_pts = grid[grid[:, 1] < 460]
    a = Observations(CAM.image_size, "oracle", [ViewObservation("a", np.zeros((len(left) + 1, 3)), np.r_[left, lone])])
    b = Observations(CAM.image_size, "oracle", [ViewObservation("b", np.zeros((len(b_pts), 3)), b_pts)])
    pts, cell = common_corners(a, b)
    assert cell == 20.0  # the median nearest-neighbour spacing
    assert np.all(pts[:, 0] < 300) and np.all(pts[:, 1] < 460)
    assert len(pts) == 2 * int(np.sum((left[:, 1] < 460)))  # each of a's kept corners, and b's corner in its cell


def test_a_half_that_extrapolates_is_not_scored_outside_the_common_region():
    """Two cameras that agree on the left of the image and differ far to the right: the corners of the
    right (seen by one half only) do not enter the common score, but do enter the every-corner one."""
    from benchmarks.halves import common_corners, observed_difference

    grid = np.stack(np.meshgrid(np.arange(10.0, 640.0, 20.0), np.arange(10.0, 480.0, 20.0)), -1).reshape(-1, 2)
    a = Observations(CAM.image_size, "oracle", [ViewObservation("a", np.zeros((len(grid), 3)), grid)])
    inner = grid[np.hypot(grid[:, 0] - 320, grid[:, 1] - 240) < 150]
    b = Observations(CAM.image_size, "oracle", [ViewObservation("b", np.zeros((len(inner), 3)), inner)])
    # the same camera but for k3: r^6 is tiny near the centre (r < 0.3: < 1e-3 of it), large in the corners
    other = Camera(CAM.image_size, CAM.fx, CAM.fy, CAM.cx, CAM.cy, 0.0, CAM.dist[:4] + (0.5,))
    pts, _ = common_corners(a, b)
    assert observed_difference(CAM, other, pts) < 0.05 < 1.0 < observed_difference(CAM, other, grid)


#: OpenCV's sample photographs of its stereo pair's two webcams (Debian's opencv-doc; ``.ci/setup`` puts them in
#: ``.cache/opencv-samples`` and ``.cache/opencv-right``, never committed): two real cameras, 9x6 board, JPEG.
_CACHE = Path(__file__).resolve().parents[1] / ".cache"
REAL_CAMERAS = {"left": _CACHE / "opencv-samples", "right": _CACHE / "opencv-right"}


def _real_folder(camera: str, tmp_path) -> Path:
    src = REAL_CAMERAS[camera]
    files = sorted(src.glob(f"{camera}[01][0-9].jpg")) if src.is_dir() else []
    if len(files) < 10:
        pytest.skip(f"OpenCV's sample photographs {camera}01..14.jpg are not in {src} (.ci/setup downloads them "
                    "from Debian's opencv-doc)")
    folder = tmp_path / camera
    folder.mkdir()
    for f in files:
        shutil.copy(f, folder / f.name)
    return folder


@pytest.mark.parametrize("camera", ["left", "right"])
def test_refined_corners_halves_agree_better_than_sb_on_real_photographs(camera, tmp_path):
    """Two real webcams: zhang's halves agree better on refined corners than on SB's, where both halves saw corners.

    No truth, no noise draw: the photographs are fixed, so the numbers are deterministic. Measured: left
    0.129 px (refine) against 0.364 px (SB), right 0.121 against 0.211; the test asks for refine below SB
    and under 0.25 px (SB's corners scatter by 0.2-0.3 px about the refined ones on these images)."""
    folder = _real_folder(camera, tmp_path)
    got = {}
    for det in ("sb", "refine"):
        obs = detect_folder(folder, "9x6:0.025", det, progress=False)
        got[det] = halves_difference(obs)["common_rms_px"]
    assert got["refine"] < got["sb"] and got["refine"] < 0.25, got


#: Splits the real-photograph photometric test scores (benchmarks.halves --splits): one split is one draw of
#: which views pin a half's distortion down, and moves a method's score by a factor of 3-4 (README).
REAL_SPLITS = 8


@pytest.mark.parametrize("camera", ["left", "right"])
def test_photometric_halves_on_real_photographs(camera, tmp_path):
    """Both webcams, 8 splits: photometric_sharp's halves agree better than zhang's on refined corners, which agree
    better than on SB's.

    Means over the 8 splits where both halves saw corners, 13 views per camera, each view's tone curve fitted
    (``python -m benchmarks.halves OBS.json --splits 8 [--method photometric_sharp --images FOLDER --board
    9x6:0.025]``): left 0.258 px (photometric) against 0.269 (zhang on refined corners) and 0.673 (SB); right
    0.204 against 0.211 and 0.393. On both cameras the edge test (``pixels = "auto"``, the default) refutes
    the all-pixel fit in every half and the corners' discs are fitted (the all-pixel fit: left 0.319, right
    0.162). The ordering asserted is the issue's as these fixed photographs give it (deterministic),
    not a difference the splits resolve: paired over the same splits, photometric minus refine is -0.011 px
    (standard error 0.028, better in 5 of 8) on the left and -0.007 (0.015, 4 of 8) on the right, while both
    are 0.38-0.54 of SB's (README, "Corners or edges").
    """
    folder = _real_folder(camera, tmp_path)
    obs = detect_folder(folder, "9x6:0.025", "sb", progress=False)
    refined = detect_folder(folder, "9x6:0.025", "refine", progress=False)
    images = image_set(str(folder), "9x6:0.025", obs)
    mean = lambda f: float(np.mean([f(k)["common_rms_px"] for k in range(REAL_SPLITS)]))  # noqa: E731
    used = []

    def photometric(k):
        d = halves_difference(obs, "photometric_sharp", images=images, split=k)
        used.extend(d["pixels_used"])
        return d

    photo = mean(photometric)
    ref = mean(lambda k: halves_difference(refined, split=k))
    sb = mean(lambda k: halves_difference(obs, split=k))
    assert used == ["corners"] * (2 * REAL_SPLITS), used  # the edge test refuted every half's all-pixel fit
    assert photo < ref < sb, (photo, ref, sb)


def test_splits_are_disjoint_halves_of_every_view():
    obs = _obs(0.0, n=11)
    names = lambda halves: tuple(h.names for h in halves)  # noqa: E731
    assert names(split_halves(obs)) == names(split_halves(obs, 0))
    seen = set()
    for k in range(1, 6):
        a, b = split_halves(obs, k)
        assert sorted(a.names + b.names) == obs.names and not set(a.names) & set(b.names)
        assert len(a.names) == 5 and a.names == sorted(a.names) and b.names == sorted(b.names)
        assert names(split_halves(obs, k)) == (a.names, b.names)  # seeded: the same split every time
        seen.add(tuple(a.names))
    assert len(seen) > 1
    for bad in (-1, 1.5, True):
        with pytest.raises(InputError, match="split"):
            split_halves(obs, bad)
