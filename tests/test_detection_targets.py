"""ChArUco and circle-grid detection on small renders against the truth, and partial ChArUco views calibrating.

Tolerances come from these renders (320 x 240, ChArUco 400 x 300, 16 spp, the default sensor's
noise, the default lens scaled to the size): the ChArUco corners come out
within ~0.1 px RMS of the truth (max ~0.4 px; CharucoDetector's cornerSubPix
on 8-bit noisy pixels), the circle centres within ~0.1 px RMS (the centroid
of the blob is not the centre's projection: perspective and distortion bias,
:mod:`scenes.circle_bias`, plus the blob detector's thresholding). The tests
allow 0.25 px RMS, 1 px max, 0.1 px mean bias: about 2-3 times what is
measured, and far below what a bug costs (a wrong id or order: a whole square
or spacing, >= 10 px here; the half-pixel convention slip: 0.5 px of bias).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from scenes.spec import load_spec, parse_spec

TARGETS = {
    "charuco": {"type": "charuco", "squares": [6, 4], "square": 0.035, "marker": 0.026, "dictionary": "DICT_4X4_50"},
    "circles": {"type": "circles", "cols": 6, "rows": 4, "spacing": 0.035, "diameter": 0.02},
    "acircles": {"type": "circles", "cols": 4, "rows": 7, "spacing": 0.025, "diameter": 0.024, "asymmetric": True},
}


#: A larger board for the partial views (40 corners; close views show 40-80 % of it).
PARTIAL = {"type": "charuco", "squares": [9, 6], "square": 0.025, "marker": 0.019, "dictionary": "DICT_4X4_50"}


def _spec(name, views=4, size=(320, 240), **poses):
    d = load_spec().to_dict()
    d["target"] = PARTIAL if name == "partial" else TARGETS[name]
    d["poses"].update({"views": views, "tilt_deg": [10.0, 35.0], "margin_px": 10.0, **poses})
    d["seed"] = 5
    return parse_spec(d).with_overrides(size=size, spp=16)


@pytest.fixture(scope="module")
def datasets(variant_llvm, tmp_path_factory):
    from renderer.dataset import render_dataset

    out = {}
    for name in TARGETS:
        folder = tmp_path_factory.mktemp(name)
        # markers need >= ~4 px per cell to decode: the ChArUco views are closer and larger
        spec = _spec(name, size=(400, 300), distance_m=[0.22, 0.35]) if name == "charuco" else _spec(name)
        render_dataset(spec, folder / "ds", progress=False, exr=False)
        out[name] = folder / "ds"
    return out


@pytest.mark.parametrize("name", list(TARGETS))
def test_detection_matches_the_truth(datasets, name):
    from benchmarks.score import detection_errors, detection_summary
    from calib.detection.detect import detect_dataset
    from scenes.truth import read_ground_truth

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = detect_dataset(datasets[name], "auto")
    gt = read_ground_truth(datasets[name])
    assert obs.detector == ("charuco" if name == "charuco" else "circles")
    assert len(obs.views) >= 3, obs.dropped
    errors = detection_errors(obs, gt)
    s = detection_summary(errors)
    worst = max(float(np.abs(e).max()) for e in errors.values())
    assert s["det_rms_px"] < 0.25 and worst < 1.0, (s, worst)
    assert abs(s["det_bias_u_px"]) < 0.1 and abs(s["det_bias_v_px"]) < 0.1, s
    if name != "charuco":
        assert all(len(v.image_points) == gt.target.n_points for v in obs.views)


def test_wrong_detector_for_the_target_is_refused(datasets):
    from calib.detection.detect import detect_dataset
    from scenes.errors import InputError

    with pytest.raises(InputError, match="detector 'sb' cannot find a charuco target"):
        detect_dataset(datasets["charuco"], "sb")
    with pytest.raises(InputError, match="detector 'charuco' cannot find a circles target"):
        detect_dataset(datasets["circles"], "charuco")


def test_partial_charuco_views_are_sampled_detected_and_calibrate(variant_llvm, tmp_path):
    """Close views that leave part of the board outside the image: the truth flags it, the detector keeps the
    corners it sees with their ids, and every calibrator solves the views of different point counts.

    Tolerance: the detection error (~0.1 px RMS) over ~230 corners in 8 views of
    a 400 x 300 image gives parameter errors of a few tenths of a pixel in fx and cx
    (measured: fx -0.5, cx 0.45, cy 0.1 px); 2 px is 4 times that and far from a
    calibrator that mis-pairs points (tens of pixels), and zhang and opencv must
    agree to 1e-4 px since they solve the same least-squares problem.
    """
    from benchmarks.score import detection_errors, score_calibration
    from calib.detection.detect import detect_dataset
    from calib.calibrators.registry import calibrate_observations
    from renderer.dataset import render_dataset
    from scenes.truth import read_ground_truth

    spec = _spec("partial", views=8, size=(400, 300), min_visible=0.4, distance_m=[0.15, 0.2], center_fraction=0.9)
    render_dataset(spec, tmp_path / "ds", progress=False, exr=False)
    gt = read_ground_truth(tmp_path / "ds")
    n = gt.target.n_points
    seen = [int(v.visible.sum()) for v in gt.views]
    assert min(seen) >= 0.4 * n and sum(s < n for s in seen) >= 3, seen  # really partial
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = detect_dataset(tmp_path / "ds", "charuco")
    counts = {len(v.image_points) for v in obs.views}
    assert len(obs.views) >= 5 and len(counts) >= 3, (counts, obs.dropped)
    for v in obs.views:  # a detected corner is a visible one
        tv = gt.view(v.name)
        ids = [int(np.argmin(np.linalg.norm(tv.object_points - p, axis=1))) for p in v.object_points]
        assert tv.visible[ids].all()
    assert max(float(np.abs(e).max()) for e in detection_errors(obs, gt).values()) < 1.0
    results = {m: calibrate_observations(m, obs, {}) for m in ("zhang", "opencv")}
    for m, r in results.items():
        sc = score_calibration(r, gt)
        assert abs(sc["fx_err"]) < 2.0 and abs(sc["cx_err"]) < 2.0 and abs(sc["cy_err"]) < 2.0, (m, sc)
    assert abs(results["zhang"].camera.fx - results["opencv"].camera.fx) < 1e-4
    from calib.calibrators.mrcal.client import is_available

    ok, why = is_available()
    if ok:  # mrcal's corners format marks the unseen corners of each view's grid
        r = calibrate_observations("mrcal", obs, {})
        assert abs(r.camera.fx - results["opencv"].camera.fx) < 1e-3 and abs(r.camera.cx - results["opencv"].camera.cx) < 1e-3
    else:
        print(f"mrcal not compared: {why}")
