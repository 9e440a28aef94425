"""``zhangbench explain`` for every lens of the table: its coefficients named from scenes.lenses, its stages, its start."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from benchmarks.lessons.text import EQUATIONS, equations, render, sections
from benchmarks.lessons.walk import Truth, walk
from scenes import lenses
from scenes.spec import load_spec, parse_spec
from scenes.truth import make_ground_truth

LIBRARY = Path(__file__).resolve().parents[1] / "scenes" / "library"
_RATIONAL = (-0.25, 0.08, 0.0006, -0.0004, -0.01, 0.02, -0.01, 0.003)
_PRISM = (0.0015, -0.0004, -0.0011, 0.0003)


def _truth(lens: str, views: int = 8):
    if lens == "fisheye":
        d = load_spec(LIBRARY / "fisheye.toml").to_dict()
    else:
        d = load_spec().to_dict()
        d["camera"].update(model=lens, dist=list(_RATIONAL + (_PRISM if lens == "thin_prism" else ())))
    d["poses"]["views"] = views
    spec = parse_spec(d)
    return spec, make_ground_truth(spec)


def _walk(lens: str, fit: str | None = None, sigma_px: float = 0.1):
    spec, gt = _truth(lens)
    rng = np.random.default_rng(3)
    img = [v.image_points + rng.normal(0.0, sigma_px, v.image_points.shape) for v in gt.views]
    return walk([v.object_points for v in gt.views], img, spec.camera.image_size, {"lens": fit or lens},
                view_names=[v.name for v in gt.views], truth=Truth.from_ground_truth(gt))


@pytest.mark.parametrize("lens", ["rational", "thin_prism"])
def test_pinhole_family_walks_zhangs_lesson_with_its_own_coefficients(lens):
    w = _walk(lens)
    table = lenses.LENSES[lens]
    assert list(w["stages"]) == ["homographies", "closed_form", "extrinsics", "distortion_init", "refined"]
    assert w["refused"] is None
    di = w["stages"]["distortion_init"]
    assert di["start_at_zero"] == [n for n in table.coeff_names if n not in ("k1", "k2")]
    r = w["stages"]["refined"]
    assert all(n in r and n in r["stddev"] and n in r["error"] for n in table.coeff_names)
    for lang in ("en", "zh"):
        text = render(sections(w, lang))
        assert "m^(K, " + ", ".join(table.coeff_names) + ", R_i, t_i, M_j)" in text  # stage 5's model, the table's
        # the final table has a row per coefficient, in the table's order
        rows = [m.group(1) for m in re.finditer(r"^  (\w+) +-?\d", text, re.M)
                if m.group(1) in table.param_names]
        assert rows[-len(table.param_names):] == list(table.param_names)
        assert " ".join(di["start_at_zero"]) in text  # stage 4 says which of its coefficients start at 0
    en = render(sections(w, "en"))
    for title in ("1. Homographies", "2. The closed form", "3. The poses", "4. Linear estimate", "5. Maximum likelihood"):
        assert title in en
    assert f"Lens {lens}, coefficients {' '.join(table.coeff_names)}: the linear estimate gives k1 k2" in en


def test_fisheye_says_which_start_and_names_its_four_coefficients():
    w = _walk("fisheye")
    assert list(w["stages"]) == ["initialisation", "refined"]
    ini, r = w["stages"]["initialisation"], w["stages"]["refined"]
    assert ini["method"].startswith("equidistant initialisation")
    assert list(ini["dist_initial"]) == ["k1", "k2", "k3", "k4"]
    # the truth's corners and poses: the refined fit stands beside them (0.1 px noise on 432 corners,
    # fitted by 8 intrinsics and 48 pose parameters: the fit is within a fraction of the noise of them)
    assert 0 < r["rms_true_px"] < 0.1
    for lang, start in (("en", "1-4. A fisheye's start: an equidistant initialisation"),
                        ("zh", "1-4. 鱼眼镜头的初值:等距模型初始化")):
        text = render(sections(w, lang))
        assert start in text and "equidistant initialisation: focal length" in text
        assert "m^(K, k1, k2, k3, k4, R_i, t_i, M_j)" in text and "p1" not in text
        assert "Homography and rows of V" not in text and "单应矩阵与 V 的两行" not in text  # none is shown
        assert " - px" not in text  # the RMS against the true corners is a number


def test_a_rational_lens_whose_closed_form_refused_says_so(monkeypatch):
    # as tests/test_lens_references.py: stage 2 refuses (B not positive definite), the rational lens starts
    # from the equidistant initialisation; explain names that start, not a fisheye's
    from calib.errors import CalibrationError  # noqa: PLC0415
    from calib.zhang import pipeline  # noqa: PLC0415

    def refuse(*args, **kwargs):
        raise CalibrationError("not_positive_definite", "the closed-form B = K^-T K^-1 is not positive definite")

    monkeypatch.setattr(pipeline, "initial_intrinsics", refuse)
    w = _walk("rational")
    # stages 1 and 2 ran (the homographies, V and the refusal), then the equidistant start and stage 5
    assert list(w["stages"]) == ["homographies", "closed_form", "initialisation", "refined"]
    assert w["stages"]["closed_form"]["refused"]["reason"] == "not_positive_definite"
    assert w["refused"] is None  # the calibration itself did not refuse
    text = render(sections(w, "en"))
    for title in ("1. Homographies", "2. The closed form", "The closed form refuses these views:",
                  "3-4. The closed form refused this lens's raw points: an equidistant start", "5. Maximum likelihood"):
        assert title in text
    assert "4. Linear estimate" not in text
    assert "with the rational coefficients at 0" in text and "A fisheye's start" not in text
    assert "m^(K, k1, k2, p1, p2, k3, k4, k5, k6, R_i, t_i, M_j)" in text


def test_brown_conrady_equations_are_the_written_ones():
    # the table's brown_conrady coefficients give the catalogue's equations character for character
    for key in EQUATIONS:
        assert equations(key) == EQUATIONS[key]


def test_explain_cli_json_of_a_fisheye_dataset(tmp_path, capsys):
    from benchmarks.cli import main  # noqa: PLC0415

    ds = tmp_path / "ds"
    assert main(["render", "fisheye", "--out", str(ds), "--views", "5", "--size", "320x256", "--spp", "4",
                 "--no-exr", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["explain", str(ds), "--detector", "oracle", "--sigma", "0.1", "--lens", "fisheye", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format"] == "zhangbench.explain/1" and doc["model"]["lens"] == "fisheye"
    assert set(doc["stages"]) == {"initialisation", "refined"}
    assert {"k1", "k2", "k3", "k4"} <= set(doc["stages"]["refined"]["stddev"])
    assert doc["stages"]["refined"]["rms_true_px"] > 0


def test_a_fisheye_board_warp_fit_states_its_bow():
    # the equidistant walk carries the bow as the pinhole one does (tests/test_zhang_board_warp.py): a
    # 2 x -1 mm bow, exact corners plus 0.1 px noise, found within 4 of its reported stds (Gaussian noise)
    d = load_spec(LIBRARY / "fisheye.toml").to_dict()
    d["target"]["warp"] = {"model": "mrcal", "x_m": 0.002, "y_m": -0.001}
    d["poses"]["views"] = 12
    spec = parse_spec(d)
    gt = make_ground_truth(spec)
    rng = np.random.default_rng(5)
    img = [v.image_points + rng.normal(0.0, 0.1, v.image_points.shape) for v in gt.views]
    w = walk([v.object_points for v in gt.views], img, spec.camera.image_size, {"lens": "fisheye", "board_warp": True},
             view_names=[v.name for v in gt.views])
    r = w["stages"]["refined"]
    bow, sd = np.array(r["board_warp_m"]), np.array(r["board_warp_stddev_m"])
    assert np.all(np.abs(bow - [0.002, -0.001]) < 4 * sd) and np.all(sd < 1e-4)
    for lang, word in (("en", "adds two columns to the Jacobian"), ("zh", "为雅可比矩阵增加两列")):
        assert word in render(sections(w, lang))
