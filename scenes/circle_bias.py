"""Where a circle's image centre lies, against the projection of its centre (pure numpy).

A circle's image is not centred on the image of its centre. Under a pinhole
the image is an ellipse (a conic), and its centre differs from the projected
circle centre by the *perspective bias* (Heikkilä 2000, "Geometric camera
calibration using circular control points", IEEE PAMI 22(10); Mallon and
Whelan 2007, "Which pattern? Biasing aspects of planar calibration patterns
and detection methods"). Lens distortion bends the ellipse and moves its
centroid further (*distortion bias*). A blob detector measures the centroid of
the blob, so this is what circle detectors are biased by; corners (chessboard,
ChArUco) are points and have no such bias.

:func:`perspective_bias_px`
    Analytic and exact for a pinhole: the circle ``(x - a)^2 + (y - b)^2 = r^2``
    of the board is the conic ``C``; through the board-to-normalised-image
    homography ``H = [r1 r2 t]`` it becomes ``C' = H^-T C H^-1``, whose centre
    is ``-A^-1 b`` (``A`` its upper-left 2 x 2 block, ``b`` its last column's
    first two entries). The bias is that centre minus ``H (a, b, 1)``, in
    normalised coordinates, mapped to pixels by the distortion's Jacobian at
    the centre and ``K`` (first order in the bias, so exact without distortion).
:func:`image_centroid_px`
    Numerical, with distortion: the area centroid of the polygon through ``n``
    projected rim points (:func:`scenes.camera.project`), what an ideal blob
    centroid would measure. Its error against the exact region is
    ``O((2 pi / n)^2)`` of the bias; at ``n = 720`` below 1e-5 of it.
"""

from __future__ import annotations

import numpy as np

from scenes.camera import Camera, distort, project
from scenes.rotation import rvec_to_matrix


def perspective_bias_px(camera: Camera, rvec, tvec_m, centres_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Centre of each circle's image ellipse minus the projection of its centre (module docstring).

    Parameters
    ----------
    camera : Camera
    rvec : (3,) radians; tvec_m : (3,) metres
        Board-to-camera pose.
    centres_m : (N, 3) ndarray, metres, board frame (z = 0)
    radius_m : float

    Returns
    -------
    (N, 2) ndarray, pixels
    """
    R = rvec_to_matrix(np.asarray(rvec, float))
    H = np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec_m, float)])
    Hinv = np.linalg.inv(H)
    K2 = np.array([[camera.fx, camera.skew], [0.0, camera.fy]])
    out = np.zeros((len(centres_m), 2))
    for k, (a, b, _) in enumerate(np.asarray(centres_m, float)):
        C = np.array([[1.0, 0.0, -a], [0.0, 1.0, -b], [-a, -b, a * a + b * b - radius_m**2]])
        Ci = Hinv.T @ C @ Hinv
        ellipse_centre = -np.linalg.solve(Ci[:2, :2], Ci[:2, 2])
        p = H @ np.array([a, b, 1.0])
        centre_n = p[:2] / p[2]
        _, J, _ = distort(centre_n[None], camera.dist_array, jacobian=True)
        out[k] = K2 @ (J[0] @ (ellipse_centre - centre_n))
    return out


def image_centroid_px(camera: Camera, rvec, tvec_m, centres_m: np.ndarray, radius_m: float, n: int = 720) -> np.ndarray:
    """Area centroid of each circle's (distorted) image, pixels, (N, 2) (module docstring)."""
    a = 2 * np.pi * np.arange(n) / n
    ring = radius_m * np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)
    out = np.zeros((len(centres_m), 2))
    for k, c in enumerate(np.asarray(centres_m, float)):
        poly = project(c + ring, rvec, tvec_m, camera)
        x, y = poly[:, 0], poly[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = cross.sum() / 2
        out[k] = [((x + xn) * cross).sum() / (6 * area), ((y + yn) * cross).sum() / (6 * area)]
    return out
