"""Calibration targets, in the board frame (metres, z = 0).

A chessboard with ``cols x rows`` inner corners (OpenCV's ``patternSize``)
has ``(cols + 1) x (rows + 1)`` squares. Its frame has the origin at the first
inner corner, x along a row of corners, y from row to row, z = 0 on the board.

Colour layout (the renderer draws it, the detectors rely on it): the square
``[i s, (i+1) s] x [j s, (j+1) s]`` for ``i in -1..cols-1``, ``j in -1..rows-1``
is dark iff ``i + j`` is even, so the outer square diagonally beyond corner 0
is dark. A light border of width ``border_m`` surrounds the squares. With one
of ``cols + 1``, ``rows + 1`` odd and the other even, the pattern is not
symmetric under a half turn, so the image tells which corner is corner 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from scenes.errors import InputError


#: Board models (how the renderer draws the squares; the truth is the same for both):
#: ``exact``: piecewise-constant reflectance, edges exactly at the square boundaries;
#: ``bilinear``: a bitmap of ``texels_per_square`` texels per square side, bilinearly
#: interpolated (a ramp one texel wide across each edge, its 0.5 level exactly on the
#: square boundary), so the image is differentiable in the camera and the pose.
BOARD_MODELS = ("exact", "bilinear")
MIN_TEXELS_PER_SQUARE = 4


class TargetError(InputError):
    """A target description that is not valid; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Chessboard:
    """A planar chessboard.

    Parameters
    ----------
    cols, rows : int
        Inner corners along x and along y (OpenCV's ``patternSize``), each at least 2.
    square_m : float
        Side of a square, metres.
    border_m : float, optional
        Light margin around the outer squares, metres; defaults to one square.
    dark, light : float
        Diffuse reflectances (or emitted radiance for an emissive board) of the two colours, in [0, 1].
    """

    cols: int
    rows: int
    square_m: float
    border_m: float | None = None
    dark: float = 0.05
    light: float = 0.85
    model: str = "exact"
    texels_per_square: int = 8

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
                raise TargetError(f"target.{name} must be an integer >= 2 (inner corners), got {v!r}")
        if not _finite(self.square_m) or self.square_m <= 0:
            raise TargetError(f"target.square must be a positive length in metres, got {self.square_m!r}")
        if self.border_m is None:
            object.__setattr__(self, "border_m", float(self.square_m))
        if not _finite(self.border_m) or self.border_m < 0:
            raise TargetError(f"target.border must be a length >= 0 in metres, got {self.border_m!r}")
        for name in ("dark", "light"):
            v = getattr(self, name)
            if not _finite(v) or not 0.0 <= v <= 1.0:
                raise TargetError(f"target.{name} must be a reflectance in [0, 1], got {v!r}")
        if not self.dark < self.light:
            raise TargetError(f"target.dark ({self.dark}) must be below target.light ({self.light})")
        if self.model not in BOARD_MODELS:
            raise TargetError(f"target.model must be one of {list(BOARD_MODELS)}, got {self.model!r}")
        n = self.texels_per_square
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < MIN_TEXELS_PER_SQUARE:
            raise TargetError(f"target.texels_per_square must be an integer >= {MIN_TEXELS_PER_SQUARE}, got {n!r}")

    @property
    def n_points(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> np.ndarray:
        """(rows * cols, 3) ndarray, metres: inner corners, x fastest (index ``r * cols + c``)."""
        c, r = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.zeros((self.n_points, 3))
        pts[:, 0] = c.ravel() * self.square_m
        pts[:, 1] = r.ravel() * self.square_m
        return pts

    def squares_outline_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the squares (without the border), metres."""
        s = self.square_m
        return (-s, -s, self.cols * s, self.rows * s)

    def outline_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the physical board, squares and border, metres."""
        x0, y0, x1, y1 = self.squares_outline_m()
        b = self.border_m
        return (x0 - b, y0 - b, x1 + b, y1 + b)

    def centre_m(self) -> np.ndarray:
        """(3,) ndarray, metres: centre of the inner-corner grid (also the centre of the squares)."""
        return np.array([(self.cols - 1) * self.square_m / 2, (self.rows - 1) * self.square_m / 2, 0.0])

    def reflectance(self, xy_board_m: np.ndarray) -> np.ndarray:
        """Reflectance at board points; the reference for renderer tests.

        Parameters
        ----------
        xy_board_m : (N, 2) ndarray, metres

        Returns
        -------
        (N,) ndarray: ``dark`` or ``light`` (``light`` on the border, NaN off the board).
        """
        xy = np.asarray(xy_board_m, dtype=float)
        i = np.floor(xy[..., 0] / self.square_m)
        j = np.floor(xy[..., 1] / self.square_m)
        x0, y0, x1, y1 = self.squares_outline_m()
        in_squares = (xy[..., 0] >= x0) & (xy[..., 0] < x1) & (xy[..., 1] >= y0) & (xy[..., 1] < y1)
        bx0, by0, bx1, by1 = self.outline_m()
        on_board = (xy[..., 0] >= bx0) & (xy[..., 0] <= bx1) & (xy[..., 1] >= by0) & (xy[..., 1] <= by1)
        dark = in_squares & ((i + j) % 2 == 0)
        out = np.where(dark, self.dark, self.light)
        return np.where(on_board, out, np.nan)

    def to_json(self) -> dict[str, Any]:
        """The target object of the file formats."""
        return {"type": "chessboard", "cols": self.cols, "rows": self.rows, "square": self.square_m}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "target") -> "Chessboard":
        if not isinstance(obj, Mapping):
            raise TargetError(f"{where} must be an object")
        if obj.get("type") != "chessboard":
            raise TargetError(f"{where}.type must be 'chessboard' (the only target so far), got {obj.get('type')!r}")
        missing = [k for k in ("cols", "rows", "square") if k not in obj]
        if missing:
            raise TargetError(f"{where} is missing {', '.join(missing)}")
        try:
            return cls(
                obj["cols"],
                obj["rows"],
                obj["square"],
                obj.get("border"),
                obj.get("dark", 0.05),
                obj.get("light", 0.85),
                obj.get("model", "exact"),
                obj.get("texels_per_square", 8),
            )
        except TargetError as exc:
            raise TargetError(str(exc).replace("target.", f"{where}.", 1)) from None


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)
