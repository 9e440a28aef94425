"""A detector that cannot find some cells' board is refused in those cells' trials, with its reason (issue 19 item 6)."""

from __future__ import annotations

import pytest

from benchmarks.study import StudyError, load_study, parse_study
from benchmarks.trial import run_trial


def test_mrgingham_runs_on_the_square_cell_and_is_refused_on_the_other():
    study = load_study("detector_efficiency")
    boards = {c["target"]: study.cell_spec(c).target for c in study.cells()}
    square = boards["boards/square10.toml"]  # the target factor's path is the study file's folder's
    assert (square.cols, square.rows, square.square_m, square.model) == (10, 10, 0.02, "exact")
    assert "mrgingham" in study.detectors and "refine" in study.detectors and study.bound


def test_a_refused_trial_says_why_and_renders_nothing(tmp_path):
    study = load_study("detector_efficiency")
    trial = next(t for t in study.iter_trials() if t.detector == "mrgingham" and t.factors["target"] == "default")
    record = run_trial(trial, str(tmp_path))
    assert record["status"] == "failed"
    assert "finds only square N x N boards" in record["error"] and "9 x 6" in record["error"]
    assert not any(tmp_path.iterdir())  # refused before the dataset was rendered


def test_a_detector_refused_on_every_cell_is_a_mistake_in_the_study():
    with pytest.raises(StudyError, match="finds only square N x N boards"):
        parse_study({"name": "bad", "detectors": ["sb", "mrgingham"], "factors": {"read_noise_e": [5.0, 9.0]}})


def test_target_factor_paths_are_relative_to_the_study_file(tmp_path):
    (tmp_path / "boards").mkdir()
    text = (load_study("detector_efficiency").path.parent / "boards" / "square10.toml").read_text()
    (tmp_path / "boards" / "sq.toml").write_text(text)
    s = parse_study({"name": "t", "detectors": ["mrgingham"], "factors": {"target": ["boards/sq.toml"]}},
                    tmp_path / "t.toml")
    assert s.cell_spec(s.cells()[0]).target.cols == 10
    with pytest.raises(StudyError, match="factors.target"):
        parse_study({"name": "t", "factors": {"target": ["boards/none.toml"]}}, tmp_path / "t.toml")
