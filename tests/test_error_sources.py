"""The error_sources study: its factor (one entry per source), its cells, its first table."""

from __future__ import annotations

import json

import pytest

from benchmarks import error_sources
from benchmarks.report import write_results
from benchmarks.runner import run_study
from benchmarks.study import StudyError, load_study, parse_study

SMALL = {
    "name": "sources_small",
    "base": "default",
    "seed": 5,
    "trials": 3,
    "calibrators": ["zhang", "zhang_warp"],
    "detectors": ["oracle"],
    "oracle_sigma_px": 0.1,
    "overrides": {"poses": {"views": 8}},
    "factors": {"error_source": ["none", "board_bow=1", "board_scale=1"]},
}


def test_all_expands_to_every_source_alone_at_three_levels():
    values = error_sources.expand(["none", "all"])
    assert values[0] == "none"
    assert len(values) == 1 + 3 * len(error_sources.SOURCES)
    study = load_study("error_sources")
    assert study.factors["error_source"] == values
    cells = study.cells()
    clean = study.cell_spec(cells[0]).to_dict()
    assert cells[0]["error_source"] == "none" and study.cell_spec(cells[0]).board_shape.is_design

    def flat(d, prefix=""):
        return {f"{prefix}{k}": v for sec, t in d.items() if isinstance(t, dict) for k, v in
                {f"{sec}.{kk}": vv for kk, vv in t.items()}.items()}

    for cell in cells[1:]:
        name, level = error_sources.parse(cell["error_source"])
        keys = error_sources.SOURCES[name].settings(level)
        d = flat(study.cell_spec(cell).to_dict())
        changed = {k for k in set(d) | set(flat(clean)) if d.get(k) != flat(clean).get(k)}
        # that source's keys (and the resolved defaults of their sections), no other source's
        assert changed and {k.split(".")[0] for k in changed} <= {k.split(".")[0] for k in keys}, (cell, changed)
        for k, v in keys.items():
            assert d[k] == v or (isinstance(v, float) and d[k] == pytest.approx(v)), (k, d[k], v)


@pytest.mark.parametrize("bad", ["board_bow=x", "bent", "board_bow"])
def test_bad_source_values(bad):
    if bad == "board_bow":  # a bare name is fine: its three levels
        assert len(parse_study({**SMALL, "factors": {"error_source": [bad]}}).cells()) == 3
        return
    with pytest.raises(StudyError, match="factors.error_source"):
        parse_study({**SMALL, "factors": {"error_source": ["none", bad]}})


def test_first_table_is_the_reports_first_and_matches_the_summary(tmp_path):
    study = parse_study(SMALL)
    run = run_study(study, tmp_path, workers=1, progress=False)
    assert run.failed == 0
    report = write_results(study, tmp_path, with_plots=True).read_text()
    assert report.index("## What each error source costs") < report.index("## Summary")
    assert (tmp_path / "plots" / "error_sources.png").is_file()
    summary = json.loads((tmp_path / "summary.json").read_text())
    rows = {(r["source"], r["calibrator"]): r for r in error_sources.first_table_rows(summary)}
    med = {(s["factors"]["error_source"], s["calibrator"]): s["metrics"]["proj_rms_px"]["median"] for s in summary}
    bow = rows[("board_bow", "zhang")]
    assert bow["proj_cost_px"] == pytest.approx(med[("board_bow=1", "zhang")] - med[("none", "zhang")])
    assert f"| board_bow | 1 mm | oracle | zhang | {bow['proj_rms_px']:.3g} (" in report
    # the physics, coarsely: a 1 mm bow biases the flat fit's fx by many of its reported stds; the warp fit
    # models it and does not move (its shift is of the order of the noise, 1 std)
    assert bow["fx_shift_sd"] > 3
    assert abs(rows[("board_bow", "zhang_warp")]["fx_shift_sd"]) < 1
