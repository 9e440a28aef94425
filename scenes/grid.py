"""The regular pixel grid over an image and the true camera's rays through it.

One grid for everything that samples the image (the score's projection
field, the projection uncertainty, the bound): pixel centres from corner to
corner (:mod:`scenes.conventions`: integer pixel coordinates at pixel centres).
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from scenes.camera import Camera, pixel_rays, pixel_rays_3d

#: The densest grid a study may ask for (``field_cols``), as ``uncertainty --cols``: 1024 columns sample a
#: 640-px image every 0.6 px, finer than any lens varies; the projection field's arrays then take ~0.2 GB
#: (about 200 B per grid point at 1024 x 768). 100000 asked for 56 GiB and failed every trial.
MAX_FIELD_COLS = 1024

#: How many cameras' true rays :func:`true_rays` keeps.
RAYS_CACHED = 8
_RAYS: OrderedDict = OrderedDict()
_RAYS_LOCK = threading.Lock()


def pixel_grid(image_size: tuple[int, int], cols: int = 64) -> tuple[tuple[int, int], np.ndarray]:
    """A regular grid of pixel centres covering the whole image, corners included.

    Parameters
    ----------
    image_size : (int, int)
        ``(width, height)``, pixels.
    cols : int
        Grid points along ``u``; the rows follow the aspect ratio.

    Returns
    -------
    grid_shape : (rows, cols)
    uv_px : (rows * cols, 2) ndarray, pixels, row-major (``u`` fastest)
    """
    w, h = image_size
    cols = max(2, int(cols))
    rows = max(2, int(round(cols * h / w)))
    u = np.linspace(0.0, w - 1.0, cols)
    v = np.linspace(0.0, h - 1.0, rows)
    uu, vv = np.meshgrid(u, v)
    return (rows, cols), np.stack([uu.ravel(), vv.ravel()], axis=1)


def true_rays(true: Camera, cols: int = 64):
    """The true model's rays through a pixel grid.

    Returns
    -------
    grid_shape : (rows, cols)
    X_cam : (rows * cols, 3) ndarray
        Ray directions ``(x, y, 1)`` in the camera frame (a fisheye: unit vectors); NaN where invalid.
    valid : (rows * cols,) bool ndarray
        Inside the true lens's one-to-one region.

    Notes
    -----
    A trial scores every calibrator against the same truth on the same grid,
    so the last :data:`RAYS_CACHED` answers are kept (keyed by the camera's
    every field); the arrays are read-only for that reason.
    """
    key = (repr(true), int(cols))  # a dataclass's repr: every field, floats exactly
    with _RAYS_LOCK:
        hit = _RAYS.get(key)
        if hit is not None:
            _RAYS.move_to_end(key)
            return hit
    hit = _compute_true_rays(true, cols)
    with _RAYS_LOCK:
        _RAYS[key] = hit
        if len(_RAYS) > RAYS_CACHED:
            _RAYS.popitem(last=False)
    return hit


def _compute_true_rays(true: Camera, cols: int):
    shape, uv = pixel_grid(true.image_size, cols)
    if true.lens.family == "angle":  # a fisheye's unit rays, at any angle it covers (beyond 90 degrees too)
        X, ok = pixel_rays_3d(uv, true)
        return shape, X, ok
    xy_n, ok = pixel_rays(uv, true)
    X = np.concatenate([xy_n, np.ones((len(xy_n), 1))], axis=1)
    X.setflags(write=False)
    ok.setflags(write=False)
    return shape, X, ok
