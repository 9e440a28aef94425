"""Checking and packing the correspondences: lists of views -> padded arrays.

Every later stage is vectorised across views, so the views are packed into
``(V, N_max, ...)`` arrays with a ``(V, N_max)`` mask; a view with fewer
points is padded with copies of its first point, masked out everywhere.
All the refusals of bad input that do not need any geometry happen here.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from calib.errors import CalibrationError

#: |z| of an object point, relative to the board's extent, above which the board is not planar.
PLANAR_TOL = 1e-9
#: The largest height off z = 0 a view's object points may have, over the board's extent: a built board
#: (bowed, measured), whose heights the final stage takes (:class:`PackedViews` ``board_z``) while the
#: closed form takes the points' (x, y). A real board bows by a few millimetres over tens of centimetres.
BUILT_TOL = 0.02
#: Second singular value / first of a view's centred points below which they are collinear.
COLLINEAR_TOL = 1e-6


@dataclasses.dataclass
class PackedViews:
    """The views of one calibration, padded to a common point count.

    Attributes
    ----------
    board_xy : (V, N, 2) ndarray
        Board points on the plane z = 0, in the unit of the object points (e.g. metres).
    uv_px : (V, N, 2) ndarray, pixels
        Observed image points.
    mask : (V, N) float ndarray
        1 for a real point, 0 for padding.
    counts : (V,) int ndarray
        Real points per view.
    names : list of str
    image_size : (int, int)
        ``(width, height)``, pixels.
    whiten : (V, N, 2, 2) ndarray or None
        Each point's ``L^-1`` (its covariance ``L L^T``) when the points are weighted
        (:func:`calib.zhang.weights.with_covariances`); None: unweighted.
    board_z : (V, N) ndarray or None
        The points' heights off the plane (a built board's: object points with a small z, at most
        :data:`BUILT_TOL` of the board's extent), board units, 0 at padding. Stages 1-4 (the
        homographies and the closed form) take ``board_xy``; the maximum-likelihood stage projects
        ``(x, y, z)`` (:func:`calib.zhang.jacobians.fill_jacobian`). None: a flat board.
    """

    board_xy: np.ndarray
    uv_px: np.ndarray
    mask: np.ndarray
    counts: np.ndarray
    names: list
    image_size: tuple
    whiten: np.ndarray | None = None
    board_z: np.ndarray | None = None

    @property
    def n_views(self) -> int:
        return len(self.names)

    @property
    def n_points(self) -> int:
        return int(self.counts.sum())


def pack_views(
    object_points: Sequence[np.ndarray],
    image_points: Sequence[np.ndarray],
    image_size,
    view_names: Sequence[str] | None = None,
) -> PackedViews:
    """Validate the correspondences and pack them into padded arrays.

    Parameters
    ----------
    object_points : list of (N_i, 3) or (N_i, 2) array_like
        Board points per view; with 3 columns the third (z) must be 0, or a built board's heights
        within :data:`BUILT_TOL` of the board's extent (:class:`PackedViews` ``board_z``).
    image_points : list of (N_i, 2) array_like, pixels
    image_size : (int, int)
        ``(width, height)``, pixels.
    view_names : list of str, optional
        Names used in messages and results; default ``view_000``, ...

    Returns
    -------
    PackedViews

    Raises
    ------
    CalibrationError
        ``mismatched_lengths``, ``bad_shape``, ``not_finite``, ``non_planar``,
        ``too_few_points`` or ``collinear_points``, naming the view.
    """
    w, h = _image_size(image_size)
    if isinstance(object_points, np.ndarray) and object_points.ndim == 2:
        raise CalibrationError("bad_shape", "object_points must be a list of (N, 3) arrays, one per view, not one array")
    if isinstance(image_points, np.ndarray) and image_points.ndim == 2:
        raise CalibrationError("bad_shape", "image_points must be a list of (N, 2) arrays, one per view, not one array")
    n_views = len(object_points)
    if len(image_points) != n_views:
        raise CalibrationError(
            "mismatched_lengths",
            f"{n_views} views of object_points but {len(image_points)} views of image_points; they must pair up",
        )
    if n_views == 0:
        raise CalibrationError("too_few_views", "no views given")
    names = _view_names(view_names, n_views)
    board = _stack_uniform(object_points, image_points)
    if board is not None:  # every view the same valid shape: no per-view checks needed
        board, uv_px = board
        counts = np.full(n_views, board.shape[1])
        mask = np.ones(board.shape[:2])
        return _check_numbers(board, uv_px, mask, counts, names, (w, h))
    objs, imgs = [], []
    for i, (obj, img) in enumerate(zip(object_points, image_points)):
        where = f"view {i} ({names[i]!r})"
        obj, img = _view_arrays(obj, img, where)
        objs.append(obj)
        imgs.append(img)
    board, uv_px, mask, counts = _pad(objs, imgs)
    return _check_numbers(board, uv_px, mask, counts, names, (w, h))


def _stack_uniform(object_points, image_points):
    """``(board (V, N, 3), uv_px (V, N, 2))`` when every view is an ndarray of one valid shape, else None."""
    try:
        shapes_o = {o.shape for o in object_points}
        shapes_i = {p.shape for p in image_points}
    except AttributeError:  # not all ndarrays
        return None
    if len(shapes_o) != 1 or len(shapes_i) != 1:
        return None
    (so,), (si,) = shapes_o, shapes_i
    if len(so) != 2 or so[1] not in (2, 3) or si != (so[0], 2) or so[0] < 4:
        return None
    try:
        board = np.stack(object_points).astype(float, copy=False)
        uv_px = np.stack(image_points).astype(float, copy=False)
    except (TypeError, ValueError):
        return None
    if so[1] == 2:
        board = np.concatenate([board, np.zeros(board.shape[:2] + (1,))], axis=2)
    return board, uv_px


def _check_numbers(board, uv_px, mask, counts, names, image_size) -> PackedViews:
    """The checks of :func:`pack_views` that need the numbers, all views at once."""
    # Each is searched for the culprit only if it fails.
    for arr, what in ((board, "object_points"), (uv_px, "image_points")):
        if np.isfinite(arr).all():
            continue
        bad = ~np.all(np.isfinite(arr), axis=2)
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise CalibrationError(
            "not_finite",
            f"view {i} ({names[i]!r}): {what}[{j}] = {arr[i, j].tolist()} is not finite "
            f"({int(bad[i].sum())} such point(s) in this view)",
        )
    xy = board[..., :2]
    board_z = None
    if board[..., 2].any():  # boards given on z = 0 exactly need no planarity test
        extent = np.max(xy.max(axis=1) - xy.min(axis=1), axis=1)
        zmax = np.max(np.abs(board[..., 2]), axis=1)
        bad = zmax > BUILT_TOL * np.maximum(extent, 1e-300)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise CalibrationError(
                "non_planar",
                f"view {i} ({names[i]!r}): object points must lie on the board plane z = 0 (Zhang's method is for "
                f"planar targets; a built board's heights up to {BUILT_TOL:.0%} of its extent are taken); "
                f"max |z| = {zmax[i]:g} for a board {extent[i]:g} across",
            )
        if np.any(zmax > PLANAR_TOL * np.maximum(extent, 1e-300)):
            board_z = np.ascontiguousarray(board[..., 2] * mask)
    ratios = _spread_ratio(np.concatenate([xy, uv_px], axis=2), mask, counts)  # (V, 2)
    for k, what in enumerate(("object points", "image points")):
        bad = ~(ratios[:, k] >= COLLINEAR_TOL)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            hint = "" if what == "object points" else " (the board is seen edge-on)"
            raise CalibrationError(
                "collinear_points",
                f"view {i} ({names[i]!r}): all {what} lie on one line{hint}; a homography needs points "
                "spanning the plane",
            )
    return PackedViews(np.ascontiguousarray(xy), uv_px, mask, counts, names, tuple(image_size), board_z=board_z)


def _spread_ratio(pts: np.ndarray, mask: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Second / first singular value of each view's centred 2-D point sets (0 for collinear points).

    Parameters
    ----------
    pts : (V, N, 2 k) ndarray
        ``k`` point sets per view side by side (e.g. board and image points).

    Returns
    -------
    ratio : (V, k) ndarray
        From the eigenvalues of each set's 2 x 2 scatter matrix, in closed form.
    """
    w = mask / counts[:, None]
    c = w[:, None, :] @ pts  # (V, 1, 2 k) centroids
    d = pts - c
    S = (d * mask[..., None]).transpose(0, 2, 1) @ d  # (V, 2 k, 2 k): the 2 x 2 diagonal blocks are the scatters
    diag = np.diagonal(S, axis1=1, axis2=2)
    sxx, syy = diag[:, 0::2], diag[:, 1::2]
    sxy = np.diagonal(S, offset=1, axis1=1, axis2=2)[:, 0::2]
    half_tr = 0.5 * (sxx + syy)
    disc = np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy**2, 0.0))
    lmax = half_tr + disc
    lmin = np.maximum(sxx * syy - sxy**2, 0.0) / np.where(lmax > 0, lmax, 1.0)
    return np.sqrt(lmin / np.where(lmax > 0, lmax, np.inf))


def _image_size(image_size) -> tuple[int, int]:
    """``(width, height)`` as positive integers, or ``bad_shape``."""
    try:
        w, h = (int(s) for s in image_size)
        if w != image_size[0] or h != image_size[1] or w <= 0 or h <= 0:
            raise ValueError
    except (TypeError, ValueError):
        raise CalibrationError("bad_shape", f"image_size must be (width, height) positive integers, got {image_size!r}") from None
    return w, h


def _view_names(view_names, n_views: int) -> list[str]:
    """The names of the views (default ``view_000``, ...), one per view."""
    if view_names is None:
        names = [f"view_{i:03d}" for i in range(n_views)]
    else:
        names = [str(n) for n in view_names]
        if len(names) != n_views:
            raise CalibrationError(
                "mismatched_lengths", f"{len(names)} view_names for {n_views} views; give one name per view"
            )
    return names


def _view_arrays(obj, img, where: str) -> tuple[np.ndarray, np.ndarray]:
    """One view's (N, 3) board points and (N, 2) pixels, checked (OpenCV's (N, 1, k) layout accepted)."""
    try:
        obj = np.asarray(obj, dtype=float)
        img = np.asarray(img, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError("bad_shape", f"{where}: points must be arrays of numbers") from None
    if obj.ndim == 3 and obj.shape[1] == 1:  # OpenCV's (N, 1, 3) layout
        obj = obj[:, 0]
    if img.ndim == 3 and img.shape[1] == 1:
        img = img[:, 0]
    if obj.ndim != 2 or obj.shape[1] not in (2, 3):
        raise CalibrationError("bad_shape", f"{where}: object_points must be (N, 3) or (N, 2), got shape {list(obj.shape)}")
    if img.ndim != 2 or img.shape[1] != 2:
        raise CalibrationError("bad_shape", f"{where}: image_points must be (N, 2) pixels, got shape {list(img.shape)}")
    if len(obj) != len(img):
        raise CalibrationError(
            "mismatched_lengths", f"{where}: {len(obj)} object points but {len(img)} image points; they must pair up"
        )
    if len(obj) < 4:
        raise CalibrationError(
            "too_few_points",
            f"{where}: {len(obj)} points; a homography needs at least 4 (in general position) per view",
        )
    if obj.shape[1] == 2:
        obj = np.concatenate([obj, np.zeros((len(obj), 1))], axis=1)
    return obj, img


def _pad(objs: list, imgs: list):
    """The views' points padded to the longest view: ``board``, ``uv_px``, ``mask`` and ``counts``.

    Padding repeats a view's first point (finite, masked out).
    """
    n_views = len(objs)
    counts = np.array([len(o) for o in objs])
    n_max = int(counts.max())
    if np.all(counts == n_max):
        board = np.stack(objs)
        uv_px = np.stack(imgs)
        mask = np.ones((n_views, n_max))
    else:
        board = np.empty((n_views, n_max, 3))
        uv_px = np.empty((n_views, n_max, 2))
        mask = np.zeros((n_views, n_max))
        for i, (b, p) in enumerate(zip(objs, imgs)):
            n = len(b)
            board[i, :n], uv_px[i, :n], mask[i, :n] = b, p, 1.0
            board[i, n:], uv_px[i, n:] = b[0], p[0]
    return board, uv_px, mask, counts
