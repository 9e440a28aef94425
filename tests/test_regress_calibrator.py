"""``zhangbench regress --calibrator`` for anyone's calibrator: the example cmd: program gets a baseline, passes
against it, and fails naming the metrics when made worse (k3 held at 0, or noise added to its output), from
the CLI and from the pytest fixture; the JUnit file is valid and names the failing cells."""

from __future__ import annotations

import shlex
import sys
import textwrap
from pathlib import Path

import pytest

from benchmarks import regress
from benchmarks.cli import main
from scenes.io import read_json

pytest_plugins = ["pytester"]

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "plugins" / "opencv_calibrator.py"
CMD = f"cmd:{shlex.quote(sys.executable)} {shlex.quote(str(EXAMPLE))} {{observations}} {{output}} --model {{model}}"
# A user's own study file: regress_oracle with 4 trials per cell instead of 12 (8 runs of the external
# program per check, ~2 s on 2 workers; the built-in study is the same code path with more trials).
STUDY_TOML = (REPO / "benchmarks" / "studies" / "regress_oracle.toml").read_text().replace("trials = 12", "trials = 4")
ARGS = ["--quiet", "--workers", "2"]


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    """The study file; also points ARGS' --studies at it for the module's tests."""
    path = tmp_path_factory.mktemp("zb-study") / "my_regress.toml"
    path.write_text(STUDY_TOML.replace('name = "regress_oracle"', 'name = "my_regress"'))
    ARGS[:] = ["--studies", str(path), "--quiet", "--workers", "2"]
    return path


@pytest.fixture(scope="module")
def baseline(tmp_path_factory, study_file):
    path = tmp_path_factory.mktemp("zb") / "zb_baseline.json"
    assert main(["regress", "--calibrator", CMD, "--baseline", str(path), "--update", *ARGS]) == 0
    return path


def test_baseline_is_written_with_tolerances_and_a_path_free_key(baseline, study_file):
    base = read_json(baseline, "baseline")
    study = base["studies"]["my_regress"]
    assert base["format"] == regress.FORMAT and study["tolerance"] == regress.TOLERANCES["regress_oracle"]
    assert {r["calibrator"] for r in study["rows"]} == {"cmd"}  # the row key holds no path of this checkout
    assert study["calibrator"] == CMD and all(r["ok"] == r["trials"] == 4 for r in study["rows"])
    assert study["metrics"] == list(regress.METRICS["regress_oracle"])  # an oracle study: the oracle metrics
    assert study["spec_hash"] == regress.load_study(study_file).content_hash()


def test_cli_passes_and_writes_junit_and_summary(baseline, tmp_path, capsys):
    from junitparser import JUnitXml

    junit, summary = tmp_path / "junit.xml", tmp_path / "summary.md"
    assert main(["regress", "--calibrator", CMD, "--baseline", str(baseline), *ARGS,
                 "--junit", str(junit), "--summary", str(summary)]) == 0
    assert "no regression" in capsys.readouterr().out
    xml = JUnitXml.fromfile(str(junit))
    n_metrics = len(regress.METRICS["regress_oracle"])
    assert xml.tests == 2 * (n_metrics + 1) and xml.failures == 0 and xml.errors == 0  # 2 cells x (metrics + count)
    assert "passed" in summary.read_text() and "no regression" in summary.read_text()


@pytest.mark.parametrize("worse, named", [("--fix-k3", "abs_k1_err"), ("--noise-px 3", "abs_cx_err")],
                         ids=["k3-dropped", "noise"])
def test_cli_fails_naming_the_metrics_when_made_worse(baseline, tmp_path, capsys, worse, named):
    import xml.etree.ElementTree as ET

    from junitparser import Failure, JUnitXml

    junit, summary = tmp_path / "junit.xml", tmp_path / "summary.md"
    status = main(["regress", "--calibrator", f"{CMD} {worse}", "--label", "cmd", "--baseline", str(baseline), *ARGS,
                   "--junit", str(junit), "--summary", str(summary)])
    out = capsys.readouterr().out
    assert status == 1
    assert f"REGRESSION: my_regress [oracle_sigma_px=0.1] oracle cmd: {named} got worse" in out
    # JUnit: valid for a reader, and the failing cases name the cell and metric, with baseline, new value, limit.
    xml = JUnitXml.fromfile(str(junit))
    failing = [(case.name, case.result[0]) for suite in xml for case in suite if case.result and isinstance(case.result[0], Failure)]
    assert xml.failures == len(failing) == out.count("REGRESSION:") > 0
    assert any(name == f"[oracle_sigma_px=0.1] oracle cmd: {named}" for name, _ in failing)
    assert all("baseline" in f.text and "limit" in f.text and "got worse" in f.message for _, f in failing)
    # The standard library's parser, against the attributes the JUnit schema requires.
    root = ET.parse(junit).getroot()
    for suite in root.iter("testsuite"):
        assert {"name", "tests", "failures", "errors", "skipped", "time"} <= set(suite.attrib)
        for case in suite.iter("testcase"):
            assert {"name", "classname", "time"} <= set(case.attrib)
    text = summary.read_text()
    assert "FAILED" in text and f"`{named}`" in text and "![changed metrics](summary.png)" in text
    first = next(line for line in text.splitlines() if line.startswith("| FAIL"))
    assert first == next(line for line in text.splitlines() if line.startswith("| ") and "study / cell" not in line
                         and "---" not in line)  # worst first: failures head the table
    assert (tmp_path / "summary.png").stat().st_size > 1000


def test_bad_input_exits_2(tmp_path, capsys, study_file):
    missing = tmp_path / "none.json"
    assert main(["regress", "--calibrator", CMD, "--baseline", str(missing), *ARGS]) == 2
    assert "baseline file not found" in capsys.readouterr().err
    assert main(["regress", "--calibrator", CMD, *ARGS]) == 2  # no --baseline: the committed one is not yours
    assert main(["regress", "--calibrator", "nosuchcal", "--baseline", str(missing), "--update", *ARGS]) == 2
    assert "unknown calibrator 'nosuchcal'" in capsys.readouterr().err
    assert main(["regress", "--calibrator", CMD, "--baseline", str(missing), "--update", "--studies", "nosuch", "--quiet"]) == 2
    assert main(["regress", "--detector", "sb", "--quiet"]) == 2


def test_unavailable_user_calibrator_is_a_failure_not_a_note():
    row = {"cell": 0, "factors": {}, "detector": "oracle", "calibrator": "mycal", "trials": 3, "ok": 3, "unavailable": 0,
           "median": {"proj_rms_px": 1.0}}
    gone = {**row, "ok": 0, "unavailable": 3, "median": {}}
    tol = {"rel": 0.05, "abs": 0.0}
    assert regress.compare("s", [row], [gone], tol)[0] == []  # zhangbench's own: mrcal missing is a note
    fails, _ = regress.compare("s", [row], [gone], tol, unavailable_ok=False)
    assert len(fails) == 1 and "unavailable" in fails[0]


def test_pytest_fixture_passes_and_fails_with_the_same_lines(baseline, study_file, pytester):
    pytester.makepyfile(textwrap.dedent(f"""
        CMD = {CMD!r}
        BASE = {str(baseline)!r}
        STUDY = {str(study_file)!r}

        def test_same(zhangbench_regress):
            out = zhangbench_regress(CMD, baseline=BASE, studies=[STUDY], workers=2)
            assert out.status == 0 and out.checks

        def test_noisy(zhangbench_regress):
            zhangbench_regress(CMD + " --noise-px 3", baseline=BASE, studies=[STUDY], label="cmd", workers=2)
    """))
    result = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*REGRESSION: my_regress [[]oracle_sigma_px=0.1[]] oracle cmd: abs_cx_err got worse*"])


def test_pytest_fixture_update_creates_the_baseline(study_file, pytester, tmp_path):
    new = tmp_path / "new_baseline.json"
    pytester.makepyfile(textwrap.dedent(f"""
        def test_make(zhangbench_regress):
            out = zhangbench_regress({CMD!r}, baseline={str(new)!r}, studies=[{str(study_file)!r}], workers=2)
            assert out.updated
    """))
    result = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--zhangbench-update")
    result.assert_outcomes(passed=1)
    assert read_json(new, "baseline")["studies"]["my_regress"]["rows"]


def test_detector_replaces_only_the_rendered_studies_detector():
    det = "cmd:prog {image} {output}"
    (o_given, o_run), (r_given, r_run) = regress.calibrator_studies("zhang", regress.STUDIES, det)
    assert o_run.detectors == ("oracle",) and o_run.calibrators == ("zhang",)
    assert r_given.detectors == ("sb",) and r_run.detectors == (det,) and r_run.calibrators == ("zhang",)
