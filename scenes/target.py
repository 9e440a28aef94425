"""Calibration targets, in the board frame (metres, z = 0): chessboards, ChArUco boards, circle grids.

Every target has ``object_points()`` (the points a detector reports, in their
id order), ``outline_m()`` (the physical board), ``centre_m()``,
``fit_points_m()`` (what must be inside the image for a full view),
``reflectance(...)`` (the reference the renderer is tested against),
``dark``/``light`` and ``to_json()``; :func:`target_from_json` reads any of
them. Pure numpy: the ArUco marker bit patterns come from OpenCV at the edge
(:func:`renderer.targets.marker_cells`) and are passed in where needed.

Chessboard
----------
A chessboard with ``cols x rows`` inner corners (OpenCV's ``patternSize``)
has ``(cols + 1) x (rows + 1)`` squares. Its frame has the origin at the first
inner corner, x along a row of corners, y from row to row, z = 0 on the board.

Colour layout (the renderer draws it, the detectors rely on it): the square
``[i s, (i+1) s] x [j s, (j+1) s]`` for ``i in -1..cols-1``, ``j in -1..rows-1``
is dark iff ``i + j`` is even, so the outer square diagonally beyond corner 0
is dark. A light border of width ``border_m`` surrounds the squares. With one
of ``cols + 1``, ``rows + 1`` odd and the other even, the pattern is not
symmetric under a half turn, so the image tells which corner is corner 0.

ChArUco (:class:`Charuco`)
--------------------------
OpenCV's ``cv2.aruco.CharucoBoard((nx, ny), square, marker, dictionary)``
(OpenCV >= 4.7 layout, ``setLegacyPattern(False)``, the default). Its frame has
the origin at the outer corner of square ``(0, 0)``, x along a row of squares,
y from row to row. Square ``(i, j)`` (column ``i``, row ``j``) spans ``[i s,
(i+1) s] x [j s, (j+1) s]`` and is dark iff ``i + j`` is even; every light
square holds a marker, numbered 0, 1, ... in row-major order (id ``k`` is the
``k``-th light square counting along rows), its ``(bits + 2)^2`` cells (a
one-cell dark border around the ``bits x bits`` code) inset by ``(s - m) / 2``.
Cell row ``r`` of a marker runs along +y, column ``c`` along +x (OpenCV's
marker image, top row first). The inner corners are the points: id ``y (nx -
1) + x`` at ``((x + 1) s, (y + 1) s, 0)``, exactly
``CharucoBoard.getChessboardCorners()``. A light border of ``border_m``
surrounds the squares.

Circle grid (:class:`CircleGrid`)
---------------------------------
Dark circles on a light board, as ``cv2.findCirclesGrid(image, (cols, rows))``
expects, with OpenCV's calibration sample's object points: symmetric, circle
``i * cols + j`` (row ``i``, column ``j``) at ``(j s, i s, 0)``; asymmetric,
at ``((2 j + i mod 2) s, i s, 0)`` (``s`` = ``spacing_m``, half the distance
between neighbours in a row; the sample's ``squareSize``). The points are the
circles' *centres*. A light border of ``border_m`` surrounds the circles'
bounding box.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from scenes.errors import InputError
from scenes.io import is_finite_number, short_repr


#: Board models (how the renderer draws the squares; the truth is the same for both):
#: ``exact``: piecewise-constant reflectance, edges exactly at the square boundaries;
#: ``bilinear``: a bitmap of ``texels_per_square`` texels per square side, bilinearly
#: interpolated (a ramp one texel wide across each edge, its 0.5 level exactly on the
#: square boundary), so the image is differentiable in the camera and the pose.
BOARD_MODELS = ("exact", "bilinear")
MIN_TEXELS_PER_SQUARE = 4
#: At most this many texels per square side: the ramp across an edge is one texel, 1/1024 of a square, below
#: a pixel for any square imaged narrower than 1024 px (a 9 x 6 board then needs ~75 million texels, ~2 GB
#: to build; :func:`renderer.dataset.check_render_budget` checks what is free). 50000 asked numpy for 163 GiB.
MAX_TEXELS_PER_SQUARE = 1024
#: At most this many corners, squares or circles along a side of a target: the largest render is 8192 px wide
#: (renderer.dataset's default pixel limit), where 2048 squares are 4 px each, about the least a corner
#: detector resolves. A 400-digit count overflowed float arithmetic.
MAX_PER_SIDE = 2048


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

    type = "chessboard"

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 2 <= v <= MAX_PER_SIDE:
                raise TargetError(f"target.{name} must be an integer >= 2 and <= {MAX_PER_SIDE} (inner corners), "
                                  f"got {short_repr(v)}")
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
        if (isinstance(n, bool) or not isinstance(n, (int, np.integer))
                or not MIN_TEXELS_PER_SQUARE <= n <= MAX_TEXELS_PER_SQUARE):
            raise TargetError(f"target.texels_per_square must be an integer >= {MIN_TEXELS_PER_SQUARE} and <= "
                              f"{MAX_TEXELS_PER_SQUARE} (MAX_TEXELS_PER_SQUARE), got {n!r}")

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

    def fit_points_m(self) -> np.ndarray:
        """(N, 3) ndarray, metres: the points a full view must show inside the image (the corners)."""
        return self.object_points()

    def extent_m(self) -> tuple[float, float]:
        """``(width, height)`` of the point grid, metres."""
        return ((self.cols - 1) * self.square_m, (self.rows - 1) * self.square_m)

    def describe(self) -> str:
        return f"{self.cols}x{self.rows} corners, {self.square_m} m squares"

    def to_json(self) -> dict[str, Any]:
        """The target object of the file formats."""
        return {"type": "chessboard", "cols": self.cols, "rows": self.rows, "square": self.square_m}

    def to_spec(self) -> dict[str, Any]:
        """Every key of the ``[target]`` table, defaults filled in.

        The board model is written unless it is the default sharp-edged board, so the
        content hash (and every cache and baseline keyed on it) of such specs is unchanged.
        """
        board_model = {"model": self.model, "texels_per_square": self.texels_per_square} if self.model != "exact" else {}
        return {**self.to_json(), "border": self.border_m, "dark": self.dark, "light": self.light, **board_model}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "target") -> "Chessboard":
        if not isinstance(obj, Mapping):
            raise TargetError(f"{where} must be an object")
        if obj.get("type") != "chessboard":
            raise TargetError(f"{where}.type must be 'chessboard', got {obj.get('type')!r}")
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
    return is_finite_number(x)


#: OpenCV's predefined ArUco dictionaries: name -> (bits per side, number of markers).
#: The same numbers as ``cv2.aruco.getPredefinedDictionary`` (``markerSize``,
#: ``bytesList.shape[0]``); ``tests/test_targets.py`` checks them against OpenCV.
ARUCO_DICTIONARIES = {
    **{f"DICT_{b}X{b}_{n}": (b, n) for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": (5, 1024),
    "DICT_APRILTAG_16h5": (4, 30),
    "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320),
    "DICT_APRILTAG_36h11": (6, 587),
    "DICT_ARUCO_MIP_36h12": (6, 250),
}


def _check_reflectances(dark: Any, light: Any) -> None:
    for name, v in (("dark", dark), ("light", light)):
        if not _finite(v) or not 0.0 <= v <= 1.0:
            raise TargetError(f"target.{name} must be a reflectance in [0, 1], got {v!r}")
    if not dark < light:
        raise TargetError(f"target.dark ({dark}) must be below target.light ({light})")


def _check_length(name: str, v: Any, positive: bool = True) -> None:
    if not _finite(v) or (v <= 0 if positive else v < 0):
        what = "a positive length" if positive else "a length >= 0"
        raise TargetError(f"target.{name} must be {what} in metres, got {v!r}")


@dataclasses.dataclass(frozen=True)
class Charuco:
    """A ChArUco board in OpenCV's ``CharucoBoard`` layout (module docstring).

    Parameters
    ----------
    squares_x, squares_y : int
        Squares along x and along y (OpenCV's ``size``), each at least 2.
    square_m, marker_m : float
        Side of a square and of a marker (its black border included), metres; ``0 < marker < square``.
    dictionary : str
        One of :data:`ARUCO_DICTIONARIES` (e.g. ``"DICT_5X5_100"``), with at least as many markers as light squares.
    border_m : float, optional
        Light margin around the squares, metres; defaults to one square.
    dark, light : float
        Reflectances of the two colours, in [0, 1].
    """

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str
    border_m: float | None = None
    dark: float = 0.05
    light: float = 0.85

    def __post_init__(self) -> None:
        for name, v in (("squares", self.squares_x), ("squares", self.squares_y)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 2 <= v <= MAX_PER_SIDE:
                raise TargetError(f"target.{name} must be [nx, ny], integers >= 2 and <= {MAX_PER_SIDE} (squares), "
                                  f"got {short_repr([self.squares_x, self.squares_y])}")
        _check_length("square", self.square_m)
        _check_length("marker", self.marker_m)
        if not self.marker_m < self.square_m:
            raise TargetError(f"target.marker ({self.marker_m} m) must be smaller than target.square ({self.square_m} m)")
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise TargetError(
                f"target.dictionary must be one of OpenCV's predefined dictionaries ({', '.join(sorted(ARUCO_DICTIONARIES))}), "
                f"got {self.dictionary!r}"
            )
        if self.n_markers > ARUCO_DICTIONARIES[self.dictionary][1]:
            raise TargetError(
                f"target.dictionary {self.dictionary} has {ARUCO_DICTIONARIES[self.dictionary][1]} markers but a "
                f"{self.squares_x}x{self.squares_y} board needs {self.n_markers}; use a larger dictionary"
            )
        if self.border_m is None:
            object.__setattr__(self, "border_m", float(self.square_m))
        _check_length("border", self.border_m, positive=False)
        _check_reflectances(self.dark, self.light)

    type = "charuco"

    @property
    def bits(self) -> int:
        """Code bits per marker side (the marker has ``bits + 2`` cells per side with its border)."""
        return ARUCO_DICTIONARIES[self.dictionary][0]

    @property
    def n_markers(self) -> int:
        return (self.squares_x * self.squares_y) // 2

    @property
    def n_points(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def object_points(self) -> np.ndarray:
        """(n_points, 3) ndarray, metres: inner corners in id order, OpenCV's ``getChessboardCorners()``."""
        x, y = np.meshgrid(np.arange(self.squares_x - 1), np.arange(self.squares_y - 1))
        pts = np.zeros((self.n_points, 3))
        pts[:, 0] = (x.ravel() + 1) * self.square_m
        pts[:, 1] = (y.ravel() + 1) * self.square_m
        return pts

    def marker_ids(self) -> np.ndarray:
        """(squares_y, squares_x) int ndarray: the marker id in each square, -1 in the dark squares."""
        j, i = np.mgrid[0 : self.squares_y, 0 : self.squares_x]
        light = (i + j) % 2 == 1
        ids = np.full(light.shape, -1)
        ids[light] = np.arange(int(light.sum()))
        return ids

    def marker_corners_m(self) -> np.ndarray:
        """(n_markers, 4, 3) ndarray, metres: each marker's corners, OpenCV's ``getObjPoints()`` order
        (top-left, top-right, bottom-right, bottom-left, with y down)."""
        ids = self.marker_ids()
        d = (self.square_m - self.marker_m) / 2
        out = np.zeros((self.n_markers, 4, 3))
        for (j, i), k in np.ndenumerate(ids):
            if k >= 0:
                x0, y0 = i * self.square_m + d, j * self.square_m + d
                m = self.marker_m
                out[k, :, :2] = [[x0, y0], [x0 + m, y0], [x0 + m, y0 + m], [x0, y0 + m]]
        return out

    def squares_outline_m(self) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.squares_x * self.square_m, self.squares_y * self.square_m)

    def outline_m(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.squares_outline_m()
        b = self.border_m
        return (x0 - b, y0 - b, x1 + b, y1 + b)

    def centre_m(self) -> np.ndarray:
        """(3,) ndarray, metres: centre of the squares (and of the corner grid)."""
        return np.array([self.squares_x * self.square_m / 2, self.squares_y * self.square_m / 2, 0.0])

    def fit_points_m(self) -> np.ndarray:
        """The corners and the outer corners of the squares: a full view shows every marker's square."""
        x0, y0, x1, y1 = self.squares_outline_m()
        outer = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
        return np.concatenate([self.object_points(), outer])

    def extent_m(self) -> tuple[float, float]:
        return (self.squares_x * self.square_m, self.squares_y * self.square_m)

    def describe(self) -> str:
        return f"ChArUco {self.squares_x}x{self.squares_y} squares of {self.square_m} m, {self.dictionary}"

    def reflectance(self, xy_board_m: np.ndarray, marker_cells: np.ndarray) -> np.ndarray:
        """Reflectance at board points; the reference for renderer tests.

        Parameters
        ----------
        xy_board_m : (N, 2) ndarray, metres
        marker_cells : (n_markers, bits + 2, bits + 2) ndarray of 0/1
            Each marker's cells, border included (1 = light), row ``r`` along +y
            (:func:`renderer.targets.marker_cells` reads them from OpenCV).

        Returns
        -------
        (N,) ndarray: ``dark`` or ``light``; NaN off the board.
        """
        xy = np.asarray(xy_board_m, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        s, m, nc = self.square_m, self.marker_m, self.bits + 2
        i = np.floor(x / s).astype(int)
        j = np.floor(y / s).astype(int)
        in_sq = (i >= 0) & (i < self.squares_x) & (j >= 0) & (j < self.squares_y)
        ic, jc = np.clip(i, 0, self.squares_x - 1), np.clip(j, 0, self.squares_y - 1)
        ids = self.marker_ids()[jc, ic]
        d = (s - m) / 2
        lx, ly = x - i * s - d, y - j * s - d
        in_marker = in_sq & (ids >= 0) & (lx >= 0) & (lx < m) & (ly >= 0) & (ly < m)
        c = np.clip(np.floor(lx / m * nc).astype(int), 0, nc - 1)
        r = np.clip(np.floor(ly / m * nc).astype(int), 0, nc - 1)
        cells = np.asarray(marker_cells)[np.maximum(ids, 0), r, c]
        is_light = np.where(in_marker, cells > 0, ~in_sq | (ids >= 0))
        out = np.where(is_light, self.light, self.dark)
        bx0, by0, bx1, by1 = self.outline_m()
        on_board = (x >= bx0) & (x <= bx1) & (y >= by0) & (y <= by1)
        return np.where(on_board, out, np.nan)

    def to_json(self) -> dict[str, Any]:
        return {
            "type": "charuco",
            "squares": [self.squares_x, self.squares_y],
            "square": self.square_m,
            "marker": self.marker_m,
            "dictionary": self.dictionary,
        }

    def to_spec(self) -> dict[str, Any]:
        return {**self.to_json(), "border": self.border_m, "dark": self.dark, "light": self.light}

    KEYS = ("type", "squares", "square", "marker", "dictionary", "border", "dark", "light")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "target") -> "Charuco":
        _check_keys(obj, cls.KEYS, ("squares", "square", "marker", "dictionary"), where)
        sq = obj["squares"]
        if not isinstance(sq, (list, tuple)) or len(sq) != 2:
            raise TargetError(f"{where}.squares must be [nx, ny] (squares along x and y), got {sq!r}")
        with _renamed(where):
            return cls(sq[0], sq[1], obj["square"], obj["marker"], obj["dictionary"], obj.get("border"),
                       obj.get("dark", 0.05), obj.get("light", 0.85))


@dataclasses.dataclass(frozen=True)
class CircleGrid:
    """Dark circles on a light board, as ``cv2.findCirclesGrid`` expects them (module docstring).

    Parameters
    ----------
    cols, rows : int
        Circles per row and rows (``findCirclesGrid``'s ``patternSize``), each at least 2, at least 6
        circles; an asymmetric grid needs an odd number of rows (OpenCV's 4 x 11).
    spacing_m : float
        Symmetric: distance between neighbouring centres; asymmetric: half the distance
        between neighbours in a row (OpenCV's ``squareSize``). Metres.
    diameter_m : float
        Circle diameter, metres: below ``spacing`` (symmetric) or ``sqrt(2) spacing``
        (asymmetric), so that no two circles touch.
    asymmetric : bool
    border_m : float, optional
        Light margin around the circles' bounding box, metres; defaults to ``spacing``.
    dark, light : float
        Reflectances, in [0, 1].
    """

    cols: int
    rows: int
    spacing_m: float
    diameter_m: float
    asymmetric: bool = False
    border_m: float | None = None
    dark: float = 0.05
    light: float = 0.85

    type = "circles"

    def __post_init__(self) -> None:
        for name, lo in (("cols", 2), ("rows", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= MAX_PER_SIDE:
                raise TargetError(f"target.{name} must be an integer >= {lo} and <= {MAX_PER_SIDE} (circles), "
                                  f"got {short_repr(v)}")
        if self.cols * self.rows < 6:
            raise TargetError(f"target: a {self.cols}x{self.rows} circle grid is too small for findCirclesGrid; use at least 6 circles")
        if not isinstance(self.asymmetric, bool):
            raise TargetError(f"target.asymmetric must be true or false, got {self.asymmetric!r}")
        if self.asymmetric and self.rows % 2 == 0:
            raise TargetError(
                f"target.rows must be odd for an asymmetric circle grid (like OpenCV's 4 x 11), got {self.rows}: with "
                "an even number of rows the grid looks the same after a half turn and findCirclesGrid orders it "
                "inconsistently with the object points"
            )
        _check_length("spacing", self.spacing_m)
        _check_length("diameter", self.diameter_m)
        limit, why = (math.sqrt(2) * self.spacing_m, "sqrt(2) x target.spacing") if self.asymmetric else (self.spacing_m, "target.spacing")
        if not self.diameter_m < limit:
            raise TargetError(
                f"target.diameter ({self.diameter_m} m) must be below {why} ({limit:.6g} m), or neighbouring circles touch"
            )
        if self.border_m is None:
            object.__setattr__(self, "border_m", float(self.spacing_m))
        _check_length("border", self.border_m, positive=False)
        _check_reflectances(self.dark, self.light)

    @property
    def radius_m(self) -> float:
        return self.diameter_m / 2

    @property
    def n_points(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> np.ndarray:
        """(rows * cols, 3) ndarray, metres: circle centres, index ``i * cols + j`` (OpenCV's sample)."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.zeros((self.n_points, 3))
        x = (2 * j + i % 2) if self.asymmetric else j
        pts[:, 0] = x.ravel() * self.spacing_m
        pts[:, 1] = i.ravel() * self.spacing_m
        return pts

    def centres_outline_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the centres, metres."""
        p = self.object_points()
        return (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max()))

    def outline_m(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.centres_outline_m()
        b = self.border_m + self.radius_m
        return (x0 - b, y0 - b, x1 + b, y1 + b)

    def centre_m(self) -> np.ndarray:
        x0, y0, x1, y1 = self.centres_outline_m()
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])

    def fit_points_m(self, n: int = 8) -> np.ndarray:
        """Every circle's centre and ``n`` points of its rim: a full view shows every whole circle."""
        c = self.object_points()
        a = 2 * np.pi * np.arange(n) / n
        rim = c[:, None, :] + self.radius_m * np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)[None]
        return np.concatenate([c, rim.reshape(-1, 3)])

    def extent_m(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.centres_outline_m()
        return (x1 - x0 + self.diameter_m, y1 - y0 + self.diameter_m)

    def describe(self) -> str:
        kind = "asymmetric" if self.asymmetric else "symmetric"
        return f"{kind} {self.cols}x{self.rows} circle grid, {self.spacing_m} m spacing, {self.diameter_m} m circles"

    def reflectance(self, xy_board_m: np.ndarray) -> np.ndarray:
        """Reflectance at board points: ``dark`` inside a circle (closed disk), ``light`` elsewhere, NaN off the board."""
        xy = np.asarray(xy_board_m, dtype=float)
        x, y = xy[..., 0] / self.spacing_m, xy[..., 1] / self.spacing_m
        rr = (self.radius_m / self.spacing_m) ** 2
        inside = np.zeros(x.shape, bool)
        # a point in a disk has its row within r < s of the centre's: floor or floor + 1 (module docstring)
        for di in (0, 1):
            i = np.clip(np.floor(y) + di, 0, self.rows - 1)
            if self.asymmetric:
                o = i % 2
                j = np.clip(np.round((x - o) / 2), 0, self.cols - 1)
                cx = 2 * j + o
            else:
                cx = np.clip(np.round(x), 0, self.cols - 1)
            inside |= (x - cx) ** 2 + (y - i) ** 2 <= rr
        out = np.where(inside, self.dark, self.light)
        bx0, by0, bx1, by1 = self.outline_m()
        on_board = (xy[..., 0] >= bx0) & (xy[..., 0] <= bx1) & (xy[..., 1] >= by0) & (xy[..., 1] <= by1)
        return np.where(on_board, out, np.nan)

    def to_json(self) -> dict[str, Any]:
        return {
            "type": "circles",
            "cols": self.cols,
            "rows": self.rows,
            "spacing": self.spacing_m,
            "diameter": self.diameter_m,
            "asymmetric": self.asymmetric,
        }

    def to_spec(self) -> dict[str, Any]:
        return {**self.to_json(), "border": self.border_m, "dark": self.dark, "light": self.light}

    KEYS = ("type", "cols", "rows", "spacing", "diameter", "asymmetric", "border", "dark", "light")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "target") -> "CircleGrid":
        _check_keys(obj, cls.KEYS, ("cols", "rows", "spacing", "diameter"), where)
        with _renamed(where):
            return cls(obj["cols"], obj["rows"], obj["spacing"], obj["diameter"], obj.get("asymmetric", False),
                       obj.get("border"), obj.get("dark", 0.05), obj.get("light", 0.85))


Target = Chessboard | Charuco | CircleGrid

#: ``type`` -> target class.
TARGET_TYPES = {"chessboard": Chessboard, "charuco": Charuco, "circles": CircleGrid}

#: Keys a ``[target]`` table may have, per type.
TARGET_KEYS = {
    "chessboard": ("type", "cols", "rows", "square", "border", "dark", "light", "model", "texels_per_square"),
    "charuco": Charuco.KEYS,
    "circles": CircleGrid.KEYS,
}


def target_from_json(obj: Mapping[str, Any], where: str = "target") -> Target:
    """Any target object (``{"type": "chessboard" | "charuco" | "circles", ...}``); errors name ``where`` and the key."""
    if not isinstance(obj, Mapping):
        raise TargetError(f"{where} must be an object")
    kind = obj.get("type", "chessboard")
    if kind not in TARGET_TYPES:
        raise TargetError(f"{where}.type must be one of {', '.join(TARGET_TYPES)}, got {kind!r}")
    return TARGET_TYPES[kind].from_json({**obj, "type": kind}, where=where)


class _renamed:
    """Rewrite ``target.`` in a TargetError raised inside to ``<where>.``."""

    def __init__(self, where: str):
        self.where = where

    def __enter__(self):
        return self

    def __exit__(self, typ, exc, tb):
        if isinstance(exc, TargetError) and self.where != "target":
            raise TargetError(str(exc).replace("target.", f"{self.where}.")) from None
        return False


def _check_keys(obj: Mapping[str, Any], allowed, required, where: str) -> None:
    if not isinstance(obj, Mapping):
        raise TargetError(f"{where} must be an object")
    unknown = sorted(set(obj) - set(allowed))
    if unknown:
        raise TargetError(f"{where}: unknown key '{unknown[0]}' for type {obj.get('type')!r} (allowed: {', '.join(allowed)})")
    missing = [k for k in required if k not in obj]
    if missing:
        raise TargetError(f"{where} is missing {', '.join(missing)}")
