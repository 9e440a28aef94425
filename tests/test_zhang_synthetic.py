"""calib.zhang on synthetic views: exact recovery without noise, optimality, stopping, stages.

Tolerances: without noise the only error is floating-point rounding
(~1e-13 px on the corners), so every parameter must come back to 1e-8
relative, five orders of magnitude above rounding and far below any
modelling error a bug would cause.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib.zhang import calibrate
from scenes.camera import Camera, project
from scenes.rotation import rotation_angle_deg, rvec_to_matrix
from synthetic import make_views

BASE = Camera((1280, 960), 1000.0, 1005.0, 645.3, 478.9, 0.0, (-0.25, 0.08, 1e-3, -5e-4, -0.01))

#: (model options, the true camera that the model can represent exactly)
MODELS = [
    ({}, BASE),
    ({"skew": True}, dataclasses.replace(BASE, skew=2.5)),
    ({"radial": 0}, dataclasses.replace(BASE, dist=(0.0, 0.0, 1e-3, -5e-4, 0.0))),
    ({"radial": 1}, dataclasses.replace(BASE, dist=(-0.25, 0.0, 1e-3, -5e-4, 0.0))),
    ({"radial": 2}, dataclasses.replace(BASE, dist=(-0.25, 0.08, 1e-3, -5e-4, 0.0))),
    ({"tangential": False}, dataclasses.replace(BASE, dist=(-0.25, 0.08, 0.0, 0.0, -0.01))),
    ({"fix_aspect": True}, dataclasses.replace(BASE, fy=1000.0)),
    ({"fix_principal_point": True}, dataclasses.replace(BASE, cx=639.5, cy=479.5)),
    ({"skew": True, "radial": 2, "tangential": False},  # Zhang's own model
     dataclasses.replace(BASE, skew=-1.5, dist=(-0.25, 0.08, 0.0, 0.0, 0.0))),
    ({"fix_aspect": True, "fix_principal_point": True, "radial": 2},
     dataclasses.replace(BASE, fy=1000.0, cx=639.5, cy=479.5, dist=(-0.25, 0.08, 1e-3, -5e-4, 0.0))),
]


def _ids(m):
    return ",".join(f"{k}={v}" for k, v in m[0].items()) or "default"


def cost(result, views) -> float:
    """Sum of squared reprojection errors (px^2), with the project's own projection (not calib.zhang's)."""
    return sum(
        float(np.sum((project(o, r, t, result.camera) - p) ** 2))
        for o, p, r, t in zip(views.object_points, views.image_points, result.rvecs, result.tvecs)
    )


@pytest.mark.parametrize("options,camera", MODELS, ids=[_ids(m) for m in MODELS])
def test_noise_free_recovery(options, camera):
    views = make_views(8, camera=camera, seed=11)
    res = calibrate(views.object_points, views.image_points, views.image_size, **options)
    assert res.converged, res.message
    assert res.method == "zhang"
    est = res.camera
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(est, name) == pytest.approx(getattr(camera, name), rel=1e-8), name
    # skew: relative to its true value when estimated, exactly 0 when not.
    if options.get("skew"):
        assert est.skew == pytest.approx(camera.skew, rel=1e-8)
    else:
        assert est.skew == 0.0
    for name, e, t in zip(("k1", "k2", "p1", "p2", "k3"), est.dist, camera.dist):
        if t == 0.0:
            assert e == 0.0, f"{name} is not in the model, so it must stay exactly 0"
        else:
            assert e == pytest.approx(t, rel=1e-8), name
    for r_est, t_est, r_true, t_true in zip(res.rvecs, res.tvecs, views.rvecs, views.tvecs):
        # 1e-8 relative on the angle of rotations of ~0.5 rad, in degrees
        assert rotation_angle_deg(rvec_to_matrix(r_est), rvec_to_matrix(r_true)) < 1e-8 * 30.0
        np.testing.assert_allclose(t_est, t_true, rtol=1e-8, atol=1e-8 * np.linalg.norm(t_true))
    assert res.rms < 1e-9


def test_result_fields_and_stages():
    views = make_views(6, noise_px=0.2, seed=3)
    res = calibrate(views.object_points, views.image_points, views.image_size, view_names=[f"img{i}" for i in range(6)])
    assert res.view_names == [f"img{i}" for i in range(6)]
    assert len(res.rvecs) == len(res.tvecs) == len(res.per_view_rms) == 6
    # OpenCV's RMS definition: sqrt(sum |e|^2 / N_points), checked against an independent projection.
    n_points = sum(len(p) for p in views.image_points)
    assert res.rms == pytest.approx(np.sqrt(cost(res, views) / n_points), rel=1e-12)
    per_view = [np.sqrt(np.mean(np.sum((project(o, r, t, res.camera) - p) ** 2, axis=1)))
                for o, p, r, t in zip(views.object_points, views.image_points, res.rvecs, res.tvecs)]
    np.testing.assert_allclose(res.per_view_rms, per_view, rtol=1e-12)
    assert res.iterations == len(res.cost_history) - 1
    assert all(b <= a for a, b in zip(res.cost_history, res.cost_history[1:])), "LM never accepts a worse step"
    assert res.cost_history[-1] == pytest.approx(res.rms**2 * n_points, rel=1e-12)
    st = res.stages
    assert len(st["homographies"]) == 6 and st["homographies"][0].shape == (3, 3)
    assert st["K_closed_form"].shape == (3, 3) and st["dist_initial"].shape == (5,)
    assert st["pose_stddev"].shape == (6, 6)
    assert set(res.stddev) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}
    # the closed form (no distortion) is already within a few percent of the truth for this lens
    assert st["K_closed_form"][0, 0] == pytest.approx(views.camera.fx, rel=0.1)


def test_optimality_nudging_each_parameter_raises_the_cost():
    """Prove optimality, not closeness: any single-parameter nudge (either sign) raises the cost."""
    views = make_views(8, noise_px=0.3, seed=5)
    res = calibrate(views.object_points, views.image_points, views.image_size, skew=True)
    F0 = cost(res, views)
    assert F0 == pytest.approx(res.rms**2 * sum(len(p) for p in views.image_points), rel=1e-10)
    # Nudges of 1% of a standard deviation: the cost rises by ~1e-4 sigma^2 ~ 1e-5 px^2 (above
    # rounding, 1e-14 F0) if the gradient is zero; a gradient would make one side fall.
    for name, sd in res.stddev.items():
        for sign in (-1.0, 1.0):
            if name in ("k1", "k2", "p1", "p2", "k3"):
                dist = list(res.camera.dist)
                dist[("k1", "k2", "p1", "p2", "k3").index(name)] += sign * 0.01 * sd
                cam = dataclasses.replace(res.camera, dist=tuple(dist))
            else:
                cam = dataclasses.replace(res.camera, **{name: getattr(res.camera, name) + sign * 0.01 * sd})
            nudged = dataclasses.replace(res, camera=cam)
            assert cost(nudged, views) > F0, f"cost does not rise when {name} moves by {sign * 0.01 * sd:g}"
    for v in range(len(res.rvecs)):
        for k in range(6):
            for sign in (-1.0, 1.0):
                rv = [r.copy() for r in res.rvecs]
                tv = [t.copy() for t in res.tvecs]
                h = sign * 0.01 * res.stages["pose_stddev"][v, k]
                (rv[v] if k < 3 else tv[v])[k % 3] += h
                nudged = dataclasses.replace(res, rvecs=rv, tvecs=tv)
                assert cost(nudged, views) > F0, f"view {v} pose parameter {k}"


def test_lm_that_cannot_converge_says_so():
    views = make_views(8, noise_px=0.2, seed=2)
    res = calibrate(views.object_points, views.image_points, views.image_size, max_iter=1)
    assert not res.converged
    assert res.iterations == 1
    assert "max_iter = 1" in res.message
    full = calibrate(views.object_points, views.image_points, views.image_size)
    assert full.converged and full.iterations > 1
    assert full.rms < res.rms


def test_stopping_rule_is_reported():
    views = make_views(8, noise_px=0.2, seed=4)
    res = calibrate(views.object_points, views.image_points, views.image_size)
    assert res.converged
    assert any(rule in res.message for rule in ("cost:", "step:", "gradient:"))


def test_partial_views_with_different_point_counts():
    """Views with different numbers of points (padded internally) give the exact answer without noise."""
    views = make_views(6, seed=8)
    rng = np.random.default_rng(1)
    obj, img = [], []
    for o, p in zip(views.object_points, views.image_points):
        keep = np.sort(rng.choice(len(o), size=rng.integers(20, len(o) + 1), replace=False))
        obj.append(o[keep])
        img.append(p[keep])
    res = calibrate(obj, img, views.image_size)
    assert res.converged
    assert res.camera.fx == pytest.approx(views.camera.fx, rel=1e-8)
    np.testing.assert_allclose(res.dist, views.camera.dist_array, rtol=1e-7, atol=1e-10)
    assert res.per_view_rms.shape == (6,)


def test_two_dimensional_object_points_and_opencv_layout_accepted():
    views = make_views(5, seed=9)
    obj2 = [o[:, :2] for o in views.object_points]
    img3 = [p[:, None, :] for p in views.image_points]  # OpenCV's (N, 1, 2)
    a = calibrate(obj2, img3, views.image_size)
    b = calibrate(views.object_points, views.image_points, views.image_size)
    np.testing.assert_allclose(a.K, b.K, rtol=1e-12)


def test_chunked_evaluation_gives_the_same_answer(monkeypatch):
    """Views are evaluated in cache-sized chunks; chunks of one view (and padded views) change nothing."""
    import sys

    views = make_views(5, noise_px=0.2, seed=12)
    obj = [o[: 70 - 7 * i] for i, o in enumerate(views.object_points)]  # different counts: padding
    img = [p[: 70 - 7 * i] for i, p in enumerate(views.image_points)]
    whole = calibrate(obj, img, views.image_size)
    monkeypatch.setattr(sys.modules["calib.zhang.problem"], "CHUNK_POINTS", 1)
    chunked = calibrate(obj, img, views.image_size)
    np.testing.assert_allclose(chunked.K, whole.K, rtol=1e-10)
    np.testing.assert_allclose(chunked.dist, whole.dist, rtol=1e-8, atol=1e-12)
    assert chunked.stddev == pytest.approx(whole.stddev, rel=1e-8)
    assert chunked.rms == pytest.approx(whole.rms, rel=1e-12)
