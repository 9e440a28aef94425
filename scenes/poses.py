"""Seeded board poses: distance, tilt, in-plane rotation and position across the image.

A pose is board-to-camera, ``X_cam = R_cam_board @ X_board + t_cam_board_m``
(:mod:`scenes.conventions`). With ``R_cam_board = I`` the board is
fronto-parallel and upright: its x runs right, its y down, and its z (the
normal) points away from the camera, so the camera sees the board's ``-z`` face.

Sampling, per view:

1. tilt ``theta`` (angle between the board normal and the optical axis) uniform
   in ``tilt_deg``, about an axis in the image plane at a uniform azimuth;
2. in-plane rotation ``psi`` uniform in ``inplane_deg`` about the board normal;
3. the grid centre placed on the ray of a pixel drawn uniformly from the
   central ``center_fraction`` of the image, at a depth uniform in ``distance_m``.

A pose is kept only if every corner lies in front of the camera, inside the
image with ``margin_px`` to spare, and inside the lens's one-to-one region
(a pinhole-family lens: the normalised radius; a fisheye: the angle from the
axis, :meth:`scenes.lenses.LensModel.field_radius`) (every point of ``target.fit_points_m()``: for a circle grid its circles' rims,
for a ChArUco board also the outer corners of its squares). With
``min_visible < 1`` (ChArUco boards, whose corners carry ids) the board may
leave the image: every point must still be in front of the camera, and at
least ``ceil(min_visible * n_points)`` (and 4) of the board's corners must meet
the other conditions; the truth's visibility flags say which.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes.camera import Camera, distort, monotonic_radius, normalized_to_pixels, pixel_rays
from scenes.errors import InputError
from scenes.rotation import matrix_to_rvec, rvec_to_matrix
from scenes.target import Target


class PoseError(InputError):
    """No valid pose exists (or none was found) for the requested ranges."""


@dataclasses.dataclass(frozen=True)
class PoseRanges:
    """Ranges the sampler draws from.

    Attributes
    ----------
    distance_m : (float, float)
        Depth of the grid centre along the optical axis, metres.
    tilt_deg : (float, float)
        Angle between the board normal and the optical axis, degrees, in [0, 85].
    inplane_deg : (float, float)
        Rotation about the board normal, degrees.
    margin_px : float
        Every corner at least this far inside the image border, pixels.
    center_fraction : float
        The grid centre's pixel is drawn from this central fraction of the image, in (0, 1].
    """

    distance_m: tuple[float, float] = (0.3, 0.6)
    tilt_deg: tuple[float, float] = (10.0, 45.0)
    inplane_deg: tuple[float, float] = (-30.0, 30.0)
    margin_px: float = 20.0
    center_fraction: float = 0.7


#: Named pose sets: ranges that studies and specs refer to by name.
POSE_SETS = {
    "random": PoseRanges(),
    "fronto": PoseRanges(tilt_deg=(0.0, 5.0)),
    "gentle": PoseRanges(tilt_deg=(5.0, 20.0)),
    "steep": PoseRanges(tilt_deg=(35.0, 60.0)),
    "close": PoseRanges(distance_m=(0.25, 0.4)),
}

#: The sampler's budget: this many tries per requested view, and at least MIN_POSE_TRIES.
POSE_TRIES_PER_VIEW = 100
MIN_POSE_TRIES = 20000

#: Fraction of the one-to-one radius the corners may reach (keeps Newton's inverse well conditioned).
ONE_TO_ONE_SAFETY = 0.95


def pose_from_angles(
    target: Target, tilt_rad: float, tilt_azimuth_rad: float, inplane_rad: float, centre_cam_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Build ``(rvec, tvec_m)`` that puts the grid centre at ``centre_cam_m`` with the given angles."""
    c, s = math.cos(inplane_rad), math.sin(inplane_rad)
    R_inplane = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    axis = np.array([math.cos(tilt_azimuth_rad), math.sin(tilt_azimuth_rad), 0.0])
    R_tilt = rvec_to_matrix(axis * tilt_rad)
    R_cam_board = R_tilt @ R_inplane
    t_cam_board_m = np.asarray(centre_cam_m, float) - R_cam_board @ target.centre_m()
    return matrix_to_rvec(R_cam_board), t_cam_board_m


def pose_is_valid(
    camera: Camera, target: Target, rvec, tvec_m, margin_px: float, min_visible: float = 1.0
) -> tuple[bool, str]:
    """Whether every corner is in front, inside the image with the margin, and in the one-to-one region.

    With ``min_visible < 1``, whether every point is in front and enough corners
    meet the other conditions (module docstring).

    Returns
    -------
    ok : bool
    reason : str
        Empty when ``ok``; otherwise what failed.
    """
    if min_visible < 1.0:
        return _partial_pose_is_valid(camera, target, rvec, tvec_m, margin_px, min_visible)
    R = rvec_to_matrix(np.asarray(rvec, float))
    X_cam = target.fit_points_m() @ R.T + np.asarray(tvec_m, float)
    if np.any(X_cam[:, 2] <= 1e-6):
        return False, "a corner is behind the camera"
    if camera.lens.family == "angle":
        ok, uv, why = _angle_model_view(camera, X_cam)
        if not np.all(ok):
            return False, why
        return _inside_image(camera, uv, margin_px)
    xy_n = X_cam[:, :2] / X_cam[:, 2:3]
    r = np.linalg.norm(xy_n, axis=1)
    if np.any(r >= ONE_TO_ONE_SAFETY * monotonic_radius(camera.dist_array)):
        return False, "a corner is outside the lens's one-to-one region"
    xy_d, J, _ = distort(xy_n, camera.dist_array, jacobian=True)
    if np.any(np.linalg.det(J) <= 0):
        return False, "the distortion folds over at a corner"
    return _inside_image(camera, normalized_to_pixels(xy_d, camera), margin_px)


def _inside_image(camera: Camera, uv: np.ndarray, margin_px: float) -> tuple[bool, str]:
    w, h = camera.image_size
    inside = (
        (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px) & (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)
    )
    if not np.all(inside):
        return False, f"a corner is within {margin_px} px of the image border or outside it"
    return True, ""


def _angle_model_view(camera: Camera, X_cam: np.ndarray):
    """A fisheye's view of camera-frame points: inside its field (angle from the axis), and their pixels.

    The angle model covers rays at any angle up to :data:`ONE_TO_ONE_SAFETY` of
    its one-to-one field (:meth:`scenes.lenses.LensModel.field_radius`, beyond
    90 degrees too); no division by ``Z``.

    Returns
    -------
    ok : (N,) bool ndarray
    uv_px : (N, 2) ndarray
    reason : str
    """
    theta = np.arctan2(np.hypot(X_cam[:, 0], X_cam[:, 1]), X_cam[:, 2])
    ok = theta < ONE_TO_ONE_SAFETY * camera.lens.field_radius(camera.dist)
    uv = normalized_to_pixels(camera.lens.project(X_cam, camera.dist_array), camera)
    return ok, uv, "a corner is outside the lens's field of view (its one-to-one angle)"


def in_view(camera: Camera, X_cam: np.ndarray, margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Which camera-frame points the image shows: in front, in the one-to-one region, no fold-over, inside.

    Parameters
    ----------
    X_cam : (N, 3) ndarray, metres, camera frame
    margin_px : float
        Distance to keep from the image border, pixels (0: the pixel areas,
        ``-0.5 <= u <= w - 0.5``, as the truth's ``visible`` flags).

    Returns
    -------
    visible : (N,) bool ndarray
    uv_px : (N, 2) ndarray, pixels (NaN where not in front)
    """
    X = np.asarray(X_cam, float)
    if camera.lens.family == "angle":  # any angle the fisheye covers, in front or not
        ok, uv, _ = _angle_model_view(camera, X)
        return ok & _in_bounds(camera, uv, margin_px), uv
    front = X[:, 2] > 1e-6
    z = np.where(front, X[:, 2], 1.0)
    xy_n = X[:, :2] / z[:, None]
    r = np.linalg.norm(xy_n, axis=1)
    ok = front & (r < ONE_TO_ONE_SAFETY * monotonic_radius(camera.dist_array))
    xy_d, J, _ = distort(xy_n, camera.dist_array, jacobian=True)
    ok &= np.linalg.det(J) > 0
    uv = normalized_to_pixels(xy_d, camera)
    ok &= _in_bounds(camera, uv, margin_px)
    uv[~front] = np.nan
    return ok, uv


def _in_bounds(camera: Camera, uv: np.ndarray, margin_px: float) -> np.ndarray:
    """Pixels inside the image with ``margin_px`` to spare (0: the pixel areas, ``-0.5 .. w - 0.5``)."""
    w, h = camera.image_size
    lo = margin_px if margin_px > 0 else -0.5
    hi_u, hi_v = (w - 1 - margin_px, h - 1 - margin_px) if margin_px > 0 else (w - 0.5, h - 0.5)
    return (uv[:, 0] >= lo) & (uv[:, 0] <= hi_u) & (uv[:, 1] >= lo) & (uv[:, 1] <= hi_v)


def _partial_pose_is_valid(camera, target, rvec, tvec_m, margin_px, min_visible):
    R = rvec_to_matrix(np.asarray(rvec, float))
    t = np.asarray(tvec_m, float)
    if np.any((target.fit_points_m() @ R.T + t)[:, 2] <= 1e-6):
        return False, "a point of the board is behind the camera"
    seen, _ = in_view(camera, target.object_points() @ R.T + t, margin_px)
    need = max(4, math.ceil(min_visible * target.n_points - 1e-9))
    if int(seen.sum()) < need:
        return False, f"only {int(seen.sum())} of {target.n_points} corners are inside the image (need {need})"
    return True, ""


def sample_poses(
    camera: Camera,
    target: Target,
    n_views: int,
    ranges: PoseRanges,
    rng: np.random.Generator,
    max_tries: int | None = None,
    min_visible: float = 1.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Draw ``n_views`` valid poses.

    Parameters
    ----------
    camera : Camera
    target : Chessboard, Charuco or CircleGrid
    n_views : int
    ranges : PoseRanges
    rng : numpy.random.Generator
        Seeded; the same generator state gives the same poses.
    max_tries : int, optional
        Default ``max(MIN_POSE_TRIES, POSE_TRIES_PER_VIEW * n_views)``.
    min_visible : float
        Fraction of the corners a view must show (< 1: part of the board may be outside the image).

    Returns
    -------
    list of (rvec (3,) radians, tvec (3,) metres), board-to-camera.

    Raises
    ------
    PoseError
        When the board cannot fit at any allowed distance, or no valid pose is found in ``max_tries``.
    """
    if min_visible >= 1.0:
        _check_can_fit(camera, target, ranges)
    budget = "given"
    if max_tries is None:
        max_tries = max(MIN_POSE_TRIES, POSE_TRIES_PER_VIEW * n_views)
        budget = f"{POSE_TRIES_PER_VIEW} per view, at least {MIN_POSE_TRIES}"
    w, h = camera.image_size
    f = ranges.center_fraction
    poses = []
    tries = 0
    last_reason = ""
    while len(poses) < n_views:
        if tries >= max_tries:
            raise PoseError(
                f"found only {len(poses)} of {n_views} valid poses in the sampler's budget of {max_tries} tries "
                f"({budget}; last rejection: {last_reason}); fewer poses.views, or widen poses.distance_m, lower poses.tilt_deg or poses.margin_px"
            )
        tries += 1
        tilt = math.radians(rng.uniform(*ranges.tilt_deg))
        azimuth = rng.uniform(0.0, 2.0 * math.pi)
        inplane = math.radians(rng.uniform(*ranges.inplane_deg))
        u = (w - 1) / 2 + rng.uniform(-0.5, 0.5) * f * (w - 1)
        v = (h - 1) / 2 + rng.uniform(-0.5, 0.5) * f * (h - 1)
        depth = rng.uniform(*ranges.distance_m)
        xy_n, ok = pixel_rays(np.array([[u, v]]), camera)
        if not ok[0]:
            last_reason = "the centre pixel is outside the lens's one-to-one region (or, for a fisheye, not in front)"
            continue
        centre = np.array([xy_n[0, 0] * depth, xy_n[0, 1] * depth, depth])
        rvec, tvec = pose_from_angles(target, tilt, azimuth, inplane, centre)
        valid, last_reason = pose_is_valid(camera, target, rvec, tvec, ranges.margin_px, min_visible)
        if valid:
            poses.append((rvec, tvec))
    return poses


def _check_can_fit(camera: Camera, target: Target, ranges: PoseRanges) -> None:
    """Fail early, with the numbers, when even a fronto-parallel board at the far distance is too big."""
    w, h = camera.image_size
    far = ranges.distance_m[1]
    grid_w, grid_h = target.extent_m()
    # Projected size ignoring distortion; barrel distortion shrinks it, so allow 30 % slack.
    need_w = camera.fx * grid_w / far * 0.7
    need_h = camera.fy * grid_h / far * 0.7
    avail_w, avail_h = w - 2 * ranges.margin_px, h - 2 * ranges.margin_px
    need, avail = sorted((need_w, need_h)), sorted((avail_w, avail_h))
    if need[0] > avail[0] or need[1] > avail[1]:
        raise PoseError(
            f"the board ({target.describe()}: "
            f"{grid_w:.3f} x {grid_h:.3f} m) cannot fit in the {w}x{h} image at poses.distance_m up to {far} m "
            f"(it spans about {need_w / 0.7:.0f} x {need_h / 0.7:.0f} px); use a smaller board or a larger distance"
        )
