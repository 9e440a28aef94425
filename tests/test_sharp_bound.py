"""The sharp board's analytic edge-coverage model and the bound built on it (calib.photometric.coverage)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib.photometric.coverage import ALL_NAMES, _rectangle_vertices, sharp_board, square_polygons_m
from calib.result import DEFAULT_MODEL
from calib.uncertainty.bound import POSE_PARAMS, crlb, free_intrinsics
from scenes.camera import Camera, project
from scenes.spec import LightingSpec, RenderSpec, SensorSpec
from scenes.target import Chessboard
from tests._polygon import area_in_box
from tests._supersampled_board import clipped_values, edge_pixels

CAMERA = Camera((200, 150), 160.0, 161.0, 101.3, 74.2, 0.0, (-0.2, 0.05, 0.001, -0.0008, -0.01))
TARGET = Chessboard(5, 4, 0.02)
POSES = [((0.25, -0.2, 0.05), (-0.045, -0.03, 0.24)), ((-0.2, 0.3, -0.1), (-0.04, -0.035, 0.26)),
         ((0.1, 0.35, 0.2), (-0.05, -0.02, 0.25))]
LEVELS = (0.05, 0.85)
WINDOW = (0, 0, 200, 150)


def _step(camera, rvec, tvec, name, delta):
    """``(camera, rvec, tvec)`` with ``name`` (a name of :func:`all_names`) moved by ``delta``."""
    r, t = np.array(rvec, float), np.array(tvec, float)
    if name in POSE_PARAMS:
        k = POSE_PARAMS.index(name)
        (r if k < 3 else t)[k % 3] += delta
        return camera, r, t
    v = camera.to_vector()
    v[camera.param_names.index(name)] += delta
    return Camera.from_vector(camera.image_size, v, camera.model), r, t


def test_coverage_is_the_area_inside_the_projected_squares():
    # reference: Sutherland-Hodgman clipping of every projected square by every pixel (tests/_polygon.py),
    # squares subdivided 40 times a side; the model cuts them into pieces of <= 1 px. The two chord
    # approximations of the distorted edges differ by ~ curvature x length^2 (measured 2.5e-5 of a
    # pixel's area at most): 2e-4 leaves margin and is far below a misplaced edge (0.01 px -> 1e-2).
    rvec, tvec = POSES[0]
    image, _, cover = sharp_board(CAMERA, TARGET, rvec, tvec, levels=LEVELS, window=WINDOW)
    dark, outline = square_polygons_m(TARGET)
    ref_dark = np.zeros((150, 200))
    for poly in _rectangle_vertices(dark, np.full(len(dark), 40)):
        uv = project(np.c_[poly, np.zeros(len(poly))], np.array(rvec), np.array(tvec), CAMERA)
        c0, r0 = np.floor(uv.min(0)).astype(int)
        c1, r1 = np.ceil(uv.max(0)).astype(int) + 1
        for r in range(max(r0, 0), min(r1, 150)):
            for c in range(max(c0, 0), min(c1, 200)):
                ref_dark[r, c] += area_in_box(uv, c - 0.5, c + 0.5, r - 0.5, r + 0.5)
    poly = _rectangle_vertices(outline, [200])[0]
    uv = project(np.c_[poly, np.zeros(len(poly))], np.array(rvec), np.array(tvec), CAMERA)
    ref_board = np.array([[area_in_box(uv, c - .5, c + .5, r - .5, r + .5) for c in range(200)] for r in range(150)])
    assert np.abs(cover - ref_board).max() < 2e-4
    ref = LEVELS[1] * ref_board + (LEVELS[0] - LEVELS[1]) * ref_dark
    assert np.abs(image - ref).max() < 2e-4
    assert ref_dark.max() > 0.99 and np.count_nonzero((ref_dark > 0.01) & (ref_dark < 0.99)) > 300


@pytest.mark.parametrize("name,h", [("fx", 1e-5), ("cy", 1e-5), ("skew", 1e-5), ("k1", 1e-7), ("p2", 1e-8),
                                    ("k3", 1e-7), ("rvec_y", 1e-7), ("tvec_x_m", 1e-8), ("tvec_z_m", 1e-8)])
def test_analytic_derivative_is_the_derivative_of_the_area(name, h):
    # central differences of the model's own area, steps moving the edges by ~1e-5 px. The area has
    # kinks where a nearly axis-parallel piece crosses a pixel line (its derivative jumps), so on those
    # few pixels the difference errs by ~ the step's motion (measured: 1.3e-4 of the norm at 1e-3 px,
    # 1e-5 at 1e-4 px, scaling with it); elsewhere truncation ~ h^2 and round-off ~ 1e-16 / h.
    # 1e-5 px steps: an error of 2e-5 of the norm is a few times that, and a wrong sign or factor is 1.
    rvec, tvec = POSES[1]
    _, jac, _ = sharp_board(CAMERA, TARGET, rvec, tvec, levels=LEVELS, window=WINDOW)
    a = jac[..., ALL_NAMES.index(name)]

    def ev(d):
        c, r, t = _step(CAMERA, rvec, tvec, name, d)
        return sharp_board(c, TARGET, r, t, levels=LEVELS, window=WINDOW)[0]

    fd = (ev(h) - ev(-h)) / (2 * h)
    assert np.linalg.norm(a) > 0
    assert np.linalg.norm(fd - a) <= 2e-5 * np.linalg.norm(a)


def _motion_step(camera, rvec, tvec, name, motion_px):
    """A step of ``name`` that moves the board's image (a grid over the whole board) by at most ``motion_px``."""
    x0, y0, x1, y1 = TARGET.outline_m()
    gx, gy = np.meshgrid(np.linspace(x0, x1, 4 * (TARGET.cols + 3)), np.linspace(y0, y1, 4 * (TARGET.rows + 3)))
    obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    base = project(obj, np.array(rvec), np.array(tvec), camera)
    probe = 1e-6 if name in POSE_PARAMS or name in ("p1", "p2") else 1e-4
    c, r, t = _step(camera, rvec, tvec, name, probe)
    return motion_px * probe / np.max(np.linalg.norm(project(obj, r, t, c) - base, axis=1))


def test_sharp_bound_matches_an_independent_clipping_bound():
    # Independent of the model's integration and derivative: each edge pixel's radiance by clipping every
    # projected square (8 chords a side) and the outline by the pixel's square (tests/_polygon.py, no
    # Green's theorem), derivatives by central differences moving the board's image by 1e-3 px
    # (tests/_supersampled_board.py). Their differences: the chords (8 a side against <= 1 px: the column
    # norms of k1, k2, whose motion is largest on the outer squares, differ by 0.6-2 %), kinks on a few
    # pixels (1e-4 of a column at this step) and the 0.5 % of the column the 4 x 4 probe of edge pixels
    # misses. Measured ratios 0.98-1.03; the target is 0.7-1.6, we hold them to 0.9-1.1.
    # (A point-sampled check, 16 x 16 points a pixel, was tried first: its ~10 % per-pixel noise is
    # spurious information that this near-degenerate 2-view problem takes at face value, 5 x too small.)
    model = {**DEFAULT_MODEL, "radial": 2, "tangential": False}  # fewer columns: each costs 2 evaluations
    ratios = analytic_over_clipping_crlb_std(CAMERA, model)
    print("analytic / clipping crlb_std:", {n: round(r, 3) for n, r in ratios.items()})
    assert all(0.9 < r < 1.1 for r in ratios.values()), ratios


@dataclasses.dataclass
class _VJ:
    image: np.ndarray
    jacobian: np.ndarray
    names: tuple


def test_dataset_bound_of_an_exact_board_is_the_sharp_board():
    bound_mod = pytest.importorskip("benchmarks.bound", reason="needs Mitsuba's llvm variant")
    model = {**DEFAULT_MODEL, "radial": 2}
    out = bound_mod.bound_of_views(CAMERA, TARGET, POSES[:2], render=RenderSpec(spp=16), lighting=LightingSpec(),
                                   sensor=SensorSpec(), model=model, render_error=False)
    assert out["board_model"] == "exact" and out["jacobian_spp"] == 0
    bil = bound_mod.bound_of_views(CAMERA, dataclasses.replace(TARGET, model="bilinear", texels_per_square=6),
                                   POSES[:2], render=RenderSpec(spp=16), lighting=LightingSpec(), sensor=SensorSpec(),
                                   model=model, render_error=False)
    assert bil["board_model"] == "bilinear"
    # a sharp edge carries more information than a one-texel ramp (here ~2 px wide)
    assert all(out["crlb_std"][n] < bil["crlb_std"][n] for n in ("fx", "fy", "cx", "cy"))


@pytest.mark.parametrize("cols, rows", [(5, 4), (9, 6), (10, 10)])
def test_square_polygons_are_the_targets_dark_squares(cols, rows):
    """The coverage model's dark rectangles are exactly the board's dark squares (no square in the border).

    Sampled on a grid of points 1/8 square apart over the whole physical board,
    border included, a point is dark in :meth:`Chessboard.reflectance` if and
    only if it lies inside one of :func:`square_polygons_m`'s rectangles.
    """
    target = Chessboard(cols, rows, 0.02, border_m=0.03)
    dark, outline = square_polygons_m(target)
    x0, y0, x1, y1 = outline[0]
    xs, ys = np.meshgrid(np.arange(x0, x1, 0.02 / 8) + 0.02 / 16, np.arange(y0, y1, 0.02 / 8) + 0.02 / 16)
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    inside = np.zeros(len(xy), bool)
    for a, b, c, d in dark:
        inside |= (xy[:, 0] > a) & (xy[:, 0] < c) & (xy[:, 1] > b) & (xy[:, 1] < d)
    np.testing.assert_array_equal(inside, target.reflectance(xy) == target.dark)


def analytic_over_clipping_crlb_std(camera, model) -> dict:
    """Per free intrinsic: the bound's std from :func:`sharp_board` over the independent clipping bound's.

    The independent bound: each edge pixel's radiance by clipping every projected square by the pixel
    (tests/_polygon.py), derivatives by central differences moving the board's image by 1e-3 px, on the
    first two of :data:`POSES` (also used by tests/test_bound_lenses.py for the other lenses).
    """
    from renderer import noise  # noqa: PLC0415 (renderer: its package imports Mitsuba)

    sensor = SensorSpec()
    names = free_intrinsics(model)
    params = names + POSE_PARAMS
    ana, ind, var_a, var_i = [], [], [], []
    for rvec, tvec in POSES[:2]:
        image, jac, _ = sharp_board(camera, TARGET, rvec, tvec, levels=LEVELS, window=WINDOW, params=params)
        ana.append(_VJ(image, jac, params))
        var_a.append(noise.linear_variance(image, sensor))
        pix = edge_pixels(camera, TARGET, rvec, tvec, WINDOW, dilate=1)
        base = clipped_values(camera, TARGET, rvec, tvec, pix, LEVELS)
        cols = []
        for name in params:
            h = _motion_step(camera, rvec, tvec, name, 1e-3)
            (cp, rp, tp), (cm, rm, tm) = (_step(camera, rvec, tvec, name, s * h) for s in (1, -1))
            cols.append((clipped_values(cp, TARGET, rp, tp, pix, LEVELS)
                         - clipped_values(cm, TARGET, rm, tm, pix, LEVELS)) / (2 * h))
        ind.append(_VJ(base[:, None], np.stack(cols, 1)[:, None, :], params))
        var_i.append(noise.linear_variance(base[:, None], sensor))
    a = crlb(ana, var_a, model, camera=camera)["crlb_std"]
    b = crlb(ind, var_i, model, camera=camera)["crlb_std"]
    return {n: a[n] / b[n] for n in names}
