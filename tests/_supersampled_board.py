"""An independent sharp-board image for the bound's tests: polygon clipping, point-in-polygon probes.

Shared with :mod:`calib.photometric.coverage` is only the camera model (the
projection of the squares' edges, subdivided): :func:`clipped_values` gives
each pixel's radiance by clipping every projected square and the board's
outline by the pixel's square (Sutherland-Hodgman, ``tests/_polygon.py``), not
by Green's theorem along the rows; derivatives are then central differences
(the caller's), not the transport theorem. :func:`edge_pixels` finds the
pixels an edge crosses by point-in-polygon probes (matplotlib's ``Path``).
"""

from __future__ import annotations

import numpy as np
from matplotlib.path import Path

from scenes.camera import project

SUBDIVISIONS = 8  # points per square side (< 2 px apart here): chords within ~1e-3 px of the distorted edges


def _polygons_px(camera, target, rvec, tvec_m):
    """Projected dark squares and the board's outline, (K, 2) pixel polygons each."""
    s = float(target.square_m)
    t = np.arange(SUBDIVISIONS) / SUBDIVISIONS

    def rect(x0, y0, x1, y1):
        xs = np.concatenate([x0 + (x1 - x0) * t, np.full_like(t, x1), x1 - (x1 - x0) * t, np.full_like(t, x0)])
        ys = np.concatenate([np.full_like(t, y0), y0 + (y1 - y0) * t, np.full_like(t, y1), y1 - (y1 - y0) * t])
        return project(np.stack([xs, ys, np.zeros_like(xs)], 1), np.asarray(rvec, float), np.asarray(tvec_m, float),
                       camera)

    dark = [rect(i * s, j * s, (i + 1) * s, (j + 1) * s) for j in range(-1, target.rows + 1)
            for i in range(-1, target.cols + 1) if (i + j) % 2 == 0]
    return dark, rect(*target.outline_m())


def _inside(poly, pts):
    """Point-in-polygon of ``pts`` (N, S, 2), only for the pixels (first axis) near the polygon's box: (N, S) bool."""
    lo, hi = poly.min(0) - 1.0, poly.max(0) + 1.0
    centre = pts.mean(1)
    near = np.all((centre >= lo) & (centre <= hi), axis=1)
    out = np.zeros(pts.shape[:2], bool)
    if near.any():
        out[near] = Path(poly).contains_points(pts[near].reshape(-1, 2)).reshape(-1, pts.shape[1])
    return out


def board_value(camera, target, rvec, tvec_m, pts: np.ndarray, levels=(0.05, 0.85)) -> np.ndarray:
    """Radiance (0 off the board) at image points ``pts`` (N, S, 2), mean over the S points of each pixel: (N,)."""
    dark, outline = _polygons_px(camera, target, rvec, tvec_m)
    in_dark = np.zeros(pts.shape[:2], bool)
    for poly in dark:
        in_dark |= _inside(poly, pts)
    on = _inside(outline, pts)
    return np.where(on, np.where(in_dark, levels[0], levels[1]), 0.0).mean(-1)


def sample_points(pixels_uv: np.ndarray, side: int, seed: int = 0) -> np.ndarray:
    """(N, side^2, 2) stratified jittered points inside the pixels (N, 2) (centres at integers)."""
    rng = np.random.default_rng(seed)
    g = np.arange(side) / side
    gx, gy = np.meshgrid(g, g)
    base = np.stack([gx.ravel(), gy.ravel()], 1) - 0.5
    jit = rng.random((len(pixels_uv), side * side, 2)) / side
    return pixels_uv[:, None, :] + base[None] + jit


def edge_pixels(camera, target, rvec, tvec_m, window, dilate: int = 1) -> np.ndarray:
    """(N, 2) integer pixels within ``dilate`` of a pixel whose 4 x 4 probe sees two radiances."""
    u0, v0, u1, v1 = window
    uu, vv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(float)
    pts = sample_points(pix, 4)
    dark, outline = _polygons_px(camera, target, rvec, tvec_m)
    code = _inside(outline, pts).astype(int)
    for poly in dark:
        code += 2 * _inside(poly, pts)
    code = code.reshape(len(pix), -1)
    mixed = (code.max(1) != code.min(1)).reshape(uu.shape)
    grown = mixed.copy()
    for _ in range(dilate):
        g = grown.copy()
        g[1:] |= grown[:-1]
        g[:-1] |= grown[1:]
        g[:, 1:] |= grown[:, :-1]
        g[:, :-1] |= grown[:, 1:]
        grown = g
    return pix[grown.ravel()].astype(int)


def clipped_values(camera, target, rvec, tvec_m, pixels: np.ndarray, levels=(0.05, 0.85)) -> np.ndarray:
    """Exact pixel-area radiance (0 off the board) of ``pixels`` (N, 2), by polygon clipping (tests/_polygon.py).

    Each projected square (and the outline, near its edges) is clipped by each
    pixel's square (Sutherland-Hodgman): no sampling noise, so central
    differences of it with small steps are the derivative of the pixel areas.
    """
    from tests._polygon import area_in_box  # noqa: PLC0415

    dark, outline = _polygons_px(camera, target, rvec, tvec_m)
    pix = np.asarray(pixels, float)
    a_dark = np.zeros(len(pix))
    for poly in dark:
        lo, hi = poly.min(0) - 1.0, poly.max(0) + 1.0
        for k in np.flatnonzero(np.all((pix >= lo) & (pix <= hi), axis=1)):
            u, v = pix[k]
            a_dark[k] += area_in_box(poly, u - 0.5, u + 0.5, v - 0.5, v + 0.5)
    # the outline: clipped near its edges (pixel centre within 1.5 px of a vertex chain), else 1 inside, 0 out
    seg_a, seg_b = outline, np.roll(outline, -1, axis=0)
    d = seg_b - seg_a
    t = np.clip(np.einsum("nsc,sc->ns", pix[:, None, :] - seg_a[None], d) / np.einsum("sc,sc->s", d, d), 0, 1)
    dist = np.min(np.linalg.norm(pix[:, None, :] - (seg_a[None] + t[..., None] * d[None]), axis=2), axis=1)
    a_board = Path(outline).contains_points(pix).astype(float)
    for k in np.flatnonzero(dist < 1.5):
        u, v = pix[k]
        a_board[k] = area_in_box(outline, u - 0.5, u + 0.5, v - 0.5, v + 0.5)
    return levels[1] * a_board + (levels[0] - levels[1]) * a_dark
