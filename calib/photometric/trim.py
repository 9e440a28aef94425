"""A board trimmed through its outer squares: its model, and the widths measured in the images.

A printed chessboard is often cut through its outer squares, so they are
narrower than the others (OpenCV's sample webcam board is, at both ends of its
10-square side, to about 0.55 of a square, with a thin strip of paper beyond
and the board's dark frame after it). The photometric fit uses only pixels
inside the squares' outer edge (:mod:`calib.photometric.region`): with whole
squares assumed, that region takes in the paper strip and the frame beyond a
trimmed edge, which the model draws as the rest of a dark square, and the
geometry bends to the misfit.

Nothing beyond the squares is known (border, frame, background), so a trimmed
edge has no model to be fitted with; its position is measured instead, as the
other edges would be by a detector, and the masks are made inside it:

    profile: along lines across every outer dark square of a side (not the
    corner squares, trimmed two ways), at 0.2, 0.35, 0.5, 0.65 and 0.8 of the square,
    from the inner corners' line outwards, the image sampled (bilinear) at
    the projections of board points through the current camera and pose,
    normalised by the view's dark and light levels (medians at the centres
    of its inner squares);
    edge: the first point past 0.1 of a square where a line rises above
    ``EDGE_LEVEL`` of the way from dark to light, linearly interpolated;
    width: the median over the side's lines in the views given (the
    photometric fit measures each view alone: a detector may put the board's
    origin at either end of a side from view to view), taken as a whole
    square when within ``WHOLE_TOL`` of one or when fewer than ``MIN_LINES``
    lines were seen.

On an edge blurred by a Gaussian PSF of sigma the quarter point lies 0.67
sigma inside the edge (on the pixel-area edge, at most half a pixel): the
safe side for a mask. Beyond that, the estimate's error is the pose's error
at the outline (the fit makes the masks again with the widths measured at
its current estimate, so the last ones are those of the fitted geometry)
and the median's spread, a fraction of a pixel, which the masks' margin
(``slack_px``) holds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.detection.detect import bilinear_sample
from scenes.camera import project
from scenes.target import Chessboard

#: The outer squares' widths in this order: ``x0`` the squares of column -1 (from ``x = 0`` to
#: ``x = -outer_x0_m``), ``x1`` of column ``cols - 1`` (from ``(cols - 1) s`` outwards), ``y0``, ``y1``
#: the same along y.
OUTER_NAMES = ("outer_x0_m", "outer_y0_m", "outer_x1_m", "outer_y1_m")

#: A measured width within this fraction of a square of a whole one is a whole square.
WHOLE_TOL = 0.05

#: Fewer lines than this seen on a side (off the image, or never turning light): a whole square.
MIN_LINES = 4

#: The lines across a square (fractions of its side) and the samples along a line (per square).
LINE_FRACTIONS = (0.2, 0.35, 0.5, 0.65, 0.8)
SAMPLES_PER_SQUARE = 200

#: The profile's start, in squares from the inner corners' line (past the corners' own blur).
START = 0.1

#: Where a line turns light, as a fraction of the way from the view's dark level to its light one.
#: A quarter, not a half: the strip of paper beyond a trimmed edge may be too thin to reach the light
#: level once blurred (on OpenCV's webcam board, seen obliquely, it peaks at 0.41-0.43 in some views,
#: with the dark frame beyond at 0.05-0.12), while a dark square's noise stays far below it.
EDGE_LEVEL = 0.25


@dataclasses.dataclass(frozen=True)
class TrimmedChessboard(Chessboard):
    """A chessboard whose outer squares are ``outer_m`` wide (:data:`OUTER_NAMES` order), metres.

    ``squares_outline_m`` (and so ``outline_m``, the border beyond it,
    :meth:`reflectance`, :mod:`calib.photometric.region`'s masks and
    :func:`calib.photometric.coverage.square_polygons_m`) follow the widths.
    """

    outer_m: tuple[float, float, float, float] = (math.nan,) * 4

    def __post_init__(self) -> None:
        super().__post_init__()
        o = tuple(float(x) for x in self.outer_m)
        if len(o) != 4 or not all(math.isfinite(x) and 0 < x <= self.square_m for x in o):
            raise ValueError(f"outer_m must be 4 widths in (0, square_m] metres, got {self.outer_m!r}")
        object.__setattr__(self, "outer_m", o)

    @classmethod
    def of(cls, target: Chessboard, outer_m) -> "TrimmedChessboard":
        """``target`` (any chessboard) with the outer widths ``outer_m`` (4,), metres."""
        fields = {f.name: getattr(target, f.name) for f in dataclasses.fields(Chessboard)}
        return cls(**fields, outer_m=tuple(float(x) for x in outer_m))

    def squares_outline_m(self) -> tuple[float, float, float, float]:
        s = self.square_m
        ox0, oy0, ox1, oy1 = self.outer_m
        return (-ox0, -oy0, (self.cols - 1) * s + ox1, (self.rows - 1) * s + oy1)


def outer_widths_m(target) -> np.ndarray:
    """(4,) ndarray, metres: the outer squares' widths, :data:`OUTER_NAMES` order (``square_m`` unless trimmed)."""
    o = getattr(target, "outer_m", None)
    return np.full(4, float(target.square_m)) if o is None else np.asarray(o, dtype=float)


def _levels(img: np.ndarray, camera, target, rvec, tvec_m) -> tuple[float, float]:
    """The view's dark and light levels: medians at the centres of its inner squares."""
    s = target.square_m
    i, j = np.meshgrid(np.arange(target.cols - 1), np.arange(target.rows - 1))
    i, j = i.ravel(), j.ravel()
    xy = np.stack([(i + 0.5) * s, (j + 0.5) * s, np.zeros(len(i))], axis=1)
    val = bilinear_sample(img, project(xy, rvec, tvec_m, camera))
    dark = (i + j) % 2 == 0
    return float(np.nanmedian(val[dark])), float(np.nanmedian(val[~dark]))


def _side_lines(target, side: int) -> tuple[np.ndarray, np.ndarray]:
    """Board points (L, S, 3) along the lines across side ``side``'s outer dark squares, and the offsets (S,), squares."""
    s = float(target.square_m)
    d = np.linspace(START, 1.0, int(SAMPLES_PER_SQUARE * (1.0 - START)) + 1)  # squares outwards
    along_x = side in (0, 2)  # the x0 and x1 sides: lines along x, across squares of one column
    n_across, n_other = (target.rows, target.cols) if along_x else (target.cols, target.rows)
    edge_index = -1 if side in (0, 1) else n_other - 1  # the outer column (row) index
    lines = []
    for k in range(n_across - 1):  # the squares between the corner squares
        if (k + edge_index) % 2:
            continue  # a light square
        for f in LINE_FRACTIONS:
            across = (k + f) * s
            out = -d * s if side in (0, 1) else (n_other - 1 + d) * s
            xy = np.stack([out, np.full_like(out, across)] if along_x else [np.full_like(out, across), out], axis=1)
            lines.append(np.concatenate([xy, np.zeros((len(d), 1))], axis=1))
    return np.array(lines), d


def measure_outer_widths_m(images_y, camera, target, rvecs, tvecs_m) -> np.ndarray:
    """The outer squares' widths seen in the images (the module docstring), metres.

    Parameters
    ----------
    images_y : sequence of (H, W) ndarray
        Each view's linear luminance.
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard
    rvecs, tvecs_m : sequence of (3,) array-like
        Board-to-camera poses, radians and metres.

    Returns
    -------
    (4,) ndarray, metres, :data:`OUTER_NAMES` order, each in ``(0, square_m]``.
    """
    s = float(target.square_m)
    widths = np.full(4, s)
    for side in range(4):
        pts, d = _side_lines(target, side)
        found = []
        for img, r, t in zip(images_y, rvecs, tvecs_m):
            img = np.asarray(img, float)
            dark, light = _levels(img, camera, target, r, t)
            if not light - dark > 0:
                continue
            uv = project(pts.reshape(-1, 3), r, t, camera)
            n = ((bilinear_sample(img, uv) - dark) / (light - dark)).reshape(pts.shape[:2])
            for line in n:
                if not np.all(np.isfinite(line)):
                    continue  # leaves the image
                up = np.flatnonzero((line[1:] > EDGE_LEVEL) & (line[:-1] <= EDGE_LEVEL))
                if not len(up):
                    continue  # dark out to a whole square
                k = up[0]
                found.append(d[k] + (EDGE_LEVEL - line[k]) / (line[k + 1] - line[k]) * (d[k + 1] - d[k]))
        if len(found) >= MIN_LINES:
            w = float(np.median(found))
            widths[side] = s if w > 1.0 - WHOLE_TOL else w * s
    return widths
