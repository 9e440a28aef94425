"""Mitsuba textures of the targets: one function per target type, exact edges, no filtering.

:func:`renderer.scene.target_texture` gives the texture of any target on the unit ``uv``
square of its board rectangle (``uv = ((x - x_min) / W, (y - y_min) / H)`` in
board metres, :mod:`renderer.scene`).

Method
------
``chessboard``
    Nested ``checkerboard`` textures (:func:`renderer.scene.board_texture`).
``charuco``
    An *analytic* texture (:class:`CharucoTexture`, a Python plugin traced into
    the render kernel by the llvm variant): from the hit point's board
    coordinates it finds the square, the marker in it (if any) and the marker
    cell, and looks the cell up in the marker bit table. Every edge, squares'
    and marker cells', sits exactly where :meth:`scenes.target.Charuco.reflectance`
    puts it (up to float32 round-off of the board coordinate, ~1e-8 m). A
    nearest-neighbour bitmap would be exact only if one texel grid could align
    with both the squares and the marker cells, i.e. if the square, the marker
    and the inset ``(square - marker) / 2`` were integer multiples of one texel;
    for common boards (40 mm squares, 30 mm 5x5 markers: cells of 30/7 mm) that
    grid is impractically fine, so the lookup is done analytically instead.
``circles``
    An analytic texture (:class:`CirclesTexture`): dark iff the hit point is
    within the radius of its nearest grid centre, as
    :meth:`scenes.target.CircleGrid.reflectance`. The circles are exact disks in
    the board plane ``z = 0`` (no polygon approximation, no disk shapes in
    front of the board, hence no parallax).

Both analytic textures are evaluated per ray sample like the checkerboard, so
the render integrates the exact pattern over each pixel's footprint; their
gradients with respect to the camera are zero (piecewise constant), as the
checkerboard's (``../shared/DESIGN.md``).

The ArUco marker bits come from OpenCV (:func:`marker_cells`), the one place
outside ``calib/`` that reads ``cv2``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from renderer.llvm import mitsuba_llvm
from scenes.target import Charuco, Chessboard, CircleGrid

mi = mitsuba_llvm()
import drjit as dr  # noqa: E402

CHARUCO_PLUGIN = "zb_charuco"
CIRCLES_PLUGIN = "zb_circles"


def marker_cells(board: Charuco) -> np.ndarray:
    """The cells of every marker of ``board``, from OpenCV's dictionary.

    Returns
    -------
    (n_markers, bits + 2, bits + 2) uint8 ndarray
        1 = light, 0 = dark, the one-cell border included; row ``r`` runs along
        the board's +y (``cv2.aruco.generateImageMarker``, top row first).
    """
    import cv2  # noqa: PLC0415 (the edge: OpenCV's bit patterns)

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    n = board.bits + 2
    out = np.stack([d.generateImageMarker(k, n, borderBits=1) for k in range(board.n_markers)])
    return (out > 127).astype(np.uint8)


def _board_xy(si, x_min: float, y_min: float, wb: float, hb: float):
    return x_min + si.uv.x * wb, y_min + si.uv.y * hb


class _AnalyticTexture(mi.Texture):
    """Common part: the board rectangle's mapping and the two values."""

    def __init__(self, props):
        super().__init__(props)
        self.x_min = props.get("x_min")
        self.y_min = props.get("y_min")
        self.wb = props.get("width")
        self.hb = props.get("height")
        self.dark = props.get("dark")
        self.light = props.get("light")

    def value(self, x, y):  # pragma: no cover (overridden)
        raise NotImplementedError

    def eval_1(self, si, active=True):
        x, y = _board_xy(si, self.x_min, self.y_min, self.wb, self.hb)
        return self.value(x, y)

    def eval(self, si, active=True):
        return mi.Color3f(self.eval_1(si, active))

    def mean(self):
        return 0.5 * (self.dark + self.light)

    def is_spatially_varying(self):
        return True

    def traverse(self, callback):
        pass

    def parameters_changed(self, keys):
        pass


class CharucoTexture(_AnalyticTexture):
    """The ChArUco board's pattern (module docstring); properties from :func:`charuco_texture`."""

    def __init__(self, props):
        super().__init__(props)
        self.nx = props.get("squares_x")
        self.ny = props.get("squares_y")
        self.s = props.get("square")
        self.m = props.get("marker")
        self.nc = props.get("cells_per_side")
        ids = np.array([int(v) for v in props.get("ids").split(",")], dtype=np.int32)
        cells = np.frombuffer(props.get("cells").encode(), dtype=np.uint8) - ord("0")
        self.ids = mi.Int32(ids)
        self.cells = mi.UInt32(cells.astype(np.uint32))

    def value(self, x, y):
        s, m, nc, nx, ny = self.s, self.m, self.nc, self.nx, self.ny
        fi, fj = dr.floor(x / s), dr.floor(y / s)
        in_sq = (fi >= 0) & (fi < nx) & (fj >= 0) & (fj < ny)
        i = mi.Int32(dr.clip(fi, 0, nx - 1))
        j = mi.Int32(dr.clip(fj, 0, ny - 1))
        mid = dr.gather(mi.Int32, self.ids, j * nx + i)
        d = (s - m) / 2
        lx = x - fi * s - d
        ly = y - fj * s - d
        in_marker = in_sq & (mid >= 0) & (lx >= 0) & (lx < m) & (ly >= 0) & (ly < m)
        c = mi.Int32(dr.clip(dr.floor(lx / m * nc), 0, nc - 1))
        r = mi.Int32(dr.clip(dr.floor(ly / m * nc), 0, nc - 1))
        cell = dr.gather(mi.UInt32, self.cells, mi.UInt32(dr.maximum(mid, 0) * (nc * nc) + r * nc + c))
        is_light = dr.select(in_marker, cell > 0, ~in_sq | (mid >= 0))
        return dr.select(is_light, mi.Float(self.light), mi.Float(self.dark))

    def to_string(self):
        return f"CharucoTexture[{self.nx}x{self.ny}]"


class CirclesTexture(_AnalyticTexture):
    """The circle grid's pattern (module docstring); properties from :func:`circles_texture`."""

    def __init__(self, props):
        super().__init__(props)
        self.cols = props.get("cols")
        self.rows = props.get("rows")
        self.sp = props.get("spacing")
        self.r = props.get("radius")
        self.asym = props.get("asymmetric")

    def value(self, x, y):
        u, v = x / self.sp, y / self.sp
        rr = (self.r / self.sp) ** 2
        inside = dr.full(mi.Bool, False, dr.width(u))
        for di in (0, 1):  # the two rows a disk containing the point can be in (scenes.target.CircleGrid.reflectance)
            i = dr.clip(dr.floor(v) + di, 0, self.rows - 1)
            if self.asym:
                o = i - 2 * dr.floor(i / 2)
                cx = 2 * dr.clip(dr.round((u - o) / 2), 0, self.cols - 1) + o
            else:
                cx = dr.clip(dr.round(u), 0, self.cols - 1)
            inside |= dr.square(u - cx) + dr.square(v - i) <= rr
        return dr.select(inside, mi.Float(self.dark), mi.Float(self.light))

    def to_string(self):
        return f"CirclesTexture[{self.cols}x{self.rows}]"


def register() -> None:
    """Register the analytic texture plugins (idempotent)."""
    mi.register_texture(CHARUCO_PLUGIN, lambda props: CharucoTexture(props))
    mi.register_texture(CIRCLES_PLUGIN, lambda props: CirclesTexture(props))


def _frame(target) -> dict[str, float]:
    x_min, y_min, x_max, y_max = (float(v) for v in target.outline_m())
    return {"x_min": x_min, "y_min": y_min, "width": x_max - x_min, "height": y_max - y_min}


def charuco_texture(target: Charuco, values: tuple[float, float]) -> dict[str, Any]:
    """The texture dictionary of a ChArUco board: ``values = (dark, light)``."""
    register()
    cells = marker_cells(target)
    return {
        "type": CHARUCO_PLUGIN,
        **_frame(target),
        "dark": float(values[0]),
        "light": float(values[1]),
        "squares_x": int(target.squares_x),
        "squares_y": int(target.squares_y),
        "square": float(target.square_m),
        "marker": float(target.marker_m),
        "cells_per_side": int(target.bits + 2),
        "ids": ",".join(str(int(k)) for k in target.marker_ids().ravel()),
        "cells": "".join(str(int(b)) for b in cells.ravel()),
    }


def circles_texture(target: CircleGrid, values: tuple[float, float]) -> dict[str, Any]:
    """The texture dictionary of a circle grid: ``values = (dark, light)``."""
    register()
    return {
        "type": CIRCLES_PLUGIN,
        **_frame(target),
        "dark": float(values[0]),
        "light": float(values[1]),
        "cols": int(target.cols),
        "rows": int(target.rows),
        "spacing": float(target.spacing_m),
        "radius": float(target.radius_m),
        "asymmetric": bool(target.asymmetric),
    }
