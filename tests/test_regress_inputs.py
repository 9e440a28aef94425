"""``zhangbench regress``: every input and output is checked before a study runs (issue 21 items 10, 11, 13, 18).

Each test replaces :func:`benchmarks.runner.run_study` with one that fails the
test, so a refusal that comes only after the work shows up as "the study ran".
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmarks import regress
from benchmarks.cli import main

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def no_run(monkeypatch):
    """run_study that fails the test: whatever is refused must be refused before it."""
    import benchmarks.runner

    def ran(*a, **k):
        raise AssertionError("the study ran before the bad input was refused")

    monkeypatch.setattr(benchmarks.runner, "run_study", ran)


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def baseline_file(tmp_path):
    path = tmp_path / "base.json"
    shutil.copy(regress.BASELINE, path)
    return path


@pytest.mark.parametrize("flag", ["--junit", "--summary"])
@pytest.mark.parametrize("own", [True, False], ids=["own", "calibrator"])
def test_report_targets_are_checked_before_the_run(tmp_path, capsys, no_run, baseline_file, flag, own):
    target = tmp_path / "a_folder"
    target.mkdir()
    args = ["regress", "--baseline", str(baseline_file), "--quiet", flag, str(target)]
    if not own:
        args += ["--calibrator", "zhang", "--studies", "regress_oracle"]
    assert main(args) == 2
    _one_line_error(capsys, flag, "a_folder")


@pytest.mark.parametrize("own", [True, False], ids=["own", "calibrator"])
def test_update_target_is_checked_before_the_run(tmp_path, capsys, no_run, own):
    target = tmp_path / "a_folder"
    target.mkdir()
    args = ["regress", "--baseline", str(target), "--update", "--quiet"]
    if not own:
        args += ["--calibrator", "zhang", "--studies", "regress_oracle"]
    assert main(args) == 2
    _one_line_error(capsys, "--baseline", "a_folder")


def test_duplicate_study_is_refused_before_the_first_runs(tmp_path, capsys, no_run):
    assert main(["regress", "--calibrator", "zhang", "--baseline", str(tmp_path / "b.json"), "--update", "--quiet",
                 "--studies", "regress_oracle,regress_render,regress_oracle"]) == 2
    _one_line_error(capsys, "regress_oracle", "twice")


@pytest.mark.parametrize("studies", ["regress_oracle", "regress_oracle,regress_render"])
def test_unknown_detector_is_refused(tmp_path, capsys, no_run, studies):
    assert main(["regress", "--calibrator", "zhang", "--baseline", str(tmp_path / "b.json"), "--update", "--quiet",
                 "--studies", studies, "--detector", "no_such_detector"]) == 2
    _one_line_error(capsys, "no_such_detector")


def test_a_detector_no_study_uses_is_refused(tmp_path, capsys, no_run):
    """Oracle-only studies detect nothing: a --detector would be silently ignored."""
    assert main(["regress", "--calibrator", "zhang", "--baseline", str(tmp_path / "b.json"), "--update", "--quiet",
                 "--studies", "regress_oracle", "--detector", "classic"]) == 2
    _one_line_error(capsys, "--detector", "regress_oracle")


@pytest.mark.parametrize("cell", [[0], "0", -1, True, 0.5, None])
def test_baseline_row_cell_must_be_a_cell_index(tmp_path, capsys, no_run, cell):
    base = json.loads(regress.BASELINE.read_text())
    base["studies"]["regress_oracle"]["rows"][0]["cell"] = cell
    path = tmp_path / "base.json"
    path.write_text(json.dumps(base))
    with pytest.raises(regress.BaselineError, match=r"studies.regress_oracle.rows\[0\].cell"):
        regress.read_baseline(path)
    assert main(["regress", "--baseline", str(path), "--quiet"]) == 2
    _one_line_error(capsys, "rows[0].cell")


@pytest.mark.parametrize("factors", ["views = 3", 'views = "345"'])
def test_bad_study_through_regress_studies(tmp_path, capsys, no_run, factors):
    study = tmp_path / "mine.toml"
    study.write_text(f'name = "mine"\ntrials = 2\n[factors]\n{factors}\n[[cell_model]]\nwhen = {{views = 3}}\n'
                     'model = {skew = true}\n')
    assert main(["regress", "--calibrator", "zhang", "--baseline", str(tmp_path / "b.json"), "--update", "--quiet",
                 "--studies", str(study)]) == 2
    _one_line_error(capsys, "factors.views must be a non-empty list")
    degenerate = tmp_path / "deg.toml"
    degenerate.write_text('name = "deg"\ntrials = 2\ntruth = "degenerate"\nfactors = 5\n')
    assert main(["regress", "--calibrator", "zhang", "--baseline", str(tmp_path / "b.json"), "--update", "--quiet",
                 "--studies", str(degenerate)]) == 2
    _one_line_error(capsys, "[factors] must be a table")


@pytest.mark.parametrize("where, value", [("median", 10**400), ("tolerance", 10**400)])
def test_baseline_number_beyond_float_range_is_refused(tmp_path, capsys, no_run, where, value):
    """A 400-digit integer in a baseline is not a number we can compare (it was an OverflowError)."""
    base = json.loads(regress.BASELINE.read_text())
    study = base["studies"]["regress_oracle"]
    if where == "median":
        study["rows"][0]["median"]["proj_rms_px"] = value
    else:
        study["tolerance"]["rel"] = value
    path = tmp_path / "base.json"
    path.write_text(json.dumps(base))
    assert main(["regress", "--baseline", str(path), "--quiet"]) == 2
    _one_line_error(capsys, "studies.regress_oracle")
