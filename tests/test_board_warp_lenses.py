"""``calibrate --board-warp`` with every lens of the table: rational, thin_prism, fisheye (calib.zhang.board_warp)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calib.model import Model
from calib.zhang import calibrate
from calib.zhang.board_warp import WarpedProblem
from calib.zhang.inputs import pack_views
from calib.zhang.problem import ParameterMap
from scenes.spec import load_spec, parse_spec
from scenes.truth import make_ground_truth
from tests.test_zhang_board_warp import check_warp_jacobian

LIBRARY = Path(__file__).resolve().parents[1] / "scenes" / "library"
SIGMA_PX = 0.1
# benchmarks/model_mismatch.py's wide rational lens (k4 = 0.62: the denominator matters), and with prism terms
_RATIONAL = (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004)
_PRISM = (0.0015, -0.0004, -0.0011, 0.0003)


def warped_truth(lens: str, x_m: float, y_m: float, views: int):
    """A bowed board seen through a ``lens`` camera: the truth (exact corners) of its spec."""
    if lens == "fisheye":
        d = load_spec(LIBRARY / "fisheye.toml").to_dict()
    else:
        d = load_spec().to_dict()
        dist = _RATIONAL + (_PRISM if lens == "thin_prism" else ())
        d["camera"].update(model=lens, dist=list(dist), fx=640.0, fy=641.0)
    d["target"]["warp"] = {"model": "mrcal", "x_m": x_m, "y_m": y_m}
    d["poses"]["views"] = views
    spec = parse_spec(d)
    return spec, make_ground_truth(spec)


@pytest.mark.parametrize("lens", ["rational", "thin_prism", "fisheye"])
def test_jacobian_matches_central_differences(lens):
    # tests/test_zhang_board_warp.py's check with the lens's own columns (steps scaled to each parameter:
    # truncation O(h^2) and round-off O(eps / h) both near 1e-8 relative; a wrong lens term is off by O(1))
    spec, gt = warped_truth(lens, 0.002, -0.001, views=4)
    rng = np.random.default_rng(5)
    views = pack_views([v.object_points for v in gt.views], [v.image_points for v in gt.views], spec.camera.image_size)
    params = ParameterMap(Model(lens=lens))
    problem = WarpedProblem(views, params)
    assert len(params.names) == len(Model(lens=lens).free_parameters()) > 4 + len(spec.camera.lens.prism)
    g = np.concatenate([params.free(spec.camera.to_vector()) * (1 + 1e-3 * rng.normal(size=len(params.names))),
                        [0.0015, -0.0005]])
    poses = np.array([np.concatenate([v.rvec, v.tvec]) for v in gt.views]) + 1e-3 * rng.normal(size=(4, 6))
    check_warp_jacobian(problem, g, poses)


@pytest.mark.parametrize("lens", ["rational", "fisheye"])
def test_board_warp_recovers_the_bow_through_the_lens(lens):
    """A 2 x -1 mm bow, exact corners of the lens plus 0.1 px Gaussian noise, 15 views, 3 noise draws.

    The noise is exactly the model's, so the fitted bow is within 4 of its reported stds (a
    Gaussian's 4-sigma: 6e-5 per draw) and the reported std is far below the bow (< 10 %, so
    the check can fail: a fit that ignored the bow is off by the whole bow). The flat fit of
    the same corners cannot absorb the bow: its RMS is larger.
    """
    spec, gt = warped_truth(lens, 0.002, -0.001, views=15)
    obj = [v.object_points for v in gt.views]
    true = np.array([0.002, -0.001])
    for seed in range(3):
        rng = np.random.default_rng(seed)
        img = [v.image_points + rng.normal(0, SIGMA_PX, v.image_points.shape) for v in gt.views]
        warp = calibrate(obj, img, spec.camera.image_size, lens=lens, board_warp=True)
        flat = calibrate(obj, img, spec.camera.image_size, lens=lens)
        w, sd = warp.board_warp["board_warp_m"], warp.board_warp["board_warp_stddev_m"]
        assert np.all(sd < 0.1 * np.abs(true)), sd
        assert np.all(np.abs(w - true) < 4 * sd), (w, sd)
        assert warp.camera.model == lens and set(warp.stddev) >= set(spec.camera.lens.coeff_names[:2])
        assert abs(warp.camera.fx - spec.camera.fx) < 4 * warp.stddev["fx"]
        assert warp.rms < flat.rms


def test_rendered_fisheye_bowed_board(tmp_path):
    """Render (the bow a displaced mesh), detect with findChessboardCornersSB, calibrate --lens fisheye --board-warp.

    The detector's error (about 0.15 px RMS here, SB's ~0.14 px on renders: DESIGN.md) is the
    noise; the reported std is computed from that RMS, but SB's error is partly a bias shared by a
    view's corners, not independent: measured 3.0 and 1.0 stds on this dataset, so 6 stds (0.2 mm
    of a 2 mm bow, 10 %) is the tolerance; a flat-board result has no bow to compare.
    """
    from benchmarks.cli import main  # noqa: PLC0415

    spec = tmp_path / "fisheye_warp.toml"
    text = (LIBRARY / "fisheye.toml").read_text()
    assert "\n[target]\n" in text
    spec.write_text(text.replace("\n[target]\n", '\n[target]\nwarp = { model = "mrcal", x_m = 0.002, y_m = -0.001 }\n'))
    ds, obs, res = tmp_path / "ds", tmp_path / "obs.json", tmp_path / "z.json"
    assert main(["render", str(spec), "--out", str(ds), "--views", "12", "--size", "640x512", "--spp", "16",
                 "--no-exr", "--quiet"]) == 0
    assert main(["detect", str(ds), "--detector", "sb", "-o", str(obs), "--quiet"]) == 0
    assert main(["calibrate", str(obs), "--lens", "fisheye", "--board-warp", "-o", str(res)]) == 0
    r = json.loads(res.read_text())
    assert r["model"]["lens"] == "fisheye" and r["model"]["board_warp"] is True
    w, sd = np.array(r["board_warp_m"]), np.array(r["board_warp_stddev_m"])
    print("bow", w, "std", sd, "rms", r["rms_px"])
    assert np.all(np.abs(w - [0.002, -0.001]) < 6 * sd), (w, sd)
    assert np.all(sd < 0.05 * 0.002)
