"""Seeded synthetic views of a planar chessboard for the calibration tests and perf scripts.

Board points, tilted poses that keep every corner inside the image, and the
projection through :func:`scenes.camera.project` (the project's one numpy
model), plus optional Gaussian pixel noise. Pure numpy, no rendering.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes.camera import Camera, project
from scenes.rotation import matrix_to_rvec, rvec_to_matrix

#: OpenCV's default model's kind of camera: 1280 x 960, moderate barrel distortion.
DEFAULT_CAMERA = Camera((1280, 960), 1000.0, 1005.0, 645.3, 478.9, 0.0, (-0.25, 0.08, 1e-3, -5e-4, -0.01))


@dataclasses.dataclass
class SyntheticViews:
    """Correspondences and the truth that made them.

    Attributes
    ----------
    camera : Camera
    object_points : list of (N, 3) ndarray, metres
    image_points : list of (N, 2) ndarray, pixels (noisy if noise was asked for)
    rvecs, tvecs : (V, 3) ndarray
        True board-to-camera poses.
    image_size : (int, int)
    """

    camera: Camera
    object_points: list
    image_points: list
    rvecs: np.ndarray
    tvecs: np.ndarray

    @property
    def image_size(self):
        return self.camera.image_size


def board_points(cols: int = 10, rows: int = 7, square_m: float = 0.025) -> np.ndarray:
    """(rows * cols, 3) inner-corner positions, x fastest: index ``r * cols + c`` -> ``(c s, r s, 0)``."""
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([c.ravel() * square_m, r.ravel() * square_m, np.zeros(c.size)], axis=1)


def _look_pose(rng, camera, obj, tilt_deg, margin_px):
    """One pose: board centre on a random ray, tilted by tilt_deg about a random in-plane axis."""
    w, h = camera.image_size
    centre = obj.mean(axis=0)
    extent = np.ptp(obj[:, :2], axis=0).max()
    for _ in range(200):
        axis_angle = rng.uniform(0, 2 * np.pi)
        axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
        tilt = np.radians(rng.uniform(*tilt_deg))
        R_tilt = rvec_to_matrix(axis * tilt)
        R_spin = rvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-0.5, 0.5)]))
        R = R_tilt @ R_spin
        # Distance: the board spans 40-70% of the focal-length field.
        z = camera.fx * extent / (rng.uniform(0.4, 0.7) * min(w, h))
        u0 = rng.uniform(0.35, 0.65) * w
        v0 = rng.uniform(0.35, 0.65) * h
        ray = np.array([(u0 - camera.cx) / camera.fx, (v0 - camera.cy) / camera.fy, 1.0])
        t = ray * z - R @ centre
        uv = project(obj, matrix_to_rvec(R), t, camera)
        if np.all(uv[:, 0] > margin_px) and np.all(uv[:, 0] < w - 1 - margin_px) and \
           np.all(uv[:, 1] > margin_px) and np.all(uv[:, 1] < h - 1 - margin_px):
            return matrix_to_rvec(R), t, uv
    raise RuntimeError("could not place the board inside the image")


def make_views(
    n_views: int = 10,
    *,
    camera: Camera = DEFAULT_CAMERA,
    cols: int = 10,
    rows: int = 7,
    square_m: float = 0.025,
    noise_px: float = 0.0,
    tilt_deg=(15.0, 45.0),
    margin_px: float = 20.0,
    seed: int = 0,
) -> SyntheticViews:
    """``n_views`` seeded views of a ``cols x rows`` board through ``camera``.

    Parameters
    ----------
    noise_px : float
        Standard deviation of the Gaussian noise added to each pixel coordinate.
    tilt_deg : (float, float)
        Range of the board's tilt from fronto-parallel, degrees.
    seed : int
        The same seed gives the same views, bit for bit.
    """
    rng = np.random.default_rng(seed)
    obj = board_points(cols, rows, square_m)
    rvecs, tvecs, img = [], [], []
    for _ in range(n_views):
        r, t, uv = _look_pose(rng, camera, obj, tilt_deg, margin_px)
        rvecs.append(r)
        tvecs.append(t)
        img.append(uv + rng.normal(0.0, noise_px, uv.shape) if noise_px > 0 else uv)
    return SyntheticViews(camera, [obj.copy() for _ in range(n_views)], img, np.array(rvecs), np.array(tvecs))


def covering_views(camera: Camera = DEFAULT_CAMERA, *, per_cell: int = 2, cols: int = 10, rows: int = 7,
                   square_m: float = 0.025, tilt_deg=(20.0, 40.0), distance_m=(0.3, 0.45), margin_px: float = 5.0,
                   seed: int = 0) -> SyntheticViews:
    """Noise-free views whose boards are centred on a 3 x 3 grid of image positions, corners included.

    ``per_cell`` boards per grid position (at 20, 50 and 80 % of the width and
    height), each tilted by ``tilt_deg`` about a random in-plane axis at a
    random depth in ``distance_m``: the whole image is observed, so the
    uncertainty at its corners is an interpolation, not an extrapolation.
    """
    rng = np.random.default_rng(seed)
    w, h = camera.image_size
    obj = board_points(cols, rows, square_m)
    centre = obj.mean(axis=0)
    rvecs, tvecs, img = [], [], []
    for fv in (0.2, 0.5, 0.8):
        for fu in (0.2, 0.5, 0.8):
            for _ in range(per_cell):
                for _attempt in range(500):
                    a = rng.uniform(0, 2 * np.pi)
                    R = rvec_to_matrix(np.array([np.cos(a), np.sin(a), 0.0]) * np.radians(rng.uniform(*tilt_deg))) \
                        @ rvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-0.5, 0.5)]))
                    ray = np.array([(fu * w - camera.cx) / camera.fx, (fv * h - camera.cy) / camera.fy, 1.0])
                    t = ray * rng.uniform(*distance_m) - R @ centre
                    uv = project(obj, matrix_to_rvec(R), t, camera)
                    if np.all(uv > margin_px) and np.all(uv[:, 0] < w - 1 - margin_px) and \
                       np.all(uv[:, 1] < h - 1 - margin_px):
                        break
                else:
                    raise RuntimeError("could not place the board inside the image")
                rvecs.append(matrix_to_rvec(R))
                tvecs.append(t)
                img.append(uv)
    return SyntheticViews(camera, [obj.copy() for _ in img], img, np.array(rvecs), np.array(tvecs))
