"""calib.zhang lands on the same optimum as cv2.calibrateCamera, with the same standard deviations.

Both minimise the same cost over the same parameters, so they must agree to
the precision of their stopping rules, not of the noise: with 0.2 px noise the
parameters' standard deviations are ~0.3 px (fx fy cx cy) and ~1e-3 (dist), so
the tolerances (1e-3 px, 1e-6, RMS 1e-6 relative) are hundreds of times
smaller than the uncertainty: another local minimum, a different model or an
unconverged run would fail them. The standard deviations are computed the
same way as OpenCV's (sigma^2 = F / (2N - n_free) times diag((J^T J)^-1) over
all free parameters, extrinsics included): 2% is the brief's bound.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.calibrators.opencv import flags_for
from calib.zhang import calibrate
from synthetic import make_views

MODELS = [
    {},
    {"radial": 2},
    {"radial": 1, "tangential": False},
    {"fix_aspect": True},
    {"fix_principal_point": True},
]
CV_ORDER = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def _cv2(views, model):
    obj = [np.asarray(o, np.float64) for o in views.object_points]
    img = [np.asarray(p, np.float64) for p in views.image_points]
    flags = flags_for(radial=model.get("radial", 3), tangential=model.get("tangential", True),
                      fix_aspect=model.get("fix_aspect", False),
                      fix_principal_point=model.get("fix_principal_point", False))
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, np.finfo(float).eps)
    rms, K, dist, rvecs, tvecs, sd, _, per_view = cv2.calibrateCameraExtended(
        obj, img, views.image_size, np.eye(3), np.zeros(5), flags=flags, criteria=crit)
    return rms, K, dist.ravel(), sd.ravel(), per_view.ravel()


@pytest.mark.parametrize("model", MODELS, ids=[",".join(f"{k}={v}" for k, v in m.items()) or "default" for m in MODELS])
@pytest.mark.parametrize("seed,n_views", [(1, 10), (2, 20)])
def test_same_optimum_as_opencv(model, seed, n_views):
    views = make_views(n_views, noise_px=0.2, seed=seed)
    res = calibrate(views.object_points, views.image_points, views.image_size, **model)
    assert res.converged, res.message
    rms, K, dist, sd, per_view = _cv2(views, model)
    np.testing.assert_allclose([res.camera.fx, res.camera.fy, res.camera.cx, res.camera.cy],
                               [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], rtol=0, atol=1e-3)
    np.testing.assert_allclose(res.dist, dist, rtol=0, atol=1e-6)
    assert res.rms == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(res.per_view_rms, per_view, rtol=1e-6)
    for i, name in enumerate(CV_ORDER):
        if sd[i] > 0:  # OpenCV reports 0 for fixed parameters
            assert res.stddev[name] == pytest.approx(sd[i], rel=0.02), name
        elif name == "fx" and model.get("fix_aspect"):
            assert res.stddev["fx"] == pytest.approx(res.stddev["fy"])  # fx = 1.0 * fy
        else:
            assert name not in res.stddev


def test_stddev_is_the_dense_covariance_over_all_parameters():
    """sigma^2 (J^T J)^-1 with sigma^2 = F / (2N - n_free), n_free counting every view's 6 pose
    parameters, from a dense finite-difference Jacobian of scenes.camera.project (independent of
    calib.zhang's Jacobians and Schur complement). Finite differences are good to ~1e-6 here;
    1e-4 relative would catch a wrong dof (2.2% for 4 views) or a missing block."""
    import dataclasses

    from scenes.camera import project

    views = make_views(4, noise_px=0.2, seed=7)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
    x0 = np.concatenate([[getattr(res.camera, n) for n in names[:4]], res.dist,
                         np.concatenate([np.concatenate([r, t]) for r, t in zip(res.rvecs, res.tvecs)])])

    def residuals(x):
        cam = dataclasses.replace(res.camera, fx=x[0], fy=x[1], cx=x[2], cy=x[3], dist=tuple(x[4:9]))
        out = []
        for v, (o, p) in enumerate(zip(views.object_points, views.image_points)):
            pose = x[9 + 6 * v: 15 + 6 * v]
            out.append((project(o, pose[:3], pose[3:], cam) - p).ravel())
        return np.concatenate(out)

    e0 = residuals(x0)
    J = np.empty((len(e0), len(x0)))
    for k in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[k]))
        d = np.zeros_like(x0)
        d[k] = h
        J[:, k] = (residuals(x0 + d) - residuals(x0 - d)) / (2 * h)
    n_free = len(x0)
    sigma2 = float(e0 @ e0) / (len(e0) - n_free)
    sd = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * sigma2)
    for i, name in enumerate(names):
        assert res.stddev[name] == pytest.approx(sd[i], rel=1e-4), name
    np.testing.assert_allclose(res.stages["pose_stddev"].ravel(), sd[9:], rtol=1e-4)
    # the whole covariance (intrinsics, poses and every cross term), from its factored form
    dense = np.linalg.inv(J.T @ J) * sigma2
    keep = [0, 1, 2, 3, 5, 6, 7, 8, 9] + list(range(10, 10 + 6 * len(views.object_points)))  # skew is fixed
    ours = res.covariance.dense()[np.ix_(keep, keep)]
    scale = np.sqrt(np.outer(np.diag(dense), np.diag(dense)))
    np.testing.assert_allclose(ours / scale, dense / scale, atol=1e-4)
    assert not res.covariance.dense()[4].any()
    # and OpenCV computes the same numbers
    _, _, _, sd_cv, _ = _cv2(views, {})
    np.testing.assert_allclose([res.stddev[n] for n in names], sd_cv[:9], rtol=0.02)
