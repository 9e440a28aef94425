"""The regular pixel grid over an image and the true camera's rays through it.

One grid for everything that samples the image (the score's projection
field, the projection uncertainty, the bound): pixel centres from corner to
corner (:mod:`scenes.conventions`: integer pixel coordinates at pixel centres).
"""

from __future__ import annotations

import numpy as np

from scenes.camera import Camera, pixel_rays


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
        Ray directions ``(x, y, 1)`` in the camera frame; NaN where invalid.
    valid : (rows * cols,) bool ndarray
        Inside the true lens's one-to-one region.
    """
    shape, uv = pixel_grid(true.image_size, cols)
    xy_n, ok = pixel_rays(uv, true)
    X = np.concatenate([xy_n, np.ones((len(xy_n), 1))], axis=1)
    return shape, X, ok
