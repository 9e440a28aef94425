"""benchmarks.photometric_study: the bound of a cell and the report's arithmetic (the study itself is long)."""

from __future__ import annotations

import math
import tomllib

import pytest

from benchmarks import photometric_study as ps
from benchmarks.study import load_study

TINY = """
name = "tiny_photometric"
description = "two fixed views of a 4 x 3 board, for the tests"
base = "default"
seed = 5
trials = 2
calibrators = ["zhang", "opencv", "photometric"]
detectors = ["sb"]

[model]
radial = 2

[overrides.camera]
image_size = [200, 150]
fx = 160.0
fy = 161.0
cx = 101.3
cy = 74.2
dist = [-0.2, 0.05, 0.001, -0.0008, 0.0]

[overrides.target]
cols = 5
rows = 4
square = 0.02
border = 0.01
model = "bilinear"
texels_per_square = 6

[overrides.poses]
views = 3
list = [
  { rvec = [0.25, -0.2, 0.05], tvec = [-0.045, -0.03, 0.24] },
  { rvec = [-0.2, 0.3, -0.1], tvec = [-0.04, -0.035, 0.26] },
  { rvec = [0.1, 0.35, 0.2], tvec = [-0.05, -0.02, 0.25] },
]

[overrides.render]
spp = 16

[factors]
"target.model" = ["bilinear", "exact"]
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "tiny_photometric.toml"
    path.write_text(TINY)
    return load_study(path)


def test_cell_bound_on_the_fits_pixels_and_the_render_error(tiny, variant_llvm):
    b0, b1 = ps.cell_bound(tiny, 0, spp=16), ps.cell_bound(tiny, 1, spp=16)
    names = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"}
    for b in (b0, b1):
        used, full = b["photometric_pixels"], b["all_covered_pixels"]
        assert set(used["crlb_std"]) == names == set(b["render_error_shift"])
        # the fit's pixels are a subset of the covered ones: less information, a larger bound
        for n in names:
            assert used["crlb_std"][n] >= full["crlb_std"][n] * (1 - 1e-9), n
        assert used["field_rms_px"] >= full["field_rms_px"] and used["pixels"] > 500
        assert b["dataset_spp"] == 16 and b["render_error_rel_noise"] > 0
    # each cell's bound is its own board's: the exact cell's the sharp board's (analytic), whose edges carry
    # more information than the bilinear ramps; the exact board's render error (discontinuous edges,
    # 16 spp) is larger than the bilinear one's
    assert (b0["board_model"], b1["board_model"]) == ("bilinear", "exact")
    assert all(b1["photometric_pixels"]["crlb_std"][n] < b0["photometric_pixels"]["crlb_std"][n] for n in names)
    assert b1["render_error_rel_noise"] > b0["render_error_rel_noise"]
    assert "moves an efficient estimate by up to" in ps._render_error_text(b1)


def _record(cell, i, errs, proj):
    out = {"errors": errs, "proj_rms_px": proj, "proj_aligned_rms_px": proj, "stddev": {k: 2.0 for k in errs},
           "status": "ok", "time_s": 1.0, "iterations": 3, "converged": True, "chi2_dof": 1.0}
    # the three calibrators of the original study: the report then describes the bilinear photometric fit
    return {"trial_id": f"{cell:04d}/sb/{i:05d}", "cell": cell,
            "methods": {m: dict(out) for m in ("zhang", "opencv", "photometric")}}


def test_report_divides_mean_squared_error_by_the_bounds_variance(tiny):
    names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]
    # errors of fx: +1, -1, +3, -3 with a bound std of 2: MSE 5, / 4 = 1.25; bias 0; var (ddof 1) 20/3 / 4
    recs = [_record(0, i, {n: (e if n == "fx" else 0.5) for n in names}, 0.3) for i, e in enumerate([1, -1, 3, -3])]
    for r in recs:  # zhang's errors 10 times the photometric fit's: 100 times its MSE
        r["methods"]["zhang"] = {**r["methods"]["zhang"], "errors": {k: 10 * v for k, v in r["methods"]["zhang"]["errors"].items()}}
    std = {n: 2.0 if n == "fx" else 1.0 for n in names}
    bounds = {"0": {"spp": 16, "dataset_spp": 16, "photometric_pixels": {"crlb_std": std, "field_rms_px": 0.1, "pixels": 1000},
                    "all_covered_pixels": {"crlb_std": std, "field_rms_px": 0.08},
                    "render_error_rel_noise": 0.05, "render_error_shift": {n: 0.01 for n in names}}}
    text = ps.report(tiny, recs, bounds)
    assert "| fx | 2 | 125 | 1.25 | 1.25 | +0.00 | 1.67 | 1.00 | 100 | 1 |" in text
    # a constant error of 0.5 with std 1: MSE / var = 0.25, bias +0.50, zero variance
    assert "| k1 | 1 | 25 | 0.25 | 0.25 | +0.50 | 0.00 | 2.00 | 100 | 1 |" in text
    # the field: mean of 0.3^2 over 0.1^2
    assert f"| projection field (px) | 0.1 | {0.09 / 0.01:.3g} | {0.09 / 0.01:.3g} |" in text
    assert "Monte-Carlo relative error sqrt(2/n): zhang " + f"{math.sqrt(2 / 4):.2f}" in text
    assert "## Cell 1" in text and "(no trials yet)" in text


def test_render_once_cell_bound_measures_the_fixed_renders_shift(tiny, variant_llvm, tmp_path):
    """Render once (16 spp here): the cell's one render is kept, and on the exact board its error against the
    analytic image and the fixed shift it gives are measured. 16 spp leaves an error of order the noise
    (the study's 1024 spp gives 0.28 of it; a stratified edge's error falls about as spp^-0.75), so the
    16384-spp render of the same views must be several times closer (spp^-0.5 at least, 32 times)."""
    once = ps.RenderOnce(16, tiny.seed, tmp_path / "linear")
    path = once.render_cell(tiny, 1)
    assert path == once.path(tiny, 1) and path.parent == tmp_path / "linear"
    linear = ps.load_linear(path)
    assert sorted(linear) == ["view_000", "view_001", "view_002"]
    b = ps.cell_bound(tiny, 1, spp=16, linear=linear, once_spp=16)
    ro = b["render_once"]
    assert ro["spp"] == 16 and set(ro["shift"]) == set(b["render_error_shift"])
    assert 0.05 < ro["error_rel_noise"] < 20
    better = ps.RenderOnce(1024, tiny.seed, tmp_path / "linear")
    b2 = ps.cell_bound(tiny, 1, spp=16, linear=ps.load_linear(better.render_cell(tiny, 1)), once_spp=1024)
    assert b2["render_once"]["error_rel_noise"] < ro["error_rel_noise"] / 4
    assert "Render once" in ps._render_once_text(b2) and "column 'render shift'" in ps._render_once_text(b2)
    # on the bilinear board (no analytic image) the error is not measured, and said so
    b0 = ps.cell_bound(tiny, 0, spp=16, linear=ps.load_linear(once.render_cell(tiny, 0)), once_spp=16)
    assert b0["render_once"]["shift"] is None and "not measured" in ps._render_once_text(b0)


def test_render_once_trial_is_the_once_specs_dataset(tiny, variant_llvm, tmp_path):
    """A trial in render-once mode scores the dataset of its spec with render.spp and render.seed set (cached
    under that spec's key), written from the cell's one render: its linear renders are the cell's."""
    from benchmarks.cache import cached_path  # noqa: PLC0415
    from scenes.spec import parse_spec  # noqa: PLC0415

    once = ps.RenderOnce(16, tiny.seed, tmp_path / "linear")
    path = once.render_cell(tiny, 1)
    trial = next(t for t in tiny.trial_list() if t.cell == 1 and t.index == 1)
    rec = ps.run_trial(trial, tmp_path / "cache", ("zhang", "opencv"), once, path)
    assert rec["render_once_spp"] == 16 and "error" not in rec, rec.get("error")
    spec = once.spec(parse_spec(trial.spec))
    assert (spec.render.spp, spec.render.seed, spec.seed) == (16, tiny.seed, trial.seed)
    folder = cached_path(spec, tmp_path / "cache")
    assert (folder / "ground_truth.json").is_file()
    assert parse_spec(tomllib.loads((folder / "spec.toml").read_text())) == spec


def test_an_output_folder_of_the_other_mode_is_refused(tmp_path):
    recs = [{"trial_id": "0001/sb/00000", "cell": 1, "methods": {}}]
    ps._check_mode(recs, 0, tmp_path / "t.jsonl")  # the same mode: fine
    with pytest.raises(ps.InputError, match="rendered per trial; this run's are rendered once at 4096 spp"):
        ps._check_mode(recs, 4096, tmp_path / "t.jsonl")
    with pytest.raises(ps.InputError, match="rendered once at 4096 spp; this run's are rendered per trial"):
        ps._check_mode([{**recs[0], "render_once_spp": 4096}], 0, tmp_path / "t.jsonl")


def test_render_once_spp_that_the_sampler_cannot_take_exits_2(tmp_path, capsys):
    code = ps.main(["--render-once-spp", "1000", "--out", str(tmp_path / "o"), "--trials", "0,1"])
    assert code == 2 and "render.spp must be a perfect square" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything is written


def test_render_draws_measure_the_spread_of_a_fresh_renders_shift(tiny, variant_llvm):
    """``render_draws``: independent renders at the datasets' spp (16 here), each against the analytic image.
    Their mean square shift is the spread plus the mean squared, and a 16-spp render's error is of order the
    noise (module test above), so the spread is not zero; the bilinear board has no analytic image: none."""
    b = ps.cell_bound(tiny, 1, spp=16, render_draws=3)
    d = b["render_draws"]
    assert (d["spp"], d["draws"]) == (16, 3) and set(d["shift_var"]) == set(b["render_error_shift"])
    assert all(v > 0 for v in d["shift_var"].values()) and d["error_rel_noise"] > 0.05
    text = ps._render_draws_text(d)
    assert "3 independent renders of the views at 16 spp" in text and "sqrt(2/2) = 1.00" in text
    assert "render_draws" not in ps.cell_bound(tiny, 0, spp=16, render_draws=3)
