"""``--detector refine[:START]``: a start detector's chessboard corners, refined with covariances.

The start corners (SB's by default) only seed the fit; the model, weights and
covariances are :mod:`calib.detection.corner_refine`'s. Corners whose fit fails are left
out of the view (a partial view, with ``ids``); a view that keeps fewer than
:data:`MIN_KEPT_FRACTION` of its corners fails.
"""

from __future__ import annotations

import numpy as np

from calib.detection.corner_refine import refine_corners
from calib.errors import DetectionError

#: A view whose refinement keeps fewer than this fraction of its corners is dropped.
MIN_KEPT_FRACTION = 0.5


def refine_points(image: np.ndarray, target, ids: np.ndarray, uv0_px: np.ndarray, sensor=None):
    """Refine a full chessboard grid of start corners.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
    target : scenes.target.Chessboard
    ids : (M,) int ndarray
        The start corners' indices into ``target.object_points()``; all of them, in order.
    uv0_px : (M, 2) ndarray, pixels
    sensor : scenes.spec.SensorSpec or None
        The pixel noise model; None: estimated from the residuals.

    Returns
    -------
    ids : (K,) int ndarray
    uv_px : (K, 2) ndarray, pixels
    covariances_px2 : (K, 2, 2) ndarray, pixels^2

    Raises
    ------
    calib.errors.DetectionError
        Not a full grid to start from, or too many corners failed.
    """
    ids = np.asarray(ids)
    n = target.n_points
    if len(ids) != n or not np.array_equal(ids, np.arange(n)):
        raise DetectionError(f"refine needs the start detector's full {target.cols}x{target.rows} grid of corners, "
                             f"got {len(ids)} of {n}")
    grid = np.asarray(uv0_px, float).reshape(target.rows, target.cols, 2)
    rc = refine_corners(image, grid, sensor)
    kept = int(rc.ok.sum())
    if kept < MIN_KEPT_FRACTION * n:
        raise DetectionError(f"refine: the corner fit failed at {n - kept} of {n} corners (blur, contrast or a start "
                             "far from the corners)")
    keep = np.flatnonzero(rc.ok)
    return keep, rc.uv_px[keep], rc.covariance_px2[keep]
