"""The independent renderer (benchmarks/independent_render.py) and its edge-integral bound (benchmarks/independent_bound.py)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from benchmarks.independent_bound import view_edge_jacobian
from benchmarks.independent_render import board_radiance, render_independent, render_linear, rodrigues, unproject
from calib.photometric.coverage import ALL_NAMES, sharp_board
from scenes.camera import Camera, project
from scenes.errors import InputError
from scenes.spec import load_spec, parse_spec
from scenes.target import Chessboard
from scenes.truth import read_ground_truth

# skew and all five distortion terms, so that every term of the Newton inversion is exercised
CAMERA = Camera((200, 150), 160.0, 161.0, 101.3, 74.2, 0.4, (-0.2, 0.05, 0.001, -0.0008, -0.01))
TARGET = Chessboard(5, 4, 0.02)
POSE = ((0.25, -0.2, 0.05), (-0.045, -0.03, 0.24))
LEVELS = (0.05, 0.85, 0.0)


def small_spec(**sensor):
    """The default spec at 240 x 180, 2 views, a 1-pixel-tolerant margin (the library's poses)."""
    spec = load_spec().with_overrides(views=2, size=(240, 180), spp=256)
    d = spec.to_dict()
    d["sensor"].update(sensor)
    return parse_spec(d)


def test_unprojection_inverts_the_camera_model_and_finds_the_true_corners():
    # the truth's corners (scenes.camera.project) unprojected by this module's own Newton inversion and
    # intersected with the board give back the board's corners: the two implementations of the lens agree
    # to round-off (1e-10 m is 1e-8 px here; a wrong sign of one distortion term moves points by >1e-4 m)
    rvec, tvec = np.array(POSE[0]), np.array(POSE[1])
    obj = TARGET.object_points()
    uv = project(obj, rvec, tvec, CAMERA)
    x, y = unproject(uv[:, 0], uv[:, 1], CAMERA)
    R = rodrigues(rvec)
    d = np.stack([x, y, np.ones_like(x)], 1) @ R  # ray directions in the board frame (R^T d)
    tb = R.T @ tvec
    lam = tb[2] / d[:, 2]
    xy = lam[:, None] * d[:, :2] - tb[:2]
    assert np.abs(xy - obj[:, :2]).max() < 1e-10
    # and the colour convention is the target's (scenes.target.Chessboard.reflectance)
    pts = np.random.default_rng(1).uniform(-0.05, 0.13, (2000, 2))
    X = np.c_[pts, np.zeros(len(pts))] @ R.T + tvec
    ref = TARGET.reflectance(pts)
    got = board_radiance(X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], R, tvec, TARGET, (TARGET.dark, TARGET.light, -1.0))
    assert np.array_equal(np.where(np.isnan(ref), -1.0, ref), got)


def test_image_is_the_pixel_area_of_the_sharp_board():
    # against the analytic pixel areas (calib.photometric.coverage, chords of <= 1 px, their own error
    # ~2.5e-5 of a pixel): n x n jittered strata on an edge pixel err by ~ n^-1.5 / 2 of the contrast
    # (DESIGN.md), 0.8 / 2 / 64 = 0.006 at n = 16, so the RMS over the edge pixels is held under 0.01.
    # Pixels away from the board's far edges: coverage.py's squares run one column and row further
    # (range(-1, cols + 1)) into the border than the target's (squares_outline_m), so those are left out.
    # A shift of the whole image is what would bias a calibration: regressing the difference on d image /
    # d cx (cy), its noise is 0.006 / |d image / d cx| ~ 3e-4 px here; 0.003 px is 10 of those.
    rvec, tvec = POSE
    image = render_linear(CAMERA, TARGET, rvec, tvec, LEVELS, 16, np.random.default_rng(3))
    ref, jac, _ = sharp_board(CAMERA, TARGET, rvec, tvec, levels=LEVELS[:2], window=(0, 0, 200, 150))
    u, v = np.meshgrid(np.arange(200.0), np.arange(150.0))
    x, y = unproject(u, v, CAMERA)
    X = np.stack([x, y, np.ones_like(x)], -1) @ rodrigues(rvec)
    tb = rodrigues(rvec).T @ np.array(tvec)
    bxy = (tb[2] / X[..., 2])[..., None] * X[..., :2] - tb[:2]
    s = TARGET.square_m
    ok = (bxy[..., 0] < TARGET.cols * s - 0.3 * s) & (bxy[..., 1] < TARGET.rows * s - 0.3 * s)
    edge = ok & (ref > 0.06) & (ref < 0.84)
    assert edge.sum() > 300
    d = image - ref
    assert np.sqrt(np.mean(d[edge] ** 2)) < 0.01
    assert np.abs(d[ok & ~edge]).max() < 0.05  # off the edges only quadrature on a pixel the probe flagged
    for name in ("cx", "cy"):
        j = jac[..., ALL_NAMES.index(name)][ok]
        shift_px = float(j @ d[ok] / (j @ j))
        assert abs(shift_px) < 3e-3, (name, shift_px)


def test_edge_integral_jacobian_matches_the_analytic_one():
    # two derivatives of the same pixel areas: pieces of 0.01 px given whole to one pixel (an error of ~1 %
    # on the few pixels a piece straddles, ~0.3 % of a column's norm) against the transport theorem on
    # exact pixel pieces. The squares of the far row/column that coverage.py adds are outside this board's
    # window only when they lie off the image, so compare on the pixels both see away from them (as above).
    rvec, tvec = POSE
    vj = view_edge_jacobian(CAMERA, TARGET, rvec, tvec, LEVELS, side=4)
    _, jac, _ = sharp_board(CAMERA, TARGET, rvec, tvec, levels=LEVELS[:2], window=(0, 0, 200, 150))
    mine = np.zeros((150, 200, len(ALL_NAMES)))
    mine[vj.pixels[:, 1], vj.pixels[:, 0]] = vj.jacobian[:, 0, :]
    u, v = np.meshgrid(np.arange(200.0), np.arange(150.0))
    x, y = unproject(u, v, CAMERA)
    R = rodrigues(rvec)
    X = np.stack([x, y, np.ones_like(x)], -1) @ R
    tb = R.T @ np.array(tvec)
    bxy = (tb[2] / X[..., 2])[..., None] * X[..., :2] - tb[:2]
    s = TARGET.square_m
    ok = (bxy[..., 0] < TARGET.cols * s - 0.3 * s) & (bxy[..., 1] < TARGET.rows * s - 0.3 * s)
    for k, name in enumerate(ALL_NAMES):
        a, b = jac[..., k][ok], mine[..., k][ok]
        assert np.linalg.norm(a - b) < 0.01 * np.linalg.norm(a), name


def test_dataset_folder_is_read_by_the_pipeline(tmp_path):
    spec = small_spec()
    out = render_independent(spec, tmp_path / "ds", side=4, progress=False)
    truth = read_ground_truth(out / "ground_truth.json")
    assert [v.name for v in truth.views] == ["view_000", "view_001"]
    img = cv2.imread(str(out / "images" / "view_000.png"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.shape == (180, 240)
    # the same spec, the same files, bit for bit
    again = render_independent(spec, tmp_path / "ds2", side=4, progress=False)
    assert (again / "images" / "view_001.png").read_bytes() == (out / "images" / "view_001.png").read_bytes()


def test_refuses_what_it_does_not_draw(tmp_path):
    d = small_spec().to_dict()
    d["lighting"]["preset"] = "area"
    with pytest.raises(InputError, match="lighting.preset"):
        render_independent(parse_spec(d), tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_agrees_with_mitsuba(variant_llvm, tmp_path):
    # the same spec, noise off, through Mitsuba (256 stratified spp) and through this renderer (16 x 16):
    # both are Monte-Carlo estimates of the same pixel areas, each ~0.006 RMS on an edge pixel (n^-1.5 / 2
    # of the 0.8 contrast), so their difference ~0.009: held under 0.012 in linear units. Through the sRGB
    # curve (slope ~2-6 codes per 0.01 at these levels) that is ~1-2 codes on an edge pixel: mean under 2.
    # Away from the edges both are exact: the codes are identical there.
    # Measured at 800 x 600 (3 views of the default spec): 0.0070 linear, 1.13-1.19 codes on the edge
    # pixels, 0.016-0.020 codes over the whole image.
    from renderer.dataset import render_dataset  # noqa: PLC0415
    from renderer.writers import read_exr  # noqa: PLC0415

    spec = small_spec(noise=False)
    mi = tmp_path / "mitsuba"
    render_dataset(spec, mi, progress=False)
    ours = render_independent(spec, tmp_path / "ours", side=16, progress=False)
    assert json.loads((mi / "ground_truth.json").read_text()) == json.loads((ours / "ground_truth.json").read_text())
    for name in ("view_000", "view_001"):
        a = cv2.imread(str(mi / "images" / f"{name}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        b = cv2.imread(str(ours / "images" / f"{name}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        la, lb = (np.asarray(read_exr(p / "images" / f"{name}.exr"), float) for p in (mi, ours))
        la = la.mean(-1) if la.ndim == 3 else la
        edge = (np.abs(la - 0.05) > 1e-3) & (np.abs(la - 0.85) > 1e-3) & (la > 1e-3)
        assert edge.sum() > 100
        near = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        print(name, "codes: mean |diff| on edge pixels", np.abs(a - b)[edge].mean(), "over the image",
              np.abs(a - b).mean(), "linear RMS on edge pixels", np.sqrt(np.mean((la - lb)[edge] ** 2)))
        assert np.array_equal(a[~near], b[~near])
        assert np.abs(a - b)[edge].mean() < 2.0
        assert np.sqrt(np.mean((la - lb)[edge] ** 2)) < 0.012


def test_acceptance_checks_on_a_small_independent_dataset(tmp_path):
    """benchmarks.independent_acceptance on 4 views at 400 x 300 (default spec, its noise): issue 19's targets.

    The bound against the edge-integral one: the two differ by the pieces' assignment (~0.3 % of a column),
    the independent render's pixel values in the noise (8 x 8 samples) and the extra row and column of dark
    squares that calib/photometric/coverage.py draws in the border (range(-1, cols + 1): more edges, a smaller
    bound). Measured 0.955-0.997 here and 0.99-1.03 on 12 views at 800 x 600; the issue's band is 0.7-1.6,
    0.9-1.1 is held. Refined corners: 0.013 px measured, against a 0.03 px target (their error is the
    refiner's model, deterministic, not the noise draw). The photometric fit against zhang on SB: 0.10 px
    against 0.74 px measured; SB's 0.1 px corner errors are systematic, so one draw does not reorder them.
    """
    from benchmarks.independent_acceptance import run  # noqa: PLC0415

    spec = load_spec().with_overrides(views=4, size=(400, 300), seed=19)
    ds = render_independent(spec, tmp_path / "ds", side=8, progress=False, exr=False)
    m = run(ds, side=8)
    ratios = {p: m["bound"]["crlb_std"][p] / m["independent"]["crlb_std"][p] for p in ("fx", "fy", "cx", "cy")}
    assert all(0.9 < r < 1.1 for r in ratios.values()), ratios
    assert m["det"]["refine"]["det_rms_px"] <= 0.03 < m["det"]["SB"]["det_rms_px"]
    assert m["scores"]["photometric_sharp"]["proj_rms_px"] < m["scores"]["zhang on SB"]["proj_rms_px"]
