"""Running part of a study: ``render_error_trials``, ``--detectors``, ``--only`` and ``--render-error-trials``."""

from __future__ import annotations

import pytest

import benchmarks.trial as trial_mod
from benchmarks.study import StudyError, load_study, parse_study
from benchmarks.study_cli import _restricted
from scenes.errors import InputError

BASE = {"name": "t", "trials": 3, "detectors": ["sb", "oracle"], "bound": True,
        "overrides": {"poses": {"views": 2}, "target": {"model": "exact"}}}


def test_render_error_on_the_first_trials_of_each_cell_only():
    st = parse_study({**BASE, "render_error_trials": 2, "factors": {"read_noise_e": [1.0, 5.0]}})
    flags = {(t.cell, t.detector, t.index): t.render_error for t in st.trial_list()}
    assert all(flags[(c, d, i)] == (i < 2) for c in (0, 1) for d in ("sb", "oracle") for i in range(3))
    assert all(t.render_error for t in parse_study(BASE).trial_list())  # absent: every trial, as before
    with pytest.raises(StudyError, match="needs bound = true"):
        parse_study({**BASE, "bound": False, "render_error_trials": 1})
    with pytest.raises(StudyError, match="'render_error_trials' must be an integer >= 1"):
        parse_study({**BASE, "render_error_trials": 0})


def test_the_key_leaves_other_studies_hashes_alone():
    """A study without the key hashes as before (the key is only in ``raw`` when written)."""
    assert parse_study(dict(BASE)).content_hash() == parse_study(dict(BASE)).content_hash()
    assert parse_study({**BASE, "render_error_trials": 1}).content_hash() != parse_study(BASE).content_hash()


def test_bound_metrics_without_the_render_error(monkeypatch, tmp_path):
    """A trial past ``render_error_trials`` asks the bound for no render error and stores no render-error metric;
    its bound cache entry is not the one of a trial with the render error."""
    calls = []

    def fake_bound(*args, render_error=True, **kwargs):
        calls.append(render_error)
        return {"crlb_std": {"fx": 0.01}, "field_rms_px": 0.02, "render_error_rel_noise": float("nan") if not
                render_error else 0.3, "render_error_shift_std": float("nan") if not render_error else 0.5}

    monkeypatch.setattr(trial_mod, "bound_of_views", fake_bound)
    st = parse_study({**BASE, "trials": 2, "detectors": ["oracle"], "render_error_trials": 1})
    first, second = st.trial_list()
    with_err = trial_mod.bound_metrics(first, tmp_path)
    assert with_err["render_error_rel_noise"] == 0.3 and calls == [True]
    without = trial_mod.bound_metrics(second, tmp_path)
    assert calls == [True, False]
    assert "render_error_rel_noise" not in without and without["crlb_field_rms_px"] == 0.02
    assert trial_mod.bound_metrics(second, tmp_path) == without and calls == [True, False]  # cached


def test_restricting_detectors_and_cells():
    study = load_study("detector_efficiency")
    sub = _restricted(study, "sb,refine", ["target=default"], 1)
    assert sub.detectors == ("sb", "refine") and sub.factors["target"] == ["default"]
    assert sub.render_error_trials == 1 and sub.name == study.name
    assert sub.content_hash() != study.content_hash()  # a results folder of its own
    assert [t.cell for t in sub.trial_list()] == [0] * (2 * study.trials)
    with pytest.raises(InputError, match="not one of the study's detectors"):
        _restricted(study, "sb,charuco", [], None)
    with pytest.raises(InputError, match="one of the study's factors"):
        _restricted(study, None, ["views=3"], None)
    with pytest.raises(InputError, match="is not one of factors.target"):
        _restricted(study, None, ["target=nope"], None)
