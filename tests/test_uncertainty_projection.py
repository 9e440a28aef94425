"""Projection uncertainty (calib.uncertainty.projection) against the spread of many noisy re-solves, as mrcal's own test does.

mrcal's ``test/test-projection-uncertainty.py``: solve one synthetic problem
many times with fresh pixel noise; project a point fixed in the board frames
(carried back by each solve's poses, averaged) with each solve's intrinsics;
the spread of those projections is what the propagated covariance predicts.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from calib.covariance import ParameterCovariance
from calib.result import CalibrationResult, read_calibration, write_calibration
from calib.uncertainty.projection import (UncertaintyError, projection_covariance, projection_jacobians, projection_stdev,
                                         worst_direction_stdev)
from calib.zhang import calibrate
from calib.zhang.jacobians import rodrigues_jacobian
from scenes.camera import pixel_rays, project_points
from scenes.rotation import rvec_to_matrix
from synthetic import DEFAULT_CAMERA, covering_views, make_views

SIGMA_PX = 0.5
N_SOLVES = 200
#: The camera of the Monte-Carlo problem: the default lens without k3 (the model still fits k3).
CAMERA = dataclasses.replace(DEFAULT_CAMERA, dist=(-0.2, 0.05, 1e-3, -5e-4, 0.0))


def _unit_rays(camera, uv):
    xy, ok = pixel_rays(uv, camera)
    assert ok.all()
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _mean_pcam_reprojection(p_cam, distance, base, sol):
    """mrcal's "mean-frames" reprojection: p_cam in every board frame of ``base``, back by ``sol``'s poses, averaged."""
    Rb, tb = rvec_to_matrix(np.array(base.rvecs)), np.array(base.tvecs)
    R, t = rvec_to_matrix(np.array(sol.rvecs)), np.array(sol.tvecs)
    if distance is None:  # a direction: rotations only
        p_b = np.einsum("vji,nj->nvi", Rb, p_cam)
        p_new = np.einsum("vij,nvj->nvi", R, p_b)
    else:
        p_b = np.einsum("vji,nvj->nvi", Rb, p_cam[:, None, :] - tb[None])
        p_new = np.einsum("vij,nvj->nvi", R, p_b) + t[None]
    return project_points(p_new.mean(axis=1), sol.camera)


@pytest.fixture(scope="module")
def solves():
    views = covering_views(CAMERA, seed=3)
    base = calibrate(views.object_points, views.image_points, views.image_size)  # noise-free: the truth
    rng = np.random.default_rng(20261215)
    sols = [calibrate(views.object_points, [p + rng.normal(0.0, SIGMA_PX, p.shape) for p in views.image_points],
                      views.image_size) for _ in range(N_SOLVES)]
    return views, base, sols


def test_noise_sigma_from_one_solve(solves):
    # sigma^2 = F / (2 N - n_free) is unbiased; its relative standard error is 1 / sqrt(2 dof),
    # about 1.8 % here (dof ~ 2400): 10 % is more than 5 standard errors.
    _, _, sols = solves
    cov = sols[0].covariance
    assert cov.dof == 2 * 18 * 70 - (9 + 6 * 18)
    assert cov.sigma_px == pytest.approx(SIGMA_PX, rel=0.10)


@pytest.mark.parametrize("method", ["mean-pcam", "intrinsics"])
def test_predicted_projection_spread_matches_monte_carlo(solves, method):
    """Worst-direction stddev within 20 %, major axis within 18 deg, at the centre, a third out and two corners.

    Tolerances: the empirical worst-direction stddev of N = 200 solves has a
    relative standard error of about 1 / sqrt(2 N) = 5 %, so 20 % is 4 standard
    errors (plus the 2 % of sigma estimated from one solve, and the first-order
    linearisation, tiny at 0.5 px noise). The major axis of a covariance
    whose eigenvalues differ by a ratio ``r`` has an angular standard error of
    about ``sqrt(r) / (r - 1) / sqrt(N)`` rad: <= 5.7 deg for ``r >= 2``, so the
    18 deg check is made where the predicted ratio is at least 2 (near
    isotropic ellipses have no defined axis) and at least half the points
    must qualify.
    """
    views, base, sols = solves
    w, h = views.image_size
    pixels = np.array([[(w - 1) / 2, (h - 1) / 2], [w / 3, h / 3], [0.0, 0.0], [w - 1.0, h - 1.0]])
    checked_axes = 0
    for distance in (1.0, None):
        d = _unit_rays(base.camera, pixels)
        p_cam = d if distance is None else distance * d
        if method == "mean-pcam":
            q = np.array([_mean_pcam_reprojection(p_cam, distance, base, s) for s in sols])
        else:  # the point fixed in the camera frame: only the intrinsics move it
            q = np.array([project_points(p_cam, s.camera) for s in sols])
        dq = q - q.mean(axis=0)
        empirical = np.einsum("mni,mnj->nij", dq, dq) / len(sols)
        predicted_sd, predicted = projection_stdev(sols[0], pixels, distance_m=distance, method=method)
        assert predicted.shape == (4, 2, 2)
        np.testing.assert_allclose(predicted_sd, worst_direction_stdev(empirical), rtol=0.20,
                                   err_msg=f"{method} at distance {distance}")
        for i in range(len(pixels)):
            lp, vp = np.linalg.eigh(predicted[i])
            if lp[1] < 2.0 * lp[0]:
                continue
            checked_axes += 1
            ve = np.linalg.eigh(empirical[i])[1]
            angle = math.degrees(math.acos(min(1.0, abs(float(ve[:, 1] @ vp[:, 1])))))
            assert angle < 18.0, (method, distance, pixels[i].tolist(), angle)
    assert checked_axes >= 4


def test_mean_pcam_is_below_the_intrinsics_alone_at_the_centre(solves):
    # The reason for mean-pcam (mrcal's docs, "uncertainty.html"): near the principal point
    # the intrinsics' uncertainty is mostly a rotation of the camera frame that the poses
    # absorb. On this problem the Monte-Carlo test above measures both; here their order.
    views, _, sols = solves
    centre = np.array([[(views.image_size[0] - 1) / 2, (views.image_size[1] - 1) / 2]])
    a, _ = projection_stdev(sols[0], centre)
    b, _ = projection_stdev(sols[0], centre, method="intrinsics")
    assert a[0] < 0.5 * b[0]


def test_covariance_propagate_is_the_dense_product():
    views = make_views(5, noise_px=0.3, seed=4)
    res = calibrate(views.object_points, views.image_points, views.image_size, skew=True, fix_aspect=True)
    cov = res.covariance
    dense = cov.dense()
    assert np.allclose(dense, dense.T, rtol=0, atol=1e-12 * np.abs(dense).max())
    rng = np.random.default_rng(1)
    A_g, A_p = rng.normal(size=(3, 2, 10)), rng.normal(size=(3, 2, 5, 6))
    A = np.concatenate([A_g, A_p.reshape(3, 2, 30)], axis=2)
    np.testing.assert_allclose(cov.propagate(A_g, A_p), A @ dense @ A.transpose(0, 2, 1), rtol=1e-9,
                               atol=1e-12 * np.abs(dense).max())
    for v in range(5):
        np.testing.assert_allclose(cov.pose(v), dense[10 + 6 * v:16 + 6 * v, 10 + 6 * v:16 + 6 * v], rtol=1e-12)
    # the tied fx = a fy: fx's row is a times fy's (a = 1 here), fixed cx... none; skew free
    np.testing.assert_allclose(dense[0], dense[1], rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("distance_m", [None, 0.7])
def test_mean_pcam_is_the_dense_propagation(distance_m):
    """projection_covariance (at infinity: the sums over views taken once) against A Cov(x) A^T with the dense Cov.

    ``A`` is built here from the definition (module docstring of
    calib.uncertainty.projection), view by view. Both are exact formulas for the
    same matrix, so they agree to round-off: the dense covariance has entries
    over ~8 orders of magnitude, hence rtol 1e-9 (a missing term is O(1)).
    """
    views = make_views(12, noise_px=0.3, seed=5)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    uv = np.array([[3.0, 5.0], [320.0, 240.0], [600.0, 90.0], [100.0, 400.0], [639.0, 479.0]])
    d = _unit_rays(res.camera, uv)
    p = d if distance_m is None else d * distance_m
    _, dq_dp, dq_di = projection_jacobians(res.camera, p)
    R, dR = rodrigues_jacobian(np.array(res.rvecs))
    t = np.array(res.tvecs)
    V = len(R)
    A = np.zeros((len(p), 2, 10 + 6 * V))
    A[:, :, :10] = dq_di
    for v in range(V):
        p_b = (p if distance_m is None else p - t[v]) @ R[v]  # R_v^T (p - t_v), row vectors
        for k in range(3):
            A[:, :, 10 + 6 * v + k] = np.einsum("nij,nj->ni", dq_dp, p_b @ dR[v, k].T) / V
        if distance_m is not None:
            A[:, :, 10 + 6 * v + 3:10 + 6 * v + 6] = dq_dp / V
    want = A @ res.covariance.dense() @ A.transpose(0, 2, 1)
    got = projection_covariance(res, uv, distance_m=distance_m)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


def test_projection_jacobians_match_finite_differences():
    cam = dataclasses.replace(DEFAULT_CAMERA, skew=1.5)
    p = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 0.8], [0.25, 0.3, 1.5]])
    _, dq_dp, dq_di = projection_jacobians(cam, p)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (project_points(p + e, cam) - project_points(p - e, cam)) / (2 * h)
        np.testing.assert_allclose(dq_dp[:, :, k], fd, rtol=1e-6, atol=1e-4)
    x0 = cam.to_vector()
    for k in range(10):
        e = np.zeros(10)
        e[k] = h * max(1.0, abs(x0[k]))
        plus = type(cam).from_vector(cam.image_size, x0 + e)
        minus = type(cam).from_vector(cam.image_size, x0 - e)
        fd = (project_points(p, plus) - project_points(p, minus)) / (2 * e[k])
        np.testing.assert_allclose(dq_di[:, :, k], fd, rtol=1e-6, atol=1e-6)


def test_covariance_round_trips_through_the_result_file(tmp_path):
    views = make_views(4, noise_px=0.2, seed=8)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    back = read_calibration(write_calibration(tmp_path / "r.json", res))
    assert isinstance(back.covariance, ParameterCovariance)
    np.testing.assert_array_equal(back.covariance.dense(), res.covariance.dense())
    uv = np.array([[100.0, 200.0], [640.0, 480.0]])
    np.testing.assert_array_equal(projection_stdev(back, uv, distance_m=2.0)[0], projection_stdev(res, uv, distance_m=2.0)[0])


def test_no_covariance_and_bad_requests_are_clear_errors():
    views = make_views(4, noise_px=0.2, seed=8)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    bare = dataclasses.replace(res, covariance=None)
    assert isinstance(bare, CalibrationResult)
    with pytest.raises(UncertaintyError, match="no parameter covariance"):
        projection_stdev(bare, [[1.0, 2.0]])
    with pytest.raises(UncertaintyError, match="method"):
        projection_stdev(res, [[1.0, 2.0]], method="nope")
    with pytest.raises(UncertaintyError, match="distance_m"):
        projection_stdev(res, [[1.0, 2.0]], distance_m=-1.0)


def test_uncertainty_command_prints_the_summary_and_writes_the_map(tmp_path, capsys):
    from benchmarks.cli import main

    views = make_views(6, noise_px=0.3, seed=9)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    path = write_calibration(tmp_path / "r.json", res)
    assert main(["uncertainty", str(path), "--distance", "1.5", "-o", str(tmp_path / "map.png")]) == 0
    out = capsys.readouterr().out
    shape_uv = __import__("calib.uncertainty.projection", fromlist=["pixel_grid"]).pixel_grid(views.image_size, 64)[1]
    sd, _ = projection_stdev(res, shape_uv, distance_m=1.5)
    assert f"median {np.nanmedian(sd):.4g} px, max {np.nanmax(sd):.4g} px" in out
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a result without a covariance: one line, exit 2, nothing written
    bare = write_calibration(tmp_path / "bare.json", dataclasses.replace(res, covariance=None))
    assert main(["uncertainty", str(bare), "-o", str(tmp_path / "none.png")]) == 2
    assert "has no covariance" in capsys.readouterr().err
    assert not (tmp_path / "none.png").exists()
