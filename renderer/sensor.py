"""The lens sensor: a Mitsuba sensor plugin that shoots each film sample's ray
through the inverse distortion and skew of that film position, for every lens
model of :data:`scenes.lenses.LENSES` (the table's ``lens`` property; the
plugin keeps its historical name ``brown_conrady``, the default model).

This is *not* a post-warp of a pinhole render: every sample's ray is the exact
inverse of :func:`scenes.camera.project_points` at that sub-pixel position, so
the render integrates the scene over each pixel's true footprint.

Per film sample (all in Dr.Jit, traced once into the render kernel):

1. Mitsuba film position ``(s, t)`` in ``[0, 1]^2`` -> OpenCV pixel
   ``u = s W - 0.5``, ``v = t H - 0.5`` (:data:`scenes.conventions.MITSUBA_FILM_OFFSET_PX`).
2. ``K^-1`` with skew -> distorted normalised ``(x_d, y_d)``.
3. Undistort by a fixed number of Newton steps (:func:`newton_undistort`) on
   :func:`distort_dr`, the Dr.Jit twin of :func:`scenes.camera.distort` (tests
   compare them), from a start point fitted per camera (:func:`start_point`,
   :func:`start_coefficients`).
   The step count is chosen per camera by running the same iteration in float64
   numpy over the film (:func:`newton_steps_for`): the fewest steps that put every
   pixel's ray within :data:`ACCURACY_PX` of it.
4. Reject fold-over: a non-positive Jacobian determinant, a radius at or beyond
   :func:`scenes.camera.monotonic_radius`, or a last Newton step above
   :data:`NEWTON_STEP_TOL` (not converged) give a zero-weight ray.
   A fisheye (Kannala-Brandt) instead inverts ``theta_d(theta)`` by Newton's
   method on the angle (:func:`scenes.lenses.fisheye_unproject_xp`, the numpy
   and Dr.Jit code being one function), gives the unit ray at any angle up to
   its one-to-one field (beyond 90 degrees too), and rejects the rest; the
   rational and thin-prism models run the Newton iteration above on
   :func:`scenes.lenses.opencv_distort_xp`.
5. Optional optics (:func:`film_response`, ``[optics]`` of the spec): the film position
   is first moved by a Gaussian point-spread function of the local sigma, and the
   sample weighted by the relative illumination (vignetting).
6. Optional thin lens (pinhole family only): origin on a disk of ``aperture_radius`` (metres) in the
   lens plane, aimed at the pinhole ray's point on the plane ``Z = focus_distance``.
7. Optional motion (``motion = True``, spec ``[motion]``, :mod:`scenes.motion`):
   the sample's time is the time of the pixel row its film position lies in
   plus a uniform offset within the exposure (:func:`sample_time_s`, from Mitsuba's time
   sample), and the ray is carried from the camera frame at that time into the
   camera frame of ``t = 0`` (:func:`rest_frame_ray`), where the board has the
   view's pose: the board moves in the scene, the image is never warped.
8. The ray is built in OpenCV's camera frame (x right, y down, z forward),
   flipped to Mitsuba's camera frame (x left, y up: ``diag(-1, -1, 1)``), then
   mapped by ``to_world``. ``to_world`` follows Mitsuba's convention, the same
   as the built-in ``perspective`` sensor: ``to_world = C2W_opencv @ diag(-1, -1, 1)``
   (see :mod:`scenes.conventions`).

Every parameter is a Dr.Jit variable made opaque (``dr.make_opaque``), so moving
the camera (``params["sensor.to_world"] = ...; params.update()``) or changing
the intrinsics reuses the compiled kernel.
"""

from __future__ import annotations

from renderer.llvm import mitsuba_llvm

mi = mitsuba_llvm()
import drjit as dr  # noqa: E402  (after mitsuba_llvm: the LLVM path must be set first)

import numpy as np  # noqa: E402

from scenes import lenses  # noqa: E402
from scenes.camera import Camera, monotonic_radius  # noqa: E402
from scenes.conventions import MITSUBA_FILM_OFFSET_PX as OFFSET_PX, PARAM_NAMES  # noqa: E402

#: Plugin name used in scene dictionaries.
PLUGIN_NAME = "brown_conrady"

#: Newton steps when the scene dictionary does not say (``newton_steps``);
#: :func:`camera_properties` always says, from :func:`newton_steps_for`.
NEWTON_STEPS = 3

#: Accuracy the step count is chosen for: the ray of every film position projects
#: back within this many pixels of it (float64 simulation; float32 round-off in the
#: kernel adds ~1e-5 px at fx = 1000).
ACCURACY_PX = 1e-4

#: Stopping rule: a ray converged iff its last Newton step satisfies
#: ``|step|^2 < NEWTON_STEP_TOL^2 * det J`` (normalised units), else it gets zero
#: weight. Newton's error after a step is ~ C |step|^2 with C ~ |f''| / (2 |f'|):
#: about 1 where the lens is well conditioned (det J ~ 1; a last step below 1e-3
#: leaves ~1e-6, 1e-3 px at fx = 1000), growing like 1 / det J next to a
#: fold-over, hence the factor det J. A diverging or oscillating iteration takes
#: far larger steps.
NEWTON_STEP_TOL = 1e-3

#: Steps after the first reuse the first step's Jacobian (the chord method): each
#: costs a distortion evaluation instead of a distortion and a Jacobian; from a
#: start error e0 the second step leaves ~|J'| e0 e1 instead of ~e1^2, still far
#: below :data:`ACCURACY_PX` for realistic lenses, and :func:`newton_steps_for`
#: counts the steps of exactly this iteration.
CHORD = True

#: Intrinsic parameters of the default lens (traversed, opaque); other lenses: :func:`params_of`.
_PARAMS = PARAM_NAMES + ("aperture_radius", "focus_distance")
#: Motion parameters (traversed, opaque; with ``motion = True`` only): seconds, and the board's
#: velocities in the camera frame (metres and radians per second, ``mi.Vector3f``).
_MOTION_TIMES = ("exposure_s", "rolling_shutter_s")
_MOTION_VECTORS = ("velocity_mps", "angular_velocity_radps")

#: Optics properties (:func:`film_response`; opaque, not traversed): the PSF's sigma at the principal point
#: and at rho = 1 (pixels), and the relative illumination's coefficients.
OPTICS_PROPS = ("psf_sigma_px", "psf_sigma_corner_px", "vignetting_a2", "vignetting_a4", "vignetting_a6")


def film_response(s, t, psf_sample, film_w, film_h, cx, cy, inv_half_diag2, psf, vignetting):
    """Where a film sample's light comes from, and its weight: the PSF and vignetting of ``[optics]``.

    A point-spread function is the distribution of where the light of one
    direction lands on the film; sampling it per film sample (the ray of the
    sample's position plus a Gaussian offset) makes each pixel integrate the
    scene over its area convolved with the PSF, as a real sensor does. With
    ``rho^2 = ((u - cx)^2 + (v - cy)^2) / (half diagonal)^2`` at the sample's
    OpenCV pixel ``(u, v)``::

        sigma  = sigma_0 + (sigma_1 - sigma_0) rho^2            (pixels)
        (u, v) -> (u, v) + sigma (n_x, n_y),   n ~ N(0, I)      (Box-Muller of psf_sample)
        weight = 1 + a2 rho^2 + a4 rho^4 + a6 rho^6             (relative illumination)

    ``rho`` (so the weight and the local sigma) is that of the sample's own
    position, the pixel the light is recorded in, not of the moved position.

    Parameters
    ----------
    s, t : Float
        Mitsuba film position in [0, 1] (``u = s W - 0.5``).
    psf_sample : Point2f or None
        Uniform 2-D sample for the Gaussian (None: no PSF).
    film_w, film_h : float
        Film size, pixels.
    cx, cy : Float
        Principal point, OpenCV pixels.
    inv_half_diag2 : float
        ``4 / (W^2 + H^2)``, 1 / px^2.
    psf : (sigma_0, sigma_1) or None
        Pixels.
    vignetting : (a2, a4, a6) or None

    Returns
    -------
    s, t : Float
        The film position to shoot the ray through.
    weight : Float or None
        Relative illumination (None without vignetting).
    """
    du = s * film_w - OFFSET_PX - cx
    dv = t * film_h - OFFSET_PX - cy
    rho2 = (du * du + dv * dv) * inv_half_diag2
    weight = None
    if vignetting is not None:
        a2, a4, a6 = vignetting
        weight = 1.0 + rho2 * (a2 + rho2 * (a4 + rho2 * a6))
    if psf is not None and psf_sample is not None:
        sigma0, sigma1 = psf
        sigma = sigma0 + (sigma1 - sigma0) * rho2
        n = mi.warp.square_to_std_normal(psf_sample)
        s = s + sigma * n.x / film_w
        t = t + sigma * n.y / film_h
    return s, t, weight


def psf_sample_of(position_sample, aperture_sample, thin_lens: bool):
    """The PSF's uniform 2-D sample: the sampler's aperture sample, or a hash when the thin lens takes it.

    Without a thin lens the aperture sample is free and stratified (the sensor asks the
    sampler for it). A thin lens needs it for the lens position; the PSF then takes two
    TEA-hashed uniforms of the sample's own film position and lens sample bits
    (independent of both, not stratified), so the lens and the PSF offsets are uncorrelated.
    """
    if not thin_lens:
        return aperture_sample
    bits = [dr.reinterpret_array(mi.UInt32, c) for c in (position_sample.x, position_sample.y,
                                                          aperture_sample.x, aperture_sample.y)]
    return mi.Point2f(mi.sample_tea_float32(bits[0] ^ bits[2], bits[1]),
                      mi.sample_tea_float32(bits[1] ^ bits[3], bits[0]))

#: Largest Newton step count on a fisheye's angle.
FISHEYE_MAX_STEPS = 12

#: A fisheye ray is valid iff ``|theta_d(theta) - r_d| < FISHEYE_THETA_TOL (1 + r_d)`` after the
#: steps (radians; float32 round-off is ~1e-7, 1e-4 px at f = 1000 is 1e-7 too, so the bound
#: only rejects a diverged iteration, e.g. beyond the fold where no angle has that r_d).
FISHEYE_THETA_TOL = 1e-5


def params_of(lens: str) -> tuple[str, ...]:
    """The sensor's traversed parameters for a lens model: its ``param_names`` and the thin lens's two."""
    return lenses.get(lens).param_names + ("aperture_radius", "focus_distance")


def distort_fn(lens: str):
    """``(x, y, *coeffs) -> (xd, yd, j00, j01, j10, j11)`` of a pinhole-family lens, for Dr.Jit or numpy."""
    if lens == lenses.DEFAULT:
        return distort_dr
    return lambda x, y, *c: lenses.opencv_distort_xp(x, y, c)


def distort_dr(x, y, k1, k2, p1, p2, k3):
    """Brown-Conrady distortion and its Jacobian, for Dr.Jit arrays, numpy arrays or floats.

    The same formula as :func:`scenes.camera.distort` (see :mod:`scenes.conventions`).

    Parameters
    ----------
    x, y : Float
        Undistorted normalised coordinates.
    k1, k2, p1, p2, k3 : Float or float
        Distortion coefficients.

    Returns
    -------
    xd, yd : Float
        Distorted normalised coordinates.
    j00, j01, j10, j11 : Float
        ``d (xd, yd) / d (x, y)``.
    """
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy = x * y
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
    d_radial_d_r2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    j00 = radial + 2.0 * x * x * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = 2.0 * xy * d_radial_d_r2 + 2.0 * p1 * x + 2.0 * p2 * y
    j11 = radial + 2.0 * y * y * d_radial_d_r2 + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, j00, j01, j01, j11


def start_point(xd, yd, g):
    """The Newton start point: a fitted approximation of the inverse distortion (Dr.Jit or numpy).

    With ``s = x_d^2 + y_d^2`` and ``g = (a1..a4, b0..b2, c0..c2)``
    (:func:`start_coefficients`)::

        A = a1 s + a2 s^2 + a3 s^3 + a4 s^4          (radial)
        B = b0 + b1 s + b2 s^2,  C = c0 + c1 s + c2 s^2   (the p1- and p2-shaped terms)
        x_0 = x_d (1 + A) + 2 x_d y_d B + (s + 2 x_d^2) C
        y_0 = y_d (1 + A) + (s + 2 y_d^2) B + 2 x_d y_d C

    the shape of the forward model's terms, so one set of coefficients serves
    both components. An empty ``g`` starts at ``(x_d, y_d)``.
    """
    if len(g) == 0:
        return xd, yd
    a1, a2, a3, a4, b0, b1, b2, c0, c1, c2 = g
    s = xd * xd + yd * yd
    radial = 1.0 + s * (a1 + s * (a2 + s * (a3 + s * a4)))
    B = b0 + s * (b1 + s * b2)
    C = c0 + s * (c1 + s * c2)
    xy2 = 2.0 * xd * yd
    x = xd * radial + xy2 * B + (s + 2.0 * xd * xd) * C
    y = yd * radial + (s + 2.0 * yd * yd) * B + xy2 * C
    return x, y


def start_coefficients(camera: Camera, grid: tuple[int, int] = (97, 73)) -> tuple[float, ...]:
    """Coefficients ``g`` of :func:`start_point` for a camera, by linear least squares.

    Fitted to the converged numpy inverse (:func:`scenes.camera.undistort`) on a
    ``grid`` of film positions spanning the whole film (``-0.5 .. W - 0.5``), the
    positions the lens maps one-to-one. For the default lens the start is within
    ~3e-4 (normalised) of the inverse, and one Newton step lands within ~2e-5 px;
    :func:`newton_steps_for` counts the steps for whatever lens.

    Returns
    -------
    g : tuple of 10 floats
    """
    from scenes.camera import pixels_to_normalized, undistort

    if not any(camera.dist):
        return (0.0,) * 10
    w, h = camera.image_size
    gu, gv = np.meshgrid(np.linspace(-OFFSET_PX, w - OFFSET_PX, grid[0]), np.linspace(-OFFSET_PX, h - OFFSET_PX, grid[1]))
    xy_d = pixels_to_normalized(np.stack([gu.ravel(), gv.ravel()], 1), camera)
    xy_n, ok = undistort(xy_d, camera.dist_array)
    if ok.sum() < 20:
        return (0.0,) * 10
    x, y = xy_d[ok].T
    s = x * x + y * y
    xy2 = 2.0 * x * y
    powers = [s**k for k in range(3)]
    ax = [x * s**k for k in range(1, 5)] + [xy2 * q for q in powers] + [(s + 2 * x * x) * q for q in powers]
    ay = [y * s**k for k in range(1, 5)] + [(s + 2 * y * y) * q for q in powers] + [xy2 * q for q in powers]
    A = np.concatenate([np.stack(ax, 1), np.stack(ay, 1)])
    rhs = np.concatenate([xy_n[ok, 0] - x, xy_n[ok, 1] - y])
    g, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    return tuple(float(c) for c in g)


def newton_undistort(xd, yd, k1, k2, p1, p2, k3, g, steps: int, chord: bool = False):
    """Newton iteration inverting :func:`distort_dr`, shared by the kernel (Dr.Jit) and numpy.

    Pure arithmetic, so the same code runs on Dr.Jit arrays (traced once: ``steps``
    is a Python int, the loop unrolls) and on float64 numpy arrays
    (:func:`newton_steps_for`).

    Parameters
    ----------
    xd, yd : Float or ndarray
        Distorted normalised coordinates.
    k1, k2, p1, p2, k3 : Float or float
        Distortion coefficients.
    g : sequence of Float or float
        :func:`start_coefficients` (empty: start at ``(x_d, y_d)``).
    steps : int

    Returns
    -------
    x, y : Float or ndarray
        Undistorted normalised coordinates after ``steps`` steps.
    det : Float or ndarray or None
        Jacobian determinant at the last step (None when ``steps == 0``).
    step2 : Float or ndarray or None
        Squared length of the last step.
    """
    return newton_invert(xd, yd, (k1, k2, p1, p2, k3), g, steps, chord, distort_dr)


def newton_invert(xd, yd, coeffs, g, steps: int, chord: bool = False, distort=distort_dr):
    """:func:`newton_undistort` for any pinhole-family lens: ``distort`` is one of :func:`distort_fn`."""
    x, y = start_point(xd, yd, g)
    det = step2 = None
    for k in range(steps):
        fx_, fy_, j00, j01, j10, j11 = distort(x, y, *coeffs)
        rx = fx_ - xd
        ry = fy_ - yd
        if k == 0 or not chord:
            # (with ``chord``, later steps reuse this Jacobian; Dr.Jit drops the unused terms)
            a00, a01, a10, a11 = j00, j01, j10, j11
            det = a00 * a11 - a01 * a10
            inv_det = 1.0 / det
        sx = (a11 * rx - a01 * ry) * inv_det
        sy = (a00 * ry - a10 * rx) * inv_det
        x = x - sx
        y = y - sy
        step2 = sx * sx + sy * sy
    return x, y, det, step2


def undistort_dr(xd, yd, k1, k2, p1, p2, k3, r_mono, g=None, steps: int = NEWTON_STEPS,
                 step_tol: float = NEWTON_STEP_TOL):
    """Invert :func:`distort_dr` in Dr.Jit and say where the inversion is valid.

    Parameters
    ----------
    xd, yd : Float
        Distorted normalised coordinates.
    k1, k2, p1, p2, k3 : Float or float
        Distortion coefficients.
    r_mono : Float or float
        :func:`scenes.camera.monotonic_radius` of the coefficients.
    g : sequence or None
        :func:`start_coefficients` (None: start at ``(x_d, y_d)``).
    steps : int
        Newton steps (a Python int: the loop is unrolled while tracing).
    step_tol : float
        Stopping rule, normalised units: converged iff the last step
        ``|dx|^2 < step_tol^2 det J`` (see :data:`NEWTON_STEP_TOL`).

    Returns
    -------
    x, y : Float
        Undistorted normalised coordinates (meaningless where ``ok`` is False).
    ok : Bool
        Converged and inside the one-to-one region: Jacobian determinant > 0 at
        the last step, radius below ``r_mono``, finite.
    """
    return invert_dr(xd, yd, (k1, k2, p1, p2, k3), r_mono, g, steps, step_tol)


def invert_dr(xd, yd, coeffs, r_mono, g=None, steps: int = NEWTON_STEPS, step_tol: float = NEWTON_STEP_TOL,
              distort=distort_dr):
    """:func:`undistort_dr` for any pinhole-family lens (``distort`` one of :func:`distort_fn`)."""
    x, y, det, step2 = newton_invert(xd, yd, coeffs, () if g is None else g, steps, CHORD, distort)
    r2 = x * x + y * y
    ok = r2 < r_mono * r_mono  # False for NaN too
    if steps:
        ok &= (det > 0.0) & (step2 < step_tol * step_tol * det)
    return x, y, ok


def implicit_undistort_grad(x0, y0, xd, yd, k1, k2, p1, p2, k3):
    """The converged inverse ``(x0, y0)`` with the implicit-function gradient attached.

    ``x0, y0`` (detached) solve ``distort(x, y) = (xd, yd)``; one Newton step from
    them, ``x = x0 - J^-1 (distort(x0; k) - (xd, yd))``, has the value ``x0`` (the
    residual is zero to round-off, so the value is kept exactly with
    ``dr.replace_grad``) and, to first order, the derivative
    ``dx = J^-1 (d(xd, yd) - d distort / dk dk)``: the exact derivative of the
    inverse, whatever start point and step count produced ``x0``.
    """
    return implicit_invert_grad(x0, y0, xd, yd, (k1, k2, p1, p2, k3), distort_dr)


def implicit_invert_grad(x0, y0, xd, yd, coeffs, distort=distort_dr):
    """:func:`implicit_undistort_grad` for any pinhole-family lens (``distort`` one of :func:`distort_fn`)."""
    fx_, fy_, j00, j01, j10, j11 = distort(x0, y0, *coeffs)
    rx = fx_ - xd
    ry = fy_ - yd
    a00, a01, a10, a11 = (dr.detach(j) for j in (j00, j01, j10, j11))
    inv_det = 1.0 / (a00 * a11 - a01 * a10)
    x = x0 - (a11 * rx - a01 * ry) * inv_det
    y = y0 - (a00 * ry - a10 * rx) * inv_det
    return dr.replace_grad(x0, x), dr.replace_grad(y0, y)


def sample_time_s(film_y, time_sample, height, rolling_shutter_s, exposure_s):
    """A film sample's time (:mod:`scenes.motion`): its pixel row's time plus a uniform offset within the exposure.

    The rows are discrete, as a sensor's: every sample of pixel row ``j`` (OpenCV ``v = j`` at its centre,
    film ``t`` in ``[j / H, (j + 1) / H)``) is exposed around ``rolling_shutter_s j / (H - 1)``.

    Parameters
    ----------
    film_y : Float
        Mitsuba's film position ``t`` in ``[0, 1)``.
    time_sample : Float
        Uniform in ``[0, 1)`` (Mitsuba's time sample; 0 when ``exposure_s`` is 0).
    height : float, pixels
    rolling_shutter_s, exposure_s : Float, seconds

    Returns
    -------
    t_s : Float, seconds: ``rolling_shutter_s j / (H - 1) + exposure_s (time_sample - 1/2)``
    """
    row = dr.clip(dr.floor(film_y * height), 0.0, height - 1.0)
    return rolling_shutter_s * row / max(height - 1.0, 1.0) + exposure_s * (time_sample - 0.5)


def _sinc(theta, theta2):
    """``sin(theta) / theta``, by its series below 1e-4 (Dr.Jit)."""
    return dr.select(theta < 1e-4, 1.0 - theta2 / 6.0, dr.sin(theta) / theta)


def rotate_back(a, x):
    """``exp(-[a]x) x`` by Rodrigues' formula, for 3-lists of Dr.Jit Floats (``a``: angle times axis, radians)."""
    theta2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    theta = dr.sqrt(theta2)
    c = dr.cos(theta)
    s_over = _sinc(theta, theta2)
    half = _sinc(0.5 * theta, 0.25 * theta2)
    c_over = 0.5 * half * half  # (1 - cos theta) / theta^2
    cross = [a[1] * x[2] - a[2] * x[1], a[2] * x[0] - a[0] * x[2], a[0] * x[1] - a[1] * x[0]]
    dot = a[0] * x[0] + a[1] * x[1] + a[2] * x[2]
    return [c * x[i] - s_over * cross[i] + c_over * dot * a[i] for i in range(3)]


def rest_frame_ray(o, d, t_s, t0_m, velocity_mps, angular_velocity_radps):
    """Carry a ray from the camera frame at time ``t`` into the camera frame of ``t = 0``.

    The board's pose at ``t`` is ``R(t) = exp([w]x t) R0``, ``T(t) = T0 + vel t``
    (:func:`scenes.motion.pose_at`), so a camera point ``p`` at time ``t`` is the
    board point that the pose of ``t = 0`` puts at
    ``p' = exp(-[w]x t) (p - T0 - vel t) + T0``; directions turn by ``exp(-[w]x t)``.

    Parameters
    ----------
    o, d : 3-lists of Float
        Ray origin (metres) and direction in the OpenCV camera frame at time ``t``.
    t_s : Float, seconds
    t0_m : 3-list of Float, metres: ``T0``
    velocity_mps, angular_velocity_radps : 3-lists of Float, camera frame

    Returns
    -------
    o0, d0 : 3-lists of Float, the same ray in the camera frame of ``t = 0``
    """
    a = [w * t_s for w in angular_velocity_radps]
    rel = [o[i] - t0_m[i] - velocity_mps[i] * t_s for i in range(3)]
    o0 = [p + t0 for p, t0 in zip(rotate_back(a, rel), t0_m)]
    return o0, rotate_back(a, d)


class BrownConradySensor(mi.Sensor):
    """Mitsuba sensor: pinhole (or thin lens) with skew and the distortion of one lens model.

    Scene-dictionary properties (all floats unless said; pixels in OpenCV's convention):

    ``lens``
        The lens model (string, static: a key of :data:`scenes.lenses.LENSES`;
        default ``brown_conrady``).
    ``fx, fy, cx, cy, skew``
        Intrinsics, pixels.
    ``k1, k2, p1, p2, k3`` (brown_conrady), or the lens model's ``coeff_names``
        Distortion, OpenCV's order.
    ``aperture_radius``
        Thin-lens aperture radius, metres; 0 (default) is a pinhole.
    ``focus_distance``
        Distance of the plane in focus along the optical axis, metres (thin lens only).
    ``near_clip, far_clip``
        Clip distances along the optical axis, metres.
    ``to_world``
        Mitsuba's camera-to-world (x left, y up, z forward), as for ``perspective``:
        ``C2W_opencv @ diag(-1, -1, 1)``.
    ``film``, ``sampler``
        As for any Mitsuba sensor (use a ``box`` rfilter).

    ``newton_steps``
        Newton steps (int; static: changes the kernel). :func:`camera_properties`
        sets it from :func:`newton_steps_for`.
    ``motion``
        Whether the board moves (bool; static). Then ``exposure_s``,
        ``rolling_shutter_s`` (seconds), ``velocity_mps`` and
        ``angular_velocity_radps`` (camera frame) are parameters too, and
        ``shutter_open = 0``, ``shutter_close = 1`` make Mitsuba draw a time sample.

    Parameters exposed to ``mi.traverse``: ``to_world`` and each of the floats
    above (except the clip distances). After ``params.update()`` the derived
    per-camera constants (``K^-1`` folded with the film offset, the start point,
    the fold-over radius, the OpenCV camera-to-world) are recomputed; all are
    opaque, so updates reuse the kernel. The Newton step count stays as built.
    """

    def __init__(self, props):
        super().__init__(props)
        if "fx" not in props or "fy" not in props:
            raise ValueError("brown_conrady sensor needs fx and fy")
        self.lens = lenses.get(str(props.get("lens", lenses.DEFAULT)), where="brown_conrady sensor lens")
        self._params = params_of(self.lens.name)
        self._distort = distort_fn(self.lens.name) if self.lens.family == "pinhole" else None
        values = {name: float(props.get(name, 0.0)) for name in self._params}
        # Static choices (they change the kernel): lens model, thin lens or pinhole, Newton steps.
        self.thin_lens = values["aperture_radius"] > 0.0
        if self.thin_lens and self.lens.family != "pinhole":
            raise ValueError(f"a thin lens is modelled for the pinhole family only, not lens {self.lens.name}")
        optics = {name: float(props.get(name, 0.0)) for name in OPTICS_PROPS}
        self.has_psf = optics["psf_sigma_px"] > 0.0 or optics["psf_sigma_corner_px"] > 0.0
        self.has_vignetting = any(optics[n] != 0.0 for n in OPTICS_PROPS[2:])
        self.optics = {name: mi.Float(v) for name, v in optics.items()}
        dr.make_opaque(*self.optics.values())
        self.m_needs_sample_3 = self.thin_lens or self.has_psf
        self.newton_steps = int(props.get("newton_steps", NEWTON_STEPS))
        for name, value in values.items():
            setattr(self, name, mi.Float(value))
        self.motion = bool(props.get("motion", False))
        if self.motion:
            for name in _MOTION_TIMES:
                setattr(self, name, mi.Float(float(props.get(name, 0.0))))
            for name in _MOTION_VECTORS:
                setattr(self, name, mi.Vector3f(0.0))
        self.near_clip = float(props.get("near_clip", 1e-3))
        self.far_clip = float(props.get("far_clip", 1e4))
        size = self.film().size()
        self.film_size = mi.ScalarVector2f(float(size[0]), float(size[1]))
        if "to_world" in props:
            matrix = np.array(props["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        else:
            matrix = np.eye(4)
        self.to_world = _transform(matrix)
        self.parameters_changed([])

    # -- mi.traverse support -------------------------------------------------
    def traverse(self, callback):
        callback.put("to_world", self.to_world, mi.ParamFlags.NonDifferentiable)
        for name in self._params + (_MOTION_TIMES + _MOTION_VECTORS if self.motion else ()):
            callback.put(name, getattr(self, name), mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys):
        # Plain Python floats assigned through SceneParameters become Dr.Jit values here.
        for name in self._params:
            value = getattr(self, name)
            if not isinstance(value, mi.Float):
                setattr(self, name, mi.Float(float(value)))
        if not isinstance(self.to_world, mi.Transform4f):
            self.to_world = _transform(self.to_world)
        if self.motion:
            self._update_motion()
        # Derived per-camera constants (numpy, from the current values), so the per-sample
        # code does no divisions by them and the start point follows the coefficients.
        camera = self.camera()
        if camera == getattr(self, "_derived_for", None):
            self._update_pose()
            return
        self._derived_for = camera
        w, h = camera.image_size
        # film (s, t) -> distorted normalised, folded into 3 multiply-adds:
        # y_d = (t H - 0.5 - cy) / fy,  x_d = (s W - 0.5 - cx - skew y_d) / fx  (0.5: OFFSET_PX)
        self.film_to_xd = [mi.Float(w / camera.fx), mi.Float(-(OFFSET_PX + camera.cx) / camera.fx),
                           mi.Float(-camera.skew / camera.fx)]
        self.film_to_yd = [mi.Float(h / camera.fy), mi.Float(-(OFFSET_PX + camera.cy) / camera.fy)]
        if self.lens.family == "pinhole":
            self.r_mono = mi.Float(monotonic_radius(camera.dist_array))
            self.g = [mi.Float(c) for c in start_coefficients(camera)]
        else:  # the fisheye's field (radians) takes the place of the one-to-one radius; no start fit
            self.r_mono = mi.Float(self.lens.field_radius(camera.dist))
            self.g = []
        dr.make_opaque(*self.film_to_xd, *self.film_to_yd, self.r_mono, *self.g,
                       *[getattr(self, n) for n in self._params])
        self._update_pose()

    def _update_pose(self):
        """OpenCV camera-to-world ``to_world @ diag(-1, -1, 1)``, as opaque scalars."""
        c2w = np.array(self.to_world.matrix, dtype=np.float64).reshape(4, 4) @ np.diag([-1.0, -1.0, 1.0, 1.0])
        self.c2w_opencv = [[mi.Float(c2w[i, j]) for j in range(4)] for i in range(3)]
        dr.make_opaque(self.to_world, *[c for row in self.c2w_opencv for c in row])
        # T0 = t_cam_board = -R c2w[:3, 3], with R = c2w[:3, :3]^T: the motion's centre of rotation
        self.t0_m = [mi.Float(x) for x in -c2w[:3, :3].T @ c2w[:3, 3]]
        dr.make_opaque(*self.t0_m)

    def _update_motion(self):
        """The motion parameters as opaque Dr.Jit values (plain numbers assigned through SceneParameters too)."""
        for name in _MOTION_TIMES:
            value = getattr(self, name)
            if not isinstance(value, mi.Float):
                setattr(self, name, mi.Float(float(value)))
        for name in _MOTION_VECTORS:
            value = getattr(self, name)
            if not isinstance(value, mi.Vector3f):
                setattr(self, name, mi.Vector3f(*[float(x) for x in np.asarray(value, float).reshape(3)]))
        dr.make_opaque(*[getattr(self, n) for n in _MOTION_TIMES + _MOTION_VECTORS])

    def attach_pose_grad(self, c2w_grad) -> None:
        """Attach gradients to the camera-to-world entries (renderer.jacobian).

        Parameters
        ----------
        c2w_grad : 3 x 4 nested list of Float
            Dr.Jit expressions of the OpenCV camera-to-world ``[R^T, -R^T t]`` whose
            gradients are tracked; the values stay those of ``to_world``
            (``dr.replace_grad``). Call :meth:`_update_pose` (or ``params.update()``)
            to drop them.
        """
        self.c2w_opencv = [[dr.replace_grad(self.c2w_opencv[i][j], c2w_grad[i][j]) for j in range(4)] for i in range(3)]

    def _tracks_grad(self) -> bool:
        """Whether an intrinsic is grad-enabled (then the ray carries the exact derivatives)."""
        return any(dr.grad_enabled(getattr(self, n)) for n in self.lens.param_names)

    def camera(self) -> Camera:
        """The current intrinsics as a :class:`scenes.camera.Camera`."""
        v = {n: float(getattr(self, n)[0]) for n in self._params}
        size = (int(self.film_size.x), int(self.film_size.y))
        dist = tuple(v[n] for n in self.lens.coeff_names)
        return Camera(size, v["fx"], v["fy"], v["cx"], v["cy"], v["skew"], dist, self.lens.name)

    # -- rays ----------------------------------------------------------------
    def _film_response(self, position_sample, aperture_sample):
        """:func:`film_response` with this sensor's optics: the film position to use and the weight (or None)."""
        if not (self.has_psf or self.has_vignetting):
            return position_sample, None
        o = self.optics
        w, h = self.film_size.x, self.film_size.y
        s, t, weight = film_response(
            position_sample.x, position_sample.y, psf_sample_of(position_sample, aperture_sample, self.thin_lens),
            w, h, self.cx, self.cy, 4.0 / (w * w + h * h),
            (o["psf_sigma_px"], o["psf_sigma_corner_px"]) if self.has_psf else None,
            (o["vignetting_a2"], o["vignetting_a4"], o["vignetting_a6"]) if self.has_vignetting else None)
        return mi.Point2f(s, t), weight

    def _camera_ray(self, position_sample, aperture_sample):
        """Ray in OpenCV's camera frame: origin, unit direction, ``1 / d_z`` and the validity mask."""
        # u = s W - 0.5, v = t H - 0.5 (OpenCV pixels), then K^-1 (see parameters_changed)
        a_x, b_x, c_x = self.film_to_xd
        a_y, b_y = self.film_to_yd
        yd = dr.fma(position_sample.y, a_y, b_y)
        xd = dr.fma(position_sample.x, a_x, dr.fma(yd, c_x, b_x))
        dist = tuple(getattr(self, n) for n in self.lens.coeff_names)
        if self.lens.family == "angle":
            return self._fisheye_ray(xd, yd, dist, position_sample)
        if not self._tracks_grad():
            x, y, ok = invert_dr(xd, yd, dist, self.r_mono, g=self.g, steps=self.newton_steps,
                                 distort=self._distort)
        else:
            # Differentiable path (renderer.jacobian): the same values, with the gradients of
            # the exact expressions attached (dr.replace_grad). K^-1 from fx, fy, cx, cy, skew:
            w, h = self.film_size.x, self.film_size.y
            yd_g = (position_sample.y * h - 0.5 - self.cy) / self.fy
            xd_g = (position_sample.x * w - 0.5 - self.cx - self.skew * yd_g) / self.fx
            xd = dr.replace_grad(xd, xd_g)
            yd = dr.replace_grad(yd, yd_g)
            x0, y0, ok = invert_dr(dr.detach(xd), dr.detach(yd), [dr.detach(c) for c in dist], self.r_mono,
                                   g=self.g, steps=self.newton_steps, distort=self._distort)
            x, y = implicit_invert_grad(x0, y0, xd, yd, dist, self._distort)
        x = dr.select(ok, x, 0.0)
        y = dr.select(ok, y, 0.0)
        if self.thin_lens:
            lens = mi.warp.square_to_uniform_disk_concentric(aperture_sample) * self.aperture_radius
            o = [lens.x, lens.y, None]
            dx = x * self.focus_distance - lens.x
            dy = y * self.focus_distance - lens.y
            dz = self.focus_distance
        else:
            o = None
            dx, dy, dz = x, y, 1.0
        n2 = dx * dx + dy * dy + dz * dz
        inv_norm = dr.rsqrt(n2)
        d = [dx * inv_norm, dy * inv_norm, dz * inv_norm]
        inv_dz = n2 * inv_norm / dz  # 1 / d_z of the unit direction (dz is 1 for a pinhole)
        return o, d, inv_dz, ok

    def _fisheye_ray(self, xd, yd, k, position_sample):
        """A fisheye's unit ray (any angle inside its field): Newton on ``theta``, the same code as numpy's.

        With an intrinsic grad-enabled (:mod:`renderer.jacobian`) the values are the same and the
        ray carries the implicit function's derivative: ``theta`` solves ``theta_d(theta; k) = r_d``,
        so ``d theta = (d r_d - d_k theta_d) / theta_d'(theta)``, which one Newton step from the
        detached solution has as its gradient (its value moves by the step, ~0 at convergence, and
        is replaced by the solution's: ``dr.replace_grad``); ``x_d, y_d`` from ``K^-1`` as for the pinhole family.
        """
        grad = self._tracks_grad()
        if grad:
            w, h = self.film_size.x, self.film_size.y
            yd_g = (position_sample.y * h - 0.5 - self.cy) / self.fy
            xd_g = (position_sample.x * w - 0.5 - self.cx - self.skew * yd_g) / self.fx
            xd, yd = dr.replace_grad(xd, xd_g), dr.replace_grad(yd, yd_g)
            k_plain = [dr.detach(c) for c in k]
            X, Y, Z, theta, slope = lenses.fisheye_unproject_xp(dr.detach(xd), dr.detach(yd), k_plain,
                                                                self.newton_steps, xp=dr)
        else:
            X, Y, Z, theta, slope = lenses.fisheye_unproject_xp(xd, yd, k, self.newton_steps, xp=dr)
        td, _ = lenses.fisheye_theta_d(theta, k_plain if grad else k, dr)
        rd = dr.sqrt(xd * xd + yd * yd)
        ok = (theta < self.r_mono) & (slope > 0.0) & (dr.abs(td - dr.detach(rd)) < FISHEYE_THETA_TOL * (1.0 + rd))
        if grad:
            f, _ = lenses.fisheye_theta_d(theta, k, dr)  # attached to k; theta detached
            theta_g = theta - (f - rd) / slope
            scale = dr.sin(theta_g) / dr.maximum(rd, 1e-30)
            X = dr.replace_grad(X, xd * scale)
            Y = dr.replace_grad(Y, yd * scale)
            Z = dr.replace_grad(Z, dr.cos(theta_g))
        X, Y, Z = (dr.select(ok, c, 0.0) for c in (X, Y, Z))
        Z = dr.select(ok, Z, 1.0)
        return None, [X, Y, Z], None, ok

    def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
        # A moving board: the sample's time is that of the row recording it, the film position as given
        # (before anything moves the position its ray is shot through).
        t_s = self._sample_time(position_sample, time) if self.motion else None
        wavelengths, wav_weight = self.sample_wavelengths(
            dr.zeros(mi.SurfaceInteraction3f), wavelength_sample, active
        )
        position_sample, optics_weight = self._film_response(position_sample, aperture_sample)
        o_cv, d_cv, inv_dz, ok = self._camera_ray(position_sample, aperture_sample)
        if self.motion:
            o_cv, d_cv = self._moving_ray(o_cv, d_cv, t_s)
        # OpenCV camera frame -> world: C2W_opencv = to_world @ diag(-1, -1, 1) (see parameters_changed)
        m = self.c2w_opencv
        d = mi.Vector3f(*[m[i][0] * d_cv[0] + m[i][1] * d_cv[1] + m[i][2] * d_cv[2] for i in range(3)])
        if self.motion:
            o = mi.Point3f(*[m[i][0] * o_cv[0] + m[i][1] * o_cv[1] + m[i][2] * o_cv[2] + m[i][3] for i in range(3)])
        elif o_cv is None:
            o = mi.Point3f(m[0][3], m[1][3], m[2][3])
        else:
            o = mi.Point3f(*[m[i][0] * o_cv[0] + m[i][1] * o_cv[1] + m[i][3] for i in range(3)])
        if inv_dz is None:  # a fisheye's ray may leave sideways or backwards: clip along the ray itself
            near_t, far_t = self.near_clip, self.far_clip - self.near_clip
        else:
            near_t, far_t = self.near_clip * inv_dz, (self.far_clip - self.near_clip) * inv_dz
        ray = mi.Ray3f(o + d * near_t, d, far_t, time, wavelengths)
        weight = dr.select(ok & active, wav_weight, 0.0)
        if optics_weight is not None:
            weight = weight * optics_weight
        return ray, weight

    def _sample_time(self, position_sample, time_sample):
        """:func:`sample_time_s` of a film sample with this sensor's shutter (seconds)."""
        return sample_time_s(position_sample.y, time_sample, self.film_size.y, self.rolling_shutter_s, self.exposure_s)

    def _moving_ray(self, o_cv, d_cv, t_s):
        """The camera-frame ray of a moving board's sample at time ``t_s``, carried to the frame of ``t = 0``."""
        o = [mi.Float(0.0)] * 3 if o_cv is None else [o_cv[0], o_cv[1], mi.Float(0.0)]
        vel = [self.velocity_mps.x, self.velocity_mps.y, self.velocity_mps.z]
        omega = [self.angular_velocity_radps.x, self.angular_velocity_radps.y, self.angular_velocity_radps.z]
        return rest_frame_ray(o, d_cv, t_s, self.t0_m, vel, omega)

    def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
        ray, weight = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
        return mi.RayDifferential3f(ray), weight

    def to_string(self):
        return (f"BrownConradySensor[lens={self.lens.name}, thin_lens={self.thin_lens}, psf={self.has_psf}, "
                f"vignetting={self.has_vignetting}]")


_REGISTERED = False


def _transform(matrix) -> "mi.Transform4f":
    """A Dr.Jit ``Transform4f`` from a (4, 4) array-like or a (scalar) Mitsuba transform."""
    if hasattr(matrix, "matrix"):
        matrix = matrix.matrix
    return mi.Transform4f(mi.Matrix4f(np.asarray(matrix, dtype=np.float32).reshape(4, 4)))


def register() -> str:
    """Register the plugin with Mitsuba (idempotent); return its name."""
    global _REGISTERED
    if not _REGISTERED:
        mi.register_sensor(PLUGIN_NAME, lambda props: BrownConradySensor(props))
        _REGISTERED = True
    return PLUGIN_NAME


def newton_steps_for(camera: Camera, max_steps: int = 12, spacing_px: float = 0.5, grid_px: float = 4.0) -> int:
    """The fewest Newton steps with which the sensor inverts every film position of ``camera``.

    Runs :func:`newton_undistort` (the kernel's own code) in float64 numpy over
    the film's outer edge (``u = -0.5 .. W - 0.5``, every ``spacing_px``: the
    largest radii, where Newton is slowest) and an interior grid every ``grid_px``
    (a fold-over inside the image slows Newton next to the fold). Returns the
    smallest count for which every position that :func:`scenes.camera.undistort`
    can invert meets the stopping rule and projects back within
    :data:`ACCURACY_PX`; at most ``max_steps`` (positions still failing then,
    next to a fold-over, render as zero-weight rays).

    Returns
    -------
    steps : int
        At least 1.
    """
    from scenes.camera import distort, normalized_to_pixels, pixels_to_normalized, undistort

    if camera.lens.family == "angle":
        return fisheye_steps_for(camera, spacing_px=spacing_px, grid_px=grid_px)
    uv = film_positions(camera, spacing_px, grid_px)
    xy_d = pixels_to_normalized(uv, camera)
    ok_np = undistort(xy_d, camera.dist_array)[1]
    uv, xy_d = uv[ok_np], xy_d[ok_np]
    if len(xy_d) == 0:
        return 1
    dist = camera.dist_array
    g = start_coefficients(camera)
    r_mono = monotonic_radius(dist)
    with np.errstate(all="ignore"):
        for steps in range(1, max_steps + 1):
            x, y, det, step2 = newton_invert(xy_d[:, 0], xy_d[:, 1], dist, g, steps, CHORD, distort_fn(camera.model))
            err_px = np.linalg.norm(normalized_to_pixels(distort(np.stack([x, y], 1), dist), camera) - uv, axis=1)
            ok = (det > 0) & (step2 < NEWTON_STEP_TOL**2 * det) & (x * x + y * y < r_mono**2) & (err_px < ACCURACY_PX)
            if np.all(ok):
                return steps
    return max_steps


def optics_properties(optics) -> dict:
    """The plugin's optics properties (:data:`OPTICS_PROPS`) for a :class:`scenes.spec.OpticsSpec` (None: none)."""
    if optics is None or not optics.active:
        return {}
    a2, a4, a6 = optics.vignetting
    return {"psf_sigma_px": optics.psf_sigma_px, "psf_sigma_corner_px": optics.psf_sigma_corner_px,
            "vignetting_a2": a2, "vignetting_a4": a4, "vignetting_a6": a6}


def camera_properties(camera: Camera) -> dict:
    """The plugin's properties for a :class:`scenes.camera.Camera` (lens model, intrinsics, Newton steps)."""
    props = {"newton_steps": newton_steps_for(camera)}
    if camera.model != lenses.DEFAULT:
        props["lens"] = camera.model
    props |= {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "skew": camera.skew}
    props |= dict(zip(camera.lens.coeff_names, camera.dist))
    return props


def film_positions(camera: Camera, spacing_px: float = 0.5, grid_px: float = 4.0) -> np.ndarray:
    """(M, 2) OpenCV pixels: the film's outer edge every ``spacing_px`` and an interior grid every ``grid_px``."""
    w, h = camera.image_size
    lo, hi_u, hi_v = -OFFSET_PX, w - OFFSET_PX, h - OFFSET_PX  # the film's edges in OpenCV pixels
    us = np.arange(lo, hi_u + 1e-9, spacing_px)
    vs = np.arange(lo, hi_v + 1e-9, spacing_px)
    edge = np.concatenate([
        np.stack([us, np.full_like(us, lo)], 1), np.stack([us, np.full_like(us, hi_v)], 1),
        np.stack([np.full_like(vs, lo), vs], 1), np.stack([np.full_like(vs, hi_u), vs], 1),
    ])
    gu, gv = np.meshgrid(np.arange(lo, w, grid_px), np.arange(lo, h, grid_px))
    return np.concatenate([edge, np.stack([gu.ravel(), gv.ravel()], 1)])


def fisheye_steps_for(camera: Camera, spacing_px: float = 0.5, grid_px: float = 4.0) -> int:
    """The fewest Newton steps on ``theta`` that put every film position's fisheye ray within :data:`ACCURACY_PX`.

    The kernel's own code (:func:`scenes.lenses.fisheye_unproject_xp`) in float64
    numpy, on the positions :func:`film_positions` that the numpy inverse
    (:meth:`scenes.lenses.LensModel.unproject`, converged) can invert; the
    error is the pixel distance between the position and the projection of its ray.
    """
    from scenes.camera import normalized_to_pixels, pixels_to_normalized

    uv = film_positions(camera, spacing_px, grid_px)
    xy_d = pixels_to_normalized(uv, camera)
    ok_np = camera.lens.unproject(xy_d, camera.dist)[1]
    uv, xy_d = uv[ok_np], xy_d[ok_np]
    k = camera.dist
    with np.errstate(all="ignore"):
        for steps in range(1, FISHEYE_MAX_STEPS + 1):
            X, Y, Z, _, _ = lenses.fisheye_unproject_xp(xy_d[:, 0], xy_d[:, 1], k, steps)
            back = normalized_to_pixels(camera.lens.project(np.stack([X, Y, Z], 1), k), camera)
            if np.all(np.linalg.norm(back - uv, axis=1) < ACCURACY_PX):
                return steps
    return FISHEYE_MAX_STEPS


def motion_properties(exposure_s: float, rolling_shutter_s: float) -> dict:
    """The plugin's properties of a moving board (velocities are set per view: ``velocity_mps`` and
    ``angular_velocity_radps`` through ``mi.traverse``). With an exposure, Mitsuba draws a time
    sample in ``[0, 1)`` (``shutter_open = 0``, ``shutter_close = 1``), which :func:`sample_time_s`
    scales to the exposure."""
    props = {"motion": True, "exposure_s": float(exposure_s), "rolling_shutter_s": float(rolling_shutter_s)}
    if exposure_s > 0:
        props.update(shutter_open=0.0, shutter_close=1.0)
    return props


def to_world_matrix(R_cam_board: np.ndarray, t_cam_board_m: np.ndarray) -> np.ndarray:
    """Mitsuba ``to_world`` (4, 4) of a camera whose pose is board-to-camera ``(R, t)``.

    The world frame is the board frame. ``C2W_opencv = [[R^T, -R^T t], [0, 1]]``
    and Mitsuba's camera frame is OpenCV's with x and y negated:
    ``to_world = C2W_opencv @ diag(-1, -1, 1, 1)``.
    """
    R = np.asarray(R_cam_board, dtype=float).reshape(3, 3)
    t = np.asarray(t_cam_board_m, dtype=float).reshape(3)
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = -R.T @ t
    return c2w @ np.diag([-1.0, -1.0, 1.0, 1.0])
