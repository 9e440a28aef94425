"""zhang against OpenCV's rational, thin-prism and fisheye calibrations on the same noisy observations."""

import numpy as np
import pytest

from calib.calibrators.opencv import calibrate as opencv_calibrate
from calib.zhang import calibrate
from scenes.camera import Camera, pixel_rays_3d, project_points
from tests.synthetic import covering_views

#: A wide lens (rational / thin prism: a k4 denominator that keeps the corners one-to-one) and a fisheye.
CAMERAS = {
    "rational": Camera((1280, 960), 700.0, 702.0, 641.3, 478.9, 0.0,
                       (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004), "rational"),
    "thin_prism": Camera((1280, 960), 700.0, 702.0, 641.3, 478.9, 0.0,
                         (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004, 0.0015, -0.0004, -0.0011, 0.0003),
                         "thin_prism"),
    "fisheye": Camera((1280, 1024), 420.0, 421.0, 641.2, 509.7, 0.0, (0.03, -0.01, 0.002, -0.0005), "fisheye"),
}


def field_difference_px(cam_true, cam_a, cam_b, grid=(40, 30)):
    """RMS and max pixel distance between two cameras' projections of the true rays through a pixel grid."""
    w, h = cam_true.image_size
    uv = np.stack(np.meshgrid(np.linspace(0, w - 1, grid[0]), np.linspace(0, h - 1, grid[1])), -1).reshape(-1, 2)
    P, ok = pixel_rays_3d(uv, cam_true)
    P = P[ok & (P[:, 2] > 0.05)]
    d = np.linalg.norm(project_points(P, cam_a) - project_points(P, cam_b), axis=1)
    return float(np.sqrt(np.mean(d * d))), float(d.max())


@pytest.mark.parametrize("lens", list(CAMERAS))
def test_zhang_and_opencv_agree_on_the_same_noisy_observations(lens):
    cam = CAMERAS[lens]
    sv = covering_views(cam, per_cell=3, seed=5)
    rng = np.random.default_rng(7)
    noisy = [p + rng.normal(0.0, 0.2, p.shape) for p in sv.image_points]
    ours = calibrate(sv.object_points, noisy, cam.image_size, lens=lens)
    ref = opencv_calibrate(sv.object_points, noisy, cam.image_size, lens=lens)
    assert ours.camera.model == ref.camera.model == lens
    # Both minimise the same reprojection error of the same model on the same points, so they
    # differ only by where each stops: 0.01 px (the acceptance) is far above a converged stop
    # (measured ~1e-7 px pinhole, ~3e-6 px fisheye) and far below what the 0.2 px noise moves the
    # field (measured 0.7 px rational, 3.9 px fisheye), so a different minimum or model fails it.
    rms, worst = field_difference_px(cam, ours.camera, ref.camera)
    assert rms < 0.01 and worst < 0.01, (rms, worst)
    assert ours.rms == pytest.approx(ref.rms, abs=1e-6)


@pytest.mark.parametrize("lens", list(CAMERAS))
def test_zhang_recovers_each_lens_exactly_without_noise(lens):
    """Not a shared wrong answer: without noise the minimum is the truth (to round-off; 1e-6 px is ~1e4 x it)."""
    cam = CAMERAS[lens]
    sv = covering_views(cam, per_cell=2, seed=3)
    ours = calibrate(sv.object_points, sv.image_points, cam.image_size, lens=lens)
    assert ours.rms < 1e-8
    assert field_difference_px(cam, ours.camera, cam)[1] < 1e-6


def test_opencv_refuses_a_fisheye_with_fixed_aspect():
    cam = CAMERAS["fisheye"]
    sv = covering_views(cam, per_cell=1, seed=1)
    with pytest.raises(Exception, match="fix_aspect=true with lens=fisheye is not supported by OpenCV"):
        opencv_calibrate(sv.object_points, sv.image_points, cam.image_size, lens="fisheye", fix_aspect=True)


def test_scores_of_a_fisheye_calibration_and_of_a_mismatched_model():
    """score reads the lens table: a fisheye truth's field covers its whole image; a smaller model is scored by K and field."""
    from benchmarks.score import score_calibration, truth_as_calibration
    from calib.detection.detect import oracle_observations
    from calib.calibrators.registry import calibrate_observations
    from scenes.spec import LIBRARY, load_spec
    from scenes.truth import make_ground_truth

    truth = make_ground_truth(load_spec(LIBRARY / "fisheye.toml").with_overrides(views=12))
    zero = score_calibration(truth_as_calibration(truth), truth)
    assert zero["proj_rms_px"] == 0.0 and zero["k4_err"] == 0.0
    obs = oracle_observations(truth, 0.1, np.random.default_rng(3))
    fe = calibrate_observations("zhang", obs, {"lens": "fisheye"})
    s = score_calibration(fe, truth)
    assert {"k1_err", "k4_err", "proj_std_px"} <= set(s)
    # 0.1 px corner noise, 12 views: the field's error is of the order of the noise, at most a few px at
    # the 90-degree corners where nothing was observed (the extrapolation; proj_std_px says how much)
    assert s["proj_rms_px"] < 5.0 and np.isfinite(s["proj_std_px"])
    bc = calibrate_observations("zhang", obs, {})  # brown_conrady fitted to a fisheye: K and the field only
    m = score_calibration(bc, truth)
    assert "k4_err" not in m and "fx_err" in m and m["proj_rms_px"] > s["proj_rms_px"]


def test_explain_says_which_initialisation_a_fisheye_used():
    from benchmarks.lessons import text
    from benchmarks.lessons.walk import to_json, walk
    from calib.detection.detect import oracle_observations
    from scenes.spec import LIBRARY, load_spec
    from scenes.truth import make_ground_truth

    truth = make_ground_truth(load_spec(LIBRARY / "fisheye.toml").with_overrides(views=6))
    obs = oracle_observations(truth, 0.0, np.random.default_rng(0))
    walked = walk(obs.object_points, obs.image_points, obs.image_size, {"lens": "fisheye"}, view_names=obs.names)
    ini = to_json(walked)["stages"]["initialisation"]
    assert ini["method"].startswith("equidistant initialisation") and ini["equidistant_focal_px"] > 0
    assert walked["stages"]["refined"]["k4"] == pytest.approx(truth.camera.dist[3], abs=1e-9)  # noise-free: exact
    assert "equidistant initialisation" in text.render(text.sections(walked, "en"))
    # and the default lens still walks Zhang's closed form
    plain = walk(obs.object_points, obs.image_points, obs.image_size, {}, view_names=obs.names)
    assert "closed_form" in plain["stages"] and "initialisation" not in plain["stages"]


@pytest.mark.parametrize("lens, lensmodel", [("rational", "LENSMODEL_OPENCV8"), ("thin_prism", "LENSMODEL_OPENCV12")])
def test_mrcal_opencv8_and_12_reach_the_same_minimum(lens, lensmodel):
    from calib.calibrators.mrcal.client import is_available
    from calib.calibrators.registry import calibrate_observations
    from calib.observations import Observations, ViewObservation as View

    ok, why = is_available()
    if not ok:
        pytest.skip(f"mrcal is not available: {why}")
    cam = CAMERAS[lens]
    sv = covering_views(cam, per_cell=3, seed=5)
    rng = np.random.default_rng(7)
    views = [View(f"v{i:02d}", o, p + rng.normal(0.0, 0.2, p.shape))
             for i, (o, p) in enumerate(zip(sv.object_points, sv.image_points))]
    obs = Observations(cam.image_size, "synthetic", views)
    ours = calibrate_observations("zhang", obs, {"lens": lens})
    ref = calibrate_observations("mrcal", obs, {"lens": lens})
    assert ref.camera.model == lens and lensmodel in ref.message
    # the same cost minimised (mrcal without regularisation): the RMS agrees to 1e-5 px (mrcal stops on
    # its own rule), and the fields to 0.01 px, as OpenCV's do
    assert ref.rms == pytest.approx(ours.rms, abs=1e-5)
    assert field_difference_px(cam, ours.camera, ref.camera)[0] < 0.01


def test_score_cli_table_follows_the_lens_table(tmp_path, capsys):
    """zhangbench score on a fisheye dataset: the parameter rows are the fisheye's (k1..k4), not Brown-Conrady's."""
    from benchmarks.cli import main
    from calib.detection.detect import oracle_observations
    from calib.observations import write_observations
    from scenes.spec import LIBRARY, load_spec
    from scenes.truth import make_ground_truth, write_ground_truth

    spec = load_spec(LIBRARY / "fisheye.toml").with_overrides(views=6)
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "spec.toml").write_text(spec.to_toml())
    truth = make_ground_truth(spec)
    write_ground_truth(ds / "ground_truth.json", truth)
    write_observations(tmp_path / "obs.json", oracle_observations(truth, 0.0, np.random.default_rng(0)))
    assert main(["calibrate", str(tmp_path / "obs.json"), "--lens", "fisheye", "-o", str(tmp_path / "cal.json")]) == 0
    capsys.readouterr()
    assert main(["score", str(ds), str(tmp_path / "cal.json")]) == 0
    out = capsys.readouterr().out
    assert "\nk4 " in out and "\np1 " not in out


def test_a_rational_lens_the_closed_form_refuses_starts_from_the_equidistant_initialisation(monkeypatch):
    """When Zhang's closed form refuses the raw points (B not positive definite, as a strong wide lens can make it),
    a rational lens starts from the equidistant initialisation and converges; brown_conrady keeps the refusal."""
    from calib.errors import CalibrationError
    from calib.zhang import pipeline

    cam = CAMERAS["rational"]
    sv = covering_views(cam, per_cell=3, seed=5)
    rng = np.random.default_rng(7)
    noisy = [p + rng.normal(0.0, 0.2, p.shape) for p in sv.image_points]

    def refuse(*args, **kwargs):
        raise CalibrationError("not_positive_definite", "the closed-form B = K^-T K^-1 is not positive definite")

    monkeypatch.setattr(pipeline, "initial_intrinsics", refuse)  # stage 2 refuses (with its fallback)
    with pytest.raises(CalibrationError, match="not positive definite"):
        calibrate(sv.object_points, noisy, cam.image_size)
    res = calibrate(sv.object_points, noisy, cam.image_size, lens="rational")
    assert res.converged and res.stages["initialisation"].startswith("Zhang's closed form refused")
    monkeypatch.undo()
    ref = calibrate(sv.object_points, noisy, cam.image_size, lens="rational")  # the closed form's start
    # the same minimum from either start: the RMS to round-off, the field to far below the noise's effect
    assert res.rms == pytest.approx(ref.rms, abs=1e-9)
    assert field_difference_px(cam, res.camera, ref.camera)[0] < 1e-3
