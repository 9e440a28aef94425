"""``calibrate --board-warp``: mrcal's bow as two more columns of Zhang's LM (calib.zhang.board_warp)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.cli import main
from calib.zhang import calibrate
from calib.zhang.board_warp import WarpedProblem
from calib.zhang.inputs import pack_views
from calib.zhang.problem import ParameterMap
from calib.model import Model
from scenes.spec import load_spec, parse_spec
from scenes.truth import make_ground_truth

SIGMA_PX = 0.1


def warped_truth(x_m=0.001, y_m=0.0, views=15):
    d = load_spec().to_dict()
    d["target"]["warp"] = {"model": "mrcal", "x_m": x_m, "y_m": y_m}
    d["poses"]["views"] = views
    spec = parse_spec(d)
    return spec, make_ground_truth(spec)


@pytest.mark.parametrize("fix_aspect", [False, True])
def test_jacobian_matches_central_differences(fix_aspect):
    spec, gt = warped_truth(0.002, -0.001, views=4)
    rng = np.random.default_rng(5)
    views = pack_views([v.object_points for v in gt.views], [v.image_points for v in gt.views], spec.camera.image_size)
    params = ParameterMap(Model(fix_aspect=fix_aspect), aspect_ratio=1.0)
    problem = WarpedProblem(views, params)
    g = np.concatenate([params.free(spec.camera.to_vector()) * (1 + 1e-3 * rng.normal(size=len(params.names))),
                        [0.0015, -0.0005]])
    poses = np.array([np.concatenate([v.rvec, v.tvec]) for v in gt.views]) + 1e-3 * rng.normal(size=(4, 6))
    check_warp_jacobian(problem, g, poses)


def test_board_warp_recovers_a_1mm_bow_and_an_unbiased_fx():
    """A 1 mm bow, oracle corners with 0.1 px noise, 15 views, 5 noise draws.

    With the warp fitted: the bow within 10 % (its reported std is about 1 % of it, so 10 %
    is ten stds: a real error, not noise, would be needed to fail) and fx within 3 reported
    stds. Without it: fx is biased by about 10 stds (20 px) in every draw, so "more than
    4 stds" separates the two fits whatever the noise.
    """
    spec, gt = warped_truth(0.001, 0.0)
    obj = [v.object_points for v in gt.views]
    fx_true = spec.camera.fx
    for seed in range(5):
        rng = np.random.default_rng(seed)
        img = [v.image_points + rng.normal(0, SIGMA_PX, v.image_points.shape) for v in gt.views]
        warp = calibrate(obj, img, spec.camera.image_size, board_warp=True)
        flat = calibrate(obj, img, spec.camera.image_size)
        w = warp.board_warp["board_warp_m"]
        assert abs(w[0] - 0.001) < 1e-4, w
        assert abs(w[1]) < 3 * warp.board_warp["board_warp_stddev_m"][1] + 1e-5, w
        assert abs(warp.camera.fx - fx_true) < 3 * warp.stddev["fx"]
        assert abs(flat.camera.fx - fx_true) > 4 * flat.stddev["fx"]
        assert warp.rms < flat.rms
        cov = np.asarray(warp.board_warp["board_warp_covariance_m2"])
        np.testing.assert_allclose(np.sqrt(np.diag(cov)), warp.board_warp["board_warp_stddev_m"])


def test_flat_board_fit_unchanged_and_warp_zero_on_flat_data():
    spec = load_spec()
    gt = make_ground_truth(spec)
    rng = np.random.default_rng(1)
    obj = [v.object_points for v in gt.views]
    img = [v.image_points + rng.normal(0, SIGMA_PX, v.image_points.shape) for v in gt.views]
    warp = calibrate(obj, img, spec.camera.image_size, board_warp=True)
    sd = warp.board_warp["board_warp_stddev_m"]
    assert np.all(np.abs(warp.board_warp["board_warp_m"]) < 4 * sd)
    assert calibrate(obj, img, spec.camera.image_size).board_warp is None


def test_cli_result_file_score_and_mrcal_reference(tmp_path, capsys):
    """The result file carries board_warp_m; score reports the board's error; mrcal's own warp agrees."""
    from calib.calibrators.mrcal.client import is_available

    from calib.observations import Observations, ViewObservation, write_observations

    spec, gt = warped_truth(0.001, 0.0005, views=10)
    rng = np.random.default_rng(2)
    obs = Observations(spec.camera.image_size, "oracle", [
        ViewObservation(v.name, v.object_points, v.image_points + rng.normal(0, SIGMA_PX, v.image_points.shape))
        for v in gt.views])
    write_observations(tmp_path / "obs.json", obs)
    assert main(["calibrate", str(tmp_path / "obs.json"), "--board-warp", "-o", str(tmp_path / "z.json")]) == 0
    res = json.loads((tmp_path / "z.json").read_text())
    assert res["model"]["board_warp"] is True
    w, sd = np.array(res["board_warp_m"]), np.array(res["board_warp_stddev_m"])
    assert np.all(np.abs(w - [0.001, 0.0005]) < 4 * sd)
    assert main(["calibrate", str(tmp_path / "obs.json"), "--method", "opencv", "--board-warp"]) == 2
    assert "board_warp" in capsys.readouterr().err
    ok, why = is_available()
    if not ok:
        pytest.skip(f"mrcal's reference warp needs Debian's mrcal: {why}")
    assert main(["calibrate", str(tmp_path / "obs.json"), "--method", "mrcal", "--board-warp", "-o",
                 str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    # the same least-squares problem: the same optimum, to far below the noise (std ~1e-5 m)
    np.testing.assert_allclose(m["board_warp_m"], w, atol=1e-8)


def test_score_reports_the_boards_error_and_explain_states_the_two_columns(capsys):
    from benchmarks.score import score_calibration
    from benchmarks.table import comparison_table

    spec, gt = warped_truth(0.001, 0.0005, views=10)
    rng = np.random.default_rng(4)
    obj = [v.object_points for v in gt.views]
    img = [v.image_points + rng.normal(0, SIGMA_PX, v.image_points.shape) for v in gt.views]
    names = [v.name for v in gt.views]
    warp = calibrate(obj, img, spec.camera.image_size, board_warp=True, view_names=names)
    flat = calibrate(obj, img, spec.camera.image_size, view_names=names)
    s = score_calibration(warp, gt)
    sd = warp.board_warp["board_warp_stddev_m"]
    assert s["board_warp_x_err_m"] == pytest.approx(warp.board_warp["board_warp_m"][0] - 0.001)
    assert abs(s["board_warp_x_z"]) < 4 and abs(s["board_warp_y_z"]) < 4
    assert s["board_warp_x_err_m"] / sd[0] == pytest.approx(s["board_warp_x_z"])
    # the warp result's own board reproduces the true corners; the flat one's cannot
    assert s["rms_true_px"] < 0.1 < score_calibration(flat, gt)["rms_true_px"]
    assert "board_warp_x_m" not in score_calibration(flat, gt)
    text = comparison_table(gt.camera, [{"method": "zhang", "status": "ok", "camera": warp.camera, "scores": s}])
    assert "board warp x [mm]" in text and "error / reported std" in text

    from benchmarks.lessons.walk import walk
    from benchmarks.lessons.text import sections, render

    walked = walk(obj, img, spec.camera.image_size, {"board_warp": True}, view_names=names)
    assert walked["stages"]["refined"]["board_warp_m"] == pytest.approx(list(warp.board_warp["board_warp_m"]))
    for lang, word in (("en", "adds two columns to the Jacobian"), ("zh", "为雅可比矩阵增加两列")):
        assert word in render(sections(walked, lang))


@pytest.mark.parametrize("field, value", [("board_warp_m", [0.001]), ("board_warp_stddev_m", [1e-5, float("nan")]),
                                          ("board_warp_covariance_m2", [[1.0, 0.0]]), ("board_warp_m", "bowed")])
def test_a_result_files_board_warp_is_validated(field, value):
    from calib.result import CalibrationFileError, CalibrationResult

    spec, gt = warped_truth(views=4)
    res = calibrate([v.object_points for v in gt.views], [v.image_points for v in gt.views], spec.camera.image_size,
                    board_warp=True)
    obj = res.to_json()
    back = CalibrationResult.from_json(json.loads(json.dumps(obj)))
    np.testing.assert_allclose(back.board_warp["board_warp_m"], res.board_warp["board_warp_m"])
    obj[field] = value
    with pytest.raises(CalibrationFileError, match=field):
        CalibrationResult.from_json(obj, where="r.json")


def check_warp_jacobian(problem, g, poses):
    """``problem.jacobian`` against central differences of itself, in ``g`` (intrinsics + warp) and the poses."""
    _, Jg, Jp = problem.jacobian(g, poses)
    # central differences, steps scaled to each parameter: truncation O(h^2) and round-off O(eps / h)
    # both stay near 1e-8 relative, far below the tolerance (a wrong term is off by O(1))
    for k in range(len(g)):
        h = 1e-5 * max(abs(g[k]), 1e-3)
        up, dn = g.copy(), g.copy()
        up[k] += h
        dn[k] -= h
        fd = (problem.jacobian(up, poses)[0] - problem.jacobian(dn, poses)[0]) / (2 * h)
        np.testing.assert_allclose(Jg[:, k], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
    for k in range(6):
        h = 1e-7
        up, dn = poses.copy(), poses.copy()
        up[:, k] += h
        dn[:, k] -= h
        fd = (problem.jacobian(g, up)[0] - problem.jacobian(g, dn)[0]) / (2 * h)
        np.testing.assert_allclose(Jp[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
