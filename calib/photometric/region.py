"""Where a view's board is: the window to render and the pixels whose appearance the board fixes.

Only the chessboard's squares are known: the width and colour of the border
around them, and whatever lies behind the board, are not (a user's board may
have any margin, on any background). So the photometric model uses only the
pixels whose *whole footprint* lies inside the outer edge of the outermost
squares (``target.squares_outline_m()``; a trimmed board's as measured,
:mod:`calib.photometric.trim`), by at least a margin:

    margin_px = FOOTPRINT_PX + blur_px + slack_px

- ``FOOTPRINT_PX`` = sqrt(2) / 2: a pixel's box footprint reaches this far
  from its centre (the render integrates over the box);
- ``blur_px``: how far the board model's own blur reaches inside the edge
  (for a bilinear texture, half a texel: the interpolation blends the last
  square texel with the border's first);
- ``slack_px``: how far the edge may move during the fit (the initial
  estimate's error; Zhang on SB corners is within a few tenths of a pixel).

Pixel coordinates follow :mod:`scenes.conventions` (integers at pixel
centres); a window is ``(u0, v0, u1, v1)``, the index box ``u0 <= u < u1``,
``v0 <= v < v1``.
"""

from __future__ import annotations

import math

import numpy as np

from calib.errors import PhotometricError
from scenes.camera import Camera, pixel_rays, project
from scenes.rotation import rvec_to_matrix

FOOTPRINT_PX = math.sqrt(2.0) / 2.0
#: Samples along each side of the squares' outline: segments of a few pixels, along which a
#: distorted edge departs from its chord by far less than a pixel (sagitta ~ L^2 / 8 r).
OUTLINE_SAMPLES = 64


def outline_board_m(target, samples: int = OUTLINE_SAMPLES) -> np.ndarray:
    """(4 * samples + 1, 3) ndarray, metres: the outer edge of the outermost squares, a closed polyline."""
    x0, y0, x1, y1 = target.squares_outline_m()
    t = np.linspace(0.0, 1.0, samples, endpoint=False)
    sides = [
        np.stack([x0 + (x1 - x0) * t, np.full_like(t, y0)], axis=1),
        np.stack([np.full_like(t, x1), y0 + (y1 - y0) * t], axis=1),
        np.stack([x1 - (x1 - x0) * t, np.full_like(t, y1)], axis=1),
        np.stack([np.full_like(t, x0), y1 - (y1 - y0) * t], axis=1),
    ]
    xy = np.concatenate(sides + [sides[0][:1]], axis=0)
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


def outline_px(camera: Camera, target, rvec, tvec_m) -> np.ndarray:
    """(M, 2) ndarray, pixels: the squares' outline projected through the camera and pose."""
    return project(outline_board_m(target), rvec, tvec_m, camera)


def square_size_px(camera: Camera, target, rvec, tvec_m) -> tuple[float, float]:
    """(smallest, largest) distance between neighbouring inner corners in the image, pixels."""
    uv = project(target.object_points(), rvec, tvec_m, camera).reshape(target.rows, target.cols, 2)
    d = np.concatenate([np.linalg.norm(np.diff(uv, axis=a), axis=-1).ravel() for a in (0, 1)])
    return float(d.min()), float(d.max())


def board_window(camera: Camera, target, rvec, tvec_m, pad_px: float, where: str = "view") -> tuple[int, int, int, int]:
    """The pixel box around the projected squares, widened by ``pad_px`` and clipped to the image.

    Raises
    ------
    PhotometricError
        When the squares project to nothing inside the image.
    """
    uv = outline_px(camera, target, rvec, tvec_m)
    if not np.all(np.isfinite(uv)):
        raise PhotometricError(f"{where}: the board's outline does not project through this camera")
    w, h = camera.image_size
    u0 = max(0, int(math.floor(uv[:, 0].min() - pad_px)))
    v0 = max(0, int(math.floor(uv[:, 1].min() - pad_px)))
    u1 = min(w, int(math.ceil(uv[:, 0].max() + pad_px)) + 1)
    v1 = min(h, int(math.ceil(uv[:, 1].max() + pad_px)) + 1)
    if u1 - u0 < 2 or v1 - v0 < 2:
        raise PhotometricError(f"{where}: the board projects outside the image")
    return (u0, v0, u1, v1)


def board_xy_of_pixels(camera: Camera, rvec, tvec_m, uv_px: np.ndarray, directions: bool = False):
    """Board-plane point (metres) seen by each pixel centre, and whether the ray exists and hits the front.

    Returns ``(xy_m (N, 2), ok (N,))``; with ``directions``, also the rays' directions in the board
    frame ``(N, 3)`` (unnormalised, ``z`` = 1 in the camera).
    """
    xy_n, ok = pixel_rays(uv_px, camera)
    R = rvec_to_matrix(np.asarray(rvec, float))
    t = np.asarray(tvec_m, float).reshape(3)
    n = R[:, 2]  # board normal in the camera frame
    ray = np.concatenate([np.nan_to_num(xy_n), np.ones((len(uv_px), 1))], axis=1)
    denom = ray @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (n @ t) / denom
    X_c = lam[:, None] * ray
    X_b = (X_c - t) @ R  # R^T (X_c - t)
    ok = ok & np.isfinite(lam) & (lam > 0)
    if directions:
        return X_b[:, :2], ok, ray @ R
    return X_b[:, :2], ok


def _distance_to_polyline(p: np.ndarray, poly: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(N,) distance from each point of ``p`` (N, 2) to the closed polyline ``poly`` (M, 2), same unit."""
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        out[s:s + chunk] = _segment_distance(p[s:s + chunk], poly)
    return out


def _segment_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) distance from the points ``p`` (N, 2) to the polyline ``poly`` (M, 2), all pairs at once."""
    a = poly[:-1]
    ab = poly[1:] - a
    ab2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    q = p[:, None, :] - a[None]
    tt = np.clip(np.sum(q * ab[None], axis=2) / ab2[None], 0.0, 1.0)
    d = q - tt[..., None] * ab[None]
    return np.sqrt(np.min(np.sum(d * d, axis=2), axis=1))


def distance_beyond(p: np.ndarray, poly: np.ndarray, threshold: float, step: int = 8) -> np.ndarray:
    """(N,) bool: is each point's distance to the closed polyline ``poly`` at least ``threshold``?

    The same answer as ``_distance_to_polyline(p, poly) >= threshold``, faster: a
    coarse polyline (every ``step``-th vertex) is within ``e`` (its Hausdorff
    distance to ``poly``, measured) of the fine one, so a point whose coarse
    distance is more than ``e`` away from ``threshold`` is decided by it, and
    only the others get the exact distance.
    """
    idx = np.unique(np.r_[np.arange(0, len(poly) - 1, step), len(poly) - 1])
    coarse = poly[idx]
    if len(coarse) < 3:
        return _distance_to_polyline(p, poly) >= threshold
    # e: the largest distance of a fine vertex from its own chord. Every point of a chord is then within
    # e of the fine polyline (its perpendicular meets the fine arc between the chord's ends) and every
    # fine point within e of the chord, so the two distances of any point differ by at most e.
    k = np.clip(np.searchsorted(idx, np.arange(len(poly)), side="right") - 1, 0, len(idx) - 2)
    a, b = coarse[k], coarse[k + 1]
    ab = b - a
    tt = np.clip(np.sum((poly - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0.0, 1.0)
    e = float(np.max(np.linalg.norm(poly - a - tt[:, None] * ab, axis=1))) * (1.0 + 1e-9) + 1e-12
    dc = _distance_to_polyline(p, coarse)
    out = dc - e >= threshold
    near = np.flatnonzero(np.abs(dc - threshold) <= e)
    if len(near):
        out[near] = _distance_to_polyline(p[near], poly) >= threshold
    return out


def near_corners(camera: Camera, target, rvec, tvec_m, window, radius_px: float | None = None,
                 radius_squares: float | None = None) -> np.ndarray:
    """Pixels of ``window`` whose centre is within a disc's radius of a projected inner corner of the board.

    Parameters
    ----------
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard
        Its inner corners (``object_points``, the design's, index ``r * cols + c``) are projected.
    rvec, tvec_m : (3,) array_like
        Board-to-camera pose (radians, metres).
    window : (u0, v0, u1, v1)
    radius_px : float, optional
        Every disc's radius, pixels; > 0.
    radius_squares : float, optional
        Each disc's radius as a fraction of its corner's projected spacing: the mean image distance to its
        neighbours along the grid's rows and columns (:func:`corner_spacing_px`), the same part of each square
        at any scale and slant; ``0 < radius_squares < 0.5``, so that neighbouring discs never meet. With
        ``radius_px`` too, each disc's radius is the smaller of the two. At least one is given.

    Returns
    -------
    (v1 - v0, u1 - u0) bool ndarray
    """
    if radius_px is None and radius_squares is None:
        raise ValueError("near_corners: give radius_px, radius_squares or both")
    u0, v0, u1, v1 = window
    near = np.zeros((v1 - v0, u1 - u0), bool)
    uv = project(target.object_points(), np.asarray(rvec, float), np.asarray(tvec_m, float), camera)
    radii = np.full(len(uv), np.inf if radius_px is None else float(radius_px))
    if radius_squares is not None:
        if not 0.0 < radius_squares < 0.5:
            raise ValueError(f"near_corners: radius_squares must be in (0, 0.5), got {radius_squares!r}")
        radii = np.minimum(radii, radius_squares * corner_spacing_px(uv, target.cols, target.rows))
    for (u, v), r in zip(uv, radii):
        if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(r)):
            continue
        a, b = max(int(math.floor(u - r)), u0), min(int(math.ceil(u + r)) + 1, u1)
        c, d = max(int(math.floor(v - r)), v0), min(int(math.ceil(v + r)) + 1, v1)
        if a >= b or c >= d:
            continue
        vv, uu = np.mgrid[c:d, a:b]
        near[c - v0:d - v0, a - u0:b - u0] |= (uu - u) ** 2 + (vv - v) ** 2 <= r * r
    return near


def corner_spacing_px(uv: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Each inner corner's mean image distance to its neighbours along the grid's rows and columns, pixels.

    Parameters
    ----------
    uv : (rows * cols, 2) ndarray
        The projected inner corners, index ``r * cols + c``, pixels (non-finite where a corner does not project).
    cols, rows : int
        The grid's inner corners per row and per column (each >= 2).

    Returns
    -------
    (rows * cols,) ndarray
        Pixels; NaN for a corner with no finite neighbour.
    """
    g = np.asarray(uv, float).reshape(rows, cols, 2)
    dx = np.linalg.norm(np.diff(g, axis=1), axis=2)  # (rows, cols - 1): between row neighbours
    dy = np.linalg.norm(np.diff(g, axis=0), axis=2)  # (rows - 1, cols)
    total, count = np.zeros((rows, cols)), np.zeros((rows, cols))
    for d, sl_a, sl_b in ((dx, (slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                          (dy, (slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        ok = np.isfinite(d)
        for sl in (sl_a, sl_b):
            total[sl] += np.where(ok, d, 0.0)
            count[sl] += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan).ravel()


def board_mask(camera: Camera, target, rvec, tvec_m, window, margin_px: float) -> np.ndarray:
    """Pixels of ``window`` whose footprint lies inside the squares' outline by at least ``margin_px``.

    Made in the image, from the outline projected through the camera
    (:func:`outline_px`): a pixel is kept when its centre lies inside that
    polygon and at least ``margin_px`` from it. The centre's side is read from
    the polygon's exact area in each pixel (:func:`calib.photometric.coverage._accumulate`,
    the board model's own coverage): a pixel at least :data:`FOOTPRINT_PX` from
    the polygon has its whole box on one side, area 1 inside and 0 outside, so
    no pixel is back-projected.

    Parameters
    ----------
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard
    rvec, tvec_m : (3,) array_like
        Board-to-camera pose (radians, metres).
    window : (u0, v0, u1, v1)
    margin_px : float
        Distance from the pixel centre to the projected outline, pixels, at
        least :data:`FOOTPRINT_PX` (see the module docstring).

    Returns
    -------
    (v1 - v0, u1 - u0) bool ndarray
    """
    from calib.photometric.coverage import _accumulate  # noqa: PLC0415 (coverage imports the projection; region stays light)

    if not margin_px >= FOOTPRINT_PX:
        raise ValueError(f"the mask's margin must be at least the pixel footprint ({FOOTPRINT_PX:.4f} px), got {margin_px!r}")
    u0, v0, u1, v1 = window
    keep = np.zeros((v1 - v0, u1 - u0), bool)
    poly = outline_px(camera, target, rvec, tvec_m)
    if not np.all(np.isfinite(poly)):
        return keep
    inside = _accumulate([poly[:-1]], [np.zeros((len(poly) - 1, 2, 0))], window, 0)[0] > 0.5
    near = _near_polyline(poly, window, margin_px)
    keep = inside & ~near
    vv, uu = np.nonzero(inside & near)
    if len(vv):
        uv = np.stack([uu + u0, vv + v0], axis=1).astype(np.float64)
        keep[vv, uu] = distance_beyond(uv, poly, margin_px)
    return keep


def _near_polyline(poly: np.ndarray, window, dist_px: float) -> np.ndarray:
    """(H_w, W_w) bool: pixels whose centre may lie within ``dist_px`` of the polyline (a superset).

    The polyline sampled every half pixel, the pixels holding a sample, grown by
    ``ceil(dist_px + 1)`` pixels in each direction: a centre within ``dist_px``
    of the polyline is within ``dist_px + 1/4`` of a sample, and the centre of
    the sample's pixel within ``sqrt(2)/2`` of the sample. Only these pixels'
    distances need computing.
    """
    import scipy.ndimage  # noqa: PLC0415 (a dependency)

    u0, v0, u1, v1 = window
    a, b = poly[:-1], poly[1:]
    n = np.maximum(np.ceil(2.0 * np.linalg.norm(b - a, axis=1)).astype(np.int64), 1)
    seg = np.repeat(np.arange(len(a)), n)
    t = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)) / n[seg]
    pts = a[seg] + t[:, None] * (b - a)[seg]
    H, W = v1 - v0, u1 - u0
    if not dist_px + 1.0 < max(H, W):  # a reach past the window's size: every pixel (the superset)
        return np.ones((H, W), bool)
    r = int(math.ceil(dist_px + 1.0))
    cu = np.rint(pts[:, 0]).astype(np.int64) - u0  # the pixel holding the sample (integer centres)
    cv = np.rint(pts[:, 1]).astype(np.int64) - v0
    # samples up to r pixels outside the window still reach into it: a grid padded by r, cropped after
    pad = np.zeros((H + 2 * r, W + 2 * r), bool)
    ok = (cu >= -r) & (cu < W + r) & (cv >= -r) & (cv < H + r)
    pad[cv[ok] + r, cu[ok] + r] = True
    grown = scipy.ndimage.maximum_filter(pad, size=2 * r + 1, mode="constant", cval=False)  # separable: a row, then a column pass
    return grown[r:r + H, r:r + W]


def common_size_windows(windows, image_size) -> list[tuple[int, int, int, int]]:
    """The windows grown to one common size (the largest width and height), each kept over its board.

    The Jacobian renderer compiles one kernel per window size, so equal sizes
    compile once for all views. A grown window stays centred on its original
    one where the image allows, else is shifted inside the image.
    """
    w, h = image_size
    ww = min(w, max(u1 - u0 for u0, _, u1, _ in windows))
    hh = min(h, max(v1 - v0 for _, v0, _, v1 in windows))
    out = []
    for u0, v0, u1, v1 in windows:
        a = int(min(max(0, (u0 + u1 - ww) // 2), w - ww))
        b = int(min(max(0, (v0 + v1 - hh) // 2), h - hh))
        out.append((a, b, a + ww, b + hh))
    return out
