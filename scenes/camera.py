"""The true camera: pinhole with skew and Brown-Conrady distortion, in numpy.

This is the one numpy implementation of the projection model; the ground
truth, the pose sampler, the scores and ``calib/zhang`` all use it. The
conventions (pixel centres, frames, distortion order) are stated once in
:mod:`scenes.conventions`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from scenes.errors import InputError
from scenes.io import is_finite_number, short_repr

from scenes.conventions import DIST_NAMES, PARAM_NAMES
from scenes.rotation import rvec_to_matrix


class CameraError(InputError):
    """A camera description that is not a valid camera; the message names the field."""


#: The widest or tallest image a camera object (and an observations file) may have, pixels: 64 times the
#: largest sensors made (~16k px), so no real camera is refused, while 2^62 or a 400-digit size (whose
#: pixel grids and margins overflow) is.
MAX_IMAGE_SIDE_PX = 2**20


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera with skew and Brown-Conrady distortion.

    Parameters
    ----------
    image_size : (int, int)
        ``(width, height)`` in pixels.
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float
        Principal point, pixels (OpenCV's pixel-centre convention).
    skew : float
        ``K[0, 1]``, pixels (Zhang's gamma).
    dist : (5,) tuple of float
        ``(k1, k2, p1, p2, k3)``, dimensionless, applied to normalised coordinates.
    """

    image_size: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        w, h = self.image_size
        if (not all(is_finite_number(s) for s in (w, h)) or int(w) != w or int(h) != h or w <= 0 or h <= 0
                or max(w, h) > MAX_IMAGE_SIDE_PX):
            raise CameraError(f"camera.image_size must be two positive integers (at most {MAX_IMAGE_SIDE_PX} px: "
                              f"MAX_IMAGE_SIDE_PX), got {short_repr(list(self.image_size))}")
        object.__setattr__(self, "image_size", (int(w), int(h)))
        for name in ("fx", "fy", "cx", "cy", "skew"):
            value = getattr(self, name)
            if not is_finite_number(value):
                raise CameraError(f"camera.{name} must be a finite number, got {short_repr(value)}")
            object.__setattr__(self, name, float(value))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise CameraError(f"camera.{name} must be positive (pixels), got {getattr(self, name)}")
        if not all(is_finite_number(d) for d in self.dist):
            raise CameraError(f"camera.dist must be 5 finite numbers {list(DIST_NAMES)}, got {short_repr(list(self.dist))}")
        dist = tuple(float(d) for d in self.dist)
        if len(dist) != 5 or not all(math.isfinite(d) for d in dist):
            raise CameraError(f"camera.dist must be 5 finite numbers {list(DIST_NAMES)}, got {list(self.dist)}")
        object.__setattr__(self, "dist", dist)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) ndarray, pixels: the intrinsic matrix."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        """(5,) ndarray: ``(k1, k2, p1, p2, k3)``."""
        return np.array(self.dist, dtype=float)

    def to_vector(self) -> np.ndarray:
        """(10,) ndarray: the parameters in the order :data:`scenes.conventions.PARAM_NAMES`."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.skew, *self.dist], dtype=float)

    @classmethod
    def from_vector(cls, image_size: tuple[int, int], vector) -> "Camera":
        """The camera of a (10,) parameter vector (order :data:`scenes.conventions.PARAM_NAMES`).

        Raises
        ------
        CameraError
            A vector of the wrong length, or one that is not a camera (e.g. ``fx <= 0``).
        """
        v = np.asarray(vector, dtype=float).ravel()
        if v.shape != (len(PARAM_NAMES),):
            raise CameraError(f"a camera vector has {len(PARAM_NAMES)} entries {list(PARAM_NAMES)}, got {v.size}")
        return cls(tuple(image_size), v[0], v[1], v[2], v[3], v[4], tuple(v[5:].tolist()))

    def scaled_to(self, image_size: tuple[int, int]) -> "Camera":
        """The same lens on a sensor resampled to ``image_size`` (fx, cx, skew scale with width; fy, cy with height).

        Pixel centres map as ``u' + 0.5 = (u + 0.5) * s``, so the principal point
        moves by the half-pixel offset as well as by the scale.
        """
        sx = image_size[0] / self.image_size[0]
        sy = image_size[1] / self.image_size[1]
        return dataclasses.replace(
            self,
            image_size=tuple(image_size),
            fx=self.fx * sx,
            fy=self.fy * sy,
            skew=self.skew * sx,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def to_json(self) -> dict[str, Any]:
        """The camera object of the file formats (``../shared/DESIGN.md``)."""
        return {
            "image_size": list(self.image_size),
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "skew": self.skew,
            "dist": list(self.dist),
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "camera") -> "Camera":
        """Read a camera object; errors name ``where`` and the field."""
        if not isinstance(obj, Mapping):
            raise CameraError(f"{where} must be an object, got {type(obj).__name__}")
        missing = [k for k in ("image_size", "fx", "fy", "cx", "cy") if k not in obj]
        if missing:
            raise CameraError(f"{where} is missing {', '.join(missing)}")
        unknown = sorted(set(obj) - {"image_size", "fx", "fy", "cx", "cy", "skew", "dist"})
        if unknown:
            raise CameraError(f"{where} has unknown field(s) {', '.join(unknown)}")
        size = obj["image_size"]
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise CameraError(f"{where}.image_size must be [width, height], got {size!r}")
        dist = obj.get("dist", [0.0] * 5)
        if not isinstance(dist, (list, tuple)) or len(dist) != 5:
            raise CameraError(f"{where}.dist must be 5 numbers {list(DIST_NAMES)}, got {dist!r}")
        try:
            return cls(tuple(size), obj["fx"], obj["fy"], obj["cx"], obj["cy"], obj.get("skew", 0.0), tuple(dist))
        except CameraError as exc:
            raise CameraError(str(exc).replace("camera.", f"{where}.", 1)) from None


# --------------------------------------------------------------------------
# Distortion (normalised coordinates -> distorted normalised coordinates)
# --------------------------------------------------------------------------


def distort_components(x: np.ndarray, y: np.ndarray, dist, jacobian: bool = False):
    """:func:`distort` on separate coordinate arrays, returning components instead of stacked arrays.

    The same model and the same arithmetic as :func:`distort` (which calls
    this), for callers that keep ``x`` and ``y`` in separate rows (e.g. the
    Jacobians of :mod:`calib.zhang.jacobians`) and would otherwise stack and
    unstack them.

    Parameters
    ----------
    x, y : ndarray, same shape
        Undistorted normalised coordinates ``X_c / Z_c`` and ``Y_c / Z_c``.
    dist : (5,) array_like
        ``(k1, k2, p1, p2, k3)``.
    jacobian : bool
        Also return the derivatives.

    Returns
    -------
    xd, yd : ndarray
        Distorted normalised coordinates.
    d_xyn : tuple of 3 ndarray
        Only with ``jacobian``: ``(dxd/dx, dxd/dy, dyd/dy)``; ``dyd/dx = dxd/dy``
        (the model's Jacobian is symmetric).
    d_dist : tuple of 10 ndarray
        Only with ``jacobian``: ``d xd / d (k1, k2, p1, p2, k3)``, then
        ``d yd / d (k1, k2, p1, p2, k3)`` (entries may be the same array object).
    """
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=float).ravel().tolist()  # Python floats: cheaper scalar arithmetic
    xx = x * x
    yy = y * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    # Common subexpressions once each, in the same order of operations as the formulas
    # (doubling is exact, so e.g. 2 (x x) == (2 x) x bit for bit).
    xx2 = 2.0 * xx
    yy2 = 2.0 * yy
    r2_xx2 = r2 + xx2
    r2_yy2 = r2 + yy2
    p1x2 = 2.0 * p1 * x
    p2x2 = 2.0 * p2 * x
    xd = x * radial + p1x2 * y + p2 * r2_xx2  # x radial + 2 p1 x y + p2 (r^2 + 2 x^2)
    yd = y * radial + p1 * r2_yy2 + p2x2 * y  # y radial + p1 (r^2 + 2 y^2) + 2 p2 x y
    if not jacobian:
        return xd, yd
    xy2 = 2.0 * (x * y)
    d_radial_d_r2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    j00 = radial + xx2 * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = xy2 * d_radial_d_r2 + p1x2 + 2.0 * p2 * y
    j11 = radial + yy2 * d_radial_d_r2 + 6.0 * p1 * y + p2x2
    r4 = r2 * r2
    x_r4 = x * r4
    y_r4 = y * r4
    d_dist = (x * r2, x_r4, xy2, r2_xx2, x_r4 * r2,
              y * r2, y_r4, r2_yy2, xy2, y_r4 * r2)
    return xd, yd, (j00, j01, j11), d_dist


def distort(xy_n: np.ndarray, dist: np.ndarray, jacobian: bool = False):
    """Apply Brown-Conrady distortion to normalised coordinates.

    Parameters
    ----------
    xy_n : (N, 2) ndarray
        Undistorted normalised coordinates ``(X_c / Z_c, Y_c / Z_c)``.
    dist : (5,) array_like
        ``(k1, k2, p1, p2, k3)``.
    jacobian : bool
        Also return the derivatives.

    Returns
    -------
    xy_d : (N, 2) ndarray
        Distorted normalised coordinates.
    d_xyd_d_xyn : (N, 2, 2) ndarray
        Only with ``jacobian``: ``d xy_d / d xy_n``.
    d_xyd_d_dist : (N, 2, 5) ndarray
        Only with ``jacobian``: ``d xy_d / d (k1, k2, p1, p2, k3)``.
    """
    xy_n = np.asarray(xy_n, dtype=float)
    out = distort_components(xy_n[..., 0], xy_n[..., 1], dist, jacobian)
    xy_d = np.stack(out[:2], axis=-1)
    if not jacobian:
        return xy_d
    (j00, j01, j11), d_dist = out[2], out[3]
    J = np.empty(xy_n.shape[:-1] + (2, 2))
    J[..., 0, 0] = j00
    J[..., 0, 1] = j01
    J[..., 1, 0] = j01
    J[..., 1, 1] = j11
    Jd = np.empty(xy_n.shape[:-1] + (2, 5))
    for i, d in enumerate(d_dist):
        Jd[..., i // 5, i % 5] = d
    return xy_d, J, Jd


def undistort(xy_d: np.ndarray, dist: np.ndarray, max_iter: int = 50, tol: float = 1e-14):
    """Invert :func:`distort` by Newton's method.

    Parameters
    ----------
    xy_d : (N, 2) ndarray
        Distorted normalised coordinates.
    dist : (5,) array_like
        ``(k1, k2, p1, p2, k3)``.

    Returns
    -------
    xy_n : (N, 2) ndarray
        Undistorted normalised coordinates; NaN where the inversion failed.
    ok : (N,) bool ndarray
        True where Newton converged to ``|distort(xy_n) - xy_d| < 1e-12`` inside
        the one-to-one region (positive Jacobian determinant, radius below
        :func:`monotonic_radius`).
    """
    xy_d = np.asarray(xy_d, dtype=float)
    dist = np.asarray(dist, dtype=float)
    xy = xy_d.copy()
    for _ in range(max_iter):
        f, J, _ = distort(xy, dist, jacobian=True)
        res = f - xy_d
        det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
        det = np.where(np.abs(det) < 1e-300, 1e-300, det)
        dx = (J[..., 1, 1] * res[..., 0] - J[..., 0, 1] * res[..., 1]) / det
        dy = (-J[..., 1, 0] * res[..., 0] + J[..., 0, 0] * res[..., 1]) / det
        step = np.stack([dx, dy], axis=-1)
        # Damp steps that would jump far (keeps Newton inside the basin).
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        step = np.where(norm > 0.5, step * (0.5 / np.maximum(norm, 1e-300)), step)
        xy = xy - step
        if np.all(np.abs(step) < tol):
            break
    f, J, _ = distort(xy, dist, jacobian=True)
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    r = np.linalg.norm(xy, axis=-1)
    ok = (np.linalg.norm(f - xy_d, axis=-1) < 1e-12) & (det > 0) & (r < monotonic_radius(dist))
    xy = np.where(ok[..., None], xy, np.nan)
    return xy, ok


def monotonic_radius(dist: np.ndarray, r_limit: float = 10.0) -> float:
    """Largest normalised radius below which the radial distortion is one-to-one.

    The radial map ``r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` is increasing on
    ``[0, r_mono)``; beyond its first stationary point the image folds over
    itself and a pixel sees two rays. Tangential terms are checked separately
    by the sign of the Jacobian determinant.

    Returns
    -------
    r_mono : float
        In normalised units; ``r_limit`` when no fold-over happens before it.
    """
    k1, k2, _, _, k3 = np.asarray(dist, dtype=float)
    # d/dr [r + k1 r^3 + k2 r^5 + k3 r^7] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3, s = r^2
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2 or k3) else np.array([])
    real = [z.real for z in np.atleast_1d(roots) if abs(z.imag) < 1e-12 and z.real > 0]
    if not real:
        return float(r_limit)
    return float(min(math.sqrt(min(real)), r_limit))


# --------------------------------------------------------------------------
# Projection
# --------------------------------------------------------------------------


def normalized_to_pixels(xy_d: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 2) distorted normalised coordinates -> (N, 2) pixels, through K (with skew)."""
    xy_d = np.asarray(xy_d, dtype=float)
    u = camera.fx * xy_d[..., 0] + camera.skew * xy_d[..., 1] + camera.cx
    v = camera.fy * xy_d[..., 1] + camera.cy
    return np.stack([u, v], axis=-1)


def pixels_to_normalized(uv_px: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) distorted normalised coordinates, through K^-1."""
    uv_px = np.asarray(uv_px, dtype=float)
    yd = (uv_px[..., 1] - camera.cy) / camera.fy
    xd = (uv_px[..., 0] - camera.cx - camera.skew * yd) / camera.fx
    return np.stack([xd, yd], axis=-1)


def project_points(X_cam_m: np.ndarray, camera: Camera) -> np.ndarray:
    """Project points given in the camera frame.

    Parameters
    ----------
    X_cam_m : (N, 3) ndarray, metres
        Points in the OpenCV camera frame; ``Z > 0`` in front of the camera.
    camera : Camera

    Returns
    -------
    uv_px : (N, 2) ndarray, pixels
    """
    X_cam_m = np.asarray(X_cam_m, dtype=float)
    xy_n = X_cam_m[..., :2] / X_cam_m[..., 2:3]
    return normalized_to_pixels(distort(xy_n, camera.dist_array), camera)


def project(object_points_m: np.ndarray, rvec: np.ndarray, tvec_m: np.ndarray, camera: Camera) -> np.ndarray:
    """Project board points through a pose and the camera.

    Parameters
    ----------
    object_points_m : (N, 3) ndarray, metres
        Points in the board (world) frame.
    rvec : (3,) ndarray, radians
        Rodrigues vector of ``R_cam_board``.
    tvec_m : (3,) ndarray, metres
        ``t_cam_board``: ``X_c = R X_board + t``.
    camera : Camera

    Returns
    -------
    uv_px : (N, 2) ndarray, pixels
    """
    R = rvec_to_matrix(np.asarray(rvec, dtype=float))
    X_cam = np.asarray(object_points_m, dtype=float) @ R.T + np.asarray(tvec_m, dtype=float).reshape(3)
    return project_points(X_cam, camera)


def pixel_rays(uv_px: np.ndarray, camera: Camera):
    """The ray through each pixel: undistorted normalised coordinates.

    Parameters
    ----------
    uv_px : (N, 2) ndarray, pixels

    Returns
    -------
    xy_n : (N, 2) ndarray
        The ray ``(x, y, 1)`` in the camera frame, NaN where it does not exist.
    ok : (N,) bool ndarray
        False where the pixel lies outside the one-to-one region of the lens.
    """
    return undistort(pixels_to_normalized(uv_px, camera), camera.dist_array)
