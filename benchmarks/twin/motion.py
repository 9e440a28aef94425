"""The twin's rolling-shutter and motion hypothesis: a per-view motion during the readout, fitted on the observations.

The model is the renderer's (:mod:`scenes.motion`, ``../shared/DESIGN.md``
"Motion"): row ``v`` is exposed at ``t = readout_s v / (H - 1)`` (``t = 0`` the
first row; the truth's continuous fixed point, to which the renderer's discrete
rows agree within half a row's time), and the board's pose at ``t`` is
``R(t) = exp([w]x t) R0``, ``T(t) = T0 + vel t``. Each corner is projected where
it is at the time of the row it falls on, by the truth's own Newton fixed point
(:func:`scenes.motion.rolling_shutter_points`).

What is identifiable
    The corners' images depend on the velocities only through ``w t`` and
    ``vel t`` with ``t = readout_s v / (H - 1)``: only ``w readout_s`` and
    ``vel readout_s`` (the board's turn and shift over the whole readout) are
    determined; the readout and the speed trade against each other exactly
    (exposure blur moves a corner's centre only at second order). So the fit
    estimates, per view, the turn (rad) and shift (m) over the readout, and the
    velocities are *reported* for a stated readout, :data:`REPORT_READOUT_S`
    (one 30 fps frame, the longest a rolling shutter may take, ``motion.frame_time_s``'s
    rule): they are the slowest motion that explains the fit; a shorter readout
    means proportionally faster motion, with the same images.

The fit
    ``scipy.optimize.least_squares`` (MINPACK's Levenberg-Marquardt; the
    Jacobian by central differences at the corners' row times, corrected for
    the times' own dependence by the implicit function theorem,
    :func:`_view_jacobian`) of the reprojection error over the free
    intrinsics of the model flags (:class:`calib.zhang.problem.ParameterMap`),
    every view's pose at ``t = 0`` and its turn and shift, started from zhang's
    calibration and zero motion. The same optimiser is run without the motion
    (:func:`fit_motion` with ``moving=False``) so the RMS drop compares two fits
    of the same code: all of it is the motion's 6 parameters per view.

Penalty (the rule of :func:`motion_explains`)
    Any 6 V extra parameters lower a least-squares fit of pure noise: with ``N``
    corners (``2 N`` residuals) and ``P`` parameters without the motion, the
    expected drop of the RMS² is the fraction ``6 V / (2 N - P)``
    (:func:`noise_drop_fraction`). The same fit on the twin's observations (no
    motion in them) gives the drop that noise and the detector's own errors
    allow. Motion explains the real RMS only when the real RMS² drop exceeds the
    larger of the two by :data:`EXPLAINS_MARGIN` of the real RMS² (a tenth:
    the pure-noise drop's own scatter is ``sqrt(12 V) / (2 N - P)``, under 0.01 for
    13 views of 54 corners, so the margin is about the size that matters, not chance).

Reading it
    The turn and shift are poorly determined one by one (a still pose of the
    first row and a faster motion, or another focal length, image much alike:
    their standard deviations say how much), but the corners each fit predicts
    are well determined: :func:`motion_effect_px` is how far the motion fit
    moves each view's corners from the still fit's. A motion component the
    views share (:func:`common_motion`) is named: a hand-held board has no
    preferred direction, so a shared one is a camera-wide pattern that the
    per-view motion may only stand in for.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import least_squares

from calib.model import Model
from calib.zhang.problem import ParameterMap
from scenes.camera import Camera, project, project_points
from scenes.errors import InputError
from scenes.motion import DEFAULT_FRAME_TIME_S, DERIVATIVE_STEP_S, MotionError, ViewMotion, rolling_shutter_points
from scenes.rotation import rvec_to_matrix

#: The readout the fitted velocities are reported for, seconds (see the module's "What is identifiable").
REPORT_READOUT_S = DEFAULT_FRAME_TIME_S
#: Motion explains the RMS when its RMS² drop beats the noise-fitting baseline by this fraction of the real RMS².
EXPLAINS_MARGIN = 0.1
#: Residual (pixels) given to every corner of a view whose motion the fixed point cannot follow (a rejected step).
FAILED_RESIDUAL_PX = 1e3
NAME = "rolling shutter and motion"
#: A motion component shared by the views (:func:`common_motion`): its mean over the views is this many standard
#: errors from zero (a hand-held board's motions have no preferred direction, so a shared one is a camera-wide pattern).
COMMON_T = 3.0
COMPONENTS = ("velocity x", "velocity y", "velocity z", "angular velocity x", "angular velocity y", "angular velocity z")
#: Central-difference steps of :meth:`_Problem.jac`: intrinsics (relative, floor 1), pose and motion (rad, m).
INTRINSIC_STEP = 1e-6
POSE_STEP = 1e-7
#: The optimiser (scipy's) and its budget of evaluations.
METHOD = "lm"
MAX_EVALUATIONS = 200


@dataclass
class MotionFit:
    """One fit (:func:`fit_motion`).

    Attributes
    ----------
    camera : Camera
    rvecs, tvecs : (V, 3) ndarrays, radians and metres: the poses at ``t = 0`` (the first row)
    turn_rad, shift_m : (V, 3) ndarrays: ``w readout_s`` and ``vel readout_s``, camera frame (zeros without motion)
    turn_std_rad, shift_std_m : (V, 3) ndarrays: their standard deviations (``sigma^2 (J^T J)^-1``)
    rms_px : float, OpenCV's RMS (``sqrt(sum |e|^2 / N)``)
    per_view_rms_px : (V,) ndarray
    n_points, n_params : int: corners ``N``, parameters ``P``
    """

    camera: Camera
    rvecs: np.ndarray
    tvecs: np.ndarray
    turn_rad: np.ndarray
    shift_m: np.ndarray
    turn_std_rad: np.ndarray
    shift_std_m: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    n_points: int
    n_params: int


def view_motion(turn_rad, shift_m, readout_s: float = REPORT_READOUT_S) -> ViewMotion:
    """The renderer's motion of a view that turns by ``turn_rad`` and shifts by ``shift_m`` over ``readout_s``."""
    return ViewMotion(np.asarray(shift_m, float) / readout_s, np.asarray(turn_rad, float) / readout_s, 0.0, readout_s)


class _Problem:
    """The residuals of views (``x = [free intrinsics, per view: rvec, tvec (, turn, shift)]``), pixels."""

    def __init__(self, views, pmap: ParameterMap, image_size, moving: bool) -> None:
        self.views, self.pmap, self.image_size, self.moving = views, pmap, tuple(image_size), moving
        self.n_g, self.per_view = len(pmap.names), 12 if moving else 6
        self.rows = np.cumsum([0] + [2 * len(v.image_points) for v in views])

    def unpack(self, x):
        cam = Camera.from_vector(self.image_size, self.pmap.full(x[:self.n_g]), model=self.pmap.lens.name)
        per = x[self.n_g:].reshape(len(self.views), self.per_view)
        if not self.moving:
            per = np.concatenate([per, np.zeros_like(per)], axis=1)
        return cam, per

    def cameras(self, x):
        """The camera at ``x`` and at ``x -+`` each free intrinsic's step (for :meth:`jac`)."""
        g = x[:self.n_g]
        steps = INTRINSIC_STEP * np.maximum(np.abs(g), 1.0)
        def cam(gg):
            return Camera.from_vector(self.image_size, self.pmap.full(gg), model=self.pmap.lens.name)
        return cam(g), [(cam(g - h * e), cam(g + h * e), h) for h, e in zip(steps, np.eye(self.n_g))]

    def __call__(self, x):
        try:
            cam, per = self.unpack(x)
        except InputError:  # not a camera (fx <= 0, ...): a step the optimiser rejects
            return np.full(self.rows[-1], FAILED_RESIDUAL_PX)
        out = np.empty(self.rows[-1])
        for k, (v, p) in enumerate(zip(self.views, per)):
            out[self.rows[k]:self.rows[k + 1]] = _view_residual(v, cam, p, self.moving)[0]
        return out

    def jac(self, x):
        """(2 N, P) the Jacobian of :meth:`__call__`: central differences at each corner's fixed row time, then the
        implicit function theorem for the time's own dependence (:func:`_view_jacobian`)."""
        _, per = self.unpack(x)
        cam, shifted = self.cameras(x)
        J = np.zeros((self.rows[-1], len(x)))
        for k, (v, p) in enumerate(zip(self.views, per)):
            c = self.n_g + self.per_view * k
            Jg, Jp = _view_jacobian(v, cam, shifted, p, self.moving)
            J[self.rows[k]:self.rows[k + 1], :self.n_g] = Jg
            J[self.rows[k]:self.rows[k + 1], c:c + self.per_view] = Jp[:, :self.per_view]
        return J


def _view_residual(view, cam: Camera, p: np.ndarray, moving: bool) -> tuple[np.ndarray, np.ndarray]:
    """One view's ``(projection - observation)`` as ``[u0, v0, u1, ...]`` (pixels) and each corner's row time (s)."""
    X, uv = view.object_points, view.image_points
    if not moving:
        return (project(X, p[:3], p[3:6], cam) - uv).ravel(), np.zeros(len(X))
    try:
        q, t = rolling_shutter_points(X, p[:3], p[3:6], view_motion(p[6:9], p[9:12]), cam, where=view.name)
    except MotionError:  # the fixed point has no unique solution at this iterate: reject the step
        return np.full(uv.size, FAILED_RESIDUAL_PX), np.zeros(len(X))
    return (q - uv).ravel(), t


def _view_jacobian(view, cam: Camera, shifted, p: np.ndarray, moving: bool):
    """``(d e / d intrinsics, d e / d (rvec, tvec, turn, shift))`` of one view, each ``(2 n, .)``.

    With the row times ``t*`` of the solution held, a central difference of
    the corners' images at those times (:class:`_AtTimes`) gives ``dQ/dθ``; the
    time of corner ``i`` follows its row, ``v* = Q_v(θ, τ(v*))`` with
    ``τ(v) = readout v / (H - 1)``, so ``dv*/dθ = (dQ_v/dθ) / (1 - g')`` with
    ``g' = dQ_v/dt τ'`` and ``dq*/dθ = dQ/dθ + dQ/dt τ' dv*/dθ``.
    """
    p = np.concatenate([p[:6], np.zeros(6)]) if len(p) == 6 else p
    at = _AtTimes(view.object_points, p, _view_residual(view, cam, p, moving)[1])
    Jg = np.stack([(project_points(at.base, hi) - project_points(at.base, lo)).ravel() / (2 * h) for lo, hi, h in shifted],
                  axis=1)
    Jp = np.stack([(project_points(at.moved(j, POSE_STEP), cam) - project_points(at.moved(j, -POSE_STEP), cam)).ravel()
                   / (2 * POSE_STEP) for j in range(12 if moving else 6)], axis=1)
    if moving:
        tau = REPORT_READOUT_S / max(cam.image_size[1] - 1, 1)
        dq_dt = (project_points(at.points(dt=DERIVATIVE_STEP_S), cam)
                 - project_points(at.points(dt=-DERIVATIVE_STEP_S), cam)) / (2 * DERIVATIVE_STEP_S)
        gain = (dq_dt * tau / (1.0 - dq_dt[:, 1:2] * tau)).ravel()  # (2 n,): dQ/dt tau / (1 - g'), per row of J
        v_rows = np.repeat(np.arange(1, 2 * len(view.object_points), 2), 2)  # each residual row's corner's v row
        Jg, Jp = Jg + gain[:, None] * Jg[v_rows], Jp + gain[:, None] * Jp[v_rows]
    return Jg, Jp


class _AtTimes:
    """A view's board points in the camera frame at fixed times ``t_s``, ``exp([w]x t) R0 X + T0 + vel t``
    (:func:`scenes.motion.pose_at`), and with one parameter of ``p`` (rvec, tvec, turn, shift) moved; the turns
    ``exp([w]x t)`` are computed once and reused where the parameter moved leaves them."""

    def __init__(self, X, p: np.ndarray, t_s: np.ndarray) -> None:
        self.X, self.p, self.t = np.asarray(X, float), p, np.asarray(t_s, float)
        self.turn = rvec_to_matrix(self.t[:, None] * (p[6:9] / REPORT_READOUT_S))
        self.base = self.points()

    def points(self, R0=None, turn=None, dt: float = 0.0) -> np.ndarray:
        """(N, 3) metres: the points with the given ``R0`` / turns (default the view's), at times ``t_s + dt``."""
        p, t = self.p, self.t + dt
        R0 = rvec_to_matrix(p[:3]) if R0 is None else R0
        if turn is None:
            turn = self.turn if dt == 0.0 else rvec_to_matrix(t[:, None] * (p[6:9] / REPORT_READOUT_S))
        return np.einsum("nij,nj->ni", turn, self.X @ R0.T) + p[3:6] + t[:, None] * (p[9:12] / REPORT_READOUT_S)

    def moved(self, j: int, step: float) -> np.ndarray:
        """(N, 3) metres: the points with parameter ``j`` of ``p`` moved by ``step``."""
        e = np.zeros(3)
        e[j % 3] = step
        if j < 3:
            return self.points(R0=rvec_to_matrix(self.p[:3] + e))
        if j < 6:
            return self.base + e
        if j < 9:
            return self.points(turn=rvec_to_matrix(self.t[:, None] * ((self.p[6:9] + e) / REPORT_READOUT_S)))
        return self.base + self.t[:, None] * (e / REPORT_READOUT_S)


def fit_motion(observations, result, moving: bool = True) -> MotionFit:
    """Refine zhang's ``result`` on ``observations`` jointly with (``moving``) or without a per-view motion.

    Parameters
    ----------
    observations : calib.observations.Observations
    result : calib.result.CalibrationResult
        The start: its camera, model flags and poses (its views, in its order).
    moving : bool
        Fit each view's turn and shift over the readout too.
    """
    views = _views_of(observations, result)
    cam0 = result.camera
    pmap = ParameterMap(Model.from_dict(result.model), aspect_ratio=cam0.fx / cam0.fy, principal_point=(cam0.cx, cam0.cy))
    problem = _Problem(views, pmap, cam0.image_size, moving)
    poses = [np.concatenate([np.ravel(r), np.ravel(t)] + ([np.zeros(6)] if moving else []))
             for r, t in zip(result.rvecs, result.tvecs)]
    x0 = np.concatenate([pmap.free(cam0.to_vector())] + poses)
    sol = least_squares(problem, x0, jac=problem.jac, x_scale="jac", method=METHOD, max_nfev=MAX_EVALUATIONS)
    cam, per = problem.unpack(sol.x)
    e = sol.fun.reshape(-1, 2)
    n, P = len(e), len(sol.x)
    std = _parameter_std(sol, 2 * n - P)[problem.n_g:].reshape(len(views), problem.per_view)
    std = np.concatenate([std, np.zeros_like(std)], axis=1) if not moving else std
    per_view = [float(np.sqrt(np.mean(np.sum(e[problem.rows[k] // 2:problem.rows[k + 1] // 2] ** 2, axis=1))))
                for k in range(len(views))]
    return MotionFit(cam, per[:, :3], per[:, 3:6], per[:, 6:9], per[:, 9:12], std[:, 6:9], std[:, 9:12],
                     float(np.sqrt(np.sum(e**2) / n)), np.array(per_view), n, P)


def _parameter_std(sol, dof: int) -> np.ndarray:
    """``sqrt(diag(sigma^2 (J^T J)^+))`` at the solution, ``sigma^2 = |e|^2 / dof``."""
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    sigma2 = float(np.sum(sol.fun**2)) / max(dof, 1)
    return np.sqrt(np.maximum(np.diag(np.linalg.pinv(J.T @ J)), 0.0) * sigma2)


def noise_drop_fraction(n_points: int, n_params_static: int, n_views: int) -> float:
    """The expected fractional drop of the RMS² that 6 parameters per view take from pure noise: ``6 V / (2 N - P)``."""
    return 6.0 * n_views / max(2 * n_points - n_params_static, 1)


def motion_effect_px(static: MotionFit, moving: MotionFit, views) -> np.ndarray:
    """(V,) per view, the RMS over its corners of how far the motion fit puts them from where the still fit does, pixels.

    The turn and shift over the readout are poorly determined one by one (a still
    pose of the first row and a faster motion, or another focal length, image
    much alike), but the corners each fit predicts are well determined: this is
    the image change the motion brings, each fit with its own camera and poses.
    With no motion it is what 6 parameters per view take from the noise.
    """
    out = []
    for k, v in enumerate(views):
        q, _ = rolling_shutter_points(v.object_points, moving.rvecs[k], moving.tvecs[k],
                                      view_motion(moving.turn_rad[k], moving.shift_m[k]), moving.camera, where=v.name)
        q0 = project(v.object_points, static.rvecs[k], static.tvecs[k], static.camera)
        out.append(float(np.sqrt(np.mean(np.sum((q - q0) ** 2, axis=1)))))
    return np.array(out)


def _views_of(observations, result) -> list:
    by_name = {v.name: v for v in observations.views}
    return [by_name[n] for n in result.view_names]


def fit_both(observations, result) -> tuple[MotionFit, MotionFit, dict]:
    """The fits without and with the motion, and their RMS drop beside the noise-fitting expectation.

    Returns
    -------
    static, moving : MotionFit
    drop : dict
        ``rms_static_px``, ``rms_with_motion_px``, ``rms_drop_fraction`` (``1 - moving / static``),
        ``rms2_drop_fraction`` (``1 - (moving / static)^2``) and ``noise_rms2_drop_fraction``
        (:func:`noise_drop_fraction`).
    """
    static = fit_motion(observations, result, moving=False)
    moving = fit_motion(observations, result, moving=True)
    ratio = moving.rms_px / static.rms_px if static.rms_px > 0 else 1.0
    drop = {"rms_static_px": static.rms_px, "rms_with_motion_px": moving.rms_px, "rms_drop_fraction": 1.0 - ratio,
            "rms2_drop_fraction": 1.0 - ratio**2,
            "noise_rms2_drop_fraction": noise_drop_fraction(static.n_points, static.n_params, len(result.view_names))}
    return static, moving, drop


def per_view_report(static: MotionFit, fit: MotionFit, observations, result) -> list[dict]:
    """Per view: the velocities for :data:`REPORT_READOUT_S`, the turn and shift over the readout (with their std),
    and the image change they bring (:func:`motion_effect_px`)."""
    effect = motion_effect_px(static, fit, _views_of(observations, result))
    out = []
    for k, name in enumerate(result.view_names):
        m = view_motion(fit.turn_rad[k], fit.shift_m[k])
        out.append({"view": name, "velocity_mps": m.velocity_mps.tolist(), "angular_velocity_radps": m.angular_velocity_radps.tolist(),
                    "shift_over_readout_m": fit.shift_m[k].tolist(), "shift_std_m": fit.shift_std_m[k].tolist(),
                    "turn_over_readout_rad": fit.turn_rad[k].tolist(), "turn_std_rad": fit.turn_std_rad[k].tolist(),
                    "motion_effect_px": float(effect[k]), "rms_with_motion_px": float(fit.per_view_rms_px[k])})
    return out


def motion_spec_dict(full: dict, fit: MotionFit) -> dict:
    """``full`` (a twin's spec dict) with the fitted camera, the poses at ``t = 0`` and each view's fitted velocities,
    under a rolling shutter of :data:`REPORT_READOUT_S` (no exposure time: the fit has none)."""
    poses = [{"rvec": [float(x) for x in r], "tvec": [float(x) for x in t],
              "velocity_mps": [float(x) for x in s / REPORT_READOUT_S],
              "angular_velocity_radps": [float(x) for x in w / REPORT_READOUT_S]}
             for r, t, w, s in zip(fit.rvecs, fit.tvecs, fit.turn_rad, fit.shift_m)]
    return {**full, "camera": fit.camera.to_json(), "poses": {"list": poses},
            "motion": {"rolling_shutter_s": REPORT_READOUT_S, "frame_time_s": DEFAULT_FRAME_TIME_S}}


def common_motion(per_view: list[dict]) -> list[dict]:
    """The motion components the views share: mean over the views at least :data:`COMMON_T` standard errors from zero.

    Each is ``{"component", "mean", "t"}`` (m/s or rad/s for :data:`REPORT_READOUT_S`; ``t = mean / (sd / sqrt(V))``).
    """
    values = np.array([v["velocity_mps"] + v["angular_velocity_radps"] for v in per_view])  # (V, 6)
    if len(values) < 3:
        return []
    mean, se = values.mean(axis=0), values.std(axis=0, ddof=1) / math.sqrt(len(values))
    t = np.divide(mean, se, out=np.zeros(6), where=se > 0)
    return [{"component": c, "mean": float(m), "t": float(tt)} for c, m, tt in zip(COMPONENTS, mean, t) if abs(tt) >= COMMON_T]


def judge(real_drop: dict, twin_drop: dict | None) -> dict:
    """The rule of :func:`motion_explains` applied: the RMS² drop beyond the noise-fitting baseline, and what it explains.

    ``baseline_rms2_drop_fraction`` is the larger of the pure-noise expectation and the twin's own drop;
    ``excess_rms2_drop_fraction`` the real drop beyond it; ``explained_rms_px`` ``sqrt(excess) * rms_static``.
    """
    base = max(real_drop["noise_rms2_drop_fraction"], twin_drop["rms2_drop_fraction"] if twin_drop else 0.0)
    excess = real_drop["rms2_drop_fraction"] - base
    return {"baseline_rms2_drop_fraction": base, "excess_rms2_drop_fraction": excess,
            "explained_rms_px": math.sqrt(max(excess, 0.0)) * real_drop["rms_static_px"],
            "explains": bool(excess >= EXPLAINS_MARGIN),
            "rule": f"motion explains the RMS when the real RMS^2 drop exceeds max(6 V / (2 N - P), the twin's drop) "
                    f"by at least {EXPLAINS_MARGIN} of the real RMS^2"}


def motion_explains(h: dict) -> bool:
    """Whether the tested hypothesis ``h`` passed the rule (module docstring, "Penalty")."""
    return bool(h.get("tested")) and bool(h.get("explains"))


def describe(h: dict) -> str:
    """One line of words for the report and the verdict."""
    tw = h.get("twin_rms_px")
    words = (f"a rolling shutter with each view's board moving (fitted: it moves the corners by a median "
             f"{h['median_motion_effect_px']:.3f} px from the still fit's; {1e3 * h['readout_s']:.1f} ms readout) lowers the real RMS^2 by {100 * h['real_rms2_drop_fraction']:.0f} % "
             f"({100 * h['noise_rms2_drop_fraction']:.0f} % expected from fitting noise with 6 parameters per view"
             + (f", {100 * h['twin_rms2_drop_fraction']:.0f} % on the twin" if h.get("twin_rms2_drop_fraction") is not None else "")
             + ")" + (f"; a twin rendered with that motion, calibrated as still, gives {tw:.3f} px" if tw is not None else ""))
    if not motion_explains(h):
        return words + ": no more than fitting noise (ruled out)"
    words += f": it explains {h['explained_rms_px']:.3f} px"
    shared = h.get("common_motion") or []
    if shared:
        words += (" (but the views share " + ", ".join(f"{c['component']} {c['mean']:+.2f} {'rad/s' if c['component'].startswith('angular') else 'm/s'}"
                                               for c in shared)
                  + ": a camera-wide pattern, not a hand-held board's random motion, so it may stand for another "
                  "systematic error)")
    return words
