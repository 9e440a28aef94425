"""Target detection: OpenCV front ends with a checked point order, and an oracle.

Detectors
---------
``"charuco"``, ``"circles"``
    ChArUco boards (``cv2.aruco.CharucoDetector``; partial boards: a view
    keeps the corners it sees, with their ids) and circle grids
    (``cv2.findCirclesGrid``, symmetric and asymmetric):
    :mod:`calib.detection.targets`. ``"auto"`` picks the target's default
    (``sb``, ``charuco`` or ``circles``, :data:`TARGET_DETECTORS`).
``"classic"``
    ``cv2.findChessboardCorners`` then ``cv2.cornerSubPix`` (window sized to
    the squares seen in the image).
``"sb"``
    ``cv2.findChessboardCornersSB``, the sector-based detector, with
    ``CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY``; where that finds no board, the
    other flag sets of :data:`SB_FLAG_SETS` in turn.
``"refine"``, ``"refine:START"``
    Any chessboard detector's corners (``START``: a built-in or plug-in
    detector; ``sb`` by default) refined by a fit of a blurred sharp
    X-junction around each corner, weighted by the sensor's variance; each
    corner gets its 2 x 2 covariance (:mod:`calib.detection.corner_refine`, model stated there).
``"mrgingham"``
    mrcal's detector (Debian's ``mrgingham`` program): square N x N boards
    only (:mod:`calib.detection.mrgingham`).
``"oracle"``
    No image: the true corners of a :class:`scenes.truth.GroundTruth` plus
    seeded Gaussian noise of ``sigma_px``, so an estimator can be studied apart
    from detection (:func:`oracle_observations`).

Corner order
------------
Image points are returned in the board's object-point order
(:meth:`scenes.target.Chessboard.object_points`: x fastest, index
``r * cols + c``). OpenCV returns a cols x rows grid but may start it at any
corner, so the order is *matched and checked*:

1. Handedness. A board seen from its front maps the board's x and y axes to
   image directions with a positive cross product (u right, v down,
   :mod:`scenes.conventions`); an ordering with the opposite sign describes the
   board seen through its back and is mirrored (columns reversed).
2. Colour. Of the orderings left (corner 0 at either end of the grid, and the
   quarter turns when ``cols == rows``), the right one is the one whose squares
   match the board's colour layout (:mod:`scenes.target`: square ``(i, j)`` is
   dark iff ``i + j`` is even, so the square diagonally beyond corner 0 is
   dark). Every square, including the outer ring, is sampled in the image
   (median of 9 bilinear samples inside it) and each pair of neighbouring
   squares votes on which of the two is darker. The winning ordering must get
   at least :data:`MIN_AGREEMENT` of the votes and beat the runner-up by
   :data:`MIN_MARGIN`; otherwise the view fails with
   :class:`DetectionError` saying so. In particular a board with ``cols +
   rows`` even looks the same after a half turn, and is refused (pass
   ``require_orientation=False`` to accept OpenCV's order for such boards when
   no truth will be compared, as for users' own images).

So a board seen upside down gets its corner 0 at the physical corner 0, and
is never scored as a 180-degree pose error.

Pixels follow :mod:`scenes.conventions` (OpenCV's: integers at pixel centres),
which is also what OpenCV's detectors report, so no conversion happens here.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
import sys
import warnings

import numpy as np

from calib.detection import targets as detect_targets
from calib.detection.linear_images import read_image  # noqa: F401 (the one image reader; callers use detect.read_image)
from calib.detection.mrgingham import mrgingham_corners
from calib.detection.plugins import external_detector
from calib.detection.plugins import is_external_detector
from calib.detection.refine import refine_points
from calib.errors import DetectionError, DetectionWarning  # noqa: F401 (defined with every error class)
from calib.observations import Observations, ViewObservation
from scenes.errors import InputError
from scenes.spec import dataset_record, load_spec, rng_for
from scenes.target import Chessboard
from scenes.truth import read_ground_truth


#: Detector names accepted by :func:`detect_image` and :func:`detect_dataset`.
IMAGE_DETECTORS = ("sb", "classic", "refine", "mrgingham", "charuco", "circles", "auto")
DETECTORS = IMAGE_DETECTORS + ("oracle",)

#: Target type -> the image detectors that can find it, the default (``"auto"``) first.
TARGET_DETECTORS = {"chessboard": ("sb", "classic", "refine", "mrgingham"), "charuco": ("charuco",), "circles": ("circles",)}

#: Detector -> the fewest inner corners a chessboard may have along each side for it (OpenCV's
#: findChessboardCorners[SB] assert "both width and height of the pattern should be bigger than 2").
MIN_CHESSBOARD_SIDE = {"sb": 3, "classic": 3}

#: Image file suffixes read by :func:`detect_image_folder`.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")

#: The winning ordering needs at least this fraction of the neighbour votes...
MIN_AGREEMENT = 0.8
#: ...and this much more than any other ordering (a half-turn-symmetric board gets a margin of 0).
MIN_MARGIN = 0.5


@dataclasses.dataclass
class DetectedObservations(Observations):
    """:class:`calib.observations.Observations` plus the views that were dropped.

    Attributes
    ----------
    dropped : list of (str, str)
        ``(view name, reason)`` for every view whose detection failed.
    total_views : int
        How many views were tried.
    """

    dropped: list = dataclasses.field(default_factory=list)
    total_views: int = 0

    def to_json(self):
        obj = super().to_json()
        obj["dropped"] = [{"name": n, "reason": r} for n, r in self.dropped]
        return obj


# --------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------


def _to_gray(image: np.ndarray, where: str = "image") -> tuple[np.ndarray, np.ndarray]:
    """(H, W[, C]) image -> (8-bit gray for OpenCV, float gray in [0, 1] for sampling)."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3) or min(img.shape[:2]) < 8:
        raise DetectionError(f"{where}: expected a (H, W) or (H, W, 3) image of at least 8x8 pixels, got shape {list(img.shape)}")
    if img.dtype == np.uint8:
        f = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        f = img.astype(np.float32) / 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        f = np.nan_to_num(img.astype(np.float32), nan=0.0)
        hi = float(f.max()) if f.size else 1.0
        if hi > 1.0:
            f = f / hi
        f = np.clip(f, 0.0, 1.0)
    else:
        raise DetectionError(f"{where}: unsupported pixel type {img.dtype} (use 8/16-bit integers or floats)")
    if f.ndim == 3:
        f = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
    gray8 = np.clip(np.rint(f * 255.0), 0, 255).astype(np.uint8)
    return gray8, f.astype(np.float64)


# --------------------------------------------------------------------------
# OpenCV front ends
# --------------------------------------------------------------------------


def _min_spacing_px(grid: np.ndarray) -> float:
    """Smallest distance between neighbouring corners of a (rows, cols, 2) grid, pixels."""
    d = [np.linalg.norm(np.diff(grid, axis=a), axis=-1).min() for a in (0, 1) if grid.shape[a] > 1]
    return float(min(d))


#: ``findChessboardCornersSB``'s flag sets, tried in this order until one finds the board. SB's search
#: is not monotone in its flags: on OpenCV's left webcam ``EXHAUSTIVE | ACCURACY`` misses left05, which
#: ``NORMALIZE_IMAGE`` finds, and on the same photographs upsampled to 1280 x 960 it misses 6 of 13,
#: which the later sets find. The first set is the default because on renders with a dark
#: background ``NORMALIZE_IMAGE``'s histogram equalisation made SB miss 2 of 6 default views and
#: tripled its corner error; the others are tried only when it finds nothing, so they can only add
#: views (tests/test_detection_detect.py::test_sb_falls_back_to_other_flag_sets).
SB_FLAG_SETS = ("EXHAUSTIVE|ACCURACY", "NORMALIZE_IMAGE|EXHAUSTIVE|ACCURACY", "NORMALIZE_IMAGE|EXHAUSTIVE",
                "ACCURACY", "NONE")


def _sb_flag_sets(cv2):
    """:data:`SB_FLAG_SETS` as OpenCV's integer flags."""
    for name in SB_FLAG_SETS:
        yield sum(getattr(cv2, "CALIB_CB_" + part) for part in name.split("|") if part != "NONE")


def _opencv_corners(gray8: np.ndarray, cols: int, rows: int, detector: str) -> np.ndarray:
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    if detector == "sb":
        for flags in _sb_flag_sets(cv2):
            found, corners = cv2.findChessboardCornersSB(gray8, (cols, rows), flags=flags)
            if found and corners is not None:
                return corners.reshape(-1, 2).astype(np.float64)
        raise DetectionError(f"findChessboardCornersSB found no {cols}x{rows} chessboard "
                             f"(tried {len(SB_FLAG_SETS)} flag sets: {', '.join(SB_FLAG_SETS)})")
    if detector == "classic":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray8, (cols, rows), flags=flags)
        if not found or corners is None:
            raise DetectionError(f"findChessboardCorners found no {cols}x{rows} chessboard")
        corners = corners.reshape(-1, 1, 2).astype(np.float32)
        # Half window below half the smallest corner spacing, so a window never reaches a
        # neighbouring corner; OpenCV's usual 11x11 window at most.
        spacing = _min_spacing_px(corners.reshape(rows, cols, 2).astype(np.float64))
        half = int(max(2, min(5, math.floor(0.4 * spacing))))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray8, corners, (half, half), (-1, -1), crit)
        return corners.reshape(-1, 2).astype(np.float64)
    raise InputError(f"detector must be one of {list(IMAGE_DETECTORS)} for images, got {detector!r}")


# --------------------------------------------------------------------------
# Order: handedness, then colour
# --------------------------------------------------------------------------


def _signed_area(grid: np.ndarray) -> float:
    """Sum over grid cells of cross(x step, y step), pixels^2: > 0 when the board is seen from its front."""
    ex = grid[:-1, 1:] - grid[:-1, :-1]
    ey = grid[1:, :-1] - grid[:-1, :-1]
    return float(np.sum(ex[..., 0] * ey[..., 1] - ex[..., 1] * ey[..., 0]))


def _candidate_orderings(grid: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Orderings of a right-handed (rows, cols, 2) grid that are again right-handed rows x cols grids."""
    rows, cols = grid.shape[:2]
    cands = [("as found", grid), ("half turn", grid[::-1, ::-1])]
    if rows == cols:
        # Quarter turns: new[r, c] = old[cols-1-c, r] and its inverse.
        cands.append(("quarter turn", np.transpose(grid, (1, 0, 2))[:, ::-1]))
        cands.append(("three-quarter turn", np.transpose(grid, (1, 0, 2))[::-1, :]))
    return cands


def _extended_grid(grid: np.ndarray) -> np.ndarray:
    """(rows + 2, cols + 2, 2): the corner grid extended by one row/column on each side, linearly."""
    rows, cols = grid.shape[:2]
    e = np.empty((rows + 2, cols + 2, 2))
    e[1:-1, 1:-1] = grid
    e[1:-1, 0] = 2 * grid[:, 0] - grid[:, 1]
    e[1:-1, -1] = 2 * grid[:, -1] - grid[:, -2]
    e[0, :] = 2 * e[1, :] - e[2, :]
    e[-1, :] = 2 * e[-2, :] - e[-3, :]
    return e


def bilinear_sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample a float image at (N, 2) pixel positions (integers at pixel centres); NaN outside or at a non-finite position."""
    h, w = img.shape
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v = np.where(ok, u, 0.0), np.where(ok, v, 0.0)
    u0 = np.clip(np.floor(u).astype(int), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, h - 2)
    fu = np.clip(u - u0, 0, 1)
    fv = np.clip(v - v0, 0, 1)
    val = (
        img[v0, u0] * (1 - fu) * (1 - fv)
        + img[v0, u0 + 1] * fu * (1 - fv)
        + img[v0 + 1, u0] * (1 - fu) * fv
        + img[v0 + 1, u0 + 1] * fu * fv
    )
    return np.where(ok, val, np.nan)


def square_intensities(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Median intensity inside every square of the board, outer ring included.

    Parameters
    ----------
    gray : (H, W) ndarray, float
    grid : (rows, cols, 2) ndarray, pixels: the inner corners in board order.

    Returns
    -------
    (rows + 1, cols + 1) ndarray
        Element ``[j + 1, i + 1]`` is square ``(i, j)`` (``i in -1..cols-1``,
        ``j in -1..rows-1``, :mod:`scenes.target`); NaN where it leaves the image.
    """
    e = _extended_grid(grid)
    p00, p10, p01, p11 = e[:-1, :-1], e[:-1, 1:], e[1:, :-1], e[1:, 1:]
    vals = []
    for s in (0.3, 0.5, 0.7):
        for t in (0.3, 0.5, 0.7):
            pt = (1 - s) * (1 - t) * p00 + s * (1 - t) * p10 + (1 - s) * t * p01 + s * t * p11
            vals.append(bilinear_sample(gray, pt))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN squares off the image
        return np.nanmedian(np.stack(vals), axis=0)


def _agreement(sq: np.ndarray) -> float:
    """Fraction of neighbouring-square pairs where the square that should be dark (i + j even) is darker."""
    j, i = np.mgrid[-1 : sq.shape[0] - 1, -1 : sq.shape[1] - 1]
    dark = (i + j) % 2 == 0
    votes = []
    for a, b, da in ((sq[:, :-1], sq[:, 1:], dark[:, :-1]), (sq[:-1, :], sq[1:, :], dark[:-1, :])):
        ok = np.isfinite(a) & np.isfinite(b) & (a != b)
        darker_a = a < b
        votes.append((darker_a == da)[ok])
    v = np.concatenate(votes)
    return float(v.mean()) if len(v) else 0.5


def order_corners(corners_px: np.ndarray, gray: np.ndarray, cols: int, rows: int, require_orientation: bool = True) -> np.ndarray:
    """Put detected corners in the board's object-point order, checking it against the colours.

    Parameters
    ----------
    corners_px : (rows * cols, 2) ndarray, pixels
        A cols x rows grid as OpenCV returns it (row after row), any start corner.
    gray : (H, W) ndarray, float
        The image, for sampling the squares.
    cols, rows : int
        Inner corners of the board.
    require_orientation : bool
        Raise when the colours cannot tell the orderings apart; with False,
        return the best-matching ordering (OpenCV's own among equals).

    Returns
    -------
    (rows * cols, 2) ndarray, pixels: index ``r * cols + c`` is board corner ``(c, r)``.

    Raises
    ------
    DetectionError
        When the colours do not single out one ordering (symmetric board,
        too little contrast, or a pattern that is not this board's).
    """
    grid = np.asarray(corners_px, float).reshape(rows, cols, 2)
    if _signed_area(grid) < 0:
        grid = grid[:, ::-1]  # seen mirrored: reverse each row so the board faces the camera
    cands = _candidate_orderings(grid)
    scores = [(_agreement(square_intensities(gray, g)), name, g) for name, g in cands]
    scores.sort(key=lambda s: -s[0])
    best, name, g = scores[0]
    runner_up = scores[1][0]
    if best >= MIN_AGREEMENT and best - runner_up >= MIN_MARGIN:
        return g.reshape(-1, 2)
    if not require_orientation:
        # The best-matching ordering (OpenCV's own among equals): on a square board this still
        # rules out the quarter turns whenever the colours can.
        return g.reshape(-1, 2)
    summary = ", ".join(f"{n} {s:.2f}" for s, n, _ in scores)
    if abs(best - runner_up) < 1e-9 and (cols + rows) % 2 == 0:
        why = (
            f"a {cols}x{rows} board (cols + rows even) looks the same after a half turn, so the image cannot tell "
            "which corner is corner 0"
        )
    else:
        why = "the square colours do not single out one orientation of the board"
    raise DetectionError(f"corner order is ambiguous: {why} (agreement with the colour layout: {summary})")


# --------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------


def check_board_for_detector(target, detector: str) -> None:
    """Refuse a board smaller than ``detector`` accepts (:data:`MIN_CHESSBOARD_SIDE`), before any image is read.

    Raises
    ------
    InputError
        Naming the board, the detector and its minimum.
    """
    least = MIN_CHESSBOARD_SIDE.get(detector)
    if least is None or getattr(target, "type", "chessboard") != "chessboard":
        return  # ChArUco and circle grids check their own minimum (scenes.target); plug-ins say theirs
    if min(int(target.cols), int(target.rows)) < least:
        raise InputError(f"a {target.cols}x{target.rows} chessboard is too small for the {detector!r} detector: "
                         f"it needs at least {least}x{least} inner corners")


def resolve_detector(target, detector: str) -> str:
    """The image detector to run on ``target`` (``"auto"`` resolved); refuses one that cannot find it.

    A board too small for the detector is refused too (:func:`check_board_for_detector`).
    """
    allowed = TARGET_DETECTORS.get(getattr(target, "type", "chessboard"), ())
    if detector == "auto":
        check_board_for_detector(target, allowed[0])
        return allowed[0]
    if detector.startswith("refine:"):
        if "refine" not in allowed:
            raise InputError(f"detector 'refine' cannot find a {target.type} target; use one of {list(allowed)} or 'auto'")
        start = detector[len("refine:"):]
        if start.startswith("refine") or start == "auto":
            raise InputError(f"refine:START needs a chessboard detector to start from (sb, classic, mrgingham or a plug-in), got {start!r}")
        return "refine:" + resolve_detector(target, start)
    if detector == "mrgingham" and getattr(target, "type", "chessboard") == "chessboard" and target.cols != target.rows:
        raise InputError(f"detector 'mrgingham' finds only square N x N boards, and this board has {target.cols} x "
                         f"{target.rows} inner corners; use sb, classic or refine")
    if detector not in IMAGE_DETECTORS:
        if is_external_detector(detector):  # a plug-in says itself which targets it finds
            return detector
        raise InputError(f"detector must be one of {list(IMAGE_DETECTORS)} for images, got {detector!r}")
    if detector not in allowed:
        raise InputError(f"detector {detector!r} cannot find a {target.type} target; use one of {list(allowed)} or 'auto'")
    check_board_for_detector(target, detector)
    return detector


def detect_points(image: np.ndarray, target, detector: str = "auto", *, require_orientation: bool = True):
    """Detect any target's points in one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
    target : Chessboard, Charuco or CircleGrid
    detector : str
        One of :data:`TARGET_DETECTORS` for the target's type, or ``"auto"``.

    Returns
    -------
    ids : (M,) int ndarray
        Indices into ``target.object_points()`` (all of them but for a partial ChArUco view).
    uv_px : (M, 2) ndarray, pixels (:mod:`scenes.conventions`)

    Raises
    ------
    DetectionError
        With the reason.
    """
    ids, uv, _ = detect_points_cov(image, target, detector, require_orientation=require_orientation)
    return ids, uv


def detect_points_cov(image: np.ndarray, target, detector: str = "auto", *, require_orientation: bool = True,
                      sensor=None, image_path=None):
    """:func:`detect_points` plus each point's covariance, when the detector gives one.

    Parameters
    ----------
    sensor : scenes.spec.SensorSpec or None
        The sensor (``refine``'s pixel variance); None: estimated from the image.
    image_path : path or None
        The image's file, for detectors that read files (``mrgingham``, plug-ins as ``refine:START``).

    Returns
    -------
    ids : (M,) int ndarray
    uv_px : (M, 2) ndarray, pixels
    covariances_px2 : (M, 2, 2) ndarray, pixels^2, or None
    """
    detector = resolve_detector(target, detector)
    if detector.startswith("refine"):
        start = detector.split(":", 1)[1] if ":" in detector else "sb"
        ids, uv0, _ = _start_points(image, target, start, require_orientation, image_path)
        return refine_points(image, target, ids, uv0, sensor)
    if detector == "mrgingham":
        gray8, gray = _to_gray(image)
        uv = mrgingham_corners(gray8, target, image_path)
        uv = order_corners(uv, gray, target.cols, target.rows, require_orientation)
        return np.arange(len(uv)), uv, None
    if detector in ("sb", "classic"):
        uv = detect_image(image, target, detector, require_orientation=require_orientation)
        return np.arange(len(uv)), uv, None

    gray8, _ = _to_gray(image)
    if detector == "charuco":
        ids, uv = detect_targets.charuco_points(gray8, target)
        return ids, uv, None
    uv = detect_targets.circle_points(gray8, target, require_orientation)
    return np.arange(len(uv)), uv, None


def _start_points(image, target, start, require_orientation, image_path):
    """The start corners of ``refine:START``: a built-in detector, or a plug-in given the image's file."""
    if start in IMAGE_DETECTORS:
        return detect_points_cov(image, target, start, require_orientation=require_orientation, image_path=image_path)
    if image_path is None:
        raise InputError(f"refine:{start}: a plug-in detector reads the image's file, and none was given")
    uv, ids = external_detector(start)(image_path, image, target)
    return (np.arange(len(uv)) if ids is None else np.asarray(ids)), np.asarray(uv, float), None


def detect_image(image: np.ndarray, target: Chessboard, detector: str = "sb", *, require_orientation: bool = True) -> np.ndarray:
    """Detect the chessboard's inner corners in one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        8/16-bit or float (linear or sRGB; only the ordering of intensities matters).
    target : Chessboard
    detector : {"sb", "classic"}
    require_orientation : bool
        See :func:`order_corners`.

    Returns
    -------
    (rows * cols, 2) ndarray, pixels (:mod:`scenes.conventions`), in
    ``target.object_points()`` order.

    Raises
    ------
    DetectionError
        With the reason (board not found, ambiguous order).
    """
    if detector not in IMAGE_DETECTORS:
        raise InputError(f"detector must be one of {list(IMAGE_DETECTORS)} for images, got {detector!r}")
    if getattr(target, "type", "chessboard") != "chessboard" or detector not in ("sb", "classic"):
        ids, uv = detect_points(image, target, detector, require_orientation=require_orientation)
        if len(ids) != target.n_points:
            raise DetectionError(f"found {len(ids)} of the {target.n_points} points (a partial view: use detect_points)")
        return uv
    check_board_for_detector(target, detector)
    gray8, gray = _to_gray(image)
    corners = _opencv_corners(gray8, target.cols, target.rows, detector)
    if corners.shape != (target.n_points, 2) or not np.all(np.isfinite(corners)):
        raise DetectionError(f"the detector returned {len(corners)} corners, expected {target.n_points}")
    return order_corners(corners, gray, target.cols, target.rows, require_orientation)


def detector_label(detector: str, sigma_px: float = 0.0) -> str:
    """The ``detector`` string written into observations files."""
    if detector == "oracle":
        return f"oracle(sigma={float(sigma_px):g}px)"
    if detector == "refine":
        return "refine:sb"
    return detector


def oracle_observations(ground_truth, sigma_px: float, rng: np.random.Generator) -> Observations:
    """True corners plus Gaussian noise: the oracle detector (no images).

    Parameters
    ----------
    ground_truth : scenes.truth.GroundTruth
    sigma_px : float
        Standard deviation of the noise on each coordinate, pixels (>= 0).
    rng : numpy.random.Generator
        Seeded (e.g. ``scenes.spec.rng_for(seed, "oracle")``); views draw from it in order.

    Returns
    -------
    DetectedObservations
        Only the corners marked visible; ``detector`` is ``"oracle(sigma=...px)"``.
        A view with no visible corner is dropped with the reason, as a
        detector drops a view without the board.
    """
    sigma_px = float(sigma_px)
    if not math.isfinite(sigma_px) or sigma_px < 0:
        raise InputError(f"sigma_px must be a finite number >= 0 (pixels), got {sigma_px!r}")
    views, dropped = [], []
    for v in ground_truth.views:
        vis = np.asarray(v.visible, bool)
        uv = np.asarray(v.image_points, float)[vis]
        noise = rng.normal(0.0, 1.0, uv.shape) * sigma_px  # always drawn: same stream for every sigma
        if not len(uv):
            dropped.append((v.name, f"no corner of the board is visible (0 of the {len(vis)})"))
            continue
        views.append(ViewObservation(v.name, np.asarray(v.object_points, float)[vis].copy(), uv + noise))
    return DetectedObservations(tuple(ground_truth.camera.image_size), detector_label("oracle", sigma_px), views,
                                dropped=dropped, total_views=len(ground_truth.views))


def _image_path(dataset_dir: Path, name: str) -> Path:
    from scenes.truth import view_image_path  # noqa: PLC0415

    return view_image_path(dataset_dir, name)


def detect_dataset(
    dataset_dir: str | os.PathLike,
    detector: str = "sb",
    sigma_px: float = 0.0,
    seed: int = 0,
    *,
    progress: bool = False,
) -> DetectedObservations:
    """Detect corners in every view of a dataset folder (or make oracle corners).

    Parameters
    ----------
    dataset_dir : path
        A dataset folder (``ground_truth.json``, ``images/<view>.png``).
    detector : {"sb", "classic", "oracle"}
    sigma_px : float
        Oracle noise, pixels (oracle only).
    seed : int
        Oracle noise seed: ``scenes.spec.rng_for(seed, "oracle")``.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    DetectedObservations
        Views in the ground truth's order; views whose detection failed are
        left out, listed in ``dropped`` and warned about (:class:`DetectionWarning`).

    Raises
    ------
    InputError
        Missing dataset or ground truth, unreadable or wrongly sized image
        (naming the file), unknown detector, or no view detected at all.
    """
    dataset_dir = Path(dataset_dir)
    _check_detector(detector, DETECTORS)
    if not dataset_dir.is_dir():
        raise InputError(f"dataset folder not found: {dataset_dir}")
    gt = read_ground_truth(dataset_dir / "ground_truth.json")
    if detector != "oracle" and sigma_px:
        raise InputError(f"--sigma applies to the oracle detector only, not {detector!r}")
    dataset = dataset_record(dataset_dir)
    if detector == "oracle":
        obs = oracle_observations(gt, sigma_px, rng_for(seed, "oracle"))
        for name, reason in obs.dropped:
            warnings.warn(f"{dataset_dir}: view {name!r} dropped: {reason}", DetectionWarning, stacklevel=2)
        if not obs.views:
            raise DetectionError(f"{dataset_dir}: no corner is visible in any of the {len(gt.views)} views")
        return DetectedObservations(obs.image_size, obs.detector, obs.views, dataset=dataset, dropped=obs.dropped,
                                    total_views=len(gt.views))

    items = [(v.name, _image_path(dataset_dir, v.name)) for v in gt.views]
    detector = resolve_detector(gt.target, detector)
    symmetric = _half_turn_symmetric(gt.target)
    views, dropped, size = _detect_views(items, gt.target, detector, not symmetric, gt.camera.image_size, progress,
                                         _dataset_sensor(dataset_dir))
    if symmetric:
        views = [_symmetry_matched(v, gt, gt.target) for v in views]
    if not views:
        reasons = "; ".join(f"{n}: {r}" for n, r in dropped[:3])
        raise DetectionError(f"{dataset_dir}: no corners detected in any of the {len(items)} views ({reasons})")
    return DetectedObservations(size, detector_label(detector), views, dataset=dataset, dropped=dropped,
                                total_views=len(items))


def _half_turn_symmetric(target) -> bool:
    """A chessboard with ``cols + rows`` even looks the same after a half turn (square ones after a quarter turn)."""
    return getattr(target, "type", "chessboard") == "chessboard" and (target.cols + target.rows) % 2 == 0


def _symmetry_matched(view: ViewObservation, gt, target) -> ViewObservation:
    """A full view of a symmetric board relabelled by the board symmetry that brings it nearest the truth.

    Such a board maps onto itself (squares and colours) under a half turn (and
    a quarter turn when square), so the image cannot say which corner is
    corner 0, and every relabelling is the *same* observation of the same
    physical board: the intrinsics calibrated from it do not change. Of these
    equivalent labellings the truth's is taken, so that poses and detection
    errors can be scored (square boards are mrgingham's only boards).
    """
    n = target.n_points
    if len(view.image_points) != n:
        return view
    truth = next(t for t in gt.views if t.name == view.name)
    true_uv = np.asarray(truth.image_points, float)
    vis = np.asarray(truth.visible, bool)
    grid = view.image_points.reshape(target.rows, target.cols, 2)
    perm = np.arange(n).reshape(target.rows, target.cols)
    best = min(_candidate_orderings(perm[..., None].astype(float)),
               key=lambda c: np.sum((grid.reshape(-1, 2)[c[1].reshape(-1).astype(int)] - true_uv)[vis] ** 2))
    order = best[1].reshape(-1).astype(int)
    cov = None if view.covariances is None else view.covariances[order]
    return ViewObservation(view.name, view.object_points, view.image_points[order], cov)


def _dataset_sensor(dataset_dir: Path):
    """The sensor of a dataset's ``spec.toml`` (the pixel noise ``refine`` weights by), or None when it has none."""
    path = Path(dataset_dir) / "spec.toml"
    if not path.is_file():
        return None
    try:
        return load_spec(path).sensor
    except InputError:
        return None


def _check_detector(detector: str, builtin: tuple) -> None:
    """Refuse a detector that is neither built in nor a plug-in (:mod:`calib.plugins`)."""
    if detector.startswith("refine:") and "refine" in builtin:
        start = detector[len("refine:"):]
        if start not in builtin and not is_external_detector(start):
            raise InputError(f"refine:START: START must be one of {[d for d in builtin if d != 'refine']}, an installed "
                             f"zhangbench.detectors entry point or cmd:'PROGRAM {{image}} {{output}}', got {start!r}")
        return
    if detector not in builtin and not is_external_detector(detector):
        raise InputError(f"detector must be one of {list(builtin)}, an installed zhangbench.detectors entry point "
                         f"or cmd:'PROGRAM {{image}} {{output}}', got {detector!r}")


def _detect_views(items, target, detector, require_orientation, image_size, progress, sensor=None):
    """Detect the board in each ``(view name, image path)``, with a progress bar.

    ``image_size`` is the size every image must have, or None to take the
    first image's. A view whose detection fails is dropped with its reason
    (and a :class:`DetectionWarning`); an unreadable image or one of the wrong
    size raises :class:`InputError` naming the file. ``sensor`` (a
    :class:`scenes.spec.SensorSpec` or None) is the pixel noise model of ``refine``.

    Returns
    -------
    views : list of ViewObservation
    dropped : list of (name, reason)
    image_size : (int, int)
    """
    views, dropped = [], []
    first = None
    bar = None
    external = None
    if detector not in DETECTORS and not detector.startswith("refine:"):  # a plug-in: entry point or cmd: program

        external = external_detector(detector)
    if progress:
        from tqdm import tqdm  # noqa: PLC0415 (measured cost: ~0.3 s to import; only for a progress bar)

        bar = tqdm(total=len(items), desc=f"detect ({detector})", unit="view", file=sys.stderr)
    try:
        for name, path in items:
            img = read_image(path)
            this = (int(img.shape[1]), int(img.shape[0]))
            if image_size is None:
                image_size, first = this, path
            elif this != tuple(image_size):
                other = f"{first.name} is" if first is not None else "the dataset's camera is"
                raise InputError(
                    f"{path}: image is {this[0]}x{this[1]} but {other} {image_size[0]}x{image_size[1]}; all images of "
                    "one camera must have the same size"
                )
            cov = None
            try:
                if external is None:
                    ids, uv, cov = detect_points_cov(img, target, detector, require_orientation=require_orientation,
                                                     sensor=sensor, image_path=path)
                else:
                    uv, ids = external(path, img, target)
            except DetectionError as exc:
                dropped.append((name, str(exc)))
                warnings.warn(f"{path}: view {name!r} dropped: {exc}", DetectionWarning, stacklevel=3)
            else:
                obj = target.object_points() if ids is None else target.object_points()[ids]
                views.append(ViewObservation(name, obj, uv, cov))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return views, dropped, tuple(image_size)


def detect_image_folder(
    folder: str | os.PathLike,
    cols: int,
    rows: int,
    square_m: float,
    detector: str = "sb",
    *,
    progress: bool = False,
    sensor=None,
) -> DetectedObservations:
    """Detect a chessboard in a folder of a user's own images.

    Parameters
    ----------
    folder : path
        Images (``*.png``, ``*.jpg``, ``*.tif``, ...), all the same size; view
        names are the file names without extension.
    cols, rows : int
        Inner corners (OpenCV's ``patternSize``).
    square_m : float
        Square size, metres.
    detector : str
        Any chessboard detector of :func:`detect_points_cov` or a plug-in.
    sensor : scenes.spec.SensorSpec or None
        The camera's sensor when known (a dataset folder's spec): ``refine``'s pixel variance.

    Returns
    -------
    DetectedObservations
        ``image_size`` from the images. Boards whose orientation the colours
        cannot tell (``cols + rows`` even) keep OpenCV's order: harmless for
        calibration, which never compares poses with a truth.

    Raises
    ------
    InputError
        No images, unreadable image, images of different sizes (naming the
        files), or no board found in any image.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder not found: {folder}")
    target = Chessboard(int(cols), int(rows), float(square_m))
    _check_detector(detector, IMAGE_DETECTORS)
    if detector in IMAGE_DETECTORS or detector.startswith("refine:"):
        detector = resolve_detector(target, detector)  # a board too small for it is refused before any image is read
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    stems = [p.stem for p in paths]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise InputError(f"{folder}: several images share the name(s) {dup} (view names are file names without extension)")
    views, dropped, size = _detect_views([(p.stem, p) for p in paths], target, detector, False, None, progress, sensor)
    if not views:
        reasons = "; ".join(f"{n}: {r}" for n, r in dropped[:3])
        raise DetectionError(f"{folder}: no {cols}x{rows} chessboard found in any of the {len(paths)} images ({reasons})")
    return DetectedObservations(size, detector_label(detector), views, dropped=dropped, total_views=len(paths))
