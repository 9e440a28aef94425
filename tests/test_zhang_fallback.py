"""Issue 21 item 20: when Zhang's full closed form fails on nearly fronto-parallel views, zhang starts from the
constrained closed form (principal point at the image centre, no skew: OpenCV's initIntrinsicParams2D), refines
every parameter, and says so; boards within 1 degree of the image plane are still refused."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from calib.zhang import CalibrationError, calibrate
from calib.zhang.closed_form import closed_form_intrinsics, initial_intrinsics
from calib.zhang.homography import estimate_homographies
from calib.zhang.inputs import pack_views
from synthetic import DEFAULT_CAMERA, make_views

#: Seeds of make_views(10, noise_px=0.2, tilt_deg=(0, 10)) on which the full closed form fails (found by
#: trying seeds 0-59: 7 of 60 fail). Each test first asserts that it still fails, so it cannot pass vacuously.
NOT_PD_SEED, ALL_WITHIN_10_DEG_SEED = 6, 9


def _views(seed):
    return make_views(10, noise_px=0.2, tilt_deg=(0.0, 10.0), seed=seed)


def _homographies(v):
    views = pack_views(v.object_points, v.image_points, v.image_size, None)
    H, _ = estimate_homographies(views.board_xy, views.uv_px, views.mask)
    return H


@pytest.mark.parametrize("seed, reason", [(NOT_PD_SEED, "not_positive_definite"),
                                          (ALL_WITHIN_10_DEG_SEED, "degenerate_views")])
def test_full_closed_form_fails_constrained_one_starts_a_refinement_that_matches_opencv(seed, reason):
    v = _views(seed)
    H = _homographies(v)
    with pytest.raises(CalibrationError) as err:  # the premise: the full closed form has no answer here
        closed_form_intrinsics(H, v.image_size)
    assert err.value.reason == reason
    cf = initial_intrinsics(H, v.image_size)
    w, h = v.image_size
    assert cf.K[0, 1] == 0 and cf.K[0, 2] == pytest.approx(0.5 * (w - 1)) and cf.K[1, 2] == pytest.approx(0.5 * (h - 1))
    assert cf.fallback.startswith("the full closed form's")

    res = calibrate(v.object_points, v.image_points, v.image_size)
    assert res.converged
    assert res.message.startswith("closed form: the full closed form's") and "constrained closed form" in res.message
    assert res.stages["closed_form_fallback"] == cf.fallback
    # Everything was refined: the principal point left the image centre.
    assert abs(res.camera.cx - 0.5 * (w - 1)) > 1e-3 and abs(res.camera.cy - 0.5 * (h - 1)) > 1e-3
    # The same maximum-likelihood optimum as OpenCV's (which starts the same way) on the same points: the two
    # stopping rules leave differences far below the parameters' own uncertainty (0.01 of a standard deviation).
    obj = [o.astype(np.float64) for o in v.object_points]
    img = [i.astype(np.float64).reshape(-1, 1, 2) for i in v.image_points]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, d, _, _ = cv2.calibrateCamera(obj, img, v.image_size, None, None, criteria=crit)
    assert res.rms == pytest.approx(rms, rel=1e-6)
    for name, ref in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        assert abs(getattr(res.camera, name) - ref) < 0.01 * res.stddev[name], name
    # And the truth within 4 reported standard deviations (a 4-sigma bound on a near-Gaussian estimate).
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(res.camera, name) - getattr(DEFAULT_CAMERA, name)) < 4 * res.stddev[name], name


def test_well_posed_views_keep_the_full_closed_form():
    v = make_views(10, noise_px=0.2, seed=3)
    res = calibrate(v.object_points, v.image_points, v.image_size)
    assert res.stages["closed_form_fallback"] == "" and not res.message.startswith("closed form:")
    np.testing.assert_array_equal(initial_intrinsics(_homographies(v), v.image_size).K,
                                  closed_form_intrinsics(_homographies(v), v.image_size).K)


def test_boards_parallel_to_the_image_are_still_refused():
    """No answer is honest there (the degeneracy gallery's fronto_parallel case, a pinhole): no fallback."""
    pinhole = dataclasses.replace(DEFAULT_CAMERA, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    v = make_views(6, camera=pinhole, noise_px=0.2, tilt_deg=(0.1, 0.8), seed=1)
    with pytest.raises(CalibrationError) as err:
        calibrate(v.object_points, v.image_points, v.image_size)
    assert err.value.reason == "degenerate_views" and "parallel to the image plane" in str(err.value)


def test_when_the_constrained_form_fails_too_the_refusal_says_both():
    """Wrong correspondences (each view's points shuffled) fit no camera: both forms fail, the message says so."""
    v = _views(NOT_PD_SEED)
    rng = np.random.default_rng(0)
    img = [i[rng.permutation(len(i))] for i in v.image_points]
    with pytest.raises(CalibrationError) as err:
        calibrate(v.object_points, img, v.image_size)
    assert err.value.reason == "not_positive_definite"
    assert "refining from the constrained closed form" in str(err.value) and "gave no camera either" in str(err.value)


def test_the_stage_record_is_what_calibrate_returns_and_refuses_with():
    """calibrate_stages keeps every stage; calibrate returns its refined result, or raises the refusal it recorded
    (the stage named): the record explain reads is the pipeline's own, not a second run."""
    from calib.zhang.pipeline import calibrate_stages

    sv = make_views(6, noise_px=0.3)
    rec = calibrate_stages(sv.object_points, sv.image_points, sv.image_size, radial=2)
    res = calibrate(sv.object_points, sv.image_points, sv.image_size, radial=2)
    assert rec.error is None and rec.refused_at == ""
    assert rec.refined.camera == res.camera and rec.refined.cost_history == res.cost_history
    np.testing.assert_array_equal(rec.closed_form.K_model, res.stages["K_initial"])
    np.testing.assert_array_equal(rec.extrinsics.rvecs, res.stages["rvecs_initial"])
    np.testing.assert_array_equal(rec.distortion_init.dist, res.stages["dist_initial"])
    # stage 1 keeps the DLT before the geometric refinement: on noisy points they differ, both fit to ~ the noise
    assert not np.allclose(rec.homographies.H_dlt / rec.homographies.H_dlt[:, 2:, 2:], rec.homographies.H)
    two = make_views(2, noise_px=0.3)
    rec = calibrate_stages(two.object_points, two.image_points, two.image_size, skew=True)
    assert rec.refused_at == "closed_form" and rec.error.reason == "too_few_views" and rec.extrinsics is None
    assert rec.closed_form.V.shape == (4, 6)  # the two views' constraints, what explain shows of the refusal
    with pytest.raises(CalibrationError) as exc:
        calibrate(two.object_points, two.image_points, two.image_size, skew=True)
    assert exc.value is rec.error or str(exc.value) == str(rec.error)
