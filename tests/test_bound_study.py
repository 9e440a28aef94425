"""Studies with the bound: the ``bound`` and ``image_width`` keys, the efficiency columns, the bound line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.study import StudyError, parse_study
from benchmarks.summary import summarize


def _row(i, fx_err, crlb_fx, proj, crlb_field):
    return {"trial_id": f"0000/sb/{i:05d}", "cell": 0, "detector": "sb", "trial": i, "seed": i, "factors": {"w": 1},
            "status": "ok", "error": "", "metrics": {"crlb_fx": crlb_fx, "crlb_field_rms_px": crlb_field},
            "calibrator": "zhang", "cal_status": "ok", "cal_error": "",
            "cal_metrics": {"fx_err": fx_err, "proj_rms_px": proj}}


def test_efficiency_is_crlb_variance_over_mean_squared_error():
    rows = [_row(0, 0.2, 0.1, 0.5, 0.05), _row(1, -0.4, 0.1, 1.0, 0.05)]
    s = summarize(rows, ["zhang"])[0]["metrics"]
    assert s["efficiency_fx"]["median"] == pytest.approx(0.01 / ((0.04 + 0.16) / 2))
    assert s["efficiency_field"]["median"] == pytest.approx(0.0025 / ((0.25 + 1.0) / 2))
    assert s["efficiency_fx"]["n"] == 2 and math.isnan(s["efficiency_fx"]["p16"])
    assert s["crlb_fx"]["median"] == pytest.approx(0.1)


def test_no_bound_no_efficiency():
    rows = [_row(0, 0.2, 0.1, 0.5, 0.05)]
    for r in rows:
        r["metrics"] = {}
    assert not any(k.startswith("efficiency_") for k in summarize(rows, ["zhang"])[0]["metrics"])


BASE = {"name": "t", "detectors": ["sb"], "calibrators": ["zhang"], "trials": 1}


def test_study_bound_and_image_width_keys():
    st = parse_study({**BASE, "bound": True, "factors": {"image_width": [320, 640]}})
    assert st.bound and all(t.bound for t in st.trial_list())
    cam = st.cell_spec({"image_width": 320}).camera
    base = st.base_spec().camera
    assert cam.image_size == (320, round(320 * base.image_size[1] / base.image_size[0]))
    assert cam.fx == pytest.approx(base.fx * 320 / base.image_size[0])
    with pytest.raises(StudyError, match="'bound' must be true or false"):
        parse_study({**BASE, "bound": "yes"})
    with pytest.raises(StudyError, match="image width >= 16"):
        parse_study({**BASE, "factors": {"image_width": [8]}})


def test_the_plot_draws_the_bound_line(tmp_path):
    pytest.importorskip("matplotlib")
    from benchmarks import plots

    summary = []
    for w, crlb in ((1, 0.1), (2, 0.05)):
        for cal in ("zhang", "opencv"):
            summary.append({"factors": {"w": w}, "detector": "sb", "calibrator": cal, "metrics": {
                "abs_fx_err": {"median": 0.3, "p16": 0.2, "p84": 0.4, "mean": 0.3, "n": 3},
                "crlb_fx": {"median": crlb, "p16": crlb, "p84": crlb, "mean": crlb, "n": 3}}})
    pos = {plots.json_key(1): 1.0, plots.json_key(2): 2.0}
    lines = plots._bound_points(summary, "w", "abs_fx_err", pos)
    assert list(lines) == [""] and sorted(lines[""]) == [(1.0, 0.1), (2.0, 0.05)]
    assert plots.plot_metric(summary, "w", "abs_fx_err", tmp_path / "p.png") is not None
