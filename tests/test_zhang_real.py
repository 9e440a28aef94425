"""calib.zhang on real corners: OpenCV's calib1 case and Zhang's own 1998 data.

The data are read from ``../shared/data`` (see their READMEs) and never copied
into the repository; without them these tests skip and say so.

Tolerances against OpenCV: the same cost, the same parameters, so only the
stopping rules differ (see test_zhang_vs_opencv.py): 1e-3 px, 1e-6 on the
distortion, 1e-6 relative on the RMS, 2% on the standard deviations.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.calibrators.opencv import calibrate as calibrate_opencv
from calib.zhang import calibrate
from real_data import load_opencv_calib1 as load_calib1
from real_data import load_zhang1998 as load_zhang

STRICT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, float(np.finfo(float).eps))


def _assert_same_optimum(ours, ref):
    np.testing.assert_allclose([ours.camera.fx, ours.camera.fy, ours.camera.cx, ours.camera.cy],
                               [ref.camera.fx, ref.camera.fy, ref.camera.cx, ref.camera.cy], rtol=0, atol=1e-3)
    np.testing.assert_allclose(ours.dist, ref.dist, rtol=0, atol=1e-6)
    assert ours.rms == pytest.approx(ref.rms, rel=1e-6)
    for name, sd in ref.stddev.items():
        assert ours.stddev[name] == pytest.approx(sd, rel=0.02), name


def test_opencv_calib1_lands_on_opencvs_result():
    obj, img, size = load_calib1()
    model = {"radial": 2}  # k3 fixed at 0, zero skew (the README's Bouguet model)
    ours = calibrate(obj, img, size, **model)
    assert ours.converged, ours.message
    _assert_same_optimum(ours, calibrate_opencv(obj, img, size, **model, criteria=STRICT))
    _assert_same_optimum(ours, calibrate_opencv(obj, img, size, **model))  # OpenCV's default criteria too
    assert ours.dist[4] == 0.0 and ours.camera.skew == 0.0


def test_zhang1998_zero_skew_agrees_with_opencv():
    obj, img, size = load_zhang()
    model = {"radial": 2, "tangential": False}
    ours = calibrate(obj, img, size, **model)
    assert ours.converged, ours.message
    _assert_same_optimum(ours, calibrate_opencv(obj, img, size, **model, criteria=STRICT))


#: Zhang's own calibration of these images (the calibration file published with MSR-TR-98-71's
#: data): a, c (skew), b, u0, v0, k1, k2, and the translation of each view (inches), as printed.
ZHANG_PUBLISHED = {"fx": "832.5", "skew": "0.204494", "fy": "832.53", "cx": "303.959", "cy": "206.585",
                   "k1": "-0.228601", "k2": "0.190353"}
ZHANG_PUBLISHED_T = [["-3.84019", "3.65164", "12.791"], ["-3.71693", "3.76928", "13.1974"],
                     ["-2.94409", "3.77653", "14.2456"], ["-3.40697", "3.6362", "12.4551"],
                     ["-4.07238", "3.21033", "14.3441"]]


def _half_unit(printed: str) -> float:
    """Half a unit of the last printed digit: the rounding of a published number."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return 0.5 * 10.0**-decimals


def test_zhang1998_with_zhangs_model_reproduces_the_paper():
    """Zhang's model (skew, k1, k2, no tangential) on his data gives his published estimates.

    Each value must match the published one to its rounding, or to 1e-3 of
    its standard deviation when that is larger: the same optimum, not merely
    a statistically compatible one.
    """
    obj, img, size = load_zhang()
    res = calibrate(obj, img, size, skew=True, radial=2, tangential=False)
    assert res.converged, res.message
    cam = res.camera
    ours = {"fx": cam.fx, "fy": cam.fy, "skew": cam.skew, "cx": cam.cx, "cy": cam.cy,
            "k1": cam.dist[0], "k2": cam.dist[1]}
    for name, printed in ZHANG_PUBLISHED.items():
        tol = max(_half_unit(printed), 1e-3 * res.stddev[name])
        assert abs(ours[name] - float(printed)) <= tol, (name, ours[name], printed)
    assert list(cam.dist[2:]) == [0.0, 0.0, 0.0]
    for v, printed in enumerate(ZHANG_PUBLISHED_T):
        for k in range(3):
            tol = max(_half_unit(printed[k]), 1e-3 * res.stages["pose_stddev"][v, 3 + k])
            assert abs(res.tvecs[v][k] - float(printed[k])) <= tol, (v, k)
    # Estimating the skew lowers the cost, but the skew is within 3 standard deviations of 0.
    zero = calibrate(obj, img, size, radial=2, tangential=False)
    assert res.rms < zero.rms
    assert abs(cam.skew) < 3 * res.stddev["skew"]
