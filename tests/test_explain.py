"""``zhangbench explain``: the stages of calib.zhang on real numbers, in English and Chinese.

Tolerances: on noise-free corners of a distortion-free camera every stage of
Zhang's method is exact up to rounding, so the closed form must equal the
truth to 1e-8 relative (the rounding of a 6 x 6 SVD of entries of order 1 is
about 1e-13; 1e-8 leaves room for the conditioning of V, about 10 here). On
Zhang's own data the refined values must be his published ones to their last
printed digit (as tests/test_zhang_real.py asks of calib.zhang itself).
"""

from __future__ import annotations

import json
import re
import string

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.lessons.messages import CATALOGUE, EN, ZH, placeholders
from benchmarks.lessons.text import render, sections
from benchmarks.lessons.walk import Truth, to_json, walk
from scenes.spec import load_spec, parse_spec
from scenes.truth import make_ground_truth, write_ground_truth


@pytest.fixture(scope="module")
def pinhole_dataset(tmp_path_factory):
    """A dataset folder with only ground_truth.json (no images): a distortion-free camera, 6 views."""
    d = load_spec().to_dict()
    d["camera"]["dist"] = [0.0] * 5
    d["camera"]["image_size"] = [640, 480]
    d["camera"].update(fx=610.0, fy=600.0, cx=321.3, cy=238.7)
    d["poses"]["views"] = 6
    spec = parse_spec(d)
    folder = tmp_path_factory.mktemp("pinhole")
    gt = make_ground_truth(spec)
    write_ground_truth(folder / "ground_truth.json", gt)
    return folder, gt


def _run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_closed_form_on_noise_free_corners_is_the_truth(capsys, pinhole_dataset):
    folder, gt = pinhole_dataset
    doc = _run_json(capsys, ["explain", str(folder), "--detector", "oracle", "--json"])
    assert doc["format"] == "zhangbench.explain/1"
    cf = doc["stages"]["closed_form"]
    cam = gt.camera
    for name in ("fx", "fy", "cx", "cy"):
        assert cf[name] == pytest.approx(getattr(cam, name), rel=1e-8), name
        assert cf["truth"][name] == getattr(cam, name)
    assert cf["skew"] == 0.0  # the model has no skew: the closed form imposes B12 = 0
    # every stage stands beside the truth; the homographies and poses are exact too
    for h in doc["stages"]["homographies"]:
        assert h["error"]["H_rel"] < 1e-9
    for e in doc["stages"]["extrinsics"]:
        assert e["error"]["rotation_deg"] < 1e-7 and e["orthonormality_error"] < 1e-9
    assert set(doc["stages"]) == {"homographies", "closed_form", "extrinsics", "distortion_init", "refined"}
    assert "pipeline_agrees" not in doc  # the stages are the pipeline's record: nothing left to agree
    r = doc["stages"]["refined"]
    assert r["cost_history"][-1] <= r["cost_history"][0]
    assert abs(r["error"]["fx"]) < 1e-6 and r["proj_rms_px"] < 1e-6


def _zhang_obs(tmp_path):
    from calib.observations import Observations, ViewObservation, write_observations
    from real_data import load_zhang1998

    obj, img, size = load_zhang1998()
    obs = Observations(size, "zhang1998", [ViewObservation(f"data{i + 1}", o, p) for i, (o, p) in enumerate(zip(obj, img))])
    path = tmp_path / "zhang.json"
    write_observations(path, obs)
    return path


def test_refined_values_on_zhangs_data_are_the_published_ones(capsys, tmp_path):
    from test_zhang_real import ZHANG_PUBLISHED, _half_unit

    path = _zhang_obs(tmp_path)
    doc = _run_json(capsys, ["explain", str(path), "--skew", "--radial", "2", "--no-tangential", "--json",
                             "--view", "data3"])
    r = doc["stages"]["refined"]
    assert r["converged"]
    for name, printed in ZHANG_PUBLISHED.items():
        tol = max(_half_unit(printed), 1e-3 * r["stddev"][name])
        assert abs(r[name] - float(printed)) <= tol, (name, r[name], printed)
    assert doc["view"] == "data3"
    cf = doc["stages"]["closed_form"]
    assert len(cf["V"]) == 10 and len(cf["V"][0]) == 6 and cf["condition_number"] > 1
    # the closed form is the paper's first estimate: within a few percent of the final one
    assert cf["fx"] == pytest.approx(r["fx"], rel=0.1)


def _numbers(text: str) -> list[str]:
    return re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)


def test_english_and_chinese_print_the_same_numbers(tmp_path, pinhole_dataset):
    from calib.detection.detect import oracle_observations
    from scenes.spec import rng_for

    folder, gt = pinhole_dataset
    obs = oracle_observations(gt, 0.3, rng_for(1, "oracle"))
    walked = walk(obs.object_points, obs.image_points, obs.image_size, {"radial": 2}, view_names=obs.names,
                  truth=Truth.from_ground_truth(gt))
    en = render(sections(walked, "en", "x"))
    zh = render(sections(walked, "zh", "x"))
    assert en != zh
    assert "单应矩阵" in zh and "内参矩阵" in zh and "列文伯格-马夸尔特" in zh and "最大似然估计" in zh
    assert _numbers(en) == _numbers(zh)
    assert len(_numbers(en)) > 200


def test_catalogue_has_every_message_in_both_languages():
    assert set(CATALOGUE) == {"en", "zh"}
    assert set(EN) == set(ZH)
    digits = re.compile(r"\d+")
    for key in EN:
        assert placeholders(EN[key]) == placeholders(ZH[key]), key
        # equation numbers and other literals must be the same in both (numbers are never translated)
        en_lit = digits.findall(re.sub(r"\{[^}]*\}", "", EN[key]))
        zh_lit = digits.findall(re.sub(r"\{[^}]*\}", "", ZH[key]))
        assert en_lit == zh_lit, key
        list(string.Formatter().parse(ZH[key]))  # well-formed
    # the standard Chinese terms are used
    zh_all = "".join(ZH.values())
    for term in ("单应矩阵", "内参矩阵", "畸变系数", "重投影误差", "最大似然估计", "列文伯格-马夸尔特"):
        assert term in zh_all, term
    # every calibrator refusal reason has a message
    from calib.errors import REASONS

    for reason in REASONS:
        assert f"reason_{reason}" in EN


def test_every_message_id_used_exists():
    """Message ids used by the code (T("...")) are all in the catalogue."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "benchmarks" / "lessons"
    used = set()
    for p in root.glob("*.py"):
        used |= set(re.findall(r"\bT\(\s*\"([a-z0-9_]+)\"\s*[,)]", p.read_text(encoding="utf-8")))
    assert used and used <= set(EN), sorted(used - set(EN))
    # ids built from a name: one per degeneracy case, per plotted stage
    from benchmarks.lessons.degenerate import CASES
    from benchmarks.lessons.lesson import STAGES

    assert {f"case_{c}" for c in CASES} | {f"plot_stage_{s}" for s in STAGES} <= set(EN)


def test_lesson_files(tmp_path, pinhole_dataset, capsys):
    from calib.detection.detect import oracle_observations
    from calib.observations import write_observations
    from scenes.spec import rng_for

    folder, gt = pinhole_dataset
    out = tmp_path / "lesson"
    assert main(["explain", str(folder), "--detector", "oracle", "--sigma", "0.2", "--radial", "2", "-o", str(out),
                 "--lang", "zh"]) == 0
    text = capsys.readouterr().out
    assert "单应矩阵" in text
    html = (out / "lesson.html").read_text(encoding="utf-8")
    md = (out / "lesson.md").read_text(encoding="utf-8")
    assert html.count("data:image/png;base64,") == 3  # residuals, field (truth known), cost
    assert "src='residuals.png'" not in html and "(residuals.png)" in md and "(field.png)" in md
    for f in ("residuals.png", "field.png", "cost.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # without a truth (observations only) there is no field plot
    obs_path = tmp_path / "obs.json"
    write_observations(obs_path, oracle_observations(gt, 0.2, rng_for(2, "oracle")))
    out2 = tmp_path / "lesson2"
    assert main(["explain", str(obs_path), "-o", str(out2)]) == 0
    assert not (out2 / "field.png").exists() and (out2 / "residuals.png").exists()


def test_refusal_is_shown_not_raised(pinhole_dataset):
    _, gt = pinhole_dataset
    v = gt.views[0]
    walked = walk([v.object_points], [v.image_points], gt.camera.image_size, {})
    assert walked["refused"]["reason"] == "too_few_views"
    assert "refined" not in walked["stages"]
    doc = to_json(walked)
    assert doc["stages"]["closed_form"]["refused"]["stage"] == "closed_form"
    text = render(sections(walked, "zh"))
    assert "视图数少于该模型闭式解所需" in text


def test_bad_input_is_one_line(capsys, pinhole_dataset, tmp_path):
    folder, _ = pinhole_dataset
    assert main(["explain", str(folder), "--detector", "oracle", "--view", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and err.count("\n") == 1
    assert main(["explain", str(tmp_path / "missing.json")]) == 2
    assert main(["explain"]) == 2
    (tmp_path / "f").write_text("x")
    assert main(["explain", str(folder), "--detector", "oracle", "-o", str(tmp_path / "f")]) == 2
    assert (tmp_path / "f").read_text() == "x"


@pytest.mark.parametrize("skew,fix_aspect,fix_pp", [(False, False, False), (True, False, False), (False, True, False),
                                                    (True, True, False), (False, False, True), (True, True, True)])
def test_explain_shows_the_pipelines_own_stages(skew, fix_aspect, fix_pp):
    """Whatever the model, the stages shown are the ones calib.zhang.calibrate computed (no second method)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import make_views

    sv = make_views(6, noise_px=0.3)
    w = walk(sv.object_points, sv.image_points, sv.image_size,
             {"skew": skew, "fix_aspect": fix_aspect, "fix_principal_point": fix_pp, "radial": 2})
    assert w["refused"] is None
    res = w["_arrays"]["result"]
    # what is shown is what the refinement started from (result.stages, kept by calibrate itself)
    assert w["stages"]["closed_form"]["fx"] == res.stages["K_closed_form"][0, 0]
    assert w["stages"]["extrinsics"][0]["rvec"] == res.stages["rvecs_initial"][0].tolist()
    assert w["stages"]["distortion_init"]["k1"] == res.stages["dist_initial"][0]
    assert w["stages"]["refined"]["fx"] == res.camera.fx and w["stages"]["refined"]["cost_history"] == res.cost_history


def test_chinese_lesson_plots_draw_the_catalogue_s_chinese_labels(pinhole_dataset):
    """With a CJK font (.ci/setup installs fonts-noto-cjk), the zh figures' titles and axis labels are the
    zh catalogue's strings, drawn with that font and no glyph missing; without one they are English."""
    import warnings

    from matplotlib import font_manager

    from benchmarks.lessons import lesson
    from calib.detection.detect import oracle_observations
    from scenes.spec import rng_for

    family = lesson.cjk_font()
    if family is None:
        pytest.skip("no font that draws Chinese is installed (bash .ci/setup as root installs fonts-noto-cjk)")
    folder, gt = pinhole_dataset
    obs = oracle_observations(gt, 0.3, rng_for(1, "oracle"))
    walked = walk(obs.object_points, obs.image_points, obs.image_size, {"radial": 2}, view_names=obs.names,
                  truth=Truth.from_ground_truth(gt))
    figs = {"residuals": lesson.residual_figure(walked, "zh"), "field": lesson.field_figure(walked, "zh"),
            "cost": lesson.cost_figure(walked, "zh")}
    stage = [ZH[f"plot_stage_{s}"] for s in lesson.STAGES]
    texts = {}
    for name, fig in figs.items():
        assert fig is not None, name
        texts[name] = [t for t in ([fig._suptitle] if fig._suptitle else []) +
                       [a.title for a in fig.axes] + [a.xaxis.label for a in fig.axes] + [a.yaxis.label for a in fig.axes]
                       if t.get_text()]
    assert texts["residuals"][0].get_text() == ZH["plot_residuals"]
    assert texts["field"][0].get_text() == ZH["plot_field"]
    cost = figs["cost"].axes[0]
    assert cost.get_title() == ZH["plot_cost"] and cost.get_xlabel() == ZH["plot_iteration"]
    assert cost.get_ylabel() == ZH["plot_cost_axis"]
    panels = [a.get_title() for a in figs["residuals"].axes]
    assert [p.split("\n")[0] for p in panels] == stage
    assert panels[0].split("\n")[1] == ZH["plot_scale"].split("{")[0] + panels[0].split("x")[-1]
    assert [a.get_title().split(":")[0] for a in figs["field"].axes if a.get_title()] == stage
    # drawn with the CJK font: the file matplotlib picks for each Chinese label has every glyph of it
    for name, ts in texts.items():
        for t in ts:
            if any(ord(ch) > 127 for ch in t.get_text()):
                assert t.get_fontfamily()[0] == family, (name, t.get_text())
                assert lesson._draws(font_manager.findfont(t.get_fontproperties()), t.get_text()), t.get_text()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for fig in figs.values():
            png = lesson._fig_png(fig)
            assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [w for w in caught if "missing from" in str(w.message)], [str(w.message) for w in caught]


def test_without_a_cjk_font_the_plots_fall_back_to_english_with_a_note(pinhole_dataset, monkeypatch, capsys):
    from benchmarks.lessons import lesson
    from calib.detection.detect import oracle_observations
    from scenes.spec import rng_for

    monkeypatch.setattr(lesson, "cjk_font", lambda: None)
    monkeypatch.setattr(lesson, "_NOTED", [])
    folder, gt = pinhole_dataset
    obs = oracle_observations(gt, 0.3, rng_for(1, "oracle"))
    walked = walk(obs.object_points, obs.image_points, obs.image_size, {"radial": 2}, view_names=obs.names)
    fig = lesson.cost_figure(walked, "zh")
    assert fig.axes[0].get_title() == EN["plot_cost"] and fig.axes[0].get_xlabel() == EN["plot_iteration"]
    lesson.residual_figure(walked, "zh")
    err = capsys.readouterr().err
    assert err == ZH["plot_no_cjk_font"] + "\n"  # one line, once


def test_explain_says_when_the_constrained_closed_form_started_the_refinement():
    """Issue 21 item 20: on nearly fronto-parallel views the full closed form fails; explain shows the
    constrained closed form zhang started from, says why, and goes on to the refinement (both languages)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic import make_views
    from test_zhang_fallback import NOT_PD_SEED

    sv = make_views(10, noise_px=0.2, tilt_deg=(0.0, 10.0), seed=NOT_PD_SEED)
    w = walk(sv.object_points, sv.image_points, sv.image_size, {})
    assert w["refused"] is None
    closed = w["stages"]["closed_form"]
    assert closed["fallback"].startswith("the full closed form's B = K^-T K^-1 is not positive definite")
    assert closed["skew"] == 0.0 and closed["cx"] == (sv.image_size[0] - 1) / 2
    assert w["stages"]["refined"]["message"].startswith("closed form: the full closed form's")
    assert "fallback" in to_json(w)["stages"]["closed_form"]
    en, zh = render(sections(w, "en")), render(sections(w, "zh"))
    assert "initIntrinsicParams2D" in en and "not positive definite" in en
    assert "约束闭式解" in zh and "initIntrinsicParams2D" in zh


def test_the_rms_lesson_points_at_the_twin(capsys, tmp_path):
    """Where the lesson gives the RMS, it says how to find out what limits it (``zhangbench twin``)."""
    path = _zhang_obs(tmp_path)
    assert main(["explain", str(path), "--skew", "--radial", "2", "--no-tangential"]) == 0
    out = capsys.readouterr().out
    assert "zhangbench twin IMAGES/" in out
    assert out.index("zhangbench twin") > out.index("RMS reprojection error")
