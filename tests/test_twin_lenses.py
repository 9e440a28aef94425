"""benchmarks.twin.run's parameter table for every lens of the table (twin_report.json's "parameters")."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.twin.run import PARAMS, _params
from calib.zhang import calibrate
from scenes.spec import load_spec
from tests.test_explain_lenses import _truth


@pytest.mark.parametrize("lens", ["brown_conrady", "rational", "fisheye"])
def test_params_name_the_lens_coefficients(lens):
    spec, gt = (load_spec().with_overrides(views=6), None) if lens == "brown_conrady" else _truth(lens, views=8)
    if gt is None:
        from scenes.truth import make_ground_truth  # noqa: PLC0415

        gt = make_ground_truth(spec)
    rng = np.random.default_rng(0)
    res = calibrate([v.object_points for v in gt.views],
                    [v.image_points + rng.normal(0, 0.1, v.image_points.shape) for v in gt.views],
                    spec.camera.image_size, lens=lens)
    p = _params(res)
    assert tuple(p) == res.camera.param_names
    assert [p[k]["value"] for k in p] == res.camera.to_vector().tolist()
    assert all(p[k]["std"] == res.stddev.get(k) for k in p)
    if lens == "brown_conrady":
        assert tuple(p) == PARAMS  # the report's brown_conrady table as it was
    else:
        assert "k4" in p and (lens != "fisheye" or "p1" not in p)


@pytest.mark.parametrize("truth_lens, fit", [("fisheye", "fisheye"), ("rational", "rational"),
                                             ("rational", "brown_conrady")])
def test_a_trial_stores_every_coefficients_std_and_z(truth_lens, fit):
    # benchmarks.trial: each reported std of the fitted lens's coefficients, its z where the truth has the
    # same coefficient (a different lens: the score compares K only, so no z for the others); every
    # stored metric is registered (benchmarks.metrics reads the lens table)
    from benchmarks.metrics import known_metrics  # noqa: PLC0415
    from benchmarks.trial import calibrate_and_score  # noqa: PLC0415
    from calib.detection.detect import oracle_observations  # noqa: PLC0415
    from scenes.spec import rng_for  # noqa: PLC0415

    spec, gt = _truth(truth_lens, views=8)
    obs = oracle_observations(gt, 0.1, rng_for(1, "oracle"))
    out = calibrate_and_score("zhang", obs, gt, {"lens": fit}, field_cols=16, available={"zhang": True})
    assert out["status"] == "ok", out["error"]
    m = out["metrics"]
    lens = out["result"].camera.lens
    assert all(f"{n}_std" in m for n in lens.coeff_names)
    same = truth_lens == fit
    assert all((f"{n}_z" in m) == same for n in lens.coeff_names)
    assert set(m) <= known_metrics(), sorted(set(m) - known_metrics())
