"""Study specs: every named study validates; bad specs fail with errors naming the key and the value."""

from __future__ import annotations

import pytest

from benchmarks.study import StudyError, load_study, parse_study, study_names, trial_seed


def test_named_studies_validate():
    names = study_names()
    for required in ("image_noise", "oracle_noise", "views", "tilt", "distortion", "zhang1999"):
        assert required in names
    for name in names:
        study = load_study(name)
        trials = study.trial_list()
        assert len(trials) == len(study.cells()) * len(study.detectors) * study.trials
        assert len({t.trial_id for t in trials}) == len(trials)


def test_oracle_studies_never_render():
    for name in ("oracle_noise", "views", "tilt", "distortion", "zhang1999", "zhang1999_planes", "zhang1999_angle"):
        assert not any(t.renders for t in load_study(name).trial_list()), name


def test_zhang1999_is_the_papers_setup():
    s = load_study("zhang1999")
    cam = s.base_spec().camera
    assert (cam.image_size, cam.fx, cam.fy, cam.skew, cam.cx, cam.cy) == ((512, 512), 1250.0, 900.0, 1.09083, 255.0, 255.0)
    assert cam.dist == (0.0,) * 5 and s.model["skew"] is True and s.model["radial"] == 0
    assert s.factors["oracle_sigma_px"][0] == 0.1 and s.factors["oracle_sigma_px"][-1] == 1.5
    planes = load_study("zhang1999_planes").factors["views"]
    assert planes[0] == 2 and planes[-1] == 16
    angles = load_study("zhang1999_angle").factors["plane_angle_deg"]
    assert angles[0] == 5.0 and angles[-1] == 75.0


def test_factors_reach_the_dataset_spec():
    s = parse_study({"name": "t", "trials": 2, "factors": {
        "views": [4, 7], "distortion_scale": [0.0, 2.0], "tilt_max_deg": [3.0], "sensor.read_noise_e": [9.0]}})
    cells = s.cells()
    assert len(cells) == 4
    spec = s.cell_spec(cells[-1])
    base = s.base_spec()
    assert spec.poses.views == 7 and spec.poses.ranges.tilt_deg == (0.0, 3.0) and spec.sensor.read_noise_e == 9.0
    assert spec.camera.dist == tuple(2.0 * d for d in base.camera.dist)
    assert s.cell_spec(cells[0]).camera.dist == (0.0,) * 5


def test_trial_seeds_depend_on_the_trial_only():
    s = parse_study({"name": "t", "trials": 3, "seed": 5, "factors": {"oracle_sigma_px": [0.1, 1.0]}})
    t = s.trial_list()
    assert [x.seed for x in t[:3]] == [x.seed for x in t[3:]] == [trial_seed(5, i) for i in range(3)]
    assert len(set(x.seed for x in t[:3])) == 3
    assert t[0].spec["seed"] == t[0].seed


@pytest.mark.parametrize(
    "data, message",
    [
        ({"trials": 0}, "'trials' must be an integer >= 1, got 0"),
        ({"trials": "many"}, "'trials' must be an integer"),
        ({"colour": 1}, "unknown key 'colour'"),
        ({"calibrators": ["zhang", "tsai"]}, "unknown calibrator 'tsai'"),
        ({"detectors": ["eyeball"]}, "unknown detector 'eyeball'"),
        ({"factors": {"views": [3, 0]}}, "factors.views: 0 is not a number of views"),
        ({"factors": {"views": 3}}, "factors.views must be a non-empty list"),
        ({"factors": {"wobble": [1]}}, "unknown factor 'wobble'"),
        ({"factors": {"oracle_sigma_px": [-1.0]}}, "factors.oracle_sigma_px: -1.0 is not a noise level"),
        ({"detectors": ["sb"], "factors": {"oracle_sigma_px": [0.1]}}, "needs detectors = ['oracle']"),
        ({"factors": {"tilt_deg": [[30.0, 10.0]]}}, "poses.tilt_deg must have low <= high"),
        ({"factors": {"sensor.read_noise_e": [-3.0]}}, "sensor.read_noise_e must be in"),
        ({"factors": {"plane_angle_deg": [10.0]}}, "needs truth = 'zhang1999'"),
        ({"model": {"skew": 1}}, "model.skew must be true or false"),
        ({"model": {"wide": True}}, "model: unknown flag(s) ['wide']"),
        ({"base": "no_such_spec"}, "spec file not found: no_such_spec"),
        ({"overrides": {"camera": {"fx": -5.0}}}, "camera.fx must be positive"),
        ({"truth": "zhang1999", "detectors": ["sb"]}, "'detectors' must be ['oracle']"),
        ({"plot": {"x": "views"}}, "plot.x must be one of the factors"),
    ],
)
def test_bad_study_specs_name_key_and_value(data, message):
    with pytest.raises(StudyError) as err:
        parse_study({"name": "bad", **data})
    assert message in str(err.value)


_WHEN_VIEWS_3 = [{"when": {"views": 3}, "model": {"skew": True}}]


@pytest.mark.parametrize(
    "data, message",
    [
        ({"factors": {"views": 3}, "cell_model": _WHEN_VIEWS_3}, "factors.views must be a non-empty list"),
        ({"factors": {"views": "345"}, "cell_model": _WHEN_VIEWS_3}, "factors.views must be a non-empty list"),
        ({"factors": 5}, "[factors] must be a table, got 5"),
        ({"factors": 5, "cell_model": _WHEN_VIEWS_3}, "[factors] must be a table, got 5"),
        ({"truth": "degenerate", "factors": 5}, "[factors] must be a table, got 5"),
        ({"truth": "degenerate", "factors": {"case": "fronto"}}, "factors.case must be a non-empty list"),
        ({"truth": "degenerate", "factors": "case"}, "[factors] must be a table"),
        ({"plot": {"x": ["views"]}, "factors": {"views": [3]}}, "plot.x must be one of the factors"),
        # a 400-digit integer (Python's TOML reader keeps it) is no setting: refused, not an OverflowError
        ({"oracle_sigma_px": 10**400}, "oracle_sigma_px: an integer of 401 digits is out of range"),
        ({"factors": {"tilt_deg": [[0, 10**400]]}}, "factors.tilt_deg[0][1]: an integer of 401 digits"),
        # issue 21 item 8 in a study: found when the study is read, not in every trial
        ({"detectors": ["sb"], "overrides": {"target": {"cols": 2, "rows": 2}}}, "too small for the 'sb' detector"),
        ({"detectors": ["classic"], "factors": {"target": ["charuco"]}}, "cannot find a charuco target"),
    ],
)
def test_scalar_and_string_factors_are_refused_not_a_type_error(data, message):
    """Issue 21 item 11: a factor that is not a list (or factors that are not a table) is a StudyError."""
    with pytest.raises(StudyError) as err:
        parse_study({"name": "bad", **data})
    assert message in str(err.value)


def test_bad_study_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("trials = [\n")
    with pytest.raises(StudyError, match="broken.toml: not valid TOML"):
        load_study(p)
    with pytest.raises(StudyError, match="study not found: nowhere"):
        load_study("nowhere")


def test_content_hash_covers_what_decides_the_trials():
    base = {"name": "h", "trials": 2, "factors": {"views": [4]}}
    h = parse_study(base).content_hash()
    assert parse_study({**base, "description": "words", "plot": {"metrics": ["proj_rms_px"]}}).content_hash() == h
    assert parse_study({**base, "trials": 3}).content_hash() != h
    assert parse_study({**base, "overrides": {"sensor": {"read_noise_e": 7.0}}}).content_hash() != h
