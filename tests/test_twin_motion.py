"""The twin's rolling-shutter and motion hypothesis (:mod:`benchmarks.twin.motion`) and the per-pose velocities of the spec.

Renders (640 x 480, 8 views, 16 spp): a board moving during a 30 ms rolling-shutter
readout with its own velocity per view (seed 5), the same camera still (seed 5),
and a still twin of other poses (seed 6), the baseline of what 6 parameters per
view take from noise and the detector's own errors.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from benchmarks.twin import motion as MO
from benchmarks.twin.build import twin_spec_dict
from benchmarks.twin.run import Calibrated, detect_and_calibrate, motion_hypothesis, verdict
from renderer.dataset import render_dataset
from scenes.errors import InputError
from scenes.motion import rolling_shutter_points
from scenes.spec import parse_spec
from scenes.truth import make_ground_truth, read_ground_truth

BOARD = (9, 6, 0.025)
FULL_WELL_E, READ_E = 20000.0, 8.0
STILL = {
    "name": "rs", "seed": 5,
    "camera": {"image_size": [640, 480], "fx": 520.0, "fy": 520.0, "cx": 321.3, "cy": 238.2, "skew": 0.0,
               "dist": [-0.2, 0.06, 0.0, 0.0, 0.0]},
    "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, "dark": 0.06, "light": 0.8},
    "poses": {"views": 8}, "render": {"spp": 16},
    "sensor": {"noise": True, "exposure": 1.0, "full_well_e": FULL_WELL_E, "read_noise_e": READ_E, "bits": 8},
    "optics": {"psf_sigma_px": 0.8},
}
READOUT_S = 0.03
#: Up to 0.2 m/s and 1 rad/s: the corners move up to ~15 px over the readout (a hand-held board, a slow webcam).
MOVING = {**STILL, "motion": {"velocity_mps": [[-0.2, 0.2], [-0.2, 0.2], [-0.1, 0.1]],
                              "angular_velocity_radps": [[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]],
                              "rolling_shutter_s": READOUT_S}}


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    root = tmp_path_factory.mktemp("twin_motion")
    out = {}
    for key, spec in (("moving", MOVING), ("still", STILL), ("twin", {**STILL, "seed": 6})):
        render_dataset(parse_spec(spec), root / key, progress=False, exr=False)
        out[key] = (root / key, detect_and_calibrate(root / key / "images", BOARD, "sb", {}))
    return root, out


def _full(cal: Calibrated) -> dict:
    """The still twin's spec of ``cal`` with the renders' own (known) sensor, as the twin would measure it."""
    stats = {"white_y": 0.8, "dark_ratio": 0.06 / 0.8, "noise_a": (READ_E / FULL_WELL_E) ** 2, "noise_b": 1 / FULL_WELL_E,
             "psf_centre_px": 0.8, "psf_corner_px": 0.8, "vignetting": [0.0, 0.0, 0.0], "jpeg_quality": None}
    return twin_spec_dict(cal.result.camera, list(zip(cal.result.rvecs, cal.result.tvecs)), BOARD, stats, spp=16)


def _vs_truth(q_by_view: dict, truth) -> float:
    e = np.concatenate([q_by_view[v.name] - v.image_points for v in truth.views if v.name in q_by_view])
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def test_the_fit_recovers_a_known_rolling_shutter_motion(renders, tmp_path):
    root, r = renders
    folder, real = r["moving"]
    truth = read_ground_truth(folder / "ground_truth.json")
    still, fit, drop = MO.fit_both(real.observations, real.result)
    views = MO._views_of(real.observations, real.result)
    predicted = {v.name: rolling_shutter_points(v.object_points, fit.rvecs[k], fit.tvecs[k],
                                                MO.view_motion(fit.turn_rad[k], fit.shift_m[k]), fit.camera)[0]
                 for k, v in enumerate(views)}
    detected = {v.name: v.image_points for v in views}
    # the dataset's motion matters: a still camera model is off the truth by over twice the detector's own error
    assert _vs_truth({v.name: q for v, q in zip(views, _still_points(still, views))}, truth) > 2 * _vs_truth(detected, truth)
    # the fitted motion predicts the true corners better than the detections it was fitted to (least squares
    # averages the detector's noise over 8 x 54 corners; a wrong motion model could not get under the noise)
    assert _vs_truth(predicted, truth) < _vs_truth(detected, truth)
    # each view's turn and shift over the readout (the identifiable products velocity x readout; the fit's readout
    # is 1/30 s, the truth's 0.03 s, and only the products matter) within 4 sigma of the fit's own covariance
    by_name = {v.name: v for v in truth.views}
    for k, v in enumerate(views):
        m = by_name[v.name].motion
        assert np.all(np.abs(fit.shift_m[k] - np.asarray(m.velocity_mps) * READOUT_S) <= 4 * fit.shift_std_m[k]), v.name
        assert np.all(np.abs(fit.turn_rad[k] - np.asarray(m.angular_velocity_radps) * READOUT_S) <= 4 * fit.turn_std_rad[k])
    # the drop is large: RMS^2 down by far more than noise fitting (6 V / (2 N - P), ~6 %) would give
    assert drop["rms2_drop_fraction"] > 0.5 > 5 * drop["noise_rms2_drop_fraction"]
    h = motion_hypothesis(real, r["twin"][1], {}, _full(real), tmp_path / "m", BOARD, "sb")
    assert h["tested"] and MO.motion_explains(h) and h["excess_rms2_drop_fraction"] > 0.5
    # the twin rendered with the fitted motion, calibrated as still, leaves about what the motion leaves on the
    # "real" images: its RMS^2 is the detector's (~0.085^2 px^2) plus the motion's, which the fit reproduces to
    # ~0.08 px (above); 25 % of an RMS of ~0.25 px covers both
    assert h["twin_rms_px"] == pytest.approx(real.result.rms, rel=0.25)
    assert h["median_motion_effect_px"] > 0.1
    words = verdict(0.25, [{"source": "detector floor", "rms_px": 0.05}, {"source": "+ noise", "rms_px": 0.08}], 0.23,
                    {"twin_detection_rms_px": 0.05}, {"tested": False}, None, h)
    assert "it explains" in words and words.index("look at motion during exposure") > 0


def _still_points(fit: MO.MotionFit, views) -> list:
    from scenes.camera import project  # noqa: PLC0415

    return [project(v.object_points, fit.rvecs[k], fit.tvecs[k], fit.camera) for k, v in enumerate(views)]


def test_a_still_board_is_not_credited_to_motion(renders, tmp_path):
    root, r = renders
    _, real = r["still"]
    still, fit, drop = MO.fit_both(real.observations, real.result)
    # the still refit is zhang's minimum again (the same model, the same observations)
    assert drop["rms_static_px"] == pytest.approx(real.result.rms, rel=1e-6)
    effect = MO.motion_effect_px(still, fit, MO._views_of(real.observations, real.result))
    # ~no motion: with i.i.d. noise, 6 parameters per view move a view's fitted corners by rms sqrt(6 / (2 n)) RMS
    # (0.02 px here); the detector's errors are correlated within a view (its RMS^2 drop is ~3x the i.i.d. one,
    # sqrt(3) in pixels), so twice that
    n = len(real.observations.views[0].image_points)
    assert np.median(effect) < 2 * real.result.rms * np.sqrt(6 / (2 * n))
    h = motion_hypothesis(real, r["twin"][1], {}, _full(real), tmp_path / "m", BOARD, "sb")
    assert h["tested"] and not MO.motion_explains(h), h
    assert h["excess_rms2_drop_fraction"] < MO.EXPLAINS_MARGIN
    assert "ruled out" in MO.describe(h)
    words = verdict(0.3, [{"source": "detector floor", "rms_px": 0.05}, {"source": "+ noise", "rms_px": 0.08}], 0.29,
                    {"twin_detection_rms_px": 0.05}, {"tested": False}, None, h)
    assert "motion during exposure" not in words and "ruled out" in words


def test_pose_list_velocities_replace_the_draw_and_keep_other_hashes():
    spec = copy.deepcopy(STILL)
    spec["poses"] = {"list": [{"rvec": [0.1, -0.2, 0.0], "tvec": [-0.1, -0.06, 0.5]},
                              {"rvec": [-0.1, 0.2, 0.1], "tvec": [-0.1, -0.06, 0.55]}]}
    plain = parse_spec(spec)
    assert "velocity_mps" not in str(plain.to_dict()) and parse_spec(plain.to_dict()).content_hash() == plain.content_hash()
    own = copy.deepcopy(spec)
    own["poses"]["list"][1].update(velocity_mps=[0.05, 0.0, -0.02], angular_velocity_radps=[0.0, 0.3, 0.0])
    with pytest.raises(InputError, match=r"poses.list\[1\] gives its own velocities"):
        parse_spec(own)  # no shutter time: nothing would show the motion
    own["motion"] = {"rolling_shutter_s": READOUT_S, "velocity_mps": [0.01, 0.0, 0.0]}
    moving = parse_spec(own)
    assert parse_spec(moving.to_dict()).content_hash() == moving.content_hash() != plain.content_hash()
    truth = make_ground_truth(moving)
    np.testing.assert_array_equal(truth.views[0].motion.velocity_mps, [0.01, 0.0, 0.0])  # the [motion] draw
    np.testing.assert_array_equal(truth.views[1].motion.velocity_mps, [0.05, 0.0, -0.02])  # its own
    np.testing.assert_array_equal(truth.views[1].motion.angular_velocity_radps, [0.0, 0.3, 0.0])
    still = make_ground_truth(plain).views[1].image_points
    assert np.max(np.abs(truth.views[1].image_points - still)) > 0.5  # the truth follows the view's own motion
    own["poses"]["list"][0]["velocity_mps"] = [0.0, "fast", 0.0]
    with pytest.raises(InputError, match=r"poses.list\[0\].velocity_mps must be 3 finite numbers"):
        parse_spec(own)


def test_common_motion_names_a_component_every_view_shares():
    """A hand-held board's motions scatter about zero; a turn all views share is named (t >= 3 standard errors)."""
    rng = np.random.default_rng(0)
    per_view = [{"velocity_mps": rng.normal(0.0, 0.1, 3).tolist(),
                 "angular_velocity_radps": [*rng.normal(0.0, 0.5, 2), -2.0 + rng.normal(0.0, 0.3)]} for _ in range(12)]
    shared = MO.common_motion(per_view)
    assert [c["component"] for c in shared] == ["angular velocity z"] and shared[0]["mean"] == pytest.approx(-2.0, abs=0.3)
    for v in per_view:
        v["angular_velocity_radps"][2] += 2.0  # the shared turn removed: nothing is named
    assert MO.common_motion(per_view) == []


def test_the_fit_jacobian_is_the_derivative_of_its_residuals(renders):
    """The implicit-function Jacobian against scipy's 3-point differences of the rolling-shutter residuals themselves."""
    from scipy.optimize._numdiff import approx_derivative  # noqa: PLC0415 (scipy's own differences, a test reference)

    from calib.zhang.problem import ParameterMap  # noqa: PLC0415

    _, r = renders
    real = r["moving"][1]
    cam = real.result.camera
    pmap = ParameterMap(real.result.model, aspect_ratio=cam.fx / cam.fy, principal_point=(cam.cx, cam.cy))
    views = MO._views_of(real.observations, real.result)[:3]
    problem = MO._Problem(views, pmap, cam.image_size, moving=True)
    motion = [0.01, -0.02, 0.01, 0.002, 0.001, -0.003]  # a 10-20 mrad turn and a few mm over the readout
    x = np.concatenate([pmap.free(cam.to_vector())] + [np.concatenate([r_, t_, motion])
                                                       for r_, t_ in zip(real.result.rvecs[:3], real.result.tvecs[:3])])
    J, Jn = problem.jac(x), approx_derivative(problem, x, method="3-point")
    # 3-point differences of a Newton fixed point solved to 1e-9 px: ~1e-6 of the largest entry (~1.7e3 px per unit)
    assert np.max(np.abs(J - Jn)) < 1e-5 * np.max(np.abs(Jn))
    assert np.max(np.abs(J[:, -6:] - Jn[:, -6:])) < 1e-5 * np.max(np.abs(Jn[:, -6:]))  # the motion's own columns
