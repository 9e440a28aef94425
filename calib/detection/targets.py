"""Detectors of ChArUco boards and circle grids (OpenCV front ends), returning ids and pixels.

``charuco``
    ``cv2.aruco.CharucoDetector`` on OpenCV's own ``CharucoBoard`` built from
    the target (same layout, :mod:`scenes.target`): markers are found and
    decoded, the inner corners between them interpolated and refined with
    ``cornerSubPix``. Partial boards are fine: a view keeps the corners it
    sees, each with its id (the index of its object point), so no ordering
    question arises.
``circles``
    ``cv2.findCirclesGrid`` (``CALIB_CB_SYMMETRIC_GRID`` or
    ``CALIB_CB_ASYMMETRIC_GRID``; not ``CALIB_CB_CLUSTERING``, which on tilted
    renders returned duplicated circles) with a ``SimpleBlobDetector`` set for dark
    circles on a light board (:func:`blob_detector`); the whole grid must be
    seen. A circle's point is its blob's centre (the centroid of its
    thresholded image, averaged over thresholds), which perspective and lens
    distortion move away from the projection of the circle's centre
    (:mod:`scenes.circle_bias`).

Circle order
------------
``findCirclesGrid`` returns a grid in the layout of the object points, but
may start it at another corner. The orderings that map the point set onto
itself are the grid's symmetries (:func:`grid_symmetries`); of those, only
the ones that show the board from its front are kept (a positive
orientation of the affine fit board -> image, u right and v down as the
board's x and y when ``R_cam_board = I``). An asymmetric grid with an odd
number of rows has one (OpenCV's standard 4 x 11 pattern): the order is
fixed. Symmetric grids, and asymmetric ones with an even number of rows, look
the same after a half turn (and a square symmetric grid after a quarter
turn): no image can tell their corner 0, so by convention point 0 is put
where the board's x axis points most nearly along +u in the image (true for
in-plane rotations within +-90 degrees, as the pose sets make them). When the
candidates' x axes point almost equally far along +u (the cosines differ by
less than 0.2: within about 6 degrees of vertical for a half turn, of the
diagonal for a square grid's quarter turns) that convention cannot decide and
the view fails (unless ``require_orientation=False``).
"""

from __future__ import annotations

import numpy as np

from calib.errors import DetectionError
from scenes.target import Charuco, CircleGrid


def _detection_error(message: str):
    return DetectionError(message)


# --------------------------------------------------------------------------
# ChArUco
# --------------------------------------------------------------------------


def opencv_board(target: Charuco):
    """``cv2.aruco.CharucoBoard`` of the target (non-legacy layout, OpenCV >= 4.7)."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    board = cv2.aruco.CharucoBoard((target.squares_x, target.squares_y), target.square_m, target.marker_m, d)
    board.setLegacyPattern(False)
    return board


def charuco_points(gray8: np.ndarray, target: Charuco, min_corners: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Detect a ChArUco board's inner corners.

    Parameters
    ----------
    gray8 : (H, W) uint8 ndarray
    target : Charuco
    min_corners : int
        Fewer corners than this fail the view (a homography needs 4).

    Returns
    -------
    ids : (M,) int ndarray
        Corner ids, increasing (indices into ``target.object_points()``).
    uv_px : (M, 2) ndarray, pixels (:mod:`scenes.conventions`)
    """
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    detector = cv2.aruco.CharucoDetector(opencv_board(target))
    corners, ids, _, marker_ids = detector.detectBoard(gray8)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or corners is None or len(ids) < min_corners:
        got = 0 if ids is None else len(ids)
        raise _detection_error(
            f"CharucoDetector found {got} corners ({n_markers} markers) of the {target.describe()}; need {min_corners}"
        )
    ids = np.asarray(ids, int).ravel()
    uv = np.asarray(corners, float).reshape(-1, 2)
    if np.any(ids < 0) or np.any(ids >= target.n_points) or len(set(ids.tolist())) != len(ids):
        raise _detection_error(f"CharucoDetector returned invalid corner ids {sorted(ids.tolist())}")
    order = np.argsort(ids)
    return ids[order], uv[order]


# --------------------------------------------------------------------------
# Circle grids
# --------------------------------------------------------------------------


def blob_detector(image_shape: tuple[int, int]):
    """A ``SimpleBlobDetector`` for dark circles on a light board.

    OpenCV's defaults cap blobs at 5000 px^2 (a 40 px radius) and need convexity
    0.95; here blobs may be up to a quarter of the image and as elongated as a
    circle seen at 75 degrees (inertia ratio ~ cos^2 = 0.07), and convexity 0.85
    tolerates the pixel staircase of small blobs.
    """
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor = True
    p.blobColor = 0
    p.filterByArea = True
    p.minArea = 8.0
    p.maxArea = float(image_shape[0] * image_shape[1]) / 4
    p.filterByCircularity = False
    p.filterByInertia = True
    p.minInertiaRatio = 0.05
    p.filterByConvexity = True
    p.minConvexity = 0.85
    p.minDistBetweenBlobs = 2.0
    return cv2.SimpleBlobDetector_create(p)


def grid_symmetries(points_xy: np.ndarray, tol: float = 1e-9) -> list[np.ndarray]:
    """Permutations ``sigma`` with ``T(p[k]) = p[sigma[k]]`` for the rotations and mirrors ``T`` of the square
    lattice (about the points' centroid) that map the point set onto itself; the identity first."""
    p = np.asarray(points_xy, float)[:, :2]
    c = p.mean(axis=0)
    q = p - c
    scale = max(float(np.abs(q).max()), 1e-300)
    out = []
    for a, b, cc, d in ((1, 0, 0, 1), (-1, 0, 0, -1), (0, -1, 1, 0), (0, 1, -1, 0),
                        (-1, 0, 0, 1), (1, 0, 0, -1), (0, 1, 1, 0), (0, -1, -1, 0)):
        t = q @ np.array([[a, b], [cc, d]], float).T
        dist = np.linalg.norm(t[:, None, :] - q[None, :, :], axis=2)
        sigma = np.argmin(dist, axis=1)
        if np.all(dist[np.arange(len(q)), sigma] <= tol * scale) and len(set(sigma.tolist())) == len(q):
            out.append(sigma)
    return out


def _affine(obj_xy: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """2 x 2 linear part of the least-squares affine map board xy -> pixels."""
    A = np.concatenate([obj_xy, np.ones((len(obj_xy), 1))], axis=1)
    sol, *_ = np.linalg.lstsq(A, uv, rcond=None)
    return sol[:2].T


def _homography_rms_px(obj_xy: np.ndarray, uv: np.ndarray) -> float:
    """RMS residual (pixels) of the DLT homography board xy -> pixels (normalised, least squares)."""
    def norm(p):
        c = p.mean(axis=0)
        s = np.sqrt(2) / max(np.mean(np.linalg.norm(p - c, axis=1)), 1e-300)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]])

    Ta, Tb = norm(obj_xy), norm(uv)
    a = (np.c_[obj_xy, np.ones(len(obj_xy))] @ Ta.T)[:, :2]
    b = (np.c_[uv, np.ones(len(uv))] @ Tb.T)[:, :2]
    rows = []
    for (x, y), (u, v) in zip(a, b):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    H = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    H = np.linalg.inv(Tb) @ H @ Ta
    q = np.c_[obj_xy, np.ones(len(obj_xy))] @ H.T
    return float(np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:3] - uv) ** 2, axis=1))))


def order_circles(centres_px: np.ndarray, target: CircleGrid, require_orientation: bool = True) -> np.ndarray:
    """Put ``findCirclesGrid``'s centres in the target's object-point order (module docstring).

    Parameters
    ----------
    centres_px : (N, 2) ndarray, pixels, as OpenCV returns them
    target : CircleGrid
    require_orientation : bool
        Fail when the convention for half-turn-symmetric grids cannot decide.

    Returns
    -------
    (N, 2) ndarray, pixels: element ``i`` is the image of ``target.object_points()[i]``.
    """
    uv = np.asarray(centres_px, float).reshape(-1, 2)
    obj = target.object_points()[:, :2]
    cands = []
    for sigma in grid_symmetries(obj):
        out = np.empty_like(uv)
        out[sigma] = uv  # hypothesis: detected point k is the image of object point sigma[k]
        A = _affine(obj, out)
        if np.linalg.det(A) > 0:
            x_dir = A[:, 0] / np.linalg.norm(A[:, 0])
            cands.append((float(x_dir[0]), out))
    if not cands:
        raise _detection_error("the circle grid found is seen mirrored (from the back of the board)")
    # A sanity check of OpenCV's grid against the layout: a wrong order is off by about a spacing,
    # lens distortion (a homography cannot follow it) by far less than a quarter of one.
    dist = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.diag(np.full(len(uv), np.inf))
    spacing_px = float(dist.min())  # nearest neighbours: 0 if a circle is reported twice
    rms = _homography_rms_px(obj, cands[0][1])
    if not rms < 0.25 * spacing_px:
        raise _detection_error(
            f"the circles found do not follow the {target.describe()} layout (homography residual {rms:.2f} px "
            f"for a spacing of {spacing_px:.1f} px)"
        )
    cands.sort(key=lambda c: -c[0])
    if len(cands) > 1 and require_orientation and cands[0][0] - cands[1][0] < 0.2:
        raise _detection_error(
            "circle order is ambiguous: this grid looks the same after a half turn and its x axis is nearly "
            "vertical in the image, so the convention (x axis towards +u) cannot tell which circle is number 0"
        )
    return cands[0][1]


def circle_points(gray8: np.ndarray, target: CircleGrid, require_orientation: bool = True) -> np.ndarray:
    """Detect every circle of the grid; (N, 2) ndarray of centres, pixels, in object-point order."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    blobs = blob_detector(gray8.shape)
    found, centres = cv2.findCirclesGrid(gray8, (target.cols, target.rows), flags=flags, blobDetector=blobs)
    if not found or centres is None or len(centres) != target.n_points:
        raise _detection_error(f"findCirclesGrid found no {target.describe()}")
    return order_circles(np.asarray(centres, float).reshape(-1, 2), target, require_orientation)
