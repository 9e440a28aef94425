"""Scores against the truth: exactly zero for the truth itself, and known values for known perturbations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks import score
from calib.observations import Observations, ViewObservation
from scenes.rotation import matrix_to_rvec, rvec_to_matrix
from scenes.spec import load_spec
from scenes.truth import make_ground_truth


@pytest.fixture(scope="module")
def truth():
    return make_ground_truth(load_spec().with_overrides(views=4))


def test_truth_scores_exactly_zero(truth):
    res = score.truth_as_calibration(truth)
    s = score.score_calibration(res, truth)
    assert "proj_std_px" not in s and "proj_z2" not in s  # the truth has no covariance: nothing is predicted
    for key, value in s.items():
        if key in ("views_matched",):
            assert value == len(truth.views)
        else:
            assert value == 0.0, key  # exact: same numbers through the same code
    obs = Observations(truth.camera.image_size, "oracle", [
        ViewObservation(v.name, v.object_points[v.visible], v.image_points[v.visible]) for v in truth.views])
    det = score.detection_summary(score.detection_errors(obs, truth))
    assert det["det_rms_px"] == 0.0 and det["det_bias_u_px"] == 0.0 and det["det_bias_v_px"] == 0.0
    assert score.agreement([res, dataclasses.replace(res, method="again")], truth) == {("truth", "again"): 0.0}


def test_principal_point_shift_gives_that_field(truth):
    # Without distortion, shifting cx by 1.5 px moves every projection by exactly (1.5, 0) px.
    true_cam = dataclasses.replace(truth.camera, dist=(0.0,) * 5)
    est = dataclasses.replace(true_cam, cx=true_cam.cx + 1.5)
    field = score.projection_field(est, true_cam, cols=20)
    assert field.valid.all()
    np.testing.assert_allclose(field.error_px, np.tile([1.5, 0.0], (len(field.error_px), 1)), atol=1e-9)
    assert field.rms_px == pytest.approx(1.5, abs=1e-9) and field.max_px == pytest.approx(1.5, abs=1e-9)
    errs = score.parameter_errors(est, true_cam)
    assert errs["cx_err"] == pytest.approx(1.5) and errs["fx_err"] == 0.0


def test_focal_scale_field_grows_with_radius(truth):
    # fx 1% too long: the error at a pixel is 1% of its distance from cx along u (no distortion).
    true_cam = dataclasses.replace(truth.camera, dist=(0.0,) * 5)
    est = dataclasses.replace(true_cam, fx=true_cam.fx * 1.01)
    f = score.projection_field(est, true_cam, cols=16)
    expected_u = 0.01 * (f.uv_px[:, 0] - true_cam.cx)
    np.testing.assert_allclose(f.error_px[:, 0], expected_u, atol=1e-9)
    np.testing.assert_allclose(f.error_px[:, 1], 0.0, atol=1e-12)
    assert score.parameter_errors(est, true_cam)["fx_rel_pct"] == pytest.approx(1.0)


def test_pose_errors_known_rotation_and_translation(truth):
    res = score.truth_as_calibration(truth)
    R0 = rvec_to_matrix(res.rvecs[1])
    Rd = rvec_to_matrix(np.array([0.0, 0.0, np.radians(0.25)]))
    res.rvecs[1] = matrix_to_rvec(Rd @ R0)
    res.tvecs[1] = res.tvecs[1] + np.array([0.003, -0.004, 0.0])  # 5 mm
    pe = score.pose_errors(res, truth)
    assert pe[truth.views[0].name] == (0.0, 0.0)
    rot, trans = pe[truth.views[1].name]
    assert rot == pytest.approx(0.25, abs=1e-9) and trans == pytest.approx(0.005, abs=1e-15)


def test_rms_to_truth_and_detection_bias(truth):
    res = score.truth_as_calibration(truth)
    # Detected corners offset by a constant (0.3, -0.4) px: bias is that vector, RMS its length 0.5 px.
    obs = Observations(truth.camera.image_size, "shifted", [
        ViewObservation(v.name, v.object_points[v.visible], v.image_points[v.visible] + [0.3, -0.4]) for v in truth.views])
    det = score.detection_summary(score.detection_errors(obs, truth))
    assert det["det_bias_u_px"] == pytest.approx(0.3) and det["det_bias_v_px"] == pytest.approx(-0.4)
    assert det["det_rms_px"] == pytest.approx(0.5)
    # The truth's model reproduces the observations up to that offset.
    assert score.rms_of(score.observation_residuals(res, obs).values()) == pytest.approx(0.5)
    assert score.rms_of(score.true_corner_residuals(res, truth).values()) == 0.0


def test_detection_of_unknown_point_is_an_error(truth):
    v = truth.views[0]
    obs = Observations(truth.camera.image_size, "x", [ViewObservation(v.name, v.object_points + 1.0, v.image_points)])
    with pytest.raises(ValueError, match="not a board corner"):
        score.detection_errors(obs, truth)
    obs = Observations(truth.camera.image_size, "x", [ViewObservation("nope", v.object_points, v.image_points)])
    with pytest.raises(ValueError, match="not in the ground truth"):
        score.detection_errors(obs, truth)


def test_aligned_field_is_the_least_squares_rotation(truth):
    # A principal point shift is mostly a rotation of the camera frame: the aligned field must be
    # well below the plain one, and the rotation found must be a minimum of the squared field
    # (nudging it by 1e-4 rad in any direction raises the cost).
    true_cam = dataclasses.replace(truth.camera, dist=(0.0,) * 5)
    est = dataclasses.replace(true_cam, cx=true_cam.cx + 0.9, cy=true_cam.cy - 0.4)
    plain = score.projection_field(est, true_cam, cols=24)
    aligned, rvec = score.aligned_field(est, true_cam, cols=24)
    assert aligned.rms_px < 0.5 * plain.rms_px
    _, X, ok = score.true_rays(true_cam, cols=24)
    uv_true = score.project_points(X[ok], true_cam)

    def cost(r):
        return np.sum((score.project_points(X[ok] @ rvec_to_matrix(r).T, est) - uv_true) ** 2)

    c0 = cost(rvec)
    assert c0 == pytest.approx(np.sum(aligned.norm_px[aligned.valid] ** 2), rel=1e-9)
    for e in np.eye(3):
        assert cost(rvec + 1e-4 * e) > c0 and cost(rvec - 1e-4 * e) > c0
    zero, r0 = score.aligned_field(true_cam, true_cam, cols=24)
    assert zero.rms_px == 0.0 and np.all(r0 == 0.0)


# --------------------------------------------------------------------------
# Under distortion: the scores against values computed independently, by hand
# --------------------------------------------------------------------------

DISTORTED = dict(dist=(-0.2, 0.05, 1e-3, -5e-4, 0.01), skew=0.8)


def _rays_checked(true_cam, cols):
    """The grid's true rays, checked independently: the true model sends each back to its grid pixel."""
    shape, X, ok = score.true_rays(true_cam, cols)
    _, uv = score.pixel_grid(true_cam.image_size, cols)
    assert ok.all()
    # forward projection written out here (not scenes.camera): x_d, then K with skew
    x, y = X[:, 0], X[:, 1]
    k1, k2, p1, p2, k3 = true_cam.dist
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = true_cam.fx * xd + true_cam.skew * yd + true_cam.cx
    v = true_cam.fy * yd + true_cam.cy
    np.testing.assert_allclose(np.stack([u, v], axis=1), uv, atol=1e-8)
    return x, y


@pytest.mark.parametrize("coef, dx, dy", [
    # the distortion is linear in each coefficient: a change d moves x_d, y_d by exactly
    ("k1", lambda x, y: x * (x * x + y * y), lambda x, y: y * (x * x + y * y)),
    ("k2", lambda x, y: x * (x * x + y * y) ** 2, lambda x, y: y * (x * x + y * y) ** 2),
    ("k3", lambda x, y: x * (x * x + y * y) ** 3, lambda x, y: y * (x * x + y * y) ** 3),
    ("p1", lambda x, y: 2 * x * y, lambda x, y: (x * x + y * y) + 2 * y * y),
    ("p2", lambda x, y: (x * x + y * y) + 2 * x * x, lambda x, y: 2 * x * y),
])
def test_projection_field_under_distortion_is_the_change_of_one_coefficient(truth, coef, dx, dy):
    true_cam = dataclasses.replace(truth.camera, **DISTORTED)
    i = ("k1", "k2", "p1", "p2", "k3").index(coef)
    d = 1e-3
    est = dataclasses.replace(true_cam, dist=tuple(c + (d if j == i else 0.0) for j, c in enumerate(true_cam.dist)))
    field = score.projection_field(est, true_cam, cols=24)
    x, y = _rays_checked(true_cam, 24)
    expected = np.stack([true_cam.fx * d * dx(x, y) + true_cam.skew * d * dy(x, y), true_cam.fy * d * dy(x, y)], axis=1)
    np.testing.assert_allclose(field.error_px, expected, rtol=1e-9, atol=1e-9)
    assert field.rms_px == pytest.approx(np.sqrt(np.mean(np.sum(expected**2, axis=1))), rel=1e-9)
    assert field.max_px == pytest.approx(np.max(np.linalg.norm(expected, axis=1)), rel=1e-9)


def test_scores_under_distortion_with_a_focal_error_and_true_poses(truth):
    # fx 0.5 % long on a distorted skewed camera: the field is 0.005 fx x_d at each true ray,
    # the true-corner residuals the same at each corner's own x_d (computed here by hand).
    true_cam = dataclasses.replace(truth.camera, **DISTORTED)
    t = dataclasses.replace(truth, camera=true_cam)
    res = score.truth_as_calibration(t)
    res.camera = dataclasses.replace(true_cam, fx=true_cam.fx * 1.005)
    field = score.projection_field(res.camera, true_cam, cols=20)
    x, y = _rays_checked(true_cam, 20)
    k1, k2, p1, p2, k3 = true_cam.dist
    r2 = x * x + y * y
    xd = x * (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    np.testing.assert_allclose(field.error_px[:, 0], 0.005 * true_cam.fx * xd, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(field.error_px[:, 1], 0.0, atol=1e-9)
    # the mean-pcam field with the true poses is the plain field (the implied rotations are I)
    mp = score.mean_pcam_field(res, t, cols=20)
    np.testing.assert_allclose(mp.error_px, field.error_px, atol=1e-9)
    # residuals at the true corners: the same formula at each corner, against true image points
    # written out here for the distorted camera (x_d through K by hand)
    views, xd_of = [], {}
    for v in t.views:
        R = rvec_to_matrix(np.asarray(v.rvec, float))
        Xc = v.object_points @ R.T + np.asarray(v.tvec, float)
        xc, yc = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
        r2c = xc * xc + yc * yc
        radc = 1 + k1 * r2c + k2 * r2c**2 + k3 * r2c**3
        xdc = xc * radc + 2 * p1 * xc * yc + p2 * (r2c + 2 * xc * xc)
        ydc = yc * radc + p1 * (r2c + 2 * yc * yc) + 2 * p2 * xc * yc
        uv = np.stack([true_cam.fx * xdc + true_cam.skew * ydc + true_cam.cx, true_cam.fy * ydc + true_cam.cy], axis=1)
        views.append(dataclasses.replace(v, image_points=uv))
        xd_of[v.name] = xdc[v.visible]
    resid = score.true_corner_residuals(res, dataclasses.replace(t, views=views))
    for v in t.views:
        np.testing.assert_allclose(resid[v.name][:, 0], 0.005 * true_cam.fx * xd_of[v.name], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(resid[v.name][:, 1], 0.0, atol=1e-9)


def test_mean_pcam_field_is_the_mean_implied_rotation(truth):
    # Every estimated pose rotated by the same small R0 (the camera frame turned): the mean-pcam
    # field is project_est(R0 d) - project_true(d) for each true ray d, which for the true camera is
    # the displacement of a pure rotation, computed here with the rotation applied to the rays.
    true_cam = dataclasses.replace(truth.camera, **DISTORTED)
    t = dataclasses.replace(truth, camera=true_cam)
    res = score.truth_as_calibration(t)
    R0 = rvec_to_matrix(np.array([1e-3, -2e-3, 5e-4]))
    res.rvecs = [matrix_to_rvec(R0 @ rvec_to_matrix(r)) for r in res.rvecs]
    mp = score.mean_pcam_field(res, t, cols=16)
    _, X, ok = score.true_rays(true_cam, 16)
    expected = score.project_points(X @ R0.T, true_cam) - score.project_points(X, true_cam)
    np.testing.assert_allclose(mp.error_px, expected, atol=1e-9)
    assert mp.rms_px > 1.0  # a 2.3 mrad turn moves projections by about 2 px: the field is not trivially 0


def test_predicted_projection_uncertainty_is_honest_over_oracle_trials(truth):
    """proj_std_px against the measured mean-pcam field over 60 oracle trials: sqrt(mean proj_z2) ~ 1.

    Each trial's (measured / predicted)^2 is a weighted chi-square dominated by a few error
    modes, so it scatters widely: its standard error over 60 trials was measured at 0.13
    (mean 0.95). [0.7, 1.3] for the root of the mean (0.49 .. 1.69 for the mean) is 3.5
    standard errors below and 5.7 above; an overconfidence by a factor 1.5 (z2 = 2.25), or a
    missing pose term (a factor of ~4 here at the centre), fails.
    """
    from calib.detection.detect import oracle_observations
    from calib.calibrators.registry import calibrate_observations
    from benchmarks.report import projection_honesty_table
    from benchmarks.summary import stats

    t = make_ground_truth(load_spec().with_overrides(views=10))
    rng = np.random.default_rng(5)
    z2, std = [], []
    for _ in range(60):
        res = calibrate_observations("zhang", oracle_observations(t, 0.3, rng), {})
        s = score.score_calibration(res, t, 32)
        z2.append(s["proj_z2"])
        std.append(s["proj_std_px"])
    assert 0.7 < np.sqrt(np.mean(z2)) < 1.3
    assert np.all(np.isfinite(std)) and np.min(std) > 0
    rows = [{"factors": {}, "detector": "oracle", "calibrator": "zhang",
             "metrics": {"proj_z2": stats(z2), "proj_std_px": stats(std)}}]
    text = "\n".join(projection_honesty_table(rows))
    assert f"{np.sqrt(np.mean(z2)):.2f} (n = 60)" in text
