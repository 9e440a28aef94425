"""The bias of circle centres: the analytic ellipse centre against an independent numerical centroid."""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes.camera import Camera, project
from scenes.circle_bias import image_centroid_px, perspective_bias_px

PINHOLE = Camera((800, 600), 625.0, 621.0, 400.6, 298.7, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0))
CENTRES = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.05, 0.1, 0.0], [0.2, 0.125, 0.0]])
POSES = [
    (np.array([0.6, -0.3, 0.1]), np.array([-0.08, -0.05, 0.35])),
    (np.array([-0.2, 0.7, -0.4]), np.array([-0.1, -0.06, 0.45])),
    (np.array([0.05, 0.02, 0.0]), np.array([-0.1, -0.06, 0.3])),
]


def test_analytic_ellipse_centre_is_the_image_centroid_under_a_pinhole():
    """Conic algebra and the polygon centroid of 4000 projected rim points agree to 1e-6 px.

    The polygon's centroid error is O((2 pi / n)^2) of the bias (< 3e-6 relative
    at n = 4000, bias < 1 px): the two independent computations must agree far
    below the ~0.01-0.3 px the bias is.
    """
    for rvec, tvec in POSES:
        for r in (0.0075, 0.0125):
            analytic = perspective_bias_px(PINHOLE, rvec, tvec, CENTRES, r)
            numeric = image_centroid_px(PINHOLE, rvec, tvec, CENTRES, r, n=4000) - project(CENTRES, rvec, tvec, PINHOLE)
            np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    big = perspective_bias_px(PINHOLE, *POSES[0], CENTRES, 0.0125)
    assert np.abs(big).max() > 0.05  # a real effect at 35 degrees of tilt


def test_bias_vanishes_fronto_parallel_and_grows_with_the_square_of_the_radius():
    rvec, tvec = np.zeros(3), np.array([-0.1, -0.06, 0.4])
    assert np.abs(perspective_bias_px(PINHOLE, rvec, tvec, CENTRES, 0.01)).max() < 1e-9  # a similarity: no bias
    rvec, tvec = POSES[0]
    b1 = np.linalg.norm(perspective_bias_px(PINHOLE, rvec, tvec, CENTRES, 0.002), axis=1)
    b2 = np.linalg.norm(perspective_bias_px(PINHOLE, rvec, tvec, CENTRES, 0.004), axis=1)
    np.testing.assert_allclose(b2 / b1, 4.0, rtol=1e-3)  # the known r^2 law (Heikkila 2000)


def test_distortion_adds_to_the_centroid_bias():
    """With the default lens the centroid moves beyond the perspective bias; with a tiny radius both vanish."""
    lens = dataclasses.replace(PINHOLE, dist=(-0.25, 0.08, 6e-4, -4e-4, -0.01))
    rvec, tvec = POSES[0]
    persp = perspective_bias_px(lens, rvec, tvec, CENTRES, 0.0125)
    centroid = image_centroid_px(lens, rvec, tvec, CENTRES, 0.0125) - project(CENTRES, rvec, tvec, lens)
    assert np.abs(centroid - persp).max() > 0.01
    tiny = image_centroid_px(lens, rvec, tvec, CENTRES, 1e-4) - project(CENTRES, rvec, tvec, lens)
    assert np.abs(tiny).max() < 1e-4


def test_trial_metrics_only_for_circle_grids():
    from benchmarks.circle_bias import circle_bias_metrics
    from calib.detection.detect import oracle_observations
    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth

    gt = make_ground_truth(load_spec("circles"))
    obs = oracle_observations(gt, 0.0, np.random.default_rng(0))
    m = circle_bias_metrics(obs, gt)
    assert m["persp_bias_rms_px"] > 0.01 and m["centroid_bias_rms_px"] > 0.01
    np.testing.assert_allclose(m["det_minus_centroid_rms_px"], m["centroid_bias_rms_px"])  # detected = true centres
    # the bias alone moves a noise-free calibration, by an amount of the order of the bias
    assert 1e-4 < abs(m["bias_only_fx_err"]) < 20 and 1e-4 < m["bias_only_proj_rms_px"] < 5, m
    gt_chess = make_ground_truth(load_spec("default"))
    assert circle_bias_metrics(oracle_observations(gt_chess, 0.0, np.random.default_rng(0)), gt_chess) == {}
