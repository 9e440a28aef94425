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

from calib.photometric.trim import outer_widths_m
from calib.zhang.jacobians import INTRINSIC_NAMES, project_views

POSE_NAMES = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")
#: The parameters of a brown_conrady camera; any other lens's are :func:`all_names` of it.
ALL_NAMES = tuple(INTRINSIC_NAMES) + POSE_NAMES


def all_names(camera) -> tuple[str, ...]:
    """The Jacobian's parameters of ``camera``: its lens's ``param_names`` (:data:`scenes.lenses.LENSES`), then the pose."""
    return tuple(camera.param_names) + POSE_NAMES


def square_polygons_m(target) -> tuple[np.ndarray, np.ndarray]:
    """The dark squares and the board's outline as rectangles in board coordinates.

    The outer squares are :func:`outer_widths_m` wide (a trimmed board, :class:`calib.photometric.trim.TrimmedChessboard`),
    and the border lies beyond them.

    Returns
    -------
    dark : (S, 4) ndarray, metres
        ``(x0, y0, x1, y1)`` of every dark square (``(i + j)`` even, as
        :meth:`scenes.target.Chessboard.reflectance`).
    outline : (1, 4) ndarray, metres
    """
    s = float(target.square_m)
    i, j = np.meshgrid(np.arange(-1, target.cols), np.arange(-1, target.rows))
    keep = (i + j) % 2 == 0
    i, j = i[keep].astype(float), j[keep].astype(float)
    dark = np.stack([i * s, j * s, (i + 1) * s, (j + 1) * s], axis=1)
    ox0, oy0, ox1, oy1 = outer_widths_m(target)
    dark[i == -1, 0] = -ox0
    dark[j == -1, 1] = -oy0
    dark[i == target.cols - 1, 2] = (target.cols - 1) * s + ox1
    dark[j == target.rows - 1, 3] = (target.rows - 1) * s + oy1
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


def _accumulate(poly_uv: list, poly_J: list, window, n_params: int, weights=None, sparse: bool = False):
    """Coverage (H, W) and its derivative (H, W, P) of a set of closed projected polylines.

    ``poly_uv[i]`` (K, 2) pixel coordinates, ``poly_J[i]`` (K, 2, P) their
    derivatives. The orientation is taken from the first polyline's signed
    area (a projection of a board in front of the camera keeps one orientation).
    ``weights`` (one per polyline): the sum of the polylines' coverages times
    their weights instead (the radiance of several regions in one pass).
    ``sparse``: the derivative as ``(flat, values)`` instead, the row-major
    indices (M,) of the pixels the boundary crosses (the only ones whose
    derivative is not 0, by the transport theorem) and their rows (M, P).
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
    if weights is not None:  # a polyline's weight scales its crossings (dy) and its boundary's motion (m)
        orient = orient * np.repeat(np.asarray(weights, float), [len(p) for p in poly_uv])[seg]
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
    m = np.stack([d[:, 1], -d[:, 0]], axis=1) * (-np.reshape(orient, (-1, 1)))
    dt = tb - ta
    dt2 = 0.5 * (tb * tb - ta * ta)
    Js0, Js1 = J0[seg[inside]], J1[seg[inside]]
    mm = m[inside]
    w0 = np.einsum("kcp,kc->kp", Js0, mm)
    w1 = np.einsum("kcp,kc->kp", Js1 - Js0, mm)
    contrib = w0 * dt[inside, None] + w1 * dt2[inside, None]
    # sum the sub-pieces of each pixel: sort by pixel, one reduceat over all the columns
    if len(flat) and n_params:
        order = np.argsort(flat, kind="stable")
        fs = flat[order]
        starts = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
        idx, vals = fs[starts], np.add.reduceat(contrib[order], starts, axis=0)
    else:
        idx, vals = np.zeros(0, np.int64), np.zeros((0, n_params))
    if sparse:
        return cover.reshape(H, W), (idx, vals)
    dcov = np.zeros((H * W, n_params))
    dcov[idx] = vals
    return cover.reshape(H, W), dcov.reshape(H, W, n_params)


def _project_polys(polys_m: list, camera, rvec, tvec_m, rows: list, pose: bool, target=None, shape=None):
    """Project board polylines; return per-polyline ``uv`` (K, 2) and ``J`` (K, 2, P).

    With a ``shape`` (a board as built, :class:`scenes.board_shape.BoardShape` or any object with its
    ``is_design`` and ``built_points_m(target, xy_m)``), each design vertex is projected where the built
    board has it, ``P = (x', y', z)`` in the board frame (:func:`calib.zhang.jacobians.project_views`'s
    ``board_z``: ``X_c = x' r_1 + y' r_2 + z r_3 + t``, its rotation derivative included).
    """
    sizes = [len(p) for p in polys_m]
    cuts = np.cumsum(sizes)[:-1]
    rvec = np.asarray(rvec, float).reshape(3)
    tvec = np.asarray(tvec_m, float).reshape(3)
    xy = np.concatenate(polys_m)
    if shape is None or shape.is_design:
        pts, z = xy, None
    else:
        built = np.asarray(shape.built_points_m(target, xy), float)  # (N, 3), board frame
        pts, z = built[:, :2], built[None, :, 2]
    uv, J = project_views(pts[None], camera.to_vector(), rvec[None], tvec[None], jacobian=True, rows=rows,
                          combined=True, lens=camera.lens, board_z=z)
    uv, J = uv[0].T, J[0].transpose(2, 1, 0)  # (N, 2), (N, 2, P)
    if not pose:
        J = J[:, :, :len(rows)]
    return np.split(uv, cuts), np.split(J, cuts)


def _board_polylines(camera, target, rvec, tvec_m, params, seg_px: float, shape=None):
    """The dark squares' and the board outline's projected polylines, pixels, and their Jacobians.

    ``shape``: the board as built (:func:`_project_polys`; None, the design).

    Returns
    -------
    uv : list of (K, 2) ndarray
    J : list of (K, 2, P) ndarray
        ``d uv / d params``.
    n_dark : int
        The first ``n_dark`` polylines are the dark squares, the rest the board's outline.
    params : tuple of str
        The names of ``J``'s columns (``params``, or all of :func:`all_names` when None).
    """
    names = all_names(camera)
    params = names if params is None else tuple(params)
    bad = [p for p in params if p not in names]
    if bad:
        raise ValueError(f"unknown parameter(s) {bad} of a {camera.model} camera; known: {', '.join(names)}")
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
    uv, J = _project_polys(dark_polys + outline_polys, camera, rvec, tvec_m, rows, pose=True, target=target,
                           shape=shape)
    idx = [names.index(p) for p in params]
    return uv, [j[:, :, idx] for j in J], len(dark_polys), params


def _radiance(uv, J, n_dark: int, window, levels, background: float, n_params: int):
    """Radiance (H, W), its Jacobian (H, W, P) and the board's coverage (H, W) from projected polylines."""
    dark_r, light_r = (float(x) for x in levels)
    a_dark, d_dark = _accumulate(uv[:n_dark], J[:n_dark], window, n_params)
    a_board, d_board = _accumulate(uv[n_dark:], J[n_dark:], window, n_params)
    bg = float(background)
    image = bg + (light_r - bg) * a_board + (dark_r - light_r) * a_dark
    jac = (light_r - bg) * d_board + (dark_r - light_r) * d_dark
    return image, jac, a_board


def sharp_board(camera, target, rvec, tvec_m, *, levels: tuple[float, float], window,
                params: Sequence[str] | None = None, seg_px: float = 1.0, background: float = 0.0, shape=None):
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
    shape : scenes.board_shape.BoardShape, optional
        The board as built (its squares' vertices where the built board has them, :func:`_project_polys`);
        None: the design, flat and true to size.

    Returns
    -------
    image : (H_w, W_w) ndarray
        Linear radiance (``background`` off the board).
    jacobian : (H_w, W_w, P) ndarray
        ``d image / d params``, the parameters' own units.
    coverage : (H_w, W_w) ndarray
        Area of each pixel on the board (1: fully on it).
    """
    uv, J, nd, params = _board_polylines(camera, target, rvec, tvec_m, params, seg_px, shape)
    return _radiance(uv, J, nd, window, levels, background, len(params))


# ---------------------------------------------------------------------------------------------
# The sharp board seen through a Gaussian PSF
# ---------------------------------------------------------------------------------------------
#
# The model: the sharp board's radiance convolved with an isotropic Gaussian PSF of standard
# deviation sigma (pixels), integrated over the pixel's box:
#
#     L_p = (I * G_sigma * box)(p)
#
# ``I * box`` is what :func:`sharp_board` computes exactly. The Gaussian is applied on a grid
# of ``s x s`` sub-pixels per pixel: the sub-pixels' areas are exact (the same edge-coverage
# model at ``s`` times the resolution; a pixel's value is the sum of its sub-pixels', so the
# box is exact), and the blur is the band-limited Gaussian of that grid, the separable kernel
# whose discrete-time Fourier transform is ``exp(-t w^2 / 2)`` for ``|w| <= pi``,
# ``t = (sigma s)^2`` (sub-pixels^2): the Gaussian itself below the grid's Nyquist frequency,
# of variance ``sigma^2`` pixel^2, the identity at sigma = 0, and smooth there (its derivative
# in ``t`` is the spectral Laplacian, not 0), so the model goes continuously to
# :func:`sharp_board` as sigma -> 0 and a fit on a sharp image can drive sigma to 0.
#
# Its error: the sub-pixel areas are integrals over cells of side 1 / s, and an edge inside a
# cell moves its area's centroid off the cell's centre; the blur treats it as at the centre.
# The error falls as 1 / s^2 and is largest at the squares' corners. Against a numerical
# convolution at 16 x 16 sub-pixels (tests/test_coverage_psf.py), the largest error over a
# view at s = 2 is 3.3 % of the contrast at sigma = 0.3 px, 1.7 % at 0.5, 0.55 % at 1, 0.13 %
# at 2, and 0 at sigma = 0 (a few pixels at the corners; the RMS over edge pixels is far
# smaller, and the fitted sigma absorbs most of it: it moves the best-fitting sigma by 0.9 % at
# 0.3 px, 0.25 % at 0.6, 0.09 % at 1).
# The derivative with respect to the PSF's variance ``sigma^2`` is analytic: the kernel's
# transform times ``-w^2 / 2``, times ``dt / dsigma^2 = s^2``. It is not 0 at sigma = 0, so
# the variance can be fitted through 0 as an ordinary parameter; a slightly negative variance
# (the transform ``exp(+|t| w^2 / 2)``, a mild sharpening) is defined too, which lets a fit on
# a sharp image scatter around 0 instead of piling up at a boundary.

#: The most negative PSF variance, pixels^2: a sharpening whose gain at the sub-pixel grid's
#: Nyquist frequency is ``exp(0.05 (s pi)^2 / 2)``, 2.7 at s = 2 (a fit on a sharp image stays
#: within a few hundredths of 0).
MIN_VAR_PX2 = -0.05

#: Sub-pixels per pixel side of the PSF model (see the comment above and tests/test_coverage_psf.py).
PSF_SUBSAMPLES = 2


def gaussian_kernel(t: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """The band-limited Gaussian of the grid, ``k_n``, and ``dk_n / dt``, ``n = -radius..radius``.

    ``k`` is the inverse discrete Fourier transform of ``exp(-t w^2 / 2)`` on ``2 radius + 1``
    frequencies ``w`` in ``[-pi, pi)``: it sums to 1, is the identity at ``t = 0``, and its
    derivative there is the spectral Laplacian (see the comment above).

    Returns
    -------
    k, dk_dt : (2 radius + 1,) ndarray
    """
    n = 2 * int(radius) + 1
    w = 2.0 * np.pi * np.fft.fftfreq(n)
    c = -0.5 * w * w
    spec = np.exp(float(t) * c)
    k = np.fft.fftshift(np.real(np.fft.ifft(spec)))
    dk = np.fft.fftshift(np.real(np.fft.ifft(c * spec)))
    return k, dk


#: The blur's smallest reach, pixels (see :func:`psf_radius_px`).
PSF_MIN_RADIUS_PX = 3


def psf_radius_px(sigma_px: float) -> int:
    """Pixels the blur reaches: 6 sigma plus one (the Gaussian's mass beyond is below 1e-9), at least 3.

    The kernel is computed on ``2 radius + 1`` points, and a different length is a slightly
    different kernel (its band-limited tails wrap differently): the fixed least reach keeps
    the model a smooth function of the variance through 0 and up to sigma = 1/3 px; beyond,
    the length grows with sigma, and each step changes the image by the kernel's tail there,
    under ``exp(-pi^2 (sigma s)^2 / 2) / (6 sigma s)^2``, 1e-5 of the contrast at s = 2.
    """
    return max(PSF_MIN_RADIUS_PX, int(math.ceil(6.0 * float(sigma_px))) + 1)


def _strided_filter(a: np.ndarray, taps: np.ndarray, s: int, n_out: int, axis: int) -> np.ndarray:
    """``out[i] = sum_m taps[m] a[s i + m]`` along ``axis`` 0 or 1 (a filter, then every ``s``-th sample).

    One scaled addition of a strided slice per tap, along the first axis of a contiguous array (a
    filter along axis 1 transposes first). Not a matrix product: BLAS's threads, on a machine whose
    cores are busy, made the banded products 4 to 5 times slower than these additions.
    """
    if axis == 1:
        t = np.ascontiguousarray(np.swapaxes(a, 0, 1))
        return np.ascontiguousarray(np.swapaxes(_strided_filter(t, taps, s, n_out, 0), 0, 1))
    out = np.zeros((n_out,) + a.shape[1:], dtype=a.dtype)
    tmp = np.empty_like(out)
    stop = s * (n_out - 1) + 1
    taps = np.asarray(taps, dtype=a.dtype)
    big = np.abs(taps) > 1e-12 * np.abs(taps).max()  # a tap below this changes no pixel by 1e-12 of the contrast
    for m in np.flatnonzero(big):
        np.multiply(a[m:m + stop:s], taps[m], out=tmp)
        out += tmp
    return out


def sharp_board_psf(camera, target, rvec, tvec_m, *, levels: tuple[float, float], window, var_px2: float,
                    params: Sequence[str] | None = None, seg_px: float = 1.0, background: float = 0.0,
                    subsamples: int = PSF_SUBSAMPLES, var_derivative: bool = True, shape=None):
    """The sharp board through a Gaussian PSF, integrated over the pixel area, and its analytic Jacobian.

    Parameters
    ----------
    camera, target, rvec, tvec_m, levels, window, params, seg_px, background, shape
        As :func:`sharp_board`.
    var_px2 : float
        The PSF's variance ``sigma^2``, pixels^2 (0 is :func:`sharp_board`'s model; at least
        :data:`MIN_VAR_PX2`, a mild sharpening, see the comment above).
    subsamples : int
        Sub-pixels per pixel side of the blur's grid (the comment above this function).
    var_derivative : bool
        Compute ``d_var`` (two more blurs of the sub-pixel image); False: ``d_var`` is None.

    Returns
    -------
    image : (H_w, W_w) ndarray
    jacobian : (H_w, W_w, P) ndarray
        ``d image / d params``.
    d_var : (H_w, W_w) ndarray or None
        ``d image / d var_px2``, per pixel^2 (None without ``var_derivative``).
    """
    var = float(var_px2)
    if not (math.isfinite(var) and var >= MIN_VAR_PX2):
        raise ValueError(f"the PSF variance must be finite and >= {MIN_VAR_PX2} pixels^2, got {var_px2!r}")
    s = int(subsamples)
    u0, v0, u1, v1 = window
    W, H = u1 - u0, v1 - v0
    rp = psf_radius_px(math.sqrt(max(var, 0.0)))
    rs = rp * s
    t = var * s * s
    k, dk = gaussian_kernel(t, rs)
    box = np.ones(s)
    taps, dtaps = np.convolve(box, k), np.convolve(box, dk)
    # the sub-pixel grid of the window widened by rp pixels, in its own units: sub-pixel (i, j) is
    # [i, i + 1] x [j, j + 1] about the origin (u0 - rp - 1/2, v0 - rp - 1/2) pixels, side 1 / s
    uv, J, nd, params = _board_polylines(camera, target, rvec, tvec_m, params, seg_px, shape)
    origin = np.array([u0 - rp - 0.5, v0 - rp - 0.5])
    uv_sub = [s * (q - origin) - 0.5 for q in uv]  # _accumulate's pixel (i, j) covers [i -+ 1/2] x [j -+ 1/2]
    J_sub = [s * j for j in J]
    sub_window = (0, 0, (W + 2 * rp) * s, (H + 2 * rp) * s)
    # each sub-pixel's radiance integral in pixel^2 (its area is 1 / s^2; the box taps sum s x s of them),
    # in one pass over every polyline, each weighted by its radiance step (_radiance's sum, no coverage)
    dark_r, light_r = (float(x) for x in levels)
    bg = float(background)
    w = np.r_[np.full(nd, dark_r - light_r), np.full(len(uv) - nd, light_r - bg)] / s**2
    image_sub, (idx_sub, jac_sub) = _accumulate(uv_sub, J_sub, sub_window, len(params), weights=w, sparse=True)
    image_sub += bg / s**2

    def rows(ty):  # rows first: the larger array is reduced by s before the columns' pass
        return _strided_filter(image_sub, ty, s, H, axis=0)

    def cols(a, tx):
        return _strided_filter(a, tx, s, W, axis=1)

    rows_taps = rows(taps)
    image = cols(rows_taps, taps)
    # the Jacobian is not 0 only at the sub-pixels the edges cross (a band one or two sub-pixels
    # wide): its blur is a sparse product, each such sub-pixel spread over the pixels its taps reach
    jac = _sparse_blur(idx_sub, jac_sub, (W + 2 * rp) * s, taps, s, (H, W)).reshape(H, W, len(params))
    if not var_derivative:
        return image, jac, None
    d_t = cols(rows(dtaps), taps) + cols(rows_taps, dtaps)
    return image, jac, s * s * d_t


def _sparse_blur(idx: np.ndarray, values: np.ndarray, width: int, taps: np.ndarray, s: int, out_shape) -> np.ndarray:
    """The separable strided filter of :func:`sharp_board_psf`'s ``blur`` applied to a sparse array.

    ``out[i, j] = sum_{a, b} taps[a] taps[b] sub[s i + a, s j + b]``, where ``sub`` (rows, ``width``)
    is 0 except at the row-major indices ``idx`` (M,), whose rows are ``values`` (M, P): the same
    sums as two dense passes, over the non-zero sub-pixels only. Returns (H W, P), row-major.
    """
    H, W = out_shape
    n_params = values.shape[1]
    if not len(idx):
        return np.zeros((H * W, n_params))
    import scipy.sparse  # noqa: PLC0415 (a dependency; loaded only with the PSF model)

    L = len(taps)
    r, c = np.divmod(idx, width)
    n = (L - 1) // s + 1  # output rows (columns) one sub-pixel reaches
    d = np.arange(n)
    i = (r // s)[:, None] - d[None]  # (M, n): candidate output rows, their taps' index a = r - s i
    j = (c // s)[:, None] - d[None]
    a, b = r[:, None] - s * i, c[:, None] - s * j
    ok_i = (i >= 0) & (i < H) & (a < L)
    ok_j = (j >= 0) & (j < W) & (b < L)
    wt = taps[np.minimum(a, L - 1)][:, :, None] * taps[np.minimum(b, L - 1)][:, None, :]  # (M, n, n)
    ok = ok_i[:, :, None] & ok_j[:, None, :]
    # the spreading matrix (H W, M) built by columns, one per sub-pixel, in order: no sort
    pix = (i[:, :, None] * W + j[:, None, :])[ok].astype(np.int32)  # scipy's index type: no conversion
    indptr = np.r_[0, np.cumsum(ok.reshape(len(idx), -1).sum(axis=1))].astype(np.int32)
    B = scipy.sparse.csc_matrix((wt[ok], pix, indptr), shape=(H * W, len(idx)))
    return B @ values
