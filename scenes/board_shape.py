"""The board as built: a bowed or warped surface and a mis-scaled print (pure numpy).

A target's ``object_points()`` are its *design*: what observations carry and
what a calibrator that assumes a flat, true-to-size board fits. A
:class:`BoardShape` says where each design point really is, in the board frame
(metres; :mod:`scenes.conventions`)::

    built(x, y) = (c_x + s_x (x - c_x),  c_y + s_y (y - c_y),  z(x, y))

``(c_x, c_y)`` is the centre of the point grid (the bounding box of
``object_points()``: a chessboard's inner corners), ``(s_x, s_y)`` is
``[target] scale`` (printed size over nominal size), and the height ``z`` is
``[target] warp``:

``warp = { model = "mrcal", x_m, y_m }``
    mrcal's ``calobject_warp``: ``z = x_m (1 - u^2) + y_m (1 - v^2)`` with
    ``u, v`` the design point mapped to ``[-1, 1]`` across the point grid
    (``u = 2 i / (cols - 1) - 1`` at corner column ``i``, as mrcal's
    ``mrcal.ref_calibration_object``: ``x_m`` is the height of the middle of
    the grid's x axis over its ends, in the board frame's +z, which points away
    from a camera that sees the board's front). Beyond the grid (the border)
    the same parabola continues.
``warp = { model = "grid", heights_m = [[...], ...] }``
    A smooth height field: ``heights_m[j][i]`` is the height (metres, board
    +z) at node ``(i, j)`` of an evenly spaced ``nx x ny`` grid spanning the
    whole physical board (``outline_m()``: squares and border), row ``j``
    along y; between the nodes a bicubic (Catmull-Rom in x and in y, the end
    nodes extended linearly) interpolates them, C1 everywhere, exact on planes.

Only the height changes with the warp (as in mrcal's model): a point keeps its
``(x, y)`` and rises along the board's normal. A shape is checked for
plausibility (:data:`MAX_SLOPE`) when it is read; whether a view sees it whole
from the front is checked per view (:func:`check_view`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from scenes.errors import InputError

WARP_MODELS = ("mrcal", "grid")
#: The steepest a built board may be anywhere, |grad z| (1 = 45 degrees): steeper is folded, not bowed
#: (a real board bows by a few millimetres over tens of centimetres: slopes of a few hundredths).
MAX_SLOPE = 1.0
#: At most this many nodes per side of a ``grid`` warp.
MAX_GRID_NODES = 256
#: Points per side at which the slope is checked.
SLOPE_SAMPLES = 129


class BoardShapeError(InputError):
    """A ``[target] warp`` or ``scale`` that is not valid; the message names the key."""


@dataclasses.dataclass(frozen=True)
class BoardShape:
    """How a built board differs from its design (module docstring).

    Attributes
    ----------
    warp : {"mrcal", "grid"} or None
    x_m, y_m : float
        mrcal's two warp parameters, metres.
    heights_m : tuple of tuple of float, or None
        The ``grid`` model's node heights, ``(ny, nx)``, metres.
    scale : (float, float)
        Printed size over nominal along x and y.
    """

    warp: str | None = None
    x_m: float = 0.0
    y_m: float = 0.0
    heights_m: tuple | None = None
    scale: tuple = (1.0, 1.0)

    @property
    def is_design(self) -> bool:
        """True when the board is built as designed (no warp, scale 1)."""
        return self.warp is None and tuple(self.scale) == (1.0, 1.0)

    def to_spec(self) -> dict[str, Any]:
        """The ``[target]`` keys of this shape (none for the design board, so such specs hash as before)."""
        out: dict[str, Any] = {}
        if self.warp == "mrcal":
            out["warp"] = {"model": "mrcal", "x_m": self.x_m, "y_m": self.y_m}
        elif self.warp == "grid":
            out["warp"] = {"model": "grid", "heights_m": [list(r) for r in self.heights_m]}
        if tuple(self.scale) != (1.0, 1.0):
            out["scale"] = list(self.scale)
        return out

    # -- geometry --------------------------------------------------------------------------------
    def height_m(self, target, xy_m: np.ndarray) -> np.ndarray:
        """(N,) ndarray, metres: the height ``z`` at design points ``xy_m`` ((N, 2), board frame)."""
        xy = np.asarray(xy_m, float).reshape(-1, 2)
        if self.warp == "mrcal":
            u, v = grid_coordinates(target, xy)
            return self.x_m * (1.0 - u * u) + self.y_m * (1.0 - v * v)
        if self.warp == "grid":
            x0, y0, x1, y1 = (float(a) for a in target.outline_m())
            H = np.asarray(self.heights_m, float)
            fu = (xy[:, 0] - x0) / (x1 - x0) * (H.shape[1] - 1)
            fv = (xy[:, 1] - y0) / (y1 - y0) * (H.shape[0] - 1)
            return _catmull_rom_2d(H, fv, fu)
        return np.zeros(len(xy))

    def built_points_m(self, target, xy_m: np.ndarray) -> np.ndarray:
        """(N, 3) ndarray, metres, board frame: where the design points ``xy_m`` ((N, 2) or (N, 3)) are built."""
        xy = np.asarray(xy_m, float)[..., :2].reshape(-1, 2)
        c = grid_centre_m(target)
        out = np.empty((len(xy), 3))
        out[:, :2] = c + np.asarray(self.scale, float) * (xy - c)
        out[:, 2] = self.height_m(target, xy)
        return out

    def max_slope(self, target) -> float:
        """The largest ``|grad z|`` over the physical board (central differences on a fine lattice)."""
        if self.warp is None:
            return 0.0
        x0, y0, x1, y1 = (float(a) for a in target.outline_m())
        hx, hy = (x1 - x0) / (SLOPE_SAMPLES - 1), (y1 - y0) / (SLOPE_SAMPLES - 1)
        gx, gy = np.meshgrid(np.linspace(x0, x1, SLOPE_SAMPLES), np.linspace(y0, y1, SLOPE_SAMPLES))
        z = self.height_m(target, np.stack([gx.ravel(), gy.ravel()], 1)).reshape(gx.shape)
        dz_dy, dz_dx = np.gradient(z, hy, hx)
        # the height is over design x, y; the built surface is stretched by the scale
        return float(np.max(np.hypot(dz_dx / self.scale[0], dz_dy / self.scale[1])))


DESIGN = BoardShape()


def grid_centre_m(target) -> np.ndarray:
    """(2,) ndarray, metres: the centre of the bounding box of ``target.object_points()``."""
    p = target.object_points()[:, :2]
    return 0.5 * (p.min(axis=0) + p.max(axis=0))


def grid_coordinates(target, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Design points mapped to ``[-1, 1]`` across the point grid (mrcal's ``calobject_warp`` coordinates)."""
    p = target.object_points()[:, :2]
    lo, hi = p.min(axis=0), p.max(axis=0)
    uv = 2.0 * (np.asarray(xy_m, float).reshape(-1, 2) - lo) / (hi - lo) - 1.0
    return uv[:, 0], uv[:, 1]


def _catmull_rom_weights(t: np.ndarray) -> np.ndarray:
    """(N, 4) weights of nodes ``i - 1 .. i + 2`` at fraction ``t`` in [0, 1] of cell ``i`` (Catmull-Rom)."""
    t2, t3 = t * t, t * t * t
    return 0.5 * np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], axis=1)


def _catmull_rom_2d(H: np.ndarray, fv: np.ndarray, fu: np.ndarray) -> np.ndarray:
    """The bicubic interpolant of node values ``H`` ((ny, nx)) at fractional node coordinates (row, column)."""
    # one ghost node on each side, extended linearly, so the end cells interpolate and planes stay exact
    P = np.pad(H, 1, mode="reflect", reflect_type="odd")
    ny, nx = H.shape
    i = np.clip(np.floor(fu).astype(int), 0, nx - 2)
    j = np.clip(np.floor(fv).astype(int), 0, ny - 2)
    wu = _catmull_rom_weights(fu - i)
    wv = _catmull_rom_weights(fv - j)
    out = np.zeros(len(fu))
    for a in range(4):
        for b in range(4):
            out += wv[:, a] * wu[:, b] * P[j + a, i + b]
    return out


# ---------------------------------------------------------------------------------------- reading
def shape_from_spec(table: Mapping[str, Any], target, where: str = "spec") -> BoardShape:
    """The :class:`BoardShape` of a ``[target]`` table (its ``warp`` and ``scale`` keys; absent: the design)."""
    scale = _scale(table.get("scale"), where) if "scale" in table else (1.0, 1.0)
    warp = table.get("warp")
    if warp is None:
        shape = BoardShape(scale=scale)
    else:
        if not isinstance(warp, Mapping):
            raise BoardShapeError(f"{where}: target.warp must be a table {{ model = \"mrcal\" | \"grid\", ... }}, got {warp!r}")
        model = warp.get("model")
        if model not in WARP_MODELS:
            raise BoardShapeError(f"{where}: target.warp.model must be one of {list(WARP_MODELS)}, got {model!r}")
        allowed = {"mrcal": {"model", "x_m", "y_m"}, "grid": {"model", "heights_m"}}[model]
        unknown = sorted(set(warp) - allowed)
        if unknown:
            raise BoardShapeError(f"{where}: unknown key 'target.warp.{unknown[0]}' for model {model!r} "
                                  f"(allowed: {', '.join(sorted(allowed))})")
        if model == "mrcal":
            shape = BoardShape("mrcal", _length(warp, "x_m", where), _length(warp, "y_m", where), scale=scale)
        else:
            shape = BoardShape("grid", heights_m=_heights(warp.get("heights_m"), where), scale=scale)
    slope = shape.max_slope(target)
    if slope > MAX_SLOPE:
        raise BoardShapeError(
            f"{where}: target.warp folds the board: its surface is {math.degrees(math.atan(slope)):.0f} degrees steep "
            f"(|grad z| = {slope:.3g}), beyond {math.degrees(math.atan(MAX_SLOPE)):.0f} degrees "
            "(a bowed board rises by millimetres; the heights are metres)"
        )
    return shape


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _length(warp: Mapping, key: str, where: str) -> float:
    v = warp.get(key, 0.0)
    if not _finite(v):
        raise BoardShapeError(f"{where}: target.warp.{key} must be a finite length in metres, got {v!r}")
    return float(v)


def _scale(v: Any, where: str) -> tuple[float, float]:
    if not isinstance(v, list) or len(v) != 2 or not all(_finite(s) for s in v):
        raise BoardShapeError(f"{where}: target.scale must be [sx, sy], two finite numbers, got {v!r}")
    if not all(s > 0 for s in v):
        raise BoardShapeError(f"{where}: target.scale must be positive (printed size over nominal size), got {v!r}")
    return (float(v[0]), float(v[1]))


def _heights(v: Any, where: str) -> tuple:
    key = "target.warp.heights_m"
    if not isinstance(v, list) or len(v) < 2 or not all(isinstance(r, list) for r in v):
        raise BoardShapeError(f"{where}: {key} must be a list of at least 2 rows of heights in metres, got {v!r}")
    nx = len(v[0])
    for j, row in enumerate(v):
        if len(row) != nx:
            raise BoardShapeError(f"{where}: {key} rows must have equal lengths: row 0 has {nx}, row {j} has {len(row)}")
        bad = [x for x in row if not _finite(x)]
        if bad:
            raise BoardShapeError(f"{where}: {key}[{j}] must hold finite heights in metres, got {bad[0]!r}")
    if nx < 2:
        raise BoardShapeError(f"{where}: {key} rows must have at least 2 heights (nodes span the board), got {nx}")
    if max(nx, len(v)) > MAX_GRID_NODES:
        raise BoardShapeError(f"{where}: {key} has {len(v)} x {nx} nodes, more than {MAX_GRID_NODES} per side")
    return tuple(tuple(float(x) for x in row) for row in v)


# ---------------------------------------------------------------------------------------- per view
def check_view(shape: BoardShape, target, R_cam_board: np.ndarray, t_cam_board_m: np.ndarray, view: str,
               where: str = "target.warp", n: int = 33) -> None:
    """Refuse a view that sees part of the built board behind the camera or from behind (the image folds).

    The built surface is sampled on an ``n x n`` lattice over the physical board;
    every sample must be in front of the camera (``z_cam > 0``), and the camera
    must be on the front side of the surface at every sample (the front faces
    board ``-z``: ``n . (c - p) > 0`` with ``n = (dz/dx, dz/dy, -1)``).

    Raises
    ------
    BoardShapeError
        Naming ``where`` (the key) and ``view``.
    """
    if shape.is_design:
        return
    x0, y0, x1, y1 = (float(a) for a in target.outline_m())
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    P = shape.built_points_m(target, xy)
    z_cam = (P @ np.asarray(R_cam_board).T + t_cam_board_m)[:, 2]
    if not np.all(z_cam > 0):
        k = int(np.argmin(z_cam))
        raise BoardShapeError(f"{where} puts the board behind the camera in view {view}: the built board's point "
                              f"{np.round(P[k], 4).tolist()} m is at z = {z_cam[k]:.4g} m in the camera frame")
    hx, hy = (x1 - x0) / (n - 1), (y1 - y0) / (n - 1)
    z = P[:, 2].reshape(n, n)
    dz_dy, dz_dx = np.gradient(z, hy, hx)
    normal = np.stack([dz_dx.ravel() / shape.scale[0], dz_dy.ravel() / shape.scale[1], -np.ones(n * n)], 1)
    centre = -np.asarray(R_cam_board).T @ np.asarray(t_cam_board_m)
    facing = np.einsum("ij,ij->i", normal, centre - P)
    if not np.all(facing > 0):
        k = int(np.argmin(facing))
        raise BoardShapeError(f"{where} folds the board in view {view}: the camera sees the built board's point "
                              f"{np.round(P[k], 4).tolist()} m from behind (the image of the board folds over)")


# ---------------------------------------------------------------------------------------- mrcal's bow of point sets
def mrcal_warp_basis(points_m: np.ndarray, grid_points_m: np.ndarray) -> np.ndarray:
    """(N, 2) ndarray: ``(1 - u^2, 1 - v^2)`` of ``points_m`` with ``u, v`` over the bounding box of ``grid_points_m``.

    mrcal's ``calobject_warp`` heights are ``basis @ (x_m, y_m)``; ``grid_points_m`` is the whole point
    grid (a chessboard's inner corners: all the design points of every view).
    """
    g = np.asarray(grid_points_m, float)[:, :2]
    lo, hi = g.min(axis=0), g.max(axis=0)
    uv = 2.0 * (np.asarray(points_m, float)[:, :2] - lo) / np.where(hi > lo, hi - lo, 1.0) - 1.0
    return 1.0 - uv * uv


def fit_mrcal_warp(object_points_m: np.ndarray, board_points_m: np.ndarray | None) -> np.ndarray:
    """(2,) ndarray, metres: the mrcal bow ``(x_m, y_m)`` closest (least squares in z) to a built board's heights.

    Exact for an mrcal-warped board; for any other shape its projection on mrcal's model; 0 for a
    board built as designed (``board_points_m`` None).
    """
    if board_points_m is None:
        return np.zeros(2)
    B = mrcal_warp_basis(object_points_m, object_points_m)
    return np.linalg.lstsq(B, np.asarray(board_points_m, float)[:, 2], rcond=None)[0]
