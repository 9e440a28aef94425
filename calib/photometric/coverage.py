"""The sharp chessboard integrated over the pixel area, and its exact derivatives: an analytic edge-coverage model.

The model (pure numpy; the one implementation shared by the image-level bound
of an ``exact``-board dataset, :mod:`benchmarks.bound`, and the photometric
calibrator's sharp board)::

    L_p(theta) = background + (light - background) * A_p(board) + (dark - light) * A_p(dark squares)

``A_p(R)`` is the area (pixels^2) of pixel ``p``'s unit square inside the
image of region ``R``: the pixel's box filter applied to a board with
perfectly sharp edges, which is what the renderer's box-filtered film
integrates (:func:`renderer.scene.checker_texture`, ``rfilter = box``), and
``dark``, ``light`` are the board's two radiances (``reflectance x
lighting.radiance``), ``background`` what a ray that misses the board sees. Pixel ``(u, v)`` covers ``[u - 1/2, u + 1/2] x [v - 1/2,
v + 1/2]`` (:mod:`scenes.conventions`: integer pixel centres).

How it is computed
    Every square's boundary (and the board's outline) is cut into straight
    pieces of at most ``seg_px`` pixels in the image, their vertices projected
    through the camera model with their analytic Jacobians
    (:func:`calib.zhang.jacobians.project_views`; with distortion the edges
    are curves, and the polyline is their chord approximation, its error of
    order ``curvature x seg_px^2``). Each piece is split where it crosses a
    pixel boundary, so every sub-piece lies in one pixel.

    Area: by Green's theorem, along each pixel row the region's indicator at
    ``x`` is the signed count of boundary crossings to its left, so
    ``A(c, r) = sum_{pieces in row r left of c} dy + sum_{pieces in (c, r)} dy (c + 1 - x_mid)``
    (a prefix sum along the row; exact for straight pieces).

    Derivative: by the transport (Reynolds) theorem the area changes only by
    the motion of the boundary, ``d A_p / d theta = oint_{boundary in p}
    (d x / d theta . n_out) ds``. ``d x / d theta`` is linear along a piece
    between its projected end points' Jacobians, so each sub-piece's integral
    is closed-form. Nothing is sampled or differenced: the model is exact up
    to the chord approximation and needs no rendering, which is why the
    photometric calibrator can re-evaluate it at every iteration.

Why an analytic coverage and not a prefiltered texture: forward AD of a sharp
texture has no gradient, and a texture prefiltered with a PSF is a different
board (a blurred one) whose information is smaller than the sharp board's;
the area integral is the sharp board itself, integrated by the pixel as the
sensor does, and its derivative is exact.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from calib.zhang.jacobians import INTRINSIC_NAMES, project_views

POSE_NAMES = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")
#: The parameters of a brown_conrady camera; any other lens's are :func:`all_names` of it.
ALL_NAMES = tuple(INTRINSIC_NAMES) + POSE_NAMES


def all_names(camera) -> tuple[str, ...]:
    """The Jacobian's parameters of ``camera``: its lens's ``param_names`` (:data:`scenes.lenses.LENSES`), then the pose."""
    return tuple(camera.param_names) + POSE_NAMES


def square_polygons_m(target) -> tuple[np.ndarray, np.ndarray]:
    """The dark squares and the board's outline as rectangles in board coordinates.

    Returns
    -------
    dark : (S, 4) ndarray, metres
        ``(x0, y0, x1, y1)`` of every dark square (``(i + j)`` even, as
        :meth:`scenes.target.Chessboard.reflectance`).
    outline : (1, 4) ndarray, metres
    """
    s = float(target.square_m)
    i, j = np.meshgrid(np.arange(-1, target.cols + 1), np.arange(-1, target.rows + 1))
    keep = (i + j) % 2 == 0
    i, j = i[keep].astype(float), j[keep].astype(float)
    dark = np.stack([i * s, j * s, (i + 1) * s, (j + 1) * s], axis=1)
    return dark, np.array([target.outline_m()], dtype=float)


def _rectangle_vertices(rects: np.ndarray, n_side: np.ndarray) -> list[np.ndarray]:
    """Each rectangle's boundary as a closed polyline (K, 2), counter-clockwise in board coordinates."""
    out = []
    for (x0, y0, x1, y1), n in zip(rects, n_side):
        t = np.arange(n) / n
        xs = np.concatenate([x0 + (x1 - x0) * t, np.full(n, x1), x1 - (x1 - x0) * t, np.full(n, x0)])
        ys = np.concatenate([np.full(n, y0), y0 + (y1 - y0) * t, np.full(n, y1), y1 - (y1 - y0) * t])
        out.append(np.stack([xs, ys], axis=1))
    return out


def _pieces(P0: np.ndarray, P1: np.ndarray):
    """Split segments ``P0 -> P1`` (M, 2) at the integer lines of both coordinates.

    Returns
    -------
    seg : (K,) int, ta, tb : (K,) float
        Sub-piece ``k`` is ``P0 + t (P1 - P0)``, ``t`` in ``[ta, tb]``, of segment ``seg[k]``.
    """
    M = len(P0)
    ts, ids = [np.zeros(M), np.ones(M)], [np.arange(M), np.arange(M)]
    for axis in (0, 1):
        a, b = P0[:, axis], P1[:, axis]
        lo = np.floor(np.minimum(a, b)) + 1.0
        hi = np.ceil(np.maximum(a, b)) - 1.0
        cnt = np.maximum(hi - lo + 1.0, 0.0).astype(np.int64)
        seg = np.repeat(np.arange(M), cnt)
        if not len(seg):
            continue
        start = np.repeat(np.cumsum(cnt) - cnt, cnt)
        k = lo[seg] + (np.arange(len(seg)) - start)
        d = b[seg] - a[seg]
        ts.append((k - a[seg]) / d)
        ids.append(seg)
    t = np.concatenate(ts)
    sid = np.concatenate(ids)
    order = np.lexsort((t, sid))
    t, sid = t[order], sid[order]
    same = sid[1:] == sid[:-1]
    return sid[:-1][same], t[:-1][same], t[1:][same]


def _accumulate(poly_uv: list, poly_J: list, window, n_params: int):
    """Coverage (H, W) and its derivative (H, W, P) of a set of closed projected polylines.

    ``poly_uv[i]`` (K, 2) pixel coordinates, ``poly_J[i]`` (K, 2, P) their
    derivatives. The orientation is taken from the first polyline's signed
    area (a projection of a board in front of the camera keeps one orientation).
    """
    u0, v0, u1, v1 = window
    W, H = u1 - u0, v1 - v0
    origin = np.array([u0 - 0.5, v0 - 0.5])
    P0 = np.concatenate([p - origin for p in poly_uv])
    P1 = np.concatenate([np.roll(p, -1, axis=0) - origin for p in poly_uv])
    J0 = np.concatenate(poly_J)
    J1 = np.concatenate([np.roll(j, -1, axis=0) for j in poly_J])
    first = poly_uv[0]
    area = 0.5 * np.sum(first[:, 0] * np.roll(first[:, 1], -1) - np.roll(first[:, 0], -1) * first[:, 1])
    orient = -1.0 if area > 0 else 1.0  # so that the interior counts +1 (see the module docstring)
    seg, ta, tb = _pieces(P0, P1)
    d = P1[seg] - P0[seg]
    Pa = P0[seg] + ta[:, None] * d
    Pb = P0[seg] + tb[:, None] * d
    mid = 0.5 * (Pa + Pb)
    col = np.floor(mid[:, 0]).astype(np.int64)
    row = np.floor(mid[:, 1]).astype(np.int64)
    dy = (Pb[:, 1] - Pa[:, 1]) * orient
    in_rows = (row >= 0) & (row < H)
    cov_acc = np.zeros((H, W + 1))
    # the crossings to the left of a pixel: +dy from the next column on (prefix sum)
    left = in_rows & (col < W)
    np.add.at(cov_acc, (row[left], np.clip(col[left] + 1, 0, W)), dy[left])
    cover = np.cumsum(cov_acc, axis=1)[:, :W]
    inside = in_rows & (col >= 0) & (col < W)
    flat = row[inside] * W + col[inside]
    part = dy[inside] * (col[inside] + 1.0 - mid[inside, 0])
    cover = cover.reshape(-1) + np.bincount(flat, weights=part, minlength=H * W)
    # d A / d theta: the integral over the sub-piece of (J(t) . n) ds, n ds = orient' (dy, -dx) dt
    m = np.stack([d[:, 1], -d[:, 0]], axis=1) * (-orient)
    dt = tb - ta
    dt2 = 0.5 * (tb * tb - ta * ta)
    Js0, Js1 = J0[seg[inside]], J1[seg[inside]]
    mm = m[inside]
    w0 = np.einsum("kcp,kc->kp", Js0, mm)
    w1 = np.einsum("kcp,kc->kp", Js1 - Js0, mm)
    contrib = w0 * dt[inside, None] + w1 * dt2[inside, None]
    # sum the sub-pieces of each pixel: sort by pixel, one reduceat over all the columns
    dcov = np.zeros((H * W, n_params))
    if len(flat) and n_params:
        order = np.argsort(flat, kind="stable")
        fs = flat[order]
        starts = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
        dcov[fs[starts]] = np.add.reduceat(contrib[order], starts, axis=0)
    return cover.reshape(H, W), dcov.reshape(H, W, n_params)


def _project_polys(polys_m: list, camera, rvec, tvec_m, rows: list, pose: bool):
    """Project board polylines; return per-polyline ``uv`` (K, 2) and ``J`` (K, 2, P)."""
    sizes = [len(p) for p in polys_m]
    xy = np.concatenate(polys_m)[None]
    uv, J = project_views(xy, camera.to_vector(), np.asarray(rvec, float)[None], np.asarray(tvec_m, float)[None],
                          jacobian=True, rows=rows, combined=True, lens=camera.lens)
    uv = uv[0].T  # (N, 2)
    J = J[0]  # (len(rows) + 6, 2, N)
    if not pose:
        J = J[:len(rows)]
    J = J.transpose(2, 1, 0)  # (N, 2, P)
    cuts = np.cumsum(sizes)[:-1]
    return np.split(uv, cuts), np.split(J, cuts)


def sharp_board(camera, target, rvec, tvec_m, *, levels: tuple[float, float], window,
                params: Sequence[str] | None = None, seg_px: float = 1.0, background: float = 0.0):
    """The sharp board's pixel-area image of one view and its analytic Jacobian.

    Parameters
    ----------
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard
    rvec, tvec_m : (3,) array-like
        Board-to-camera pose, radians and metres.
    levels : (dark, light)
        The two radiances of the board (linear units of the image).
    window : (u0, v0, u1, v1)
        Pixel index box, end exclusive.
    params : sequence of str, optional
        Names from :func:`all_names` of the camera (its lens's parameters, then the pose), in column order;
        default all of them.
    seg_px : float
        Longest straight piece of an edge, pixels (the chord approximation of a distorted edge).
    background : float
        Radiance off the board.

    Returns
    -------
    image : (H_w, W_w) ndarray
        Linear radiance (``background`` off the board).
    jacobian : (H_w, W_w, P) ndarray
        ``d image / d params``, the parameters' own units.
    coverage : (H_w, W_w) ndarray
        Area of each pixel on the board (1: fully on it).
    """
    names = all_names(camera)
    params = names if params is None else tuple(params)
    bad = [p for p in params if p not in names]
    if bad:
        raise ValueError(f"unknown parameter(s) {bad} of a {camera.model} camera; known: {', '.join(names)}")
    dark_r, light_r = (float(x) for x in levels)
    rows = list(range(len(camera.param_names)))
    dark, outline = square_polygons_m(target)
    # pieces of at most seg_px: the longest image of a square side (its corners) sets the subdivision
    corners = np.concatenate([dark[:, [0, 1]], dark[:, [2, 1]], dark[:, [2, 3]], dark[:, [0, 3]]])
    cuv, _ = _project_polys([corners], camera, rvec, tvec_m, rows, pose=True)
    q = cuv[0].reshape(4, -1, 2)
    side_px = np.max(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=2))
    n = max(1, int(math.ceil(side_px / float(seg_px))))
    dark_polys = _rectangle_vertices(dark, np.full(len(dark), n))
    outline_n = [max(1, int(math.ceil(n * (r[2] - r[0]) / target.square_m))) for r in outline]
    outline_polys = _rectangle_vertices(outline, outline_n)
    uv, J = _project_polys(dark_polys + outline_polys, camera, rvec, tvec_m, rows, pose=True)
    idx = [names.index(p) for p in params]
    J = [j[:, :, idx] for j in J]
    nd = len(dark_polys)
    a_dark, d_dark = _accumulate(uv[:nd], J[:nd], window, len(params))
    a_board, d_board = _accumulate(uv[nd:], J[nd:], window, len(params))
    bg = float(background)
    image = bg + (light_r - bg) * a_board + (dark_r - light_r) * a_dark
    jac = (light_r - bg) * d_board + (dark_r - light_r) * d_dark
    return image, jac, a_board
