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
tvec_z_m, black, white)`` (:data:`VIEW_PARAMS`); the shared ones are the free
intrinsics of the model flags (:class:`calib.zhang.problem.ParameterMap`).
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
from calib.photometric.coverage import sharp_board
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
    """

    name: str
    window: tuple
    mask: np.ndarray
    observed: np.ndarray
    quant_var: np.ndarray
    seed: int


class ViewModel:
    """Renders of one view's model at given parameters (a thin layer over :mod:`renderer.jacobian`)."""

    def __init__(self, data: ViewData, target, settings: RenderSettings, image_size):
        self.data = data
        self.target = target
        self.settings = settings
        self.image_size = tuple(image_size)

    def _sharp(self, full, pose, names):
        """The sharp board's ``R`` (H_w, W_w) and ``dR/d names`` (H_w, W_w, P), analytic (:mod:`calib.photometric.coverage`)."""
        cam = camera_from_full(self.image_size, full)
        levels = (float(self.target.dark), float(self.target.light))  # emissive at unit radiance, as the renders
        image, jac, _ = sharp_board(cam, self.target, pose[:3], pose[3:6], levels=levels, window=self.data.window,
                                    params=names)
        return image, jac

    def render(self, full: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(N,) render ``R`` at the masked pixels."""
        from renderer.jacobian import render_view_linear  # noqa: PLC0415 (measured cost: Mitsuba and drjit load, ~0.4 s and LLVM)

        if self.target.model == "exact":
            return self._sharp(full, pose, ())[0][self.data.mask]
        cam = camera_from_full(self.image_size, full)
        img = render_view_linear(cam, self.target, pose[:3], pose[3:6], render=self.settings.render,
                                 lighting=self.settings.lighting, window=self.data.window, seed=self.data.seed)
        return np.asarray(img, np.float64)[self.data.mask]

    def render_jacobian(self, full: np.ndarray, pose: np.ndarray, intrinsic_rows):
        """``R`` (N,) and ``dR/d(intrinsics[rows], pose)`` (N, len(rows) + 6) at the masked pixels."""
        from renderer.jacobian import render_view_jacobian, render_view_linear  # noqa: PLC0415 (measured cost: Mitsuba and drjit load, ~0.4 s and LLVM)

        cam = camera_from_full(self.image_size, full)
        names = tuple(INTRINSIC_PARAMS[i] for i in intrinsic_rows) + POSE_PARAMS
        if self.target.model == "exact":
            R, J = self._sharp(full, pose, names)
            return R[self.data.mask], J[self.data.mask]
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
        return R[m], J[m]


def predict(R: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """``black + (white - black) R``."""
    black, white = float(levels[0]), float(levels[1])
    return black + (white - black) * R


def fit_levels(R: np.ndarray, observed: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares ``(black, white)`` of ``observed ~ black + (white - black) R``.

    Raises
    ------
    PhotometricError
        When the render has no contrast over the pixels (no edge and no two colours seen).
    """
    w = np.ones_like(R) if weights is None else weights
    A = np.stack([1.0 - R, R], axis=1) * np.sqrt(w)[:, None]
    if np.ptp(R) < 1e-6:
        raise PhotometricError("the board's squares show no contrast in this view's window")
    return np.linalg.lstsq(A, observed * np.sqrt(w), rcond=None)[0]
