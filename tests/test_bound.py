"""The Cramér–Rao bound: the sensor's variance model and the properties the bound must have."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from scenes.camera import Camera
from scenes.spec import LightingSpec, RenderSpec, SensorSpec, SpecError, parse_spec
from scenes.target import Chessboard

from renderer import noise


# ----------------------------------------------------------- noise variance
@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("level", [0.05, 0.3, 0.85])
def test_variance_model_matches_noisy_draws(level, bits):
    sensor = SensorSpec(bits=bits)
    img = np.full((100, 100), level)
    rng = np.random.default_rng(5)
    codes = np.stack([noise.simulate(img, sensor, rng).astype(float) for _ in range(4)])
    empirical = codes.var()
    predicted = noise.code_variance(img[:1, :1], sensor)[0, 0]
    # 40000 draws: the sample variance's relative standard error is sqrt(2 / 40000) = 0.7 %;
    # the delta method's neglected curvature of the sRGB curve is < 1 % at these levels. 4 %.
    assert empirical == pytest.approx(predicted, rel=0.04)


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("level", [0.05, 0.3, 0.85])
def test_linear_variance_matches_decoded_draws(level, bits):
    """The Fisher weight's variance, in radiance units, against noisy codes decoded back to radiance.

    Decoding (the sRGB curve's inverse, colour-science, then / exposure) is independent of
    linear_variance's delta-method formula. 40000 draws: the sample variance's relative standard
    error is sqrt(2 / 40000) = 0.7 %; the neglected curvature of the curve is < 1 % at these
    levels (as in the test above). 4 %.
    """
    import colour

    sensor = SensorSpec(bits=bits)
    img = np.full((100, 100), level)
    rng = np.random.default_rng(6)
    codes = np.stack([noise.simulate(img, sensor, rng).astype(float) for _ in range(4)])
    decoded = np.asarray(colour.cctf_decoding(codes / ((1 << bits) - 1), function="sRGB")) / sensor.exposure
    assert decoded.var() == pytest.approx(noise.linear_variance(img[:1, :1], sensor)[0, 0], rel=0.04)


# ------------------------------------------------------- explicit pose lists
BASE = {"camera": {"image_size": [320, 240], "fx": 250.0, "fy": 251.0, "cx": 160.0, "cy": 120.0},
        "target": {"cols": 9, "rows": 6, "square": 0.025}}


def test_pose_list_sets_the_views_and_round_trips():
    import tomllib

    d = {**BASE, "poses": {"list": [{"rvec": [0.1, 0.2, 0.0], "tvec": [-0.1, -0.06, 0.5]},
                                    {"rvec": [-0.2, 0.1, 0.1], "tvec": [-0.1, -0.07, 0.55]}]}}
    spec = parse_spec(d)
    assert spec.poses.views == 2
    assert parse_spec(tomllib.loads(spec.to_toml())) == spec
    from scenes.truth import make_ground_truth

    gt = make_ground_truth(spec)
    np.testing.assert_array_equal(gt.views[1].tvec, [-0.1, -0.07, 0.55])


@pytest.mark.parametrize("poses, message", [
    ({"list": []}, "poses.list must be a non-empty array"),
    ({"list": [{"rvec": [0, 0, 0]}]}, "poses.list[0] must have exactly the keys rvec and tvec"),
    ({"list": [{"rvec": [0, 0], "tvec": [0, 0, 1]}]}, "poses.list[0].rvec must be 3 finite numbers"),
    ({"list": [{"rvec": [0, 0, 0], "tvec": [0, 0, -1]}]}, "poses.list[0].tvec puts the board's origin at z = -1.0"),
    ({"list": [{"rvec": [0, 0, 0], "tvec": [0, 0, 1]}], "views": 3}, "poses.views is 3 but poses.list has 1"),
])
def test_pose_list_errors_are_one_line(poses, message):
    with pytest.raises(SpecError, match=None) as exc:
        parse_spec({**BASE, "poses": poses})
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_board_model_is_validated_and_recorded():
    spec = parse_spec({**BASE, "target": {**BASE["target"], "model": "bilinear", "texels_per_square": 6}})
    assert spec.to_dict()["target"]["model"] == "bilinear" and spec.to_dict()["target"]["texels_per_square"] == 6
    assert "model = \"bilinear\"" in spec.to_toml()
    # the default (exact) board is not written, so the hashes of existing specs do not change
    assert "model" not in parse_spec(BASE).to_dict()["target"]
    with pytest.raises(SpecError, match="target.texels_per_square must be an integer >= 4"):
        parse_spec({**BASE, "target": {**BASE["target"], "texels_per_square": 2}})
    with pytest.raises(SpecError, match="target.model must be one of"):
        parse_spec({**BASE, "target": {**BASE["target"], "model": "smooth"}})


# -------------------------------------------------------- bound properties
bound_mod = pytest.importorskip("benchmarks.bound", reason="needs Mitsuba's llvm variant")

CAMERA = Camera((200, 150), 160.0, 161.0, 101.3, 74.2, 0.0, (-0.2, 0.05, 0.001, -0.0008, -0.01))
TARGET = Chessboard(5, 4, 0.02, model="bilinear", texels_per_square=6)
POSES_A = [((0.25, -0.2, 0.05), (-0.045, -0.03, 0.24)), ((-0.2, 0.3, -0.1), (-0.04, -0.035, 0.26)),
           ((0.1, 0.35, 0.2), (-0.05, -0.02, 0.25)), ((-0.3, -0.15, -0.05), (-0.035, -0.03, 0.23))]
RENDER = RenderSpec(spp=16)
LIGHT = LightingSpec()
MODEL = {"radial": 2, "tangential": True}


def _bound(poses, sensor=SensorSpec(), model=MODEL, nuisances=()):
    return bound_mod.bound_of_views(CAMERA, TARGET, poses, render=RENDER, lighting=LIGHT, sensor=sensor,
                                    model=model, nuisances=nuisances, render_error=False)


@pytest.fixture(scope="module")
def views():
    """The Jacobians of POSES_A (rendered once; the properties below reuse them)."""
    from calib.uncertainty.bound import POSE_PARAMS, free_intrinsics
    from renderer.jacobian import render_view_jacobian

    names = free_intrinsics({"radial": 3, "skew": True})
    out = []
    for i, (r, t) in enumerate(POSES_A):
        win = bound_mod.board_window(CAMERA, TARGET, r, t)
        out.append(render_view_jacobian(CAMERA, TARGET, r, t, render=RENDER, lighting=LIGHT, window=win,
                                        params=names + POSE_PARAMS, seed=7919 * i))
    return out


def _crlb(views, sensor=SensorSpec(), model=MODEL, nuisances=()):
    from calib.uncertainty.bound import crlb

    return crlb(views, [noise.linear_variance(v.image, sensor) for v in views], model, camera=CAMERA,
                nuisances=nuisances, masks=[v.coverage >= 1 for v in views])


@pytest.fixture(scope="module")
def base(views):
    return _crlb(views)


def test_bound_of_views_is_the_bound_of_its_jacobians(base):
    # bound_of_views renders the same windows with the same seeds as the `views` fixture
    b = _bound(POSES_A)
    for name, std in base["crlb_std"].items():
        assert b["crlb_std"][name] == pytest.approx(std, rel=1e-9), name


def test_halving_the_noise_variance_shrinks_every_bound_by_sqrt2(views):
    # Twice the full well with sqrt(2) x the read noise: in radiance units the shot variance
    # L / (exposure F) and the read variance r^2 / (exposure F)^2 both halve exactly; 16-bit
    # quantisation (~1e-9 of the variance) keeps the total halved. (Four times the full well
    # with the read noise halved, at the same exposure, divides the shot variance by 4.)
    s = SensorSpec(bits=16)
    half = dataclasses.replace(s, full_well_e=2 * s.full_well_e, read_noise_e=s.read_noise_e * math.sqrt(2))
    L = np.linspace(0.05, 0.85, 5)[None, :]
    np.testing.assert_allclose(noise.linear_variance(L, half), noise.linear_variance(L, s) / 2, rtol=1e-6)
    a, b = _crlb(views, sensor=s), _crlb(views, sensor=half)
    for name, std in a["crlb_std"].items():
        assert std / b["crlb_std"][name] == pytest.approx(math.sqrt(2), rel=0.05), name
    assert a["field_rms_px"] / b["field_rms_px"] == pytest.approx(math.sqrt(2), rel=0.05)


def test_doubling_the_views_shrinks_the_bounds_by_about_sqrt2(base):
    # The same poses twice, rendered with a different sample pattern each time (bound_of_views
    # seeds each view by its index): the information doubles up to the Jacobians' Monte-Carlo
    # noise (a few %).
    b = _bound(POSES_A + POSES_A)
    for name, std in base["crlb_std"].items():
        assert std / b["crlb_std"][name] == pytest.approx(math.sqrt(2), rel=0.05), name


def test_a_fixed_parameter_is_absent_and_the_others_do_not_grow(views, base):
    for flags, gone in (({"fix_principal_point": True}, {"cx", "cy"}), ({"tangential": False}, {"p1", "p2"}),
                        ({"radial": 1}, {"k2"})):
        fixed = _crlb(views, model={**MODEL, **flags})
        assert set(fixed["crlb_std"]) == set(base["crlb_std"]) - gone
        for name, std in fixed["crlb_std"].items():
            assert std <= base["crlb_std"][name] * (1 + 1e-9), name
    free = _crlb(views, model={**MODEL, "skew": True})  # one more free parameter: nothing shrinks
    assert "skew" in free["crlb_std"]
    for name, std in base["crlb_std"].items():
        assert free["crlb_std"][name] >= std * (1 - 1e-9), name


def test_fix_aspect_ties_fx_to_fy(views, base):
    tied = _crlb(views, model={**MODEL, "fix_aspect": True})
    assert "fx" not in tied["crlb_std"] and tied["crlb_std"]["fy"] <= base["crlb_std"]["fy"] * (1 + 1e-9)


def test_nuisances_only_loosen_the_bound(views, base):
    b = _crlb(views, nuisances=("black", "white"))
    for name, std in base["crlb_std"].items():
        assert b["crlb_std"][name] >= std * (1 - 1e-9), name


def test_misfit_shift_is_the_estimate_that_misfit_moves_to(views):
    """``shift_std`` of a misfit ``e = J_p delta`` (the pixels of a camera moved by ``delta`` in one
    parameter) is ``delta / std`` in that parameter and 0 in the others: the linearised estimate
    moves exactly there. A misfit that a pose change explains moves no intrinsic."""
    from calib.uncertainty.bound import POSE_PARAMS, crlb

    sensor = SensorSpec()
    var = [noise.linear_variance(v.image, sensor) for v in views]
    masks = [v.coverage >= 1 for v in views]

    def run(residuals):
        return crlb(views, var, MODEL, camera=CAMERA, masks=masks, residuals=residuals)

    for name, delta in (("fx", 0.02), ("k1", 3e-5), ("p2", -4e-6)):
        out = run([delta * v.jacobian[..., list(v.names).index(name)] for v in views])
        for p, s in out["shift_std"].items():
            expect = delta / out["crlb_std"][name] if p == name else 0.0
            assert s == pytest.approx(expect, abs=1e-6 * max(1.0, abs(expect))), (name, p)
    k = list(views[0].names).index(POSE_PARAMS[2])
    out = run([(0.01 if i == 1 else 0.0) * v.jacobian[..., k] for i, v in enumerate(views)])
    assert max(abs(s) for s in out["shift_std"].values()) < 1e-6


def test_render_error_is_measured_with_the_datasets_renderer():
    # two renders of the dataset's own renderer (its exact board here, whose bound is the sharp
    # board's, analytic): an exact board's edges are discontinuous, so its render error is larger
    exact = dataclasses.replace(TARGET, model="exact")
    rb = bound_mod.bound_of_views(CAMERA, TARGET, POSES_A[:2], render=RENDER, lighting=LIGHT, sensor=SensorSpec(),
                                  model=MODEL)
    re = bound_mod.bound_of_views(CAMERA, exact, POSES_A[:2], render=RENDER, lighting=LIGHT, sensor=SensorSpec(),
                                  model=MODEL)
    assert (rb["board_model"], re["board_model"]) == ("bilinear", "exact")
    assert 0 < rb["render_error_rel_noise"] < re["render_error_rel_noise"]
    assert set(rb["render_error_shift"]) == set(rb["crlb_std"])
    assert rb["render_error_shift_std"] == max(abs(v) for v in rb["render_error_shift"].values()) > 0


def test_bound_file_and_cli(tmp_path, capsys):
    import json

    from benchmarks.cli import main
    from renderer.dataset import render_dataset

    d = {**{k: dict(v) for k, v in BASE.items()}, "name": "tiny", "seed": 2}
    d["camera"] = CAMERA.to_json()
    d["target"] = {"cols": 5, "rows": 4, "square": 0.02, "model": "bilinear", "texels_per_square": 6}
    d["poses"] = {"list": [{"rvec": list(r), "tvec": list(t)} for r, t in POSES_A]}
    d["render"] = {"spp": 16}
    render_dataset(parse_spec(d), tmp_path / "ds", progress=False, exr=False)
    assert main(["bound", str(tmp_path / "ds"), "--radial", "2", "-o", str(tmp_path / "b.json")]) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    assert out["format"] == "zhangbench.bound/1" and out["views"] == 4
    assert set(out["crlb_std"]) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"}
    assert out["field_rms_px"] > 0 and out["render_error_rel_noise"] > 0 and out["render_error_shift_std"] > 0
    assert "crlb_std" in capsys.readouterr().out
    assert main(["bound", str(tmp_path / "nope")]) == 2


def test_zhang_on_detected_corners_does_not_beat_the_bound(views):
    """Zhang on SB corners of noisy renders: its squared errors over K draws are no smaller
    than the bound allows, beyond their Monte-Carlo error.

    For any unbiased estimator with error variance >= CRLB variance (and more so with a
    bias), sum_k e_k^2 / var_CRLB over K independent draws is (for Gaussian errors)
    at least a chi-square with K degrees of freedom; the test fails only below its
    0.1 % quantile.
    """
    from scipy.stats import chi2

    from calib.detection.detect import DetectionError, detect_image
    from calib.observations import Observations, ViewObservation
    from calib.calibrators.registry import calibrate_observations
    from renderer.jacobian import render_view_linear

    model = {"radial": 3}
    sensor = SensorSpec()
    bound = _crlb(views, sensor=sensor, model=model)
    linear = [render_view_linear(CAMERA, TARGET, r, t, render=RENDER, lighting=LIGHT, seed=11) for r, t in POSES_A]
    rng = np.random.default_rng(42)
    errors = {name: [] for name in ("fx", "fy", "cx", "cy")}
    K = 6
    for _ in range(K):
        views = []
        for i, img in enumerate(linear):
            try:
                uv = detect_image(noise.simulate(img, sensor, rng), TARGET, "sb")
            except DetectionError:
                continue
            views.append(ViewObservation(f"v{i}", TARGET.object_points(), uv))
        assert len(views) >= 3, "SB did not find the board in enough views"
        res = calibrate_observations("zhang", Observations(CAMERA.image_size, "sb", views), model)
        for name in errors:
            errors[name].append(getattr(res.camera, name) - getattr(CAMERA, name))
    for name, e in errors.items():
        stat = float(np.sum(np.square(e))) / bound["crlb_std"][name] ** 2
        assert stat >= chi2.ppf(1e-3, K), f"{name}: sum e^2 / var_CRLB = {stat:.3g} over {K} draws"
