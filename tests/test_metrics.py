"""benchmarks/metrics.py: one registry of the metrics, and what reads it (study parser, plots, table, regress)."""

from __future__ import annotations

import pytest

from benchmarks.metrics import BETTER, KNOWN_CALIBRATORS, axis_label, known_metrics, metric, registry
from benchmarks.regress import METRICS as REGRESS_METRICS
from benchmarks.regress import checks
from benchmarks.table import SCORE_ROWS


def test_every_metric_is_complete():
    for name, m in registry().items():
        assert m.name == name and m.label and m.better in BETTER, m
    assert {f"agree_{c}_px" for c in KNOWN_CALIBRATORS} <= known_metrics()
    assert "agree_cmd:mine_px" in known_metrics(("zhang", "cmd:mine"))
    assert metric("agree_cmd:mine_px").unit == "px" and metric("no_such_metric") is None


def test_signed_errors_have_their_abs_twin():
    for name, m in registry().items():
        if name.endswith("_err") and not name.startswith("abs_"):
            twin = metric(f"abs_{name}")
            assert twin is not None and twin.unit == m.unit and twin.better == "lower", name


def test_labels_and_units():
    # the plots' axis labels (as they were when plots.py kept its own table)
    assert axis_label("proj_rms_px") == "projection error field RMS [px]"
    assert axis_label("abs_k1_err") == "|k1 error|"
    assert axis_label("abs_fx_rel_pct") == "|fx (alpha) relative error| [%]"
    assert axis_label("unregistered_thing") == "unregistered_thing"
    assert dict((n, (label, s)) for n, label, s in SCORE_ROWS)["trans_err_m"] == ("translation error RMS [mm]", 1000.0)


def test_regress_compares_lower_is_better_metrics():
    """The baseline's rule (new > baseline x (1 + rel) + abs regresses) holds for every compared metric."""
    for names in REGRESS_METRICS.values():
        assert all(metric(n) is not None and metric(n).better == "lower" for n in names)


@pytest.mark.parametrize("name, new, status", [("proj_rms_px", 1.2, "fail"), ("proj_rms_px", 0.8, "improved"),
                                               ("efficiency_field", 0.8, "fail"), ("efficiency_field", 1.2, "improved"),
                                               ("efficiency_field", 1.01, "pass")])
def test_regress_reads_which_way_is_better(name, new, status):
    row = {"cell": 0, "detector": "oracle", "calibrator": "zhang", "factors": {}, "ok": 3, "trials": 3, "unavailable": 0}
    recs = checks("s", [{**row, "median": {name: 1.0}}], [{**row, "median": {name: new}}], {"rel": 0.05, "abs": 0.0})
    assert [r["status"] for r in recs if r["metric"] == name] == [status]
