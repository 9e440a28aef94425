"""Image Jacobians: the derivative of a noise-free render w.r.t. the camera and the pose, by Dr.Jit AD.

API (shared with :mod:`calib.photometric` and :mod:`calib.uncertainty.bound`)::

    all_params(camera) = camera.param_names + POSE_PARAMS   # the lens table's layout (scenes.lenses), then
    POSE_PARAMS = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")   # board -> camera
    INTRINSIC_PARAMS = brown_conrady's ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")

    render_view_jacobian(camera, target, rvec, tvec_m, *, render, lighting,
                         params=all_params(camera), window=None, seed=0) -> ViewJacobian

The intrinsics' derivatives, for every lens, are the sensor's implicit-function
gradients of its Newton inverse (of the distortion for the pinhole family, of
``theta_d(theta)`` for the fisheye).
    render_view_linear(camera, target, rvec, tvec_m, *, render, lighting, window=None, seed=0)
        -> (H_w, W_w) float64

``image`` is the noise-free linear render (the board's radiance, before the
sensor model of :mod:`renderer.noise`); ``jacobian[..., k]`` is
``d image / d params[k]`` in the parameter's own units (pixels, dimensionless,
radians, metres).

How the derivative is obtained
    A piecewise-constant board (``target.model = "exact"``) has a zero AD
    gradient almost everywhere: the image of an edge moves, but no sample's
    value changes differentiably. The ``bilinear`` board model
    (:func:`renderer.scene.bilinear_texture`: a bitmap with
    ``target.texels_per_square`` texels per square, bilinearly interpolated, its
    0.5-level crossings exactly on the square boundaries) is differentiable:
    every sample's value depends smoothly on where its ray meets the board.
    The chain is all Dr.Jit forward-mode AD, nothing by finite differences:

    sample position -> :class:`renderer.sensor.BrownConradySensor` ray (``K^-1``
    and the inverse distortion with the implicit-function gradient,
    :func:`renderer.sensor.implicit_undistort_grad`; the camera-to-world from a
    Dr.Jit Rodrigues of ``rvec``) -> Mitsuba's ``scene.ray_intersect`` (in AD mode
    the surface interaction, hence ``si.uv``, stays attached to the ray) -> the
    bitmap's bilinear lookup -> the box-filtered pixel (mean over its samples).

    Pixels an edge of the board *outline* (board to background, a geometric
    silhouette) crosses lack that edge's derivative; ``coverage`` marks them
    (strictly between 0 and 1). Use pixels with ``coverage == 1`` (or windows
    inside the board) where the derivative must be complete.

Sampling
    This module integrates each pixel itself (not ``mi.render``): ``spp``
    stratified samples per pixel (``sqrt(spp)`` squared; any ``spp`` with
    ``multijitter``, jittered on a ``ceil(sqrt)`` grid), jittered by a hash of
    ``(seed, pixel, sample)``, the same pattern for the same seed whatever the
    parameters, so finite differences of :func:`render_view_linear` with a fixed
    seed are smooth. Its expectation is the dataset renderer's
    (:class:`renderer.scene.BoardScene`), with a different sample pattern.

Speed
    Every parameter and the window placement are opaque Dr.Jit values, so one
    kernel per (parameter, window size, spp) is compiled and reused for every
    view, camera and seed. The scene is loaded once per (image size, target,
    lighting, render settings) and cached.

Lighting: ``emissive`` (radiance x reflectance) and ``uniform`` (a diffuse board
under a constant environment: the same value in expectation) are supported;
``area`` is refused (its smooth fall-off is not modelled here).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from renderer.llvm import mitsuba_llvm
from scenes import lenses
from scenes.camera import Camera
from scenes.errors import InputError

mi = mitsuba_llvm()
import drjit as dr  # noqa: E402

from renderer import sensor as bc_sensor  # noqa: E402
from renderer.scene import BoardScene, SceneError, board_texture, check_pose  # noqa: E402

#: The intrinsics of a brown_conrady camera; any camera's are its lens's ``param_names`` (:func:`all_params`).
INTRINSIC_PARAMS = lenses.LENSES[lenses.DEFAULT].param_names
POSE_PARAMS = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")
ALL_PARAMS = INTRINSIC_PARAMS + POSE_PARAMS


def all_params(camera: Camera) -> tuple[str, ...]:
    """The Jacobian's parameters of ``camera``: its lens's ``param_names`` (:data:`scenes.lenses.LENSES`), the pose."""
    return tuple(camera.param_names) + POSE_PARAMS

#: Lighting presets the Jacobian supports.
JACOBIAN_PRESETS = ("emissive", "uniform")


class JacobianError(InputError):
    """A request the Jacobian renderer cannot serve; the message says which setting."""


@dataclasses.dataclass
class ViewJacobian:
    """The noise-free render of one view's window and its derivatives.

    Attributes
    ----------
    image : (H_w, W_w) float64 ndarray
        Linear render (radiance; the value before the sensor model).
    jacobian : (H_w, W_w, P) float64 ndarray
        ``d image / d names[k]`` in the parameters' own units.
    names : tuple of str
        The P parameter names, in column order.
    window : (u0, v0, u1, v1)
        Pixel index box rendered, end exclusive (``image[r, c]`` is pixel ``(u0 + c, v0 + r)``).
    coverage : (H_w, W_w) float64 ndarray
        Fraction of each pixel's samples whose ray meets the board (1: fully on the board).
    """

    image: np.ndarray
    jacobian: np.ndarray
    names: tuple
    window: tuple
    coverage: np.ndarray | None = None

    def column(self, name: str) -> np.ndarray:
        """``(H_w, W_w)``: the derivative w.r.t. ``name``."""
        return self.jacobian[..., self.names.index(name)]


# ------------------------------------------------------------------ the scene
class _Context:
    """A loaded scene plus the opaque values that place the window and the pose."""

    def __init__(self, camera: Camera, target, lighting, render):
        preset = str(lighting.preset)
        if preset not in JACOBIAN_PRESETS:
            raise JacobianError(
                f"lighting.preset {preset!r}: image Jacobians support {', '.join(JACOBIAN_PRESETS)} only"
            )
        if getattr(target, "model", "exact") != "bilinear":
            # still works (zero derivative inside squares): callers decide; see module docstring
            pass
        self.preset = preset
        self.radiance = float(lighting.radiance)
        # the two values a sample takes off the ramps (float32, as the texture returns them)
        # Both presets' expected radiance is the reflectance times lighting.radiance (emissive:
        # by definition; uniform: a diffuse board under a constant environment, unoccluded).
        levels = (float(target.dark) * self.radiance, float(target.light) * self.radiance)
        self.texture = mi.load_dict(board_texture(target, levels))
        self.levels = tuple(float(np.float32(v)) for v in levels)
        self.board = BoardScene(camera, target, lighting, render)
        self.scene = self.board.scene
        self.params = self.board.params
        self.sensor = self.scene.sensors()[0]
        self.camera = camera
        self.thin_lens = bool(self.sensor.thin_lens)

    def set_camera(self, camera: Camera) -> None:
        if camera == self.camera:
            return
        if camera.image_size != self.camera.image_size:
            raise JacobianError("internal: camera image size changed within a context")
        for name in ("fx", "fy", "cx", "cy", "skew"):
            self.params[f"sensor.{name}"] = float(getattr(camera, name))
        for name, value in zip(camera.lens.coeff_names, camera.dist):
            self.params[f"sensor.{name}"] = float(value)
        self.params.update()
        self.camera = camera


_CONTEXTS: dict = {}
_MAX_CONTEXTS = 4


def _context(camera: Camera, target, lighting, render) -> _Context:
    key = (camera.image_size, camera.model, target, lighting.preset, float(lighting.radiance), int(render.spp), str(render.sampler),
           float(getattr(render, "aperture_radius_m", 0.0) or 0.0), float(getattr(render, "focus_distance_m", 0.5)))
    ctx = _CONTEXTS.get(key)
    if ctx is None:
        if len(_CONTEXTS) >= _MAX_CONTEXTS:
            _CONTEXTS.pop(next(iter(_CONTEXTS)))
        ctx = _CONTEXTS[key] = _Context(camera, target, lighting, render)
    ctx.set_camera(camera)
    return ctx


# ------------------------------------------------------------------- helpers
def rodrigues_dr(rx, ry, rz):
    """Rotation matrix (3 x 3 nested list of Float) of a Rodrigues vector, in Dr.Jit (differentiable).

    ``R = I + a [r]x + b [r]x^2`` with ``a = sin(t) / t``, ``b = (1 - cos t) / t^2``,
    ``t = |r|``; below ``t = 1e-4`` the series ``a = 1 - t^2/6``, ``b = 1/2 - t^2/24``.
    """
    t2 = rx * rx + ry * ry + rz * rz
    t = dr.sqrt(t2)
    small = t2 < 1e-8
    safe_t = dr.select(small, 1.0, t)
    a = dr.select(small, 1.0 - t2 / 6.0, dr.sin(safe_t) / safe_t)
    b = dr.select(small, 0.5 - t2 / 24.0, (1.0 - dr.cos(safe_t)) / (safe_t * safe_t))
    K = [[0.0, -rz, ry], [rz, 0.0, -rx], [-ry, rx, 0.0]]
    K2 = [[sum(K[i][k] * K[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return [[(1.0 if i == j else 0.0) + a * K[i][j] + b * K2[i][j] for j in range(3)] for i in range(3)]


def _window(camera: Camera, window) -> tuple[int, int, int, int]:
    w, h = camera.image_size
    if window is None:
        return (0, 0, w, h)
    try:
        u0, v0, u1, v1 = (int(x) for x in window)
    except (TypeError, ValueError):
        raise JacobianError(f"window must be (u0, v0, u1, v1) pixel indices, got {window!r}") from None
    if not (0 <= u0 < u1 <= w and 0 <= v0 < v1 <= h):
        raise JacobianError(f"window {window!r} is empty or outside the {w}x{h} image")
    return (u0, v0, u1, v1)


def _opaque(value, cls=None):
    cls = cls or mi.Float
    v = cls(value)
    dr.make_opaque(v)
    return v


#: Rounds of the TEA hash that draws the jitter of every sample (:func:`_jitter`): with 8, the mean
#: jitter of a pixel's 256 samples has the spread of independent uniforms (0.018 of a cell); with 4 it
#: is 0.060 (tests/test_jacobian.py::test_sample_jitter_is_independent).
TEA_ROUNDS = 8


def _jitter(gidx, j, seed_o, spp: int, sampler: str):
    """Position in the pixel, ``(xi_x, xi_y)`` in [0, 1)^2, of sample ``j`` of a pixel (window-wide index ``gidx``).

    ``stratified``: the pixel is cut into ``sqrt(spp)^2`` cells, sample ``j`` is
    uniform in cell ``j`` (row-major); ``multijitter``: the same with a
    ``ceil(sqrt(spp))``-wide grid. The uniforms come from the TEA hash of
    ``(gidx, seed)`` with :data:`TEA_ROUNDS` rounds: 4 rounds (Mitsuba's
    default) leave the jitters of a pixel's consecutive samples correlated, so
    the centroid of a pixel's samples wanders 3x further than independent
    jitter would, and a fixed-seed render is off like a random sub-pixel shift
    of every pixel.
    """
    side = math.isqrt(spp) if sampler == "stratified" else math.ceil(math.sqrt(spp))
    rows = side if sampler == "stratified" else math.ceil(spp / side)
    jy = j // side
    jx = j - jy * side
    r0, r1 = mi.sample_tea_32(gidx, seed_o, TEA_ROUNDS)
    scale = 2.0**-32
    return (mi.Float(jx) + mi.Float(r0) * scale) * (1.0 / side), (mi.Float(jy) + mi.Float(r1) * scale) * (1.0 / rows)


def _trace(ctx: _Context, window, spp: int, seed: int, sampler: str, pixels=None, per_sample: bool = False):
    """Per-pixel mean value, coverage and ramp-sample count (Dr.Jit, lazily) of the current sensor state.

    ``pixels`` (UInt32 indices into the window, row-major) restricts the work to
    those pixels; every sample keeps the position it has in the whole window
    (its hash uses the window-wide sample index), so the pattern does not depend on it.
    """
    u0, v0, u1, v1 = window
    ww, hw = u1 - u0, v1 - v0
    n_pix = ww * hw if pixels is None else dr.width(pixels)
    n = n_pix * spp
    w, h = ctx.camera.image_size
    idx = dr.arange(mi.UInt32, n)
    slot = idx // spp
    j = idx - slot * spp
    pix = slot if pixels is None else dr.gather(mi.UInt32, pixels, slot)
    gidx = pix * spp + j
    ww_o = _opaque(ww, mi.UInt32)
    py = pix // ww_o
    px = pix - py * ww_o
    seed_o = _opaque(seed & 0xFFFFFFFF, mi.UInt32)
    xi_x, xi_y = _jitter(gidx, j, seed_o, spp, sampler)
    u0_o, v0_o = _opaque(float(u0)), _opaque(float(v0))
    s = (u0_o + mi.Float(px) + xi_x) * (1.0 / w)
    t = (v0_o + mi.Float(py) + xi_y) * (1.0 / h)
    if ctx.thin_lens:
        a0, a1 = mi.sample_tea_32(gidx, seed_o ^ 0x9E3779B9, TEA_ROUNDS)
        aperture = mi.Point2f(mi.Float(a0) * 2.0**-32, mi.Float(a1) * 2.0**-32)
    else:
        aperture = mi.Point2f(0.5, 0.5)
    ray, weight = ctx.sensor.sample_ray(0.0, 0.5, mi.Point2f(s, t), aperture)
    si = ctx.scene.ray_intersect(ray)
    hit = si.is_valid()
    # The board's texture evaluated directly (not through the emitter / BSDF virtual call:
    # that avoids a dispatch and keeps the AD graph re-traversable, see _edge_gradients).
    value = ctx.texture.eval_1(si, hit)
    wgt = weight[0]
    ok = hit & (wgt > 0)
    # a sample off the two texel values lies on a ramp: its value moves with the parameters
    plain = dr.detach(value)
    ramp = ok & (plain != ctx.levels[0]) & (plain != ctx.levels[1])
    value = dr.select(hit, value * wgt, 0.0)
    if per_sample:
        return value, slot
    inv = 1.0 / spp
    return (dr.block_sum(value, spp) * inv, dr.block_sum(dr.select(ok, 1.0, 0.0), spp) * inv,
            dr.block_sum(dr.select(ramp, 1.0, 0.0), spp))


def _pose_c2w(rvec, tvec_m, grad_indices=()):
    """OpenCV camera-to-world ``[R^T, -R^T t]`` (3 x 4 nested Float) and the grad-enabled coordinates.

    The six pose coordinates ``(rvec, tvec_m)`` are opaque Floats; those at
    ``grad_indices`` are grad-enabled and returned in that order.
    """
    coords = [_opaque(float(c)) for c in list(rvec) + list(tvec_m)]
    leaves = []
    for i in grad_indices:
        dr.enable_grad(coords[i])
        leaves.append(coords[i])
    r, tv = coords[:3], coords[3:]
    R = rodrigues_dr(*r)
    c2w = [[R[j][i] for j in range(3)] + [-(R[0][i] * tv[0] + R[1][i] * tv[1] + R[2][i] * tv[2])] for i in range(3)]
    return c2w, leaves


def check_params(params, camera: Camera) -> tuple[str, ...]:
    names = tuple(params)
    known = all_params(camera)
    bad = [p for p in names if p not in known]
    if bad:
        raise JacobianError(f"unknown Jacobian parameter(s) {bad} of a {camera.model} camera; known: {', '.join(known)}")
    if len(set(names)) != len(names):
        raise JacobianError(f"Jacobian parameters repeated: {list(names)}")
    return names


def _prepare(camera, target, rvec, tvec_m, render, lighting, window):
    check_pose(rvec, tvec_m)
    ctx = _context(camera, target, lighting, render)
    ctx.board.set_pose(rvec, tvec_m)
    return ctx, _window(camera, window)


# ------------------------------------------------------------------------ API
def render_view_linear(camera: Camera, target, rvec, tvec_m, *, render, lighting, window=None, seed: int = 0) -> np.ndarray:
    """The noise-free linear render of one view (primal only, fast).

    Parameters
    ----------
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard
        Its ``model`` decides the board (use ``"bilinear"`` for derivatives).
    rvec, tvec_m : (3,) array-like
        Board-to-camera pose, radians and metres.
    render : scenes.spec.RenderSpec
        ``spp``, ``sampler``, thin lens.
    lighting : scenes.spec.LightingSpec
    window : (u0, v0, u1, v1) or None
        Pixel index box, end exclusive; None is the whole image.
    seed : int
        Sample pattern.

    Returns
    -------
    (H_w, W_w) float64 ndarray
    """
    ctx, win = _prepare(camera, target, rvec, tvec_m, render, lighting, window)
    value = _trace(ctx, win, int(render.spp), int(seed), str(render.sampler))[0]
    u0, v0, u1, v1 = win
    return np.array(value, dtype=np.float64).reshape(v1 - v0, u1 - u0)


def render_view_jacobian(camera: Camera, target, rvec, tvec_m, *, render, lighting,
                         params=None, window=None, seed: int = 0) -> ViewJacobian:
    """The noise-free render of one view and its Jacobian w.r.t. ``params``, by forward-mode AD.

    Parameters
    ----------
    camera, target, rvec, tvec_m, render, lighting, window, seed
        As for :func:`render_view_linear`.
    params : sequence of str, optional
        Names from :func:`all_params` of the camera (its lens's intrinsics, the pose); default all.

    Returns
    -------
    ViewJacobian
    """
    names = check_params(all_params(camera) if params is None else params, camera)
    ctx, win = _prepare(camera, target, rvec, tvec_m, render, lighting, window)
    spp, sampler = int(render.spp), str(render.sampler)
    u0, v0, u1, v1 = win
    shape = (v1 - v0, u1 - u0)
    value, covered, ramps = _trace(ctx, win, spp, int(seed), sampler)
    dr.eval(value, covered, ramps)
    image = np.array(value, dtype=np.float64).reshape(shape)
    coverage = np.array(covered, dtype=np.float64).reshape(shape)
    # Only pixels with a sample on a ramp have a non-zero derivative (every other sample's
    # value is a texel value, constant in the parameters): the AD passes trace those alone.
    edge = np.flatnonzero(np.array(ramps) > 0).astype(np.uint32)
    jac = np.zeros((shape[0] * shape[1], len(names)))
    if len(edge):
        for k, grad in enumerate(_edge_gradients(ctx, names, rvec, tvec_m, win, spp, int(seed), sampler,
                                                 mi.UInt32(edge))):
            jac[edge, k] = grad
    return ViewJacobian(image=image, jacobian=jac.reshape(shape + (len(names),)), names=names, window=win,
                        coverage=coverage)


def _edge_gradients(ctx: _Context, names, rvec, tvec_m, win, spp, seed, sampler, pixels):
    """``[d value / d name for name in names]`` (numpy, one per name) over ``pixels``, in one kernel.

    One trace per parameter, with only that parameter's leaf grad-enabled and one
    forward traversal each; the tangents are kept lazy (scatter-added into the
    pixels) and evaluated together. Dr.Jit's value numbering merges the traces'
    identical primal operations, so the fused kernel computes the shared primal
    once beside the tangents. (A single trace traversed once per leaf would be
    the same, but re-traversing the graph crashes drjit 1.5 here.)
    """
    sensor = ctx.sensor
    saved_pose = sensor.c2w_opencv
    n_pix = dr.width(pixels)
    sums = []
    for name in names:
        intrinsic = name not in POSE_PARAMS
        if intrinsic:
            orig = getattr(sensor, name)
            leaf = mi.Float(orig)
            dr.enable_grad(leaf)
            setattr(sensor, name, leaf)
        else:
            c2w, (leaf,) = _pose_c2w(rvec, tvec_m, [POSE_PARAMS.index(name)])
            sensor.attach_pose_grad(c2w)
        try:
            value, slot = _trace(ctx, win, spp, seed, sampler, pixels, per_sample=True)
            dr.forward_from(leaf)
            total = dr.zeros(mi.Float, n_pix)
            dr.scatter_reduce(dr.ReduceOp.Add, total, dr.grad(value), slot)
            sums.append(total)
        finally:
            if intrinsic:
                setattr(sensor, name, orig)
            else:
                sensor.c2w_opencv = saved_pose
    dr.eval(*sums)
    return [np.array(g, dtype=np.float64) / spp for g in sums]


# ------------------------------------------------------- finite differences
def apply_step(camera: Camera, rvec, tvec_m, name: str, delta: float):
    """``(camera, rvec, tvec_m)`` with parameter ``name`` moved by ``delta`` (its own units).

    For tests and benchmarks that compare :func:`render_view_jacobian` with
    finite differences of :func:`render_view_linear`.
    """
    rvec = np.array(rvec, dtype=float).reshape(3)
    tvec_m = np.array(tvec_m, dtype=float).reshape(3)
    coeffs = camera.lens.coeff_names
    if name in coeffs:
        dist = list(camera.dist)
        dist[coeffs.index(name)] += delta
        return dataclasses.replace(camera, dist=tuple(dist)), rvec, tvec_m
    if name in camera.param_names:
        return dataclasses.replace(camera, **{name: getattr(camera, name) + delta}), rvec, tvec_m
    i = POSE_PARAMS.index(name)
    if i < 3:
        rvec[i] += delta
    else:
        tvec_m[i - 3] += delta
    return camera, rvec, tvec_m


def fd_step(camera: Camera, target, rvec, tvec_m, name: str, motion_px: float = 0.005) -> float:
    """A finite-difference step for ``name`` that moves the board's image by at most ``motion_px``.

    The motion is measured on a grid over the whole board (squares and border,
    4 points per square side). The render is piecewise smooth (the bilinear
    texture has kinks one texel apart), so the central difference's truncation
    error grows like the fraction of samples whose hit point crosses a kink,
    ``~ motion / texel`` (measured: ~1 % at 0.005 px with 1.5 px texels, ~2 % at
    0.02 px); float32 round-off of the ray (~1e-5 px) bounds it from below.
    """
    from scenes.camera import project

    x0, y0, x1, y1 = target.outline_m()
    n = max(2, int(round(4 * (x1 - x0) / target.square_m)))
    m = max(2, int(round(4 * (y1 - y0) / target.square_m)))
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, m))
    obj = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    base = project(obj, np.asarray(rvec, float), np.asarray(tvec_m, float), camera)
    probe = {"p1": 1e-5, "p2": 1e-5}.get(name, 1e-4 if name in camera.param_names else 1e-6)
    c, r, t = apply_step(camera, rvec, tvec_m, name, probe)
    moved = np.max(np.linalg.norm(project(obj, r, t, c) - base, axis=1)) / probe
    if not moved > 0:
        raise JacobianError(f"parameter {name} does not move the board's image in this view")
    return motion_px / moved
