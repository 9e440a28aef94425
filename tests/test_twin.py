"""``zhangbench twin``: the measurements on a rendered stand-in of known blur, noise, levels and JPEG; the report; bad input.

The stand-in is a rendered folder of images whose spec is known; the twin is run
on its images alone (as a user's photographs), and what it measures is compared
with the spec, and its own images with the stand-in's by the same measurement.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
import shutil

import cv2
import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.twin import measure as M
from benchmarks.twin.jpeg import ijg_table, jpeg_quality
from benchmarks.twin.run import check_twin_output, image_paths, measure_views, not_our_twin
from calib.calibrators.registry import calibrate_observations
from calib.cli import load_source
from calib.result import read_calibration
from renderer.dataset import render_dataset
from scenes.errors import InputError, OutputError
from scenes.spec import parse_spec

STAND_IN = {
    "name": "standin", "seed": 11,
    "camera": {"image_size": [640, 480], "fx": 520.0, "fy": 520.0, "cx": 321.3, "cy": 238.2, "skew": 0.0,
               "dist": [-0.2, 0.06, 0.0, 0.0, 0.0]},
    "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, "dark": 0.06, "light": 0.8},
    "poses": {"views": 6},
    "render": {"spp": 36},
    "sensor": {"noise": True, "exposure": 1.0, "full_well_e": 4000.0, "read_noise_e": 8.0, "bits": 8, "jpeg_quality": 85},
    "optics": {"psf_sigma_px": 1.0, "psf_sigma_corner_px": 1.6, "vignetting": [-0.25, 0.0, 0.0]},
}
BOARD = "9x6:0.025"


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """The stand-in's images in a plain folder, and the twin run on them."""
    root = tmp_path_factory.mktemp("twin")
    render_dataset(parse_spec(STAND_IN), root / "ds", progress=False, exr=False)
    photos = root / "photos"
    shutil.copytree(root / "ds" / "images", photos)
    assert main(["twin", str(photos), "--board", BOARD, "-o", str(root / "TWIN"), "--quiet"]) == 0
    report = json.loads((root / "TWIN" / "twin_report.json").read_text())
    return root, photos, report


@pytest.mark.parametrize("quality", [10, 49, 50, 75, 90, 100])
def test_jpeg_quality_from_the_quantization_tables(quality):
    ok, buf = cv2.imencode(".jpg", np.full((16, 16), 128, np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert jpeg_quality(buf.tobytes()) == (quality, 0.0)
    assert jpeg_quality(b"\x89PNG....") is None
    assert ijg_table(50)[0] == 16  # libjpeg's quality 50 is the Annex K table itself


def test_twin_measures_the_stand_in(twin_run):
    root, photos, report = twin_run
    m = report["measured"]["median"]
    # edge sigma within 25 % (acceptance); the ESF fit of 6 views x ~60 edges is good to a few %
    assert m["psf_centre_px"] == pytest.approx(1.0, rel=0.25)
    assert m["psf_corner_px"] == pytest.approx(1.6, rel=0.25)
    # noise within 35 % (acceptance): the std at the light level, against the spec's shot + read noise
    y = 0.8
    true_std = 255 * float(M.srgb_slope(np.array([y]))[0]) * math.sqrt(y / 4000.0 + (8.0 / 4000.0) ** 2)
    est_std = 255 * float(M.srgb_slope(np.array([y]))[0]) * math.sqrt(m["noise_a"] + m["noise_b"] * y)
    assert est_std == pytest.approx(true_std, rel=0.35)
    assert m["jpeg_quality"] == 85
    assert m["vignetting"][0] == pytest.approx(-0.25, abs=0.08)  # a2 over rho <= ~0.8 of 6 views
    # levels within 20 grey levels: the white at the centre, the black from its ratio
    assert M.srgb_encode(m["white_y"]) == pytest.approx(M.srgb_encode(0.8), abs=20)
    assert M.srgb_encode(m["white_y"] * m["dark_ratio"]) == pytest.approx(M.srgb_encode(0.06), abs=20)


def test_twin_images_match_the_photographs(twin_run):
    """The twin's own images, measured the same way, against the photographs (the acceptance's independent check)."""
    root, photos, report = twin_run
    twin_cal = read_calibration(root / "TWIN" / "calibration.json")
    real = report["measured"]["per_view"]
    twin = measure_views(image_paths(root / "TWIN" / "images"), twin_cal, (9, 6, 0.025))["per_view"]
    med = lambda d, k: float(np.median([v[k] for v in d.values()]))  # noqa: E731
    assert med(twin, "black_code") == pytest.approx(med(real, "black_code"), abs=20)
    assert med(twin, "white_code") == pytest.approx(med(real, "white_code"), abs=20)
    assert med(twin, "noise_std_white_code") == pytest.approx(med(real, "noise_std_white_code"), rel=0.35)
    assert med(twin, "psf_centre_px") == pytest.approx(med(real, "psf_centre_px"), rel=0.25)


def test_twin_report_numbers(twin_run):
    root, photos, report = twin_run
    assert report["format"] == "zhangbench.twin/1"
    # real_rms_px is calibrate's (the same detection and calibration calls), to 3 %
    obs = load_source(str(photos), BOARD)
    model = {"skew": False, "radial": 3, "tangential": True, "fix_aspect": False, "fix_principal_point": False}
    assert report["real_rms_px"] == pytest.approx(calibrate_observations("zhang", obs, model).rms, rel=0.03)
    # twin_rms_px is a detect + calibrate of the twin as a dataset folder, to 10 %
    twin_obs = load_source(str(root / "TWIN"), None)
    assert report["twin_rms_px"] == pytest.approx(calibrate_observations("zhang", twin_obs, model).rms, rel=0.10)
    assert report["twin_truth_vs_real_corners_px"]["median"] < 0.5
    assert [b["source"] for b in report["budget"]][0].startswith("detector floor")
    assert report["budget"][-1]["rms_px"] == pytest.approx(report["twin_rms_px"])
    explained = report["twin_rms_px"]
    assert math.isclose(explained**2 + report["unexplained_rms_px"] ** 2, report["real_rms_px"] ** 2, rel_tol=0.10) \
        or report["unexplained_rms_px"] == 0.0
    assert report["twin_projection_error_px"]["rms"] > 0
    assert report["verdict"]


def test_twin_reruns_into_its_own_folder_and_refuses_the_users(twin_run, tmp_path, capsys):
    root, photos, report = twin_run
    assert not_our_twin(root / "TWIN") == ""
    check_twin_output(root / "TWIN")  # a twin of ours may be replaced by the next run
    mixed = tmp_path / "mixed"
    shutil.copytree(root / "TWIN", mixed)
    (mixed / "budget" / "1_noise" / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="notes.txt"):
        check_twin_output(mixed)
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    assert main(["twin", str(photos), "--board", BOARD, "-o", str(user), "--quiet"]) == 2
    assert (user / "notes.txt").read_text() == "keep" and len(list(user.iterdir())) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refusing" in err[0]


@pytest.mark.parametrize("case", ["no_board", "two_boards", "mixed_sizes", "unreadable"])
def test_twin_bad_input(twin_run, tmp_path, capsys, case):
    root, photos, report = twin_run
    folder = tmp_path / "imgs"
    folder.mkdir()
    files = sorted(photos.iterdir())
    blank = np.full((480, 640), 128, np.uint8)
    if case == "no_board":
        for k in range(4):
            cv2.imwrite(str(folder / f"b{k}.png"), blank)
    elif case == "two_boards":
        for f in files[:2]:
            shutil.copy(f, folder / f.name)
        cv2.imwrite(str(folder / "b.png"), blank)
    elif case == "mixed_sizes":
        for f in files[:3]:
            shutil.copy(f, folder / f.name)
        cv2.imwrite(str(folder / "zz.png"), np.full((240, 320), 128, np.uint8))
    else:
        for f in files[:3]:
            shutil.copy(f, folder / f.name)
        (folder / "broken.jpg").write_bytes(b"not a jpeg")
    before = sorted((p.name, p.read_bytes()) for p in folder.iterdir())
    out = tmp_path / "TWIN"
    assert main(["twin", str(folder), "--board", BOARD, "-o", str(out), "--quiet"]) == 2
    # one error line, the last (before it, a warning names each view dropped for having no board)
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    err = [line for line in lines if line.startswith("zhangbench twin: error:")]
    assert len(err) == 1 and lines[-1] == err[0], lines
    word = {"no_board": "no 9x6 chessboard", "two_boards": "only 2 image", "mixed_sizes": "zz.png",
            "unreadable": "broken.jpg"}[case]
    assert word in err[0], err
    assert sorted((p.name, p.read_bytes()) for p in folder.iterdir()) == before
    assert not out.exists()


def test_board_warp_hypothesis(twin_run, tmp_path):
    """With ``--board-warp`` in the calibrator (the board-warp branch), the bow is fitted and a bowed twin rendered."""
    from benchmarks.twin.build import twin_spec_dict  # noqa: PLC0415
    from benchmarks.twin.run import Calibrated, board_warp_hypothesis  # noqa: PLC0415
    from calib.model import Model  # noqa: PLC0415

    root, photos, report = twin_run
    model = {"skew": False, "radial": 3, "tangential": True, "fix_aspect": False, "fix_principal_point": False}
    obs = load_source(str(photos), BOARD)
    real = Calibrated(obs, calibrate_observations("zhang", obs, model))
    full = twin_spec_dict(real.result.camera, list(zip(real.result.rvecs, real.result.tvecs)), (9, 6, 0.025),
                          {**report["measured"]["median"], "jpeg_quality": None}, spp=4)
    h = board_warp_hypothesis(real, model, full, tmp_path / "warp", (9, 6, 0.025), "sb")
    try:
        Model.from_dict({**model, "board_warp": True})
    except InputError:
        assert h["tested"] is False and "board" in h["why"]
        pytest.skip("calib.model has no board_warp flag on this checkout (calibrate --board-warp not merged): "
                    "only the 'not tested' report is checked")
    # the stand-in's board is flat: the fitted bow is small (well under a millimetre) and changes the RMS little
    assert h["tested"] and max(abs(x) for x in h["fitted_warp_m"]) < 1e-3
    assert abs(h["real_rms_drop_fraction"]) < 0.2 and h["twin_rms_px"] is not None


#: OpenCV's sample webcam, from Debian's opencv-doc (``.ci/setup`` downloads it into ``.cache/opencv-samples``;
#: never committed): ``ZHANGBENCH_OPENCV_SAMPLES`` names another folder holding left01.jpg .. left14.jpg.
_CACHED_SAMPLES = Path(__file__).resolve().parents[1] / ".cache" / "opencv-samples"
OPENCV_SAMPLES = os.environ.get("ZHANGBENCH_OPENCV_SAMPLES", str(_CACHED_SAMPLES) if _CACHED_SAMPLES.is_dir()
                                else "/usr/share/doc/opencv-doc/examples/data")


def test_twin_on_opencv_sample_webcam(tmp_path):
    """Real photographs: the twin's images against them by the same measurements (the issue's acceptance)."""
    src = Path(OPENCV_SAMPLES)
    files = sorted(src.glob("left[01][0-9].jpg")) if src.is_dir() else []
    if len(files) < 10:
        pytest.skip(f"OpenCV's sample images left01..14.jpg are not in {src} (set ZHANGBENCH_OPENCV_SAMPLES to the "
                    "folder of Debian's opencv-doc examples/data)")
    photos = tmp_path / "left"
    photos.mkdir()
    for f in files:
        shutil.copy(f, photos / f.name)
    assert main(["twin", str(photos), "--board", BOARD, "-o", str(tmp_path / "TWIN"), "--quiet"]) == 0
    report = json.loads((tmp_path / "TWIN" / "twin_report.json").read_text())
    obs = load_source(str(photos), BOARD)
    model = {"skew": False, "radial": 3, "tangential": True, "fix_aspect": False, "fix_principal_point": False}
    assert report["real_rms_px"] == pytest.approx(calibrate_observations("zhang", obs, model).rms, rel=0.03)
    assert report["twin_truth_vs_real_corners_px"]["median"] < 0.5
    twin = measure_views(image_paths(tmp_path / "TWIN" / "images"), read_calibration(tmp_path / "TWIN" / "calibration.json"),
                         (9, 6, 0.025))["per_view"]
    real = report["measured"]["per_view"]
    med = lambda d, k: float(np.median([v[k] for v in d.values()]))  # noqa: E731
    # the acceptance's tolerances: levels 20 grey levels, noise 35 %, edge-spread sigma 25 %
    assert med(twin, "black_code") == pytest.approx(med(real, "black_code"), abs=20)
    assert med(twin, "white_code") == pytest.approx(med(real, "white_code"), abs=20)
    assert med(twin, "noise_std_white_code") == pytest.approx(med(real, "noise_std_white_code"), rel=0.35)
    assert med(twin, "psf_centre_px") == pytest.approx(med(real, "psf_centre_px"), rel=0.25)
    assert med(twin, "psf_corner_px") == pytest.approx(med(real, "psf_corner_px"), rel=0.25)
    # the rolling-shutter and motion hypothesis is tested on the photographs: a fit per view, its penalty, its twin
    h = next(h for h in report["hypotheses"] if h["name"] == "rolling shutter and motion")
    assert h["tested"], h
    assert len(h["per_view"]) == len(report["per_view"])
    # the still refit is zhang's minimum again; 6 more parameters per view cannot raise the RMS of a converged fit
    assert h["real_rms_static_refit_px"] == pytest.approx(report["real_rms_px"], rel=1e-4)
    assert 0 < h["real_rms_with_motion_px"] <= h["real_rms_static_refit_px"]
    assert 0 < h["noise_rms2_drop_fraction"] < 0.2 and h["twin_rms2_drop_fraction"] is not None
    assert h["explains"] == (h["excess_rms2_drop_fraction"] >= 0.1)
    assert h["twin_rms_px"] is not None and h["twin_rms_px"] > 0
    assert "rolling shutter" in report["verdict"] and ("ruled out" in report["verdict"]) != h["explains"]


def test_richer_lens_hypothesis(twin_run):
    """The real observations calibrated with zhang's rational lens and mrcal's splined model, their RMS in the report."""
    root, photos, report = twin_run
    h = next(h for h in report["hypotheses"] if h["name"] == "richer lens model")
    assert h["tested"], h
    obs = load_source(str(photos), BOARD)
    flags = {"skew": False, "fix_aspect": False, "fix_principal_point": False, "lens": "rational"}
    rational = calibrate_observations("zhang", obs, flags).rms
    assert h["zhang_rational"]["rms_px"] == pytest.approx(rational, rel=1e-6)  # the same call on the same observations
    # the stand-in's lens is brown-conrady (k1, k2): the rational model nests it, so the RMS cannot rise (beyond the
    # optimiser's tolerance) and its 3 extra coefficients fit noise alone, a few % of 6 views x 54 corners x 2
    assert -0.01 < h["zhang_rational"]["real_rms_drop_fraction"] < 0.1
    assert h["zhang_rational"]["twin_rms_drop_fraction"] is not None
    if "skipped" in h["mrcal_splined"]:
        assert "mrcal" in h["mrcal_splined"]["skipped"]
        pytest.skip(f"mrcal's splined model not checked: {h['mrcal_splined']['skipped']}")
    m = h["mrcal_splined"]
    assert m["lensmodel"].startswith("LENSMODEL_SPLINED_STEREOGRAPHIC")
    # a perfect lens: the splined model's hundreds of knots fit noise only; the real (stand-in) drop and the twin's
    # perfect-lens drop are alike, within 0.15 (the verdict's margin for "explains" is 0.1 beyond the twin's drop)
    assert 0 < m["rms_px"] < report["real_rms_px"]
    assert abs(m["real_rms_drop_fraction"] - m["twin_rms_drop_fraction"]) < 0.15
    assert "richer lens model" in report["verdict"] or "splined" in report["verdict"]


def test_richer_lens_hypothesis_without_mrcal(twin_run, monkeypatch):
    """Without mrcal the splined fit is skipped with the reason; zhang's rational fit still runs."""
    import calib.calibrators.mrcal.client as client  # noqa: PLC0415
    from benchmarks.twin.lens import describe, lens_explains, richer_lens_hypothesis  # noqa: PLC0415
    from benchmarks.twin.run import Calibrated  # noqa: PLC0415

    root, photos, report = twin_run
    monkeypatch.setattr(client, "is_available", lambda: (False, "no mrcal on this test's PATH"))
    model = {"skew": False, "radial": 3, "tangential": True, "fix_aspect": False, "fix_principal_point": False}
    obs = load_source(str(photos), BOARD)
    real = Calibrated(obs, calibrate_observations("zhang", obs, model))
    h = richer_lens_hypothesis(real, real, model)
    assert h["mrcal_splined"] == {"skipped": "mrcal is unavailable: no mrcal on this test's PATH"}
    assert h["tested"] and "rms_px" in h["zhang_rational"]
    assert "mrcal's splined model not run (mrcal is unavailable" in describe(h)
    assert not lens_explains(h)  # the same observations as real and twin: no drop beyond the twin's
