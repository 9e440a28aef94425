"""A board trimmed through its outer squares (calib.photometric.trim): the widths measured, the photometric fit's masks.

Images: benchmarks/independent_render.py (ray-cast supersampling of the
target's ``reflectance`` geometry, its own camera model), which draws a
:class:`TrimmedChessboard` from its ``squares_outline_m``: nothing of
calib.photometric draws them. The trimmed board has a thin light border
(0.15 of a square) and a black background beyond, as OpenCV's sample webcam
board has its dark frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.independent_render import render_independent, render_linear
from calib.calibrators.registry import ImageSet
from calib.photometric import PhotometricError, PhotometricOptions, calibrate_photometric
from calib.result import DEFAULT_MODEL
from calib.photometric.trim import OUTER_NAMES, TrimmedChessboard, measure_outer_widths_m
from scenes.camera import Camera
from scenes.spec import load_spec
from scenes.target import Chessboard
from scenes.truth import read_ground_truth
from tests.test_photometric import _detect

CAMERA = Camera((320, 240), 300.0, 300.0, 160.3, 119.6, 0.0, (-0.15, 0.05, 0.0, 0.0, 0.0))
TARGET = Chessboard(7, 5, 0.02, border_m=0.003)
WIDTHS = (0.55, 1.0, 0.45, 0.7)  # squares: x0 and x1 trimmed (as the webcam board), y1 too, y0 whole
POSES = [((0.2, -0.25, 0.05), (-0.06, -0.04, 0.30)), ((-0.25, 0.2, -0.1), (-0.065, -0.045, 0.32)),
         ((0.1, 0.3, 0.15), (-0.07, -0.035, 0.31))]
LEVELS = (0.05, 0.85, 0.0)


def _trimmed(widths=WIDTHS, target=TARGET):
    return TrimmedChessboard.of(target, np.asarray(widths) * target.square_m)


def test_trimmed_board_geometry():
    b = _trimmed()
    s = TARGET.square_m
    assert np.allclose(b.squares_outline_m(), (-0.55 * s, -s, 6 * s + 0.45 * s, 4 * s + 0.7 * s))
    # the reflectance follows: dark just inside a trimmed edge, light (border) just beyond it
    assert b.reflectance(np.array([[-0.5 * s, 1.5 * s]]))[0] == b.dark
    assert b.reflectance(np.array([[-0.6 * s, 1.5 * s]]))[0] == b.light
    with pytest.raises(ValueError, match="outer_m"):
        TrimmedChessboard.of(TARGET, (0.01, 0.0, 0.01, 0.01))


@pytest.mark.parametrize("widths", [WIDTHS, (1.0, 1.0, 1.0, 1.0)])
def test_measures_the_outer_widths(widths):
    """Noise-free renders at the true poses, each view alone: each side's width from 0.03 of a square inside to 0.005 outside.

    The quarter point (EDGE_LEVEL) of the pixel-area edge lies inside the edge by a quarter of the pixel's
    width across it, 0.25-0.35 px (0.0125-0.018 of these 20-pixel squares); the profile's samples are 1/200
    of a square apart and interpolated. A whole side is measured as whole (within WHOLE_TOL: taken as whole).
    """
    board = _trimmed(widths)
    ims = [render_linear(CAMERA, board, r, t, LEVELS, side=8, rng=np.random.default_rng(k))
           for k, (r, t) in enumerate(POSES)]
    for im, (r, t) in zip(ims, POSES):
        got = measure_outer_widths_m([im], CAMERA, TARGET, [r], [t]) / TARGET.square_m
        for name, w, g in zip(OUTER_NAMES, widths, got):
            assert (g == 1.0) if w == 1.0 else -0.03 < g - w < 0.005, (name, w, g)


def test_dark_beyond_a_whole_square_is_whole():
    # no border: the squares end on the black background, no line turns light, every side is whole
    board = dataclasses.replace(TARGET, border_m=0.0)
    ims = [render_linear(CAMERA, board, r, t, LEVELS, side=4) for r, t in POSES]
    got = measure_outer_widths_m(ims, CAMERA, TARGET, [p[0] for p in POSES], [p[1] for p in POSES])
    assert np.all(got == TARGET.square_m)


@pytest.fixture(scope="module")
def trimmed_dataset(tmp_path_factory):
    """4 views at 400 x 300 of the default spec's camera and poses (its sensor noise), the board trimmed as the webcam's."""
    spec = load_spec().with_overrides(views=4, size=(400, 300), seed=23)
    t = spec.target
    board = TrimmedChessboard.of(dataclasses.replace(t, border_m=0.15 * t.square_m),
                                 (0.55 * t.square_m, t.square_m, 0.5 * t.square_m, t.square_m))
    ds = render_independent(dataclasses.replace(spec, target=board), tmp_path_factory.mktemp("trim") / "ds", side=8,
                            progress=False, exr=False)
    return ds, spec, board


def _fit(ds, spec, outer):
    obs = _detect(ds / "images", spec.target)
    images = ImageSet({n: ds / "images" / f"{n}.png" for n in obs.names}, spec.target, spec.sensor)
    return calibrate_photometric(obs, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", outer_squares=outer))


def test_photometric_fit_of_a_trimmed_board(trimmed_dataset):
    """With the widths measured the fit is the sharp board's; taken as whole squares it is not.

    Measured here, each view's widths within 0.03 of a square of the truth, mostly inside it (the quarter
    point's offset, the fitted pose's error at the outline and the noise; the masks' margin holds
    ``slack_px`` = 1 px of error, 0.05 of a square at these 20-pixel squares); intrinsics 1.3-2.2 reported
    stds from the truth with chi-square/dof 1.80. The same
    views of a whole board give 1.5-3.2 stds and 1.77 (the independent renderer's own 8 x 8 samples per
    pixel and its sensor's codes, the same with or without the trim). Whole squares assumed, the masks hold
    the light strip and the black background beyond the trimmed edges, which the model draws as dark
    squares: chi-square/dof 635, fx 58 stds off.
    """
    ds, spec, board = trimmed_dataset
    truth = read_ground_truth(ds / "ground_truth.json").camera
    res = _fit(ds, spec, "measured")
    st = res.stages["photometric"]
    got = np.array([[w[n] for n in OUTER_NAMES] for w in st["outer_squares_m"].values()])
    assert np.all(np.abs(got - np.array(board.outer_m)) < 0.05 * board.square_m), got
    errs = {p: (getattr(res.camera, p) - getattr(truth, p)) / res.stddev[p] for p in ("fx", "fy", "cx", "cy")}
    assert all(abs(e) < 4 for e in errs.values()), errs
    assert st["chi2_dof"] < 2.0
    assert st["tone"] is None  # a dataset: its spec says its codes are sRGB, so tone "auto" fits none
    whole = _fit(ds, spec, "whole")
    assert all(w == {n: board.square_m for n in OUTER_NAMES} for w in whole.stages["photometric"]["outer_squares_m"].values())
    assert whole.stages["photometric"]["chi2_dof"] > 10 * st["chi2_dof"]
    assert max(abs(getattr(whole.camera, p) - getattr(truth, p)) / whole.stddev[p] for p in ("fx", "fy")) > 10


def test_refuses_an_unknown_outer_squares_option(trimmed_dataset):
    ds, spec, _ = trimmed_dataset
    with pytest.raises(PhotometricError, match="outer_squares must be one of"):
        _fit(ds, spec, "cut")
