"""The model_mismatch study's claim on one seeded trial: a too-small model hides its error behind a good RMS."""

import math

import pytest

from benchmarks import model_mismatch as mm


@pytest.fixture(scope="module")
def wide_rows():
    rows, fields = mm.one_trial(mm.truths()["wide (rational)"], 0)
    return {r["fit"]: r for r in rows}, fields


def test_brown_conrady_on_a_wide_lens_reports_a_good_rms_and_errs_more(wide_rows):
    rows, fields = wide_rows
    bc, right = rows["brown_conrady"], rows["rational"]
    # the RMS differs by a few percent (0.2 px noise sets both) ...
    assert bc["rms_px"] < 1.1 * right["rms_px"]
    # ... the projection error by more than the noise can explain: the right model's error is its
    # uncertainty (~0.47 px here), the small model's is over 2 x that and beyond what it reports
    assert bc["proj_seen_rms_px"] > 2.0 * right["proj_seen_rms_px"]
    assert bc["proj_seen_rms_px"] > 1.5 * bc["proj_std_px"]
    assert right["proj_seen_rms_px"] < 1.5 * right["proj_std_px"]
    assert set(fields) >= {"brown_conrady", "rational", "thin_prism"}


def test_report_table_lists_every_fit(wide_rows):
    rows, _ = wide_rows
    rs = [dict(r, truth="wide (rational)") for r in rows.values()]
    text = mm.report(mm.summarise(rs), 1)
    assert "| wide (rational) | brown_conrady |" in text and "| wide (rational) | rational |" in text
    assert all(math.isfinite(r["rms_px"]) for r in rows.values())


def test_bad_arguments_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert mm.main(["--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err
    assert mm.main(["--trials", "0", "--out", str(tmp_path / "o")]) == 2
