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

from scenes import lenses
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
    """A pinhole camera with skew and the distortion of one lens model (:mod:`scenes.lenses`).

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
    dist : tuple of float
        The lens model's coefficients in its order (``brown_conrady``:
        ``(k1, k2, p1, p2, k3)``), dimensionless, applied to normalised coordinates.
    model : str
        The lens model, a key of :data:`scenes.lenses.LENSES` (default ``brown_conrady``).
    """

    image_size: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    model: str = lenses.DEFAULT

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
        try:
            lens = lenses.get(self.model)
            dist = lens.check_coeffs(tuple(self.dist) if isinstance(self.dist, (list, tuple, np.ndarray))
                                     else self.dist)
        except lenses.LensError as exc:
            raise CameraError(str(exc)) from None
        object.__setattr__(self, "dist", dist)

    @property
    def lens(self) -> lenses.LensModel:
        """The lens model (:data:`scenes.lenses.LENSES`)."""
        return lenses.LENSES[self.model]

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of :meth:`to_vector`'s entries: ``fx fy cx cy skew`` then the lens coefficients."""
        return self.lens.param_names

    @property
    def K(self) -> np.ndarray:
        """(3, 3) ndarray, pixels: the intrinsic matrix."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        """(n,) ndarray: the lens coefficients (``brown_conrady``: ``(k1, k2, p1, p2, k3)``)."""
        return np.array(self.dist, dtype=float)

    def to_vector(self) -> np.ndarray:
        """(5 + n,) ndarray: the parameters in the order :attr:`param_names` (:data:`PARAM_NAMES` for brown_conrady)."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.skew, *self.dist], dtype=float)

    @classmethod
    def from_vector(cls, image_size: tuple[int, int], vector, model: str = lenses.DEFAULT) -> "Camera":
        """The camera of a parameter vector in the order of ``model``'s :attr:`param_names`.

        Raises
        ------
        CameraError
            A vector of the wrong length, or one that is not a camera (e.g. ``fx <= 0``).
        """
        names = lenses.get(model).param_names
        v = np.asarray(vector, dtype=float).ravel()
        if v.shape != (len(names),):
            raise CameraError(f"a {model} camera vector has {len(names)} entries {list(names)}, got {v.size}")
        return cls(tuple(image_size), v[0], v[1], v[2], v[3], v[4], tuple(v[5:].tolist()), model)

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
        } | ({} if self.model == lenses.DEFAULT else {"model": self.model})

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "camera") -> "Camera":
        """Read a camera object; errors name ``where`` and the field."""
        if not isinstance(obj, Mapping):
            raise CameraError(f"{where} must be an object, got {type(obj).__name__}")
        missing = [k for k in ("image_size", "fx", "fy", "cx", "cy") if k not in obj]
        if missing:
            raise CameraError(f"{where} is missing {', '.join(missing)}")
        unknown = sorted(set(obj) - {"image_size", "fx", "fy", "cx", "cy", "skew", "dist", "model"})
        if unknown:
            raise CameraError(f"{where} has unknown field(s) {', '.join(unknown)}")
        size = obj["image_size"]
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise CameraError(f"{where}.image_size must be [width, height], got {size!r}")
        try:
            lens = lenses.get(obj.get("model", lenses.DEFAULT), where=f"{where}.model")
        except lenses.LensError as exc:
            raise CameraError(str(exc)) from None
        dist = obj.get("dist", [0.0] * lens.n_coeffs)
        if not isinstance(dist, (list, tuple)) or len(dist) != lens.n_coeffs:
            raise CameraError(f"{where}.dist must be {lens.n_coeffs} numbers {list(lens.coeff_names)} for lens model "
                              f"{lens.name}, got {dist!r}")
        try:
            return cls(tuple(size), obj["fx"], obj["fy"], obj["cx"], obj["cy"], obj.get("skew", 0.0), tuple(dist),
                       lens.name)
        except CameraError as exc:
            raise CameraError(str(exc).replace("camera.", f"{where}.", 1)) from None


# --------------------------------------------------------------------------
# Distortion (normalised coordinates -> distorted normalised coordinates), per lens model
# --------------------------------------------------------------------------

#: Brown-Conrady on separate coordinate arrays (:func:`scenes.lenses.brown_conrady_components`).
distort_components = lenses.brown_conrady_components


def distort(xy_n: np.ndarray, dist: np.ndarray, jacobian: bool = False):
    """Distort normalised coordinates with the lens model of ``dist`` (its length names it).

    Parameters
    ----------
    xy_n : (N, 2) ndarray
        Undistorted normalised coordinates ``(X_c / Z_c, Y_c / Z_c)``.
    dist : (n,) array_like
        The coefficients of one model of :data:`scenes.lenses.LENSES`
        (5: brown_conrady ``k1 k2 p1 p2 k3``, 8: rational, 12: thin_prism, 4: fisheye).
    jacobian : bool
        Also return the derivatives.

    Returns
    -------
    xy_d : (N, 2) ndarray
        Distorted normalised coordinates.
    d_xyd_d_xyn : (N, 2, 2) ndarray
        Only with ``jacobian``: ``d xy_d / d xy_n``.
    d_xyd_d_dist : (N, 2, n) ndarray
        Only with ``jacobian``: ``d xy_d / d dist``.
    """
    dist = np.asarray(dist, dtype=float).ravel()
    return lenses.for_length(dist.size).distort(xy_n, dist, jacobian)


def undistort(xy_d: np.ndarray, dist: np.ndarray, max_iter: int = 50, tol: float = 1e-14):
    """Invert :func:`distort` (Newton's method; see :meth:`scenes.lenses.LensModel.undistort`).

    Returns
    -------
    xy_n : (N, 2) ndarray
        Undistorted normalised coordinates; NaN where the inversion failed.
    ok : (N,) bool ndarray
        True where the inversion converged to ``1e-12`` inside the one-to-one region.
    """
    dist = np.asarray(dist, dtype=float).ravel()
    return lenses.for_length(dist.size).undistort(xy_d, dist, max_iter, tol)


def monotonic_radius(dist: np.ndarray, r_limit: float = lenses.R_LIMIT) -> float:
    """Largest normalised radius below which the distortion is one-to-one (in front of the camera).

    The pinhole family's :meth:`scenes.lenses.LensModel.field_radius`; for a
    fisheye, ``tan`` of its half field of view, capped at ``r_limit`` (rays at
    or beyond 90 degrees have no normalised radius).
    """
    dist = np.asarray(dist, dtype=float).ravel()
    lens = lenses.for_length(dist.size)
    r = lens.field_radius(dist)
    if lens.family == "angle":
        return float(min(math.tan(r), r_limit)) if r < math.pi / 2 else float(r_limit)
    return float(min(r, r_limit))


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
    return normalized_to_pixels(camera.lens.project(X_cam_m, camera.dist_array), camera)


def project_jacobians(P_cam: np.ndarray, camera: Camera):
    """Projection of camera-frame points and its derivatives: the one ``d uv / d intrinsics`` of the project.

    (The zhang LM's fused, component-major version for many views at once is
    :func:`calib.zhang.jacobians.fill_jacobian`; tests check the two agree.)

    Parameters
    ----------
    P_cam : (N, 3) ndarray
        Points (or directions) in the camera frame (the pinhole family: ``Z > 0``).
    camera : Camera

    Returns
    -------
    uv_px : (N, 2) ndarray, pixels
    duv_dP : (N, 2, 3) ndarray, pixels per unit of ``P``
    duv_dintrinsics : (N, 2, 5 + n) ndarray
        In the order of ``camera.param_names`` (``fx fy cx cy skew`` then the coefficients).
    """
    xy_d, J_P, J_c = camera.lens.project_jacobian(P_cam, camera.dist_array)
    Kl = np.array([[camera.fx, camera.skew], [0.0, camera.fy]])
    uv = xy_d @ Kl.T + np.array([camera.cx, camera.cy])
    n_k = len(lenses.INTRINSIC_K_NAMES)
    idx = {n: i for i, n in enumerate(lenses.INTRINSIC_K_NAMES)}
    d_i = np.zeros((len(uv), 2, n_k + camera.lens.n_coeffs))
    d_i[:, 0, idx["fx"]] = xy_d[:, 0]
    d_i[:, 1, idx["fy"]] = xy_d[:, 1]
    d_i[:, 0, idx["cx"]] = 1.0
    d_i[:, 1, idx["cy"]] = 1.0
    d_i[:, 0, idx["skew"]] = xy_d[:, 1]
    d_i[:, :, n_k:] = Kl @ J_c
    return uv, Kl @ J_P, d_i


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
    return camera.lens.undistort(pixels_to_normalized(uv_px, camera), camera.dist_array)


def pixel_rays_3d(uv_px: np.ndarray, camera: Camera):
    """The unit ray through each pixel, at any angle the lens model covers (a fisheye beyond 90 degrees).

    Returns
    -------
    P_cam : (N, 3) ndarray
        Unit vectors in the camera frame, NaN where the ray does not exist.
    ok : (N,) bool ndarray
    """
    return camera.lens.unproject(pixels_to_normalized(uv_px, camera), camera.dist_array)
