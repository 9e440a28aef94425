"""calib.calibrators.opencv (cv2.calibrateCameraExtended behind our call) and calib.calibrators.registry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.observations import Observations, ViewObservation
from calib.calibrators.opencv import calibrate as calibrate_opencv
from calib.calibrators.opencv import flags_for
from calib.calibrators.registry import METHODS, RegistryError, available_methods, calibrate_observations
from calib.zhang import CalibrationError
from scenes.errors import InputError
from synthetic import make_views


@pytest.fixture(scope="module")
def views():
    return make_views(8, noise_px=0.2, seed=31)


def test_flags_are_opencvs():
    assert flags_for() == 0
    assert flags_for(radial=2) == cv2.CALIB_FIX_K3
    assert flags_for(radial=0, tangential=False) == (
        cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    assert flags_for(fix_aspect=True, fix_principal_point=True) == (
        cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_PRINCIPAL_POINT)


def test_skew_is_refused(views):
    with pytest.raises(InputError, match="OpenCV cannot estimate skew"):
        calibrate_opencv(views.object_points, views.image_points, views.image_size, skew=True)


@pytest.mark.parametrize("model", [{}, {"radial": 1, "tangential": False}, {"fix_aspect": True}])
def test_same_as_raw_cv2(views, model):
    """The wrapper passes our options to OpenCV unchanged and reports what OpenCV returned.

    (Equal to 1e-9, not bit for bit: OpenCV's parallel sums are not always in the same order.)"""
    res = calibrate_opencv(views.object_points, views.image_points, views.image_size, **model)
    flags = flags_for(**{k: v for k, v in model.items()})
    rms, K, dist, rvecs, tvecs, sd, _, per_view = cv2.calibrateCameraExtended(
        [np.asarray(o, float) for o in views.object_points], [np.asarray(p, float) for p in views.image_points],
        views.image_size, np.eye(3), np.zeros(5), flags=flags)
    assert res.method == "opencv"
    assert res.rms == pytest.approx(rms, rel=1e-9)
    np.testing.assert_allclose(res.K, K, rtol=1e-9)
    np.testing.assert_allclose(res.dist, dist.ravel(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.per_view_rms, per_view.ravel(), rtol=1e-9)
    np.testing.assert_allclose(np.array(res.rvecs), np.array(rvecs).reshape(-1, 3), rtol=1e-9, atol=1e-12)
    assert res.stddev["fy"] == pytest.approx(sd.ravel()[1], rel=1e-6)
    if model.get("fix_aspect"):
        assert res.K[0, 0] == pytest.approx(res.K[1, 1], rel=1e-12)
        assert res.stddev["fx"] == res.stddev["fy"]
    if model.get("radial") == 1:
        assert set(res.stddev) == {"fx", "fy", "cx", "cy", "k1"}
        assert list(res.dist[1:]) == [0.0] * 4


def test_fixed_principal_point_is_held(views):
    res = calibrate_opencv(views.object_points, views.image_points, views.image_size, fix_principal_point=True)
    w, h = views.image_size
    assert (res.camera.cx, res.camera.cy) == ((w - 1) / 2, (h - 1) / 2)
    res = calibrate_opencv(views.object_points, views.image_points, views.image_size, fix_principal_point=True,
                           principal_point=(650.0, 470.0))
    assert (res.camera.cx, res.camera.cy) == (650.0, 470.0)
    assert "cx" not in res.stddev


def test_bad_input_is_a_calibration_error_not_a_cv2_error(views):
    img = [p.copy() for p in views.image_points]
    img[0][0, 0] = np.nan
    with pytest.raises(CalibrationError, match="view 0"):
        calibrate_opencv(views.object_points, img, views.image_size)


def _obs(views):
    return Observations(views.image_size, "synthetic",
                        [ViewObservation(f"v{i}", o, p) for i, (o, p) in enumerate(zip(views.object_points,
                                                                                         views.image_points))])


def test_registry_runs_both_and_they_agree(views):
    assert {"zhang", "opencv"} <= set(METHODS)
    avail = available_methods()
    assert avail["zhang"] is True and avail["opencv"] is True
    obs = _obs(views)
    a = calibrate_observations("zhang", obs, {"radial": 2})
    b = calibrate_observations("opencv", obs, {"radial": 2})
    assert a.method == "zhang" and b.method == "opencv"
    assert a.view_names == b.view_names == obs.names
    assert a.model == b.model == {"skew": False, "radial": 2, "tangential": True, "fix_aspect": False,
                                  "fix_principal_point": False}
    # the same optimum (see test_zhang_vs_opencv.py for the tolerances)
    np.testing.assert_allclose(a.K, b.K, atol=1e-3)


def test_registry_refuses_unknown_methods_and_flags(views):
    obs = _obs(views)
    with pytest.raises(RegistryError, match="unknown calibration method 'nope'"):
        calibrate_observations("nope", obs, {})
    with pytest.raises(RegistryError, match="unknown flag"):
        calibrate_observations("zhang", obs, {"radial": 2, "k4": True})
    with pytest.raises(RegistryError, match="model.radial"):
        calibrate_observations("zhang", obs, {"radial": 5})
    with pytest.raises(InputError, match="skew"):
        calibrate_observations("opencv", obs, {"skew": True})


@pytest.mark.parametrize("model", [{}, {"fix_aspect": True, "radial": 2}, {"fix_principal_point": True}],
                         ids=["default", "aspect,radial2", "fixed-pp"])
def test_opencv_result_carries_a_covariance_whose_diagonal_is_opencvs(model):
    # OpenCV returns only standard deviations; the covariance is sigma^2 (J^T J)^-1 at
    # OpenCV's solution with our Jacobians. Its diagonal must be OpenCV's stdDeviationsIntrinsics
    # squared: same formula, same point, so equal to OpenCV's stopping accuracy (1e-4 relative
    # would catch a wrong dof, 0.5 % here, or a missing pose block).
    views = make_views(8, noise_px=0.3, seed=2)
    res = calibrate_opencv(views.object_points, views.image_points, views.image_size, **model)
    assert res.covariance is not None and res.covariance.n_views == 8
    ours = res.covariance.stddev()
    for name, sd in res.stddev.items():
        assert ours[name] == pytest.approx(sd, rel=1e-4), name
    assert set(ours) == set(res.stddev)
