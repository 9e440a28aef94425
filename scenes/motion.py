"""The board's motion during a view (spec ``[motion]``): velocities, exposure and rolling shutter.

Conventions, stated once (``../shared/DESIGN.md``, "Motion"):

Time
    ``t = 0`` is the middle of the first row's exposure. Row ``v`` (OpenCV
    pixels: centres at integers, :mod:`scenes.conventions`) is exposed during
    ``t_row(v) +- exposure_s / 2`` with ``t_row(v) = rolling_shutter_s * v / (H - 1)``
    (:func:`row_time_s`); ``rolling_shutter_s = 0`` is a global shutter. The
    renderer exposes each pixel row ``j`` as a sensor does: every sample in it
    at ``t_row(j)`` plus its offset within the exposure.
Pose at t
    ``R(t) = exp([w]x t) R0``, ``T(t) = T0 + vel t`` (:func:`pose_at`): the
    board turns about its own origin, with ``vel`` (``velocity_mps``) and ``w``
    (``angular_velocity_radps``) in the camera frame. A view's ``rvec`` and
    ``tvec`` are ``R0`` and ``T0``.
Frame time
    ``frame_time_s`` (default 1/30 s, a 30 fps camera) is the frame period. A
    row is reset and read once per frame, so both ``exposure_s`` and the
    readout ``rolling_shutter_s`` must fit in it: each ``<= frame_time_s``.
Truth
    A corner's ``image_points`` is where the corner is at the time of the row
    it falls on, the fixed point ``v = proj_v(pose(t_row(v)))``
    (:func:`rolling_shutter_points`, solved by Newton to :data:`FIXED_POINT_TOL_PX`);
    with a global shutter that is the pose at ``t = 0``. At a row's centre this
    is exactly what the rendered row shows; between row centres the rows are
    discrete, and a corner's image in its row is off the fixed point by at
    most its image speed times half a row's time, ``|dq/dt| rs / (2 (H - 1))``
    (0.03 px for a corner crossing the image at 1000 px/s with a 30 ms readout
    over 480 rows).

Each velocity component is a number or a range ``[low, high]``; a range gives
each view its own draw from the dataset's ``rng_for(seed, "motion")`` stream
(:meth:`MotionSpec.draw`), so the poses' stream (and every spec without
motion) is unchanged. A ``[poses] list`` entry may carry its own
``velocity_mps`` / ``angular_velocity_radps``: they replace that view's draw
(every view is still drawn, so the others' velocities do not shift).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes.camera import Camera, project_points
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix

#: The default frame period: a 30 fps camera, seconds.
DEFAULT_FRAME_TIME_S = 1.0 / 30.0

#: The rolling-shutter fixed point is solved until ``|proj_v(pose(t_row(v))) - v|`` is below this (pixels);
#: the error in ``v`` is this over ``1 - g'`` (:func:`rolling_shutter_points`), far below 1e-6 px.
FIXED_POINT_TOL_PX = 1e-9
#: Newton steps at most (it converges in 3-5 for any motion a camera can image).
FIXED_POINT_MAX_ITER = 50
#: Time step of the central difference giving Newton's derivative, seconds.
DERIVATIVE_STEP_S = 1e-5

#: A board point is in front of the camera iff its depth exceeds this (metres), as in :mod:`scenes.poses`.
MIN_DEPTH_M = 1e-6
#: Times at which the in-front check evaluates the motion over a view's exposure and readout (between
#: them the Lipschitz bound of :func:`check_in_front` covers the rest).
CHECK_TIMES = 257

_ZERO_RANGE = ((0.0, 0.0),) * 3


class MotionError(InputError):
    """A motion the truth or the renderer cannot follow; the message names the key and the view."""


@dataclasses.dataclass(frozen=True)
class ViewMotion:
    """One view's motion (drawn from :class:`MotionSpec`).

    Attributes
    ----------
    velocity_mps : (3,) ndarray, metres per second, camera frame
    angular_velocity_radps : (3,) ndarray, radians per second, camera frame
    exposure_s, rolling_shutter_s : float, seconds
    """

    velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    exposure_s: float = 0.0
    rolling_shutter_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class MotionSpec:
    """``[motion]``: each velocity component as a ``(low, high)`` range (equal ends: a fixed value).

    Attributes
    ----------
    velocity_mps : 3 x (float, float), metres per second, camera frame
    angular_velocity_radps : 3 x (float, float), radians per second, camera frame
    exposure_s : float, seconds, >= 0
    rolling_shutter_s : float, seconds, >= 0 (0: global shutter)
    frame_time_s : float, seconds (the rule ``exposure_s, rolling_shutter_s <= frame_time_s``)
    """

    velocity_mps: tuple = _ZERO_RANGE
    angular_velocity_radps: tuple = _ZERO_RANGE
    exposure_s: float = 0.0
    rolling_shutter_s: float = 0.0
    frame_time_s: float = DEFAULT_FRAME_TIME_S

    @property
    def active(self) -> bool:
        """Whether anything moves or is exposed over time (an inactive spec is left out of the resolved spec)."""
        moving = any(x != 0.0 for pair in self.velocity_mps + self.angular_velocity_radps for x in pair)
        return moving or self.exposure_s > 0.0 or self.rolling_shutter_s > 0.0

    def to_dict(self) -> dict:
        """The resolved ``[motion]`` table: a fixed component as a number, a range as ``[low, high]``."""
        def vec(pairs):
            return [lo if lo == hi else [lo, hi] for lo, hi in pairs]

        return {
            "velocity_mps": vec(self.velocity_mps),
            "angular_velocity_radps": vec(self.angular_velocity_radps),
            "exposure_s": self.exposure_s,
            "rolling_shutter_s": self.rolling_shutter_s,
            "frame_time_s": self.frame_time_s,
        }

    def draw(self, n_views: int, rng: np.random.Generator) -> list[ViewMotion]:
        """Each view's velocities: per view, six uniform draws (velocity x, y, z, then angular x, y, z).

        Every component is drawn, fixed ones too (``uniform(a, a)`` is exactly ``a``), so turning one
        component into a range does not shift the others' draws.
        """
        out = []
        for _ in range(n_views):
            vel = np.array([rng.uniform(lo, hi) for lo, hi in self.velocity_mps])
            omega = np.array([rng.uniform(lo, hi) for lo, hi in self.angular_velocity_radps])
            out.append(ViewMotion(vel, omega, self.exposure_s, self.rolling_shutter_s))
        return out


def row_time_s(v_px, rolling_shutter_s: float, height: int):
    """The time row ``v`` (OpenCV pixels, continuous) is exposed around: ``rolling_shutter_s v / (H - 1)``.

    Parameters
    ----------
    v_px : float or ndarray, pixels
    rolling_shutter_s : float, seconds
    height : int, pixels (an image of one row has every row at ``t = 0``)

    Returns
    -------
    t_s : float or ndarray, seconds
    """
    return rolling_shutter_s * np.asarray(v_px, float) / max(height - 1, 1)


def time_span_s(motion: ViewMotion, height: int) -> tuple[float, float]:
    """First to last instant any row is exposed (rows 0 .. H - 1), seconds."""
    t_last = float(row_time_s(height - 1, motion.rolling_shutter_s, height))
    return -motion.exposure_s / 2.0, t_last + motion.exposure_s / 2.0


def pose_at(rvec, tvec_m, motion: ViewMotion, t_s) -> tuple[np.ndarray, np.ndarray]:
    """The board's pose at time(s) ``t_s``: ``R(t) = exp([w]x t) R0``, ``T(t) = T0 + vel t``.

    Parameters
    ----------
    rvec : (3,) ndarray, radians (``R0``)
    tvec_m : (3,) ndarray, metres (``T0``)
    motion : ViewMotion
    t_s : float or (N,) ndarray, seconds

    Returns
    -------
    R_cam_board : (3, 3) or (N, 3, 3) ndarray
    t_cam_board_m : (3,) or (N, 3) ndarray
    """
    t = np.asarray(t_s, float)
    R0 = rvec_to_matrix(np.asarray(rvec, float))
    turn = rvec_to_matrix(t[..., None] * np.asarray(motion.angular_velocity_radps, float))
    return turn @ R0, np.asarray(tvec_m, float) + t[..., None] * np.asarray(motion.velocity_mps, float)


def points_cam_at(object_points_m, rvec, tvec_m, motion: ViewMotion, t_s) -> np.ndarray:
    """Each board point in the camera frame at its own time.

    Parameters
    ----------
    object_points_m : (N, 3) ndarray, metres, board frame
    t_s : (N,) ndarray or float, seconds

    Returns
    -------
    X_cam_m : (N, 3) ndarray, metres, camera frame
    """
    X = np.asarray(object_points_m, float)
    t = np.broadcast_to(np.asarray(t_s, float), (len(X),))
    R, T = pose_at(rvec, tvec_m, motion, t)
    return np.einsum("nij,nj->ni", R, X) + T


def rolling_shutter_points(object_points_m, rvec, tvec_m, motion: ViewMotion, camera: Camera, where: str = "view"):
    """Where each board point is imaged: at the time of the row it falls on.

    Solves the fixed point ``v = g(v) = proj_v(pose(t_row(v)))`` per point by
    Newton on ``f(v) = g(v) - v``, with ``g'`` from a central difference in time
    (:data:`DERIVATIVE_STEP_S`), from ``v`` at ``t = 0``, until
    ``|f(v)| < FIXED_POINT_TOL_PX``. The solution is unique when ``g' < 1``
    (the corner's image moves across rows slower than the shutter scans them);
    otherwise the corner is seen in several rows or none, and that is an error.
    With a global shutter it is the projection at ``t = 0``.

    Parameters
    ----------
    object_points_m : (N, 3) ndarray, metres, board frame
    rvec, tvec_m : (3,) ndarrays, radians and metres: the pose at ``t = 0``
    motion : ViewMotion
    camera : Camera
    where : str
        Names the view in errors.

    Returns
    -------
    image_points : (N, 2) ndarray, pixels
    t_s : (N,) ndarray, seconds: the time each point is imaged at

    Raises
    ------
    MotionError
        A point behind the camera at an iterate, no convergence, or ``g' >= 1``.
    """
    X = np.asarray(object_points_m, float)
    h = camera.image_size[1]
    rs = float(motion.rolling_shutter_s)

    def image_at(t):
        X_cam = points_cam_at(X, rvec, tvec_m, motion, t)
        if np.any(~(X_cam[:, 2] > MIN_DEPTH_M)):
            raise MotionError(f"{where}: motion.velocity_mps / motion.angular_velocity_radps put a board point "
                              f"behind the camera at t = {float(np.max(t)):.6g} s while solving the rolling shutter")
        return project_points(X_cam, camera)

    t = np.zeros(len(X))
    uv = image_at(t)
    if rs == 0.0:
        return uv, t
    dt_dv = rs / max(h - 1, 1)
    v = uv[:, 1].copy()  # start: the row at t = 0
    for _ in range(FIXED_POINT_MAX_ITER):
        t = row_time_s(v, rs, h)
        uv = image_at(t)
        f = uv[:, 1] - v
        dv_dt = (image_at(t + DERIVATIVE_STEP_S)[:, 1] - image_at(t - DERIVATIVE_STEP_S)[:, 1]) / (2 * DERIVATIVE_STEP_S)
        g_prime = dv_dt * dt_dv
        if np.all(np.abs(f) < FIXED_POINT_TOL_PX):
            if np.any(g_prime >= 1.0):
                i = int(np.argmax(g_prime))
                raise MotionError(
                    f"{where}: motion.velocity_mps / motion.angular_velocity_radps move point {i}'s image across "
                    f"rows {g_prime[i]:.3g} times as fast as motion.rolling_shutter_s scans them (>= 1: it is seen "
                    "in several rows or none); lower the velocities or the readout time"
                )
            return uv, t
        v = v + f / (1.0 - g_prime)  # Newton on f(v) = g(v) - v
    raise MotionError(
        f"{where}: the rolling-shutter fixed point v = proj(pose(t(v))) did not converge to {FIXED_POINT_TOL_PX} px "
        f"in {FIXED_POINT_MAX_ITER} Newton steps (largest residual {float(np.max(np.abs(f))):.3g} px); "
        "motion.velocity_mps / motion.angular_velocity_radps are too fast for motion.rolling_shutter_s"
    )


def check_in_front(points_m, rvec, tvec_m, motion: ViewMotion, height: int, where: str = "view") -> None:
    """Refuse a motion that puts a board point behind the camera, or shows the board's back, during the view.

    Over the view's exposure and readout (:func:`time_span_s`) every point must
    have depth above :data:`MIN_DEPTH_M`, and the camera centre must stay on the
    board's front side (``z < 0`` in the board frame, as
    :func:`renderer.scene.check_pose`). Checked at :data:`CHECK_TIMES` times
    ``dt`` apart; between them a depth changes by at most ``L dt / 2`` below the
    smaller neighbour, with ``L = |w| max|X| + |vel|`` (a point's speed), and the
    camera centre's board z (``-R(t)^T T(t)``, whose rate is ``R^T ([w]x T - vel)``) by at most
    ``L_c dt / 2`` with ``L_c = |w| max|T(t)| + |vel|``, so the margins are required at the samples.

    Raises
    ------
    MotionError
        Naming the velocity keys, the view and the time.
    """
    t0, t1 = time_span_s(motion, height)
    times = np.linspace(t0, t1, CHECK_TIMES)
    dt = (t1 - t0) / (CHECK_TIMES - 1)
    X = np.asarray(points_m, float)
    speed_w = float(np.linalg.norm(motion.angular_velocity_radps))
    speed_v = float(np.linalg.norm(motion.velocity_mps))
    depth_margin = (speed_w * float(np.max(np.linalg.norm(X, axis=1))) + speed_v) * dt / 2
    R, T = pose_at(rvec, tvec_m, motion, times)
    depth = np.einsum("kj,nj->kn", R[:, 2, :], X) + T[:, 2:3]  # (times, points)
    centre_z = -np.einsum("kji,kj->ki", R, T)[:, 2]  # camera centre in the board frame, -R^T T
    t_max_m = float(np.max(np.linalg.norm(T, axis=1))) + speed_v * dt / 2  # |T(t)| between the samples too
    centre_margin = (speed_w * t_max_m + speed_v) * dt / 2
    keys = "motion.velocity_mps / motion.angular_velocity_radps"
    bad = np.flatnonzero(np.min(depth, axis=1) <= MIN_DEPTH_M + depth_margin)
    if len(bad):
        raise MotionError(
            f"{where}: {keys} put a board point behind the camera at t = {times[bad[0]]:.6g} s, within the view's "
            f"exposure and readout ({t0:.6g} .. {t1:.6g} s)"
        )
    bad = np.flatnonzero(centre_z >= -centre_margin)
    if len(bad):
        raise MotionError(
            f"{where}: {keys} turn the board's back to the camera at t = {times[bad[0]]:.6g} s, within the view's "
            f"exposure and readout ({t0:.6g} .. {t1:.6g} s)"
        )

