"""The degeneracy gallery: every case produces the failure it names, and the explanation names the direction.

Each case is seeded (seed 0) oracle corners, so the outcomes are fixed; the
thresholds say what "the failure" is, with a margin from the noise:

- a refusal: zhang raises the named CalibrationError reason;
- a silent failure: a calibrator returns, its reported RMS is at most twice
  the injected noise (the RMS of N(0, sigma) residuals is sigma times
  sqrt(1 - n_params / 2N) < sigma, so 2 sigma is generous), and its error is
  large: a focal length off by more than 3 percent, or a projection error at
  the image's edges above 20 times the reported RMS. On a well-posed set-up
  of the same camera and noise the focal error is about 0.15 percent and the
  projection error below 4 times the RMS (the smooth_bias case's first row,
  checked below), so these are failures, not bad luck.

noise_growing renders (it needs Mitsuba's llvm variant, and skips saying so
without it); its thresholds come from seeds 0-5 (see its test).
"""

from __future__ import annotations

import pytest

from benchmarks.cli import main
from benchmarks.lessons import degenerate
from benchmarks.lessons.degenerate import CASES, RENDERED, explain_case, get_case

FAST = ("zhang", "opencv")  # mrcal (a subprocess, ~10 s a case) is exercised once below


@pytest.fixture(scope="module")
def outcomes():
    return {}


def _case(outcomes, name):
    if name not in outcomes:
        outcomes[name] = explain_case(name, seed=0, methods=FAST)
    return outcomes[name]


def _names_explanation(out, case):
    named = {"null": out["unobservable"], "edge": out["edge_names"], "bias": out.get("bias_names", [])}[case.explained_by]
    assert set(named) & set(case.unobservable), (named, case.unobservable)


def _silent(r, sigma):
    assert r["status"] == "ok"
    assert r["rms_px"] <= 2 * sigma
    assert abs(r["fx_rel_pct"]) > 3 or r["edge_rms_px"] > 20 * r["rms_px"], r


def test_one_view(outcomes):
    out = _case(outcomes, "one_view")
    assert out["results"]["zhang"]["status"] == "refused" and out["results"]["zhang"]["reason"] == "too_few_views"
    assert out["V"]["rank"] == 2 and out["V"]["cols"] == 5  # 2 equations for 4 ratios of b
    assert out["V"]["weakest_singular_value"] < 1e-12
    assert out["J"]["schur_null_dim"] == 2  # one homography: 8 numbers for 6 pose + 4 intrinsics
    _names_explanation(out, get_case("one_view"))


def test_two_views_with_skew(outcomes):
    out = _case(outcomes, "two_views_skew")
    assert out["results"]["zhang"]["reason"] == "too_few_views"
    assert out["results"]["opencv"]["status"] == "refused"  # OpenCV has no skew
    assert out["V"]["rank"] == 4 and out["V"]["cols"] == 6  # 4 equations for 5 ratios
    assert out["J"]["schur_null_dim"] == 1
    _names_explanation(out, get_case("two_views_skew"))


def test_fronto_parallel_zhang_refuses_opencv_is_silently_wrong(outcomes):
    out = _case(outcomes, "fronto_parallel")
    case = get_case("fronto_parallel")
    assert out["results"]["zhang"]["reason"] in ("degenerate_views", "not_positive_definite")
    _silent(out["results"]["opencv"], case.sigma_px)
    assert abs(out["results"]["opencv"]["fx_rel_pct"]) > 3
    # nearly parallel (past the refusal threshold): zhang returns too, the focal length off by percent
    _silent(out["nearly"]["zhang"], case.sigma_px)
    assert abs(out["nearly"]["zhang"]["fx_rel_pct"]) > 3
    _names_explanation(out, case)


def test_one_axis_focal_lengths_trade(outcomes):
    out = _case(outcomes, "one_axis")
    case = get_case("one_axis")
    assert out["V"]["rank"] == out["V"]["cols"] - 2  # one more null direction than b itself
    assert out["V"]["residual_of_truth"] < 1e-12 and out["V"]["weakest_singular_value"] < 1e-9
    assert out["J"]["schur_null_dim"] == 1
    _silent(out["results"]["zhang"], case.sigma_px)
    _names_explanation(out, case)
    assert set(out["unobservable"]) == {"fx", "fy"}


def test_centre_only_distortion_extrapolates_badly(outcomes):
    out = _case(outcomes, "centre_only")
    case = get_case("centre_only")
    r = out["results"]["zhang"]
    _silent(r, case.sigma_px)
    assert r["edge_rms_px"] > 20 * r["rms_px"]
    _names_explanation(out, case)


def test_far_small_board(outcomes):
    out = _case(outcomes, "far_small")
    case = get_case("far_small")
    _silent(out["results"]["zhang"], case.sigma_px)
    assert abs(out["results"]["zhang"]["fx_rel_pct"]) > 3
    _names_explanation(out, case)


def test_smooth_bias(outcomes):
    out = _case(outcomes, "smooth_bias")
    case = get_case("smooth_bias")
    rows = {(r["sigma_px"], r["bias_px"]): r for r in out["sweep"]}
    assert out["V"]["weakest_singular_value"] > 0.1  # well posed: b stands apart from every other direction
    base = rows[(0.1, 0.0)]
    # the well-posed reference of the module docstring
    assert abs(base["fx_rel_pct"]) < 0.5 and base["proj_rms_px"] < 4 * base["rms_px"]
    # white noise: error and RMS grow together (both ~ sigma)
    assert rows[(1.0, 0.0)]["rms_px"] > 5 * base["rms_px"]
    # a smooth bias: the error grows several-fold, the reported RMS moves by under 2 percent
    big = rows[(0.1, 2.0)]
    assert big["proj_rms_px"] > 4 * base["proj_rms_px"]
    assert big["rms_px"] == pytest.approx(base["rms_px"], rel=0.02)
    assert out["bias_absorbed"] > 0.99
    _names_explanation(out, case)


def test_noise_growing(variant_llvm):
    """Rendered blur: the error grows by pixels, the reported RMS by tenths of a pixel, and stays far below it.

    Measured with seeds 0-5 (zhang, full model; first and most blurred set): the reported RMS grows by
    0.10-0.23 px, the projection error by 0.5-7.1 px (3.4 to 37 times more; seed 4 is the weakest draw),
    the projection error at the largest blur is 6.3-33 times the reported RMS, fx is off by +0.15 to +1.6
    percent, and 0.32-0.49 of the detector's error lies in the span of J (white noise: 0.06). The renders
    are deterministic (seeded poses, noise and samplers), so seed 0 gives the same numbers every run; the
    thresholds below sit under the worst of the six seeds, so they test the claim, not one draw's luck.
    """
    out = explain_case("noise_growing", seed=0, methods=FAST)
    case = get_case("noise_growing")
    rows = out["blur_sweep"]
    first, last = rows[0], rows[-1]
    assert [r["aperture_m"] for r in rows] == list(degenerate.BLUR_APERTURES_M)
    assert all(r["status"] == "ok" for r in rows) and last["views"] >= 8
    # the error is there: the blur biases the detector, and the calibration with it
    assert last["det_rms_px"] > 2 * first["det_rms_px"]
    assert last["fx_rel_pct"] > 0.1
    # ... and the reported RMS does not show it: sub-pixel, growing by a fraction of what the error grows
    assert last["rms_px"] < 0.5
    b = out["blur_summary"]
    assert b["proj_delta_px"] > 3 * b["rms_delta_px"] and b["proj_delta_px"] > 0.4
    assert last["proj_rms_px"] > 5 * last["rms_px"]
    # why: the detector's error is smooth across each board, far more of it in the span of J than for noise
    assert all(r["absorbed"] > 3 * r["absorbed_random"] for r in rows)
    assert out["results"]["zhang"]["status"] == out["results"]["opencv"]["status"] == "ok"
    assert abs(out["results"]["opencv"]["fx_rel_pct"] - last["fx_rel_pct"]) < 0.1  # the same failure, not zhang's
    _names_explanation(out, case)
    text = degenerate.render(out, "en")
    assert "noise_growing" in text and f"{last['rms_px']:.4g}" in text


def test_every_case_is_tested():
    tested = {n[len("test_"):] for n in globals() if n.startswith("test_")}
    assert len(CASES) == 8 and RENDERED == ("noise_growing",) and all(get_case(c).expect in ("refusal", "silent") for c in CASES)
    assert len([t for t in tested if t not in ("every_case_is_tested", "cli_lists_and_explains", "mrcal_runs_or_says_why",
                                                 "study_runs_the_cases", "cell_model_validation_and_planes_at_two_views",
                                                 "gallery_text_same_numbers_in_both_languages")]) == len(CASES)


def test_cli_lists_and_explains(capsys):
    assert main(["explain", "--degenerate"]) == 0
    listing = capsys.readouterr().out
    assert all(c in listing for c in CASES)
    assert main(["explain", "--degenerate", "two_views_skew", "--lang", "zh"]) == 0
    zh = capsys.readouterr().out
    assert "拒绝" in zh and "不可观" in zh
    assert main(["explain", "--degenerate", "nope"]) == 2
    assert "one_view" in capsys.readouterr().err
    assert main(["explain", "--degenerate", "one_view", "-o", "somewhere"]) == 2
    assert "--json" in capsys.readouterr().err


def test_mrcal_runs_or_says_why():
    from calib.calibrators.registry import available_methods

    out = explain_case("fronto_parallel", seed=0, methods=("mrcal",))
    r = out["results"]["mrcal"]
    status = available_methods().get("mrcal")
    if status is not True:
        assert r["status"] == "unavailable" and r["reason"]
    else:
        _silent(r, get_case("fronto_parallel").sigma_px)


def test_study_runs_the_cases():
    """degeneracy.toml: the cases as a study, each with the case's model (per-cell overrides)."""
    from benchmarks.study import load_study

    study = load_study("degeneracy")
    cells = study.cells()
    assert [c["case"] for c in cells] == [c for c in CASES if c not in RENDERED]
    for cell in cells:
        assert study.model_for(cell) == {**study.model, **get_case(cell["case"]).model}, cell
    planes = load_study("zhang1999_planes")
    for cell in planes.cells():
        assert planes.model_for(cell)["skew"] is (cell["views"] != 2)
    trials = [t for t in study.trial_list() if t.index == 0]
    from benchmarks.trial import prepare

    truth, obs = prepare(trials[0], None)
    assert len(truth.views) == 1 and degenerate.get_case(trials[0].factors["case"]).name == "one_view"


def test_cell_model_validation_and_planes_at_two_views():
    from benchmarks.study import StudyError, load_study, parse_study
    from benchmarks.trial import calibrate_all, prepare

    base = {"name": "x", "truth": "zhang1999", "model": {"skew": True, "radial": 0, "tangential": False},
            "factors": {"views": [2, 3]}}
    for bad in ([{"when": {"views": 7}, "model": {"skew": False}}],     # matches no cell
                [{"when": {"views": 2}, "model": {"skew": 0}}],         # wrong type
                [{"when": {"views": 2}}],                               # no model
                {"when": {"views": 2}, "model": {}}):                   # not an array of tables
        with pytest.raises(StudyError, match="cell_model"):
            parse_study({**base, "cell_model": bad})
    study = load_study("zhang1999_planes")
    trial = next(t for t in study.trial_list() if t.factors["views"] == 2 and t.index == 0)
    assert trial.model["skew"] is False
    truth, obs = prepare(trial, None)
    scores, _ = calibrate_all(trial, truth, obs)
    assert scores["zhang"]["status"] == "ok", scores["zhang"]["error"]


def test_gallery_text_same_numbers_in_both_languages(outcomes):
    import re

    out = _case(outcomes, "smooth_bias")
    en, zh = degenerate.render(out, "en"), degenerate.render(out, "zh")
    num = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
    assert en != zh and num.findall(en) == num.findall(zh)
