"""The photometric forward model of one view and its Jacobian.

Predicted linear intensity of pixel ``i`` of view ``v``::

    y_i = black_v + (white_v - black_v) * R_i(g, pose_v)

``R`` is the noise-free render of the board (:mod:`renderer.jacobian`: the
board's reflectance pattern, emissive, unit radiance, the band-limited
``bilinear`` board model, so that it is differentiable; or, for a target
whose ``model`` is ``exact``, the sharp board integrated over each pixel's
area with its analytic Jacobian, :mod:`calib.photometric.coverage`), ``black`` and
``white`` are the view's photometric nuisances: the intensity the image
would have where the render is 0 and where it is 1 (exposure, gain and
offset of that shot together). Their derivatives are analytic,
``dy/dblack = 1 - R``, ``dy/dwhite = R``; those of the intrinsics and the
pose are ``(white - black) dR/dtheta`` from the renderer's AD.

A view's parameters are ``p_v = (rvec_x, rvec_y, rvec_z, tvec_x_m, tvec_y_m,
tvec_z_m, black, white)`` (:data:`VIEW_PARAMS`), laid out by :class:`ViewLayout`, which
may add two nuisances:

- ``levels = "affine"``: ``black`` and ``white`` are planar fields over the image,
  ``black(u, v) = b_0 + b_u xi + b_v eta`` (and ``white`` alike), ``xi = (u - (w - 1) / 2) / (w / 2)``,
  ``eta = (v - (h - 1) / 2) / (h / 2)`` (fixed image coordinates, so the
  parameters keep their meaning when the window moves): the lighting's falloff
  and the lens's vignetting across the board, which a photograph has and a
  constant pair cannot follow (:func:`level_basis`);
- ``tone``: the view's tone curve to second or third order, ``y = black + (white - black) T(R)``
  with ``T(R) = R + kappa_1 R (1 - R) + kappa_2 R (1 - R) (2 R - 1)`` (:func:`tone_curve`):
  a photograph's codes are not sRGB (the decoding of :mod:`calib.detection.linear_images`)
  but the camera's own response, often adapted frame by frame, and over one view's range
  of radiance, black to white, any smooth response is this polynomial to its order. ``T``
  keeps 0 and 1 (the levels keep their meaning) and must rise where the edges are
  (:func:`tone_rises`). Its terms are 0 at the plateaus and even about an edge, so
  they take little from the edges' positions;
- ``psf``: the variance ``sigma^2`` (pixels^2) of the view's Gaussian PSF (sharp
  board only, :func:`calib.photometric.coverage.sharp_board_psf`),
  ``dy/dsigma^2 = (white - black) dR/dsigma^2``. The variance, not ``log sigma``:
  its derivative is not 0 at sigma = 0, so on a sharp image it is fitted through
  0 (its estimate scatters around 0, down to the model's mild sharpening
  :data:`~calib.photometric.coverage.MIN_VAR_PX2`) instead of running to
  ``log sigma -> -inf`` with a vanishing Jacobian column, and no boundary biases
  it or, through it, the intrinsics.

The shared parameters are the free intrinsics of the model flags (:class:`calib.zhang.problem.ParameterMap`).
The model is rendered only over the view's window and evaluated only at the
pixels of its mask (:mod:`calib.photometric.region`). Every render of a view
uses the same sampler seed, so the cost is a deterministic function of the
parameters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.errors import PhotometricError
from calib.model import Supports
from calib.photometric.coverage import sharp_board, sharp_board_psf
from scenes.camera import Camera, CameraError
from scenes.conventions import PARAM_NAMES

#: The full intrinsic vector, in the renderer's and calib.zhang's order (the lens table's brown_conrady layout).
INTRINSIC_PARAMS = PARAM_NAMES
POSE_PARAMS = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")
LEVEL_PARAMS = ("black", "white")
VIEW_PARAMS = POSE_PARAMS + LEVEL_PARAMS


#: What the photometric fit estimates (the registry's check, before any detection): the brown_conrady lens only.
SUPPORTS = Supports(lens_why="its fit is written for the brown_conrady intrinsic vector (calib.photometric.model."
                             "INTRINSIC_PARAMS: fx fy cx cy skew k1 k2 p1 p2 k3) and its start, camera and result take "
                             "no other lens's coefficients; calibrate with --method zhang")

LEVEL_FIELDS = ("constant", "affine")


@dataclasses.dataclass(frozen=True)
class ViewLayout:
    """Where each of a view's parameters sits in its vector ``p_v``: pose, black, white, tone, PSF.

    Attributes
    ----------
    n_basis : int
        Terms of each level field: 1 (constant) or 3 (affine, :func:`level_basis`).
    psf : bool
        Whether the last entry is the variance ``sigma^2`` (pixels^2) of the view's PSF.
    n_tone : int
        Terms of the view's tone curve after the levels: 0, 1 (``kappa_1``) or 2 (:func:`tone_curve`).
    """

    n_basis: int = 1
    psf: bool = False
    n_tone: int = 0

    @classmethod
    def of(cls, levels: str, psf: bool, n_tone: int = 0) -> "ViewLayout":
        if levels not in LEVEL_FIELDS:
            raise PhotometricError(f"photometric option levels must be one of {list(LEVEL_FIELDS)}, got {levels!r}")
        if n_tone not in (0, 1, 2):
            raise PhotometricError(f"a view's tone curve has 0, 1 or 2 terms, got {n_tone!r}")
        return cls(1 if levels == "constant" else 3, bool(psf), int(n_tone))

    @property
    def m(self) -> int:
        return 6 + 2 * self.n_basis + self.n_tone + int(self.psf)

    @property
    def black(self) -> slice:
        return slice(6, 6 + self.n_basis)

    @property
    def white(self) -> slice:
        return slice(6 + self.n_basis, 6 + 2 * self.n_basis)

    @property
    def levels(self) -> slice:
        return slice(6, 6 + 2 * self.n_basis)

    @property
    def tone(self) -> slice:
        return slice(6 + 2 * self.n_basis, 6 + 2 * self.n_basis + self.n_tone)

    @property
    def psf_index(self) -> int:
        return 6 + 2 * self.n_basis + self.n_tone

    def var_px2(self, p: np.ndarray) -> float:
        """The view's PSF variance, pixels^2 (0 without a PSF nuisance; may be slightly negative)."""
        return float(p[self.psf_index]) if self.psf else 0.0

    def sigma_px(self, p: np.ndarray) -> float:
        """The view's PSF sigma, pixels: ``sqrt(max(variance, 0))``."""
        return float(np.sqrt(max(self.var_px2(p), 0.0)))

    def initial(self, pose: np.ndarray, sigma0_px: float) -> np.ndarray:
        """A starting vector: the pose, levels (0, 1) (flat), the PSF at ``sigma0_px``."""
        p = np.zeros(self.m)
        p[:6] = pose
        p[self.white.start] = 1.0
        if self.psf:
            p[self.psf_index] = float(sigma0_px) ** 2
        return p


def level_basis(window, mask: np.ndarray, image_size, n_basis: int) -> np.ndarray:
    """(N, n_basis) basis of the level fields at the masked pixels: ``1`` or ``(1, xi, eta)`` (module docstring)."""
    u0, v0, u1, v1 = window
    vv, uu = np.mgrid[v0:v1, u0:u1]
    w, h = image_size
    cols = [np.ones(int(mask.sum()))]
    if n_basis == 3:
        cols += [(uu[mask] - 0.5 * (w - 1)) / (0.5 * w), (vv[mask] - 0.5 * (h - 1)) / (0.5 * h)]
    return np.stack(cols, axis=1)


def camera_from_full(image_size, full: np.ndarray) -> Camera:
    """A :class:`~scenes.camera.Camera` from the 10-vector of :data:`INTRINSIC_PARAMS` (CameraError if invalid)."""
    return Camera.from_vector(tuple(image_size), [float(x) for x in full])


@dataclasses.dataclass
class RenderSettings:
    """How the model is rendered.

    Attributes
    ----------
    render : scenes.spec.RenderSpec
        Sampler and spp of the residual's render (a pinhole: the model has no defocus).
    jacobian_render : scenes.spec.RenderSpec
        The same with the (lower) spp of the Jacobian's render.
    lighting : scenes.spec.LightingSpec
        ``emissive`` at unit radiance: the render is the reflectance pattern.
    """

    render: object
    jacobian_render: object
    lighting: object


@dataclasses.dataclass
class ViewData:
    """One view's observed pixels and where they are.

    Attributes
    ----------
    name : str
    window : (u0, v0, u1, v1)
    mask : (H_w, W_w) bool ndarray
        The pixels used (:func:`calib.photometric.region.board_mask`).
    observed : (N,) ndarray
        Linear intensities of the masked pixels (row-major order of the window).
    quant_var : (N,) ndarray
        Quantisation variance of those pixels, linear units^2.
    seed : int
        Sampler seed of this view's model renders.
    basis : (N, n_basis) ndarray
        The level fields' basis at the masked pixels (:func:`level_basis`).
    mask_sigma_px : float
        The PSF sigma the mask's margin allowed for (pixels; 0 without a PSF nuisance).
    board : scenes.target target or None
        The board the mask was made for: the target, or its outer squares as this view's image shows
        them (:mod:`calib.photometric.trim`).
    """

    name: str
    window: tuple
    mask: np.ndarray
    observed: np.ndarray
    quant_var: np.ndarray
    seed: int
    basis: np.ndarray
    mask_sigma_px: float = 0.0
    board: object = None


class ViewModel:
    """Renders of one view's model at given parameters (a thin layer over :mod:`renderer.jacobian`)."""

    def __init__(self, data: ViewData, target, settings: RenderSettings, image_size, layout: ViewLayout = ViewLayout(),
                 shape=None):
        self.data = data
        self.shape = shape  # the board as built (sharp board only; None: the design)
        self.target = target
        self.settings = settings
        self.image_size = tuple(image_size)
        self.layout = layout

    def _sharp(self, full, p, names, var_derivative: bool = True):
        """The sharp board's ``R`` (H_w, W_w), ``dR/d names`` (H_w, W_w, P) and ``dR/dsigma^2`` (or None), analytic.

        :mod:`calib.photometric.coverage`: without a PSF nuisance the pixel-area model, with one the same through
        the view's Gaussian PSF.
        """
        cam = camera_from_full(self.image_size, full)
        levels = (float(self.target.dark), float(self.target.light))  # emissive at unit radiance, as the renders
        if not self.layout.psf:
            image, jac, _ = sharp_board(cam, self.target, p[:3], p[3:6], levels=levels, window=self.data.window,
                                        params=names, shape=self.shape)
            return image, jac, None
        return sharp_board_psf(cam, self.target, p[:3], p[3:6], levels=levels, window=self.data.window,
                               var_px2=self.layout.var_px2(p), params=names, var_derivative=var_derivative,
                               shape=self.shape)

    def render(self, full: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(N,) render ``R`` at the masked pixels (``pose``: the view's vector, pose first)."""
        from renderer.jacobian import render_view_linear  # noqa: PLC0415 (measured cost: Mitsuba and drjit load, ~0.4 s and LLVM)

        if self.target.model == "exact":
            return self._sharp(full, pose, (), var_derivative=False)[0][self.data.mask]
        cam = camera_from_full(self.image_size, full)
        img = render_view_linear(cam, self.target, pose[:3], pose[3:6], render=self.settings.render,
                                 lighting=self.settings.lighting, window=self.data.window, seed=self.data.seed)
        return np.asarray(img, np.float64)[self.data.mask]

    def render_jacobian(self, full: np.ndarray, pose: np.ndarray, intrinsic_rows):
        """``R`` (N,), ``dR/d(intrinsics[rows], pose)`` (N, len(rows) + 6) and ``dR/dsigma^2`` (N,) or None, masked."""
        from renderer.jacobian import render_view_jacobian, render_view_linear  # noqa: PLC0415 (measured cost: Mitsuba and drjit load, ~0.4 s and LLVM)

        cam = camera_from_full(self.image_size, full)
        names = tuple(INTRINSIC_PARAMS[i] for i in intrinsic_rows) + POSE_PARAMS
        if self.target.model == "exact":
            R, J, dsig = self._sharp(full, pose, names)
            m = self.data.mask
            return R[m], J[m], (None if dsig is None else dsig[m])
        vj = render_view_jacobian(cam, self.target, pose[:3], pose[3:6], render=self.settings.jacobian_render,
                                  lighting=self.settings.lighting, params=names, window=self.data.window,
                                  seed=self.data.seed)
        if tuple(vj.names) != names:
            order = [list(vj.names).index(n) for n in names]
            J = np.asarray(vj.jacobian, np.float64)[..., order]
        else:
            J = np.asarray(vj.jacobian, np.float64)
        if self.settings.jacobian_render.spp == self.settings.render.spp:
            R = np.asarray(vj.image, np.float64)
        else:
            R = np.asarray(render_view_linear(cam, self.target, pose[:3], pose[3:6], render=self.settings.render,
                                              lighting=self.settings.lighting, window=self.data.window,
                                              seed=self.data.seed), np.float64)
        m = self.data.mask
        return R[m], J[m], None


def tone_terms(R: np.ndarray, n_tone: int) -> np.ndarray:
    """(N, n_tone) the tone curve's terms at ``R``: ``R (1 - R)``, then ``R (1 - R) (2 R - 1)``."""
    q = R * (1.0 - R)
    return np.stack([q, q * (2.0 * R - 1.0)][:n_tone], axis=1) if n_tone else np.zeros((len(R), 0))


def tone_curve(R: np.ndarray, tone=()) -> tuple[np.ndarray, np.ndarray]:
    """``T(R) = R + sum_k kappa_k t_k(R)`` and ``dT/dR`` (:func:`tone_terms`; no terms: ``R`` and 1)."""
    tone = np.asarray(tone, float)
    if not len(tone):
        return R, np.ones_like(R)
    T = R + tone_terms(R, len(tone)) @ tone
    dT = 1.0 + tone[0] * (1.0 - 2.0 * R)
    if len(tone) > 1:
        dT = dT + tone[1] * (6.0 * R * (1.0 - R) - 1.0)
    return T, dT


#: The range of ``R`` over which a view's tone curve must rise (:func:`tone_rises`): the middle half of
#: an edge, where it is one. Beyond it the slope is left free: a camera's knee towards saturation
#: flattens the response at the white plateau, which the cubic follows by turning over just before
#: ``R = 1`` (OpenCV's left webcam, views left08 and left12: by 6e-4 of the contrast, at ``R`` 0.96).
TONE_RISE_RANGE = (0.25, 0.75)


def tone_rises(tone) -> bool:
    """Whether ``T`` rises over :data:`TONE_RISE_RANGE`: ``dT/dR > 0`` at its ends and, with two terms, at its vertex.

    ``dT/dR = 1 + kappa_1 (1 - 2 R) + kappa_2 (6 R (1 - R) - 1)`` is linear in ``R``, or a parabola
    whose least value on an interval is at an end or at its vertex ``1/2 - kappa_1 / (6 kappa_2)``.
    """
    tone = np.asarray(tone, float)
    if not len(tone):
        return True
    lo, hi = TONE_RISE_RANGE
    R = [lo, hi]
    if len(tone) > 1 and tone[1] != 0.0:
        R.append(float(np.clip(0.5 - tone[0] / (6.0 * tone[1]), lo, hi)))
    return bool(np.all(tone_curve(np.array(R), tone)[1] > 0.0))


def level_fields(levels: np.ndarray, basis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(black, white)`` at the pixels: (N,) each, or scalars without a basis (constant levels)."""
    levels = np.asarray(levels, float)
    k = len(levels) // 2
    if basis is None:
        return float(levels[0]), float(levels[1])
    return basis @ levels[:k], basis @ levels[k:]


def predict(R: np.ndarray, levels: np.ndarray, basis: np.ndarray | None = None, tone=()) -> np.ndarray:
    """``black + (white - black) T(R)`` (the level fields at the pixels with a ``basis``, :func:`level_basis`;
    ``T`` the view's tone curve, :func:`tone_curve`, the identity without terms)."""
    black, white = level_fields(levels, basis)
    return black + (white - black) * tone_curve(R, tone)[0]


def level_jacobian(R: np.ndarray, basis: np.ndarray, tone=()) -> np.ndarray:
    """(N, 2 n_basis): ``d y / d (black terms, white terms)`` = ``(basis (1 - T), basis T)``, ``T = T(R)``."""
    T = tone_curve(R, tone)[0]
    return np.concatenate([basis * (1.0 - T)[:, None], basis * T[:, None]], axis=1)


def tone_jacobian(R: np.ndarray, levels: np.ndarray, basis: np.ndarray | None, n_tone: int) -> np.ndarray:
    """(N, n_tone): ``d y / d kappa`` = ``(white - black) t_k(R)`` (:func:`tone_terms`)."""
    black, white = level_fields(levels, basis)
    return np.reshape(white - black, (-1, 1)) * tone_terms(R, n_tone)


def fit_levels(R: np.ndarray, observed: np.ndarray, weights: np.ndarray | None = None,
               basis: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares levels of ``observed ~ black + (white - black) R``: ``(black, white)``, or the fields' terms.

    Raises
    ------
    PhotometricError
        When the render has no contrast over the pixels (no edge and no two colours seen).
    """
    w = np.ones_like(R) if weights is None else weights
    A = level_jacobian(R, np.ones((len(R), 1)) if basis is None else basis) * np.sqrt(w)[:, None]
    if np.ptp(R) < 1e-6:
        raise PhotometricError("the board's squares show no contrast in this view's window")
    return np.linalg.lstsq(A, observed * np.sqrt(w), rcond=None)[0]
