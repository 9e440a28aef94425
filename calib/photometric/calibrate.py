"""``calibrate_photometric``: fit the camera to the pixels, starting from Zhang on detected corners.

The chain (each stage one module):

1. initial estimate: :func:`calib.zhang.calibrate` on the detected corners
   (OpenCV's SB detector, :mod:`calib.detection.detect`);
2. per view, the window around the board and the mask of pixels whose
   appearance the squares fix (:mod:`calib.photometric.region`), inside the
   outer squares as the images show them (a board trimmed through its outer
   squares, :mod:`calib.photometric.trim`), the observed linear intensities
   there (:mod:`calib.detection.linear_images`);
3. per view, the photometric nuisances ``black``, ``white`` (constants, or
   planar fields with ``levels = "affine"``) by linear least squares on the
   initial render (:mod:`calib.photometric.model`), the tone curve's terms
   for images of unknown encoding, and, for the sharp board, the PSF's
   variance ``sigma^2`` (started at ``psf_sigma0_px``);
4. the weights ``1 / var(y)`` (:mod:`calib.detection.pixel_variance`): the
   dataset's sensor model when its spec is known, else given, else fitted to
   the residuals of a first, unweighted pass; with ``whiten = "ar"``, also a
   whitening filter of the pixels' correlated noise, fitted to the same
   residuals, through which the later passes fit (generalised least squares,
   :mod:`calib.photometric.whiten`);
5. Levenberg-Marquardt over the free intrinsics, every pose and every view's
   nuisances with the Schur complement over the views
   (:mod:`calib.photometric.lm`), in passes: the next with the weights and
   the mask recomputed at the last pass's estimate (when the noise model was
   fitted, when the board left its mask, or when the fitted PSF reaches
   differently than the mask allowed for; :func:`_fit_stages`);
6. standard deviations from the normal equations of the last pass
   (residuals in units of their standard deviation, so ``(J^T W J)^-1``
   itself, not rescaled: with the sensor model this is the inverse Fisher
   information, comparable with the Cramér-Rao bound of :mod:`calib.uncertainty.bound`);
7. on a user's photographs of a chessboard (``pixels = "auto"``), stages 2-6 again on
   the inner corners' discs alone, started at that fit, and the corners' fit kept when
   the all-pixel estimate lies outside its confidence region (:mod:`calib.photometric.edge_test`).

It reads only the images and the target's geometry (and, for a dataset
folder, the sensor section of its spec): never a ground truth.

The user's images of a board are taken to show the squares of ``target``
(dark where :mod:`scenes.target` says); the border around them and the
background are never used (:mod:`calib.photometric.region`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
import warnings
import zlib

import numpy as np

from calib.errors import DivergenceError, PhotometricError
from calib.detection.linear_images import read_linear
from calib.errors import PhotometricWarning  # noqa: F401 (defined with every error class)
from calib.model import Model
from calib.photometric import region
from calib.photometric.trim import OUTER_NAMES, TrimmedChessboard, measure_outer_widths_m, outer_widths_m
from calib.photometric.coverage import MIN_VAR_PX2
from calib.photometric.edge_test import edge_test
from calib.photometric.lm import Blocks, covariance, levenberg_marquardt
from calib.photometric.whiten import ViewFilter, Whitening, fit_whitening, residual_correlation
from calib.photometric.model import (INTRINSIC_PARAMS, SUPPORTS, RenderSettings, ViewData, ViewLayout, ViewModel,
                                     camera_from_full, fit_levels, level_basis, level_fields, level_jacobian, predict,
                                     tone_curve, tone_jacobian, tone_rises)
from calib.detection.pixel_variance import AffineVariance, fit_affine_variance, sensor_variance
from calib.covariance import ParameterCovariance
from calib.result import CalibrationResult
from calib.zhang import calibrate as zhang
from calib.zhang.problem import ParameterMap
from scenes.camera import CameraError, project
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Chessboard


@dataclasses.dataclass(frozen=True)
class PhotometricOptions:
    """Settings of the photometric calibrator.

    Attributes
    ----------
    spp : int
        Samples per pixel of the residual's render (a perfect square: stratified sampler).
        Every render of a view uses the same sample pattern, so its Monte-Carlo
        error is a fixed misfit that moves the estimate: measured on the
        ``photometric_efficiency`` views, by at most 0.15 of the bound's
        standard deviation at 256 spp and 0.04 at 1024 (residual renders are
        a small part of the cost: 1024 takes about 20 % longer than 256).
    jacobian_spp : int
        Samples per pixel of the Jacobian's render. Its error only slows the
        steps and widens the estimate's spread: with 16 spp the variance is
        1.008 times that with exact Jacobians (same measurement).
    coarse_spp, coarse_jacobian_spp : int
        The same for a first, coarse stage that brings the fit from the
        initial estimate (tens of standard deviations off) to within about
        one standard deviation, stopping at ``coarse_stop_decrease``; the
        fine stage then needs one or two steps. ``coarse_spp = 0`` skips it.
    slack_px : float
        How far the squares' outline may move from where the mask was made,
        pixels; part of the mask's margin (:mod:`calib.photometric.region`).
    max_iter : int
        Jacobians (differentiable renders of every view) per pass, at most.
    stop_decrease : float
        Stopping rule, chi-square units (:mod:`calib.photometric.lm`).
    min_pixels : int
        A view with fewer usable pixels is dropped.
    variance : AffineVariance or None
        The noise model; None: the spec's sensor model if known, else fitted.
    max_passes : int
        Passes at most: a pass ends when the fit converges, or when the board
        would move more than the pass's slack from where its mask was made (the
        mask and window are then made again at the current estimate, with
        twice the slack; a converged pass with a widened slack is followed by
        one at ``slack_px``: :func:`_fit_stages`).
    initial : CalibrationResult or None
        Start from this calibration (camera and poses of the same views)
        instead of Zhang's method on the corners.
    progress : bool
        A progress bar on stderr (one tick per Jacobian: chi-square, step, damping, ETA).
    board : "bilinear" or "sharp"
        The board model. ``bilinear``: AD renders of the band-limited bilinear
        board (:mod:`renderer.jacobian`). ``sharp``: the board with sharp edges
        integrated over each pixel's area, its image and Jacobian analytic
        (:mod:`calib.photometric.coverage`, the one model shared with the bound
        of an exact-board dataset): no render, no sampling error, so ``spp``
        and the coarse stage do not apply.
    psf : bool
        With the sharp board: fit a Gaussian PSF per view, its variance
        ``sigma^2`` a nuisance of the view (:func:`calib.photometric.coverage.sharp_board_psf`,
        :class:`calib.photometric.model.ViewLayout` for why the variance),
        started at ``psf_sigma0_px``; the fitted sigmas are in
        ``stages["photometric"]["psf_sigma_px"]``, the variances (signed) and their
        standard deviations beside them. On a sharp image the variance goes to
        about 0, where the model is the pixel-area board itself. The bilinear
        board has no PSF nuisance (its texture is its own blur).
    psf_sigma0_px : float
        The PSF's starting sigma, pixels.
    psf_max_px : float
        A trial point with a larger sigma is refused (a blur that wide has no edge left to fit).
    levels : "constant" or "affine"
        The black and white levels of a view: constant, or planar fields over
        the image (:func:`calib.photometric.model.level_basis`: the lighting's
        falloff and vignetting of a photograph). Default ``affine``: on OpenCV's
        sample photographs two disjoint halves of the views agree to 0.367 px
        with it and 0.53 px with constant levels (chi-square/dof 1.12 and 1.44
        against 1.51 and 1.40; README). On the exact board's renders (an emissive board: no
        falloff) the 48-trial efficiency study gives the same reported
        standard deviations as the bound's (README).
    tone : "auto", "none", "quadratic" or "cubic"
        Each view's tone curve (:class:`calib.photometric.model.ViewLayout`): ``T(R)`` with one
        (quadratic) or two (cubic) terms fitted per view, or none. ``auto``: quadratic for
        images whose encoding is not known (a user's photographs: the camera's response,
        not the sRGB curve they are decoded with), none for a dataset's renders (its spec
        says they are sRGB). On OpenCV's left webcam the quadratic term alone takes the
        chi-square per degree of freedom from 1.91 to 1.11 at the fitted geometry, the
        cubic to 1.06, a sharpening halo term by 0.004 (README); fitted, the quadratic
        ends at 1.21 in 7 steps, the cubic at 1.20 without meeting the stopping rule in
        20 (its second term and the reweighting trade off in the two views near
        saturation), with the same intrinsics to 0.05 px. The fitted terms are in
        ``stages["photometric"]["tone"]``.
    whiten : "none" or "ar"
        Correlated pixel noise (:mod:`calib.photometric.whiten`). ``none``: the pixels are
        taken as independent, and the result's message says when their residuals are not
        (``stages["photometric"]["residual_correlation"]``). ``ar``: a 2-D autoregressive
        whitening filter is fitted to the weighted residuals (when the noise model is
        fitted, with it; else after the first converged pass) and the later passes fit
        by generalised least squares through it; the coefficients are in
        ``stages["photometric"]["whitening"]``. On OpenCV's webcams it whitens the
        residuals (0.76-0.82 between neighbours -> within 0.05 of 0) and widens the
        standard deviations by 1.6 times, but the halves of 8 splits agree no better
        (left 0.279 px against 0.239 without, right 0.166 against 0.162; README), and
        it takes 2.7 times as long (55 s against 21 s on the left webcam,
        ``benchmarks/perf/photometric.py --whiten ar``): so not the default.
    outer_squares : "measured" or "whole"
        A chessboard's outer squares: their widths measured in the images
        (:mod:`calib.photometric.trim`: a printed board trimmed through its
        outer squares, as OpenCV's sample webcam board is at both x ends to
        about half a square) and the masks made inside them, or taken as
        whole squares. Measured again whenever the masks are made, at the
        current estimate; the widths are in ``stages["photometric"]["outer_squares_m"]``.
        On whole-square boards they are measured as whole and nothing changes.
    pixels : "auto", "all", "corners" or "edges"
        Which of the board's pixels the fit uses: all of them inside the squares; only those in a disc
        about each projected inner corner (a chessboard's; at the current estimate, whenever the masks
        are made), which carry what a corner detector sees; or only the others, the
        edges between the corners (a diagnosis: an error the images carry along the edges and not at the
        corners shows as a difference between the two fits). ``auto`` (the default): for a dataset's
        renders (its spec known, as ``tone = "auto"`` decides), all, the model drawing the board as the
        renderer did; for a user's photographs, all the pixels, then the corners' discs started there, and
        the corners' fit is kept when the all-pixel estimate lies outside its confidence region
        (:func:`calib.photometric.edge_test.edge_test`, a conservative form of Hausman's test, at level
        :data:`calib.photometric.edge_test.ALPHA`: an X-junction's centre is unmoved by what shifts the
        edges, ink spread, a tone curve acting on the blur, a PSF drawn wrong, edges that bend), else the
        all-pixel fit; ``stages["photometric"]["edge_test"]`` says which and why. On a board other than a
        chessboard, all. On OpenCV's webcams the test refutes the edges by chi-square 530-762 on 9
        degrees of freedom (README, "Corners or edges"). Correlated residuals make the test's chi-square
        larger than its nominal law (the standard deviations take the pixels as independent), so on
        photographs it errs towards the corners, the consistent one of the two.
    corner_radius_px : float or None
        The discs' radius, pixels (> 0), at most ``corner_radius_squares`` of the corner's spacing. Default 8
        (a quarter of the 35 px spacing of OpenCV's webcam board, for which it was chosen).
    corner_radius_squares : float or None
        The discs' radius at most this fraction of each corner's projected spacing (its mean image distance to
        its grid neighbours, :func:`calib.photometric.region.corner_spacing_px`), in (0, 0.5); None: no
        such cap. Default 0.25: a disc holds the X-junction and at most the first quarter of its four edges,
        clear of its neighbours' and of a trimmed outer square down to about 0.3 of a square wide, at any
        image scale (8 px alone is half a square at a 16 px spacing). The radius is in pixels first because
        on OpenCV's left webcam the discs grown with the squares (0.25 of the spacing alone, 6-11 px) take in
        more of the edges' error: the halves of two splits agree to 0.54 and 0.52 px against 0.37 and 0.41
        with 8 px (README, "Corners or edges"). At least one of the two is given.
    """

    spp: int = 1024
    jacobian_spp: int = 16
    coarse_spp: int = 16
    coarse_jacobian_spp: int = 4
    coarse_stop_decrease: float = 1.0
    slack_px: float = 1.0
    max_iter: int = 20
    stop_decrease: float = 1e-2
    min_pixels: int = 200
    variance: AffineVariance | None = None
    max_passes: int = 8
    initial: CalibrationResult | None = None
    progress: bool = False
    board: str = "bilinear"
    psf: bool = True
    psf_sigma0_px: float = 0.5
    psf_max_px: float = 10.0
    levels: str = "affine"
    tone: str = "auto"
    whiten: str = "none"
    outer_squares: str = "measured"
    pixels: str = "auto"
    corner_radius_px: float | None = 8.0
    corner_radius_squares: float | None = 0.25


def _render_settings(spp: int, jacobian_spp: int) -> RenderSettings:
    for name, n in (("spp", spp), ("jacobian_spp", jacobian_spp)):
        if not isinstance(n, int) or n < 1 or math.isqrt(n) ** 2 != n:
            raise PhotometricError(f"photometric option {name} must be a perfect square >= 1 (stratified sampler), got {n!r}")
    base = RenderSpec(sampler="stratified")
    render = dataclasses.replace(base, spp=spp, aperture_radius_m=0.0)
    jac = dataclasses.replace(base, spp=jacobian_spp, aperture_radius_m=0.0)
    return RenderSettings(render, jac, LightingSpec("emissive", 1.0))


BOARD_MODELS = ("bilinear", "sharp")


def _model_target(target, board: str = "bilinear"):
    """The board the model draws: the user's squares, as the bilinear board (AD renders) or the sharp one (analytic)."""
    if board not in BOARD_MODELS:
        raise PhotometricError(f"photometric option board must be one of {list(BOARD_MODELS)}, got {board!r}")
    return dataclasses.replace(target, model="bilinear" if board == "bilinear" else "exact")


#: A PSF's reach that changed by more than this, pixels, makes the mask again (:func:`_psf_reach_changed`).
PSF_REACH_MOVE_PX = 0.5

#: The widest slack a pass may get, in units of ``slack_px`` (:func:`_fit_stages`).
MAX_SLACK_FACTOR = 8.0

#: The unit-weights pass (before the noise model is fitted to its residuals) stops when a step would
#: lower its cost by at most this fraction (its chi-square has no unit to give ``stop_decrease`` a
#: meaning): it only brings the fit near the optimum and gives the residuals for the noise model. On
#: OpenCV's left webcam, the noise model fitted there and the one fitted after that pass had gone on
#: to converge by ``stop_decrease`` differ by 1.3 % in gain and 0.2 % in read variance.
UNIT_PASS_STOP = 1e-4

#: The unit-weights pass's slack, in units of ``slack_px``: it starts from corners (Zhang on SB's
#: squares' outline is off by 1-3 px in photographs), and with the standard slack its board leaves its
#: mask after a step or two, each time costing a new mask and a Jacobian. Its wider margin drops a few
#: pixels by the outline from that pass only: the noise model is fitted to the residuals on the masks
#: made again at ``slack_px`` (the pixels the weighted pass uses; on the wider ones, which leave out the
#: misfit by the outline, the fitted gain is 1.7 times smaller on OpenCV's left webcam).
UNIT_PASS_SLACK = 4.0

#: How far a PSF's blur reaches, in sigmas, for the mask's margin (the Gaussian's tail beyond: 0.1 %).
PSF_REACH_SIGMAS = 3.0


def _margin_px(camera, target, rvec, tvec, slack_px: float, sigma_px: float = 0.0) -> float:
    """The mask's margin: footprint + half a texel of the bilinear board (at its largest in this view) + slack.

    The sharp board has no texel: footprint + the PSF's reach (:data:`PSF_REACH_SIGMAS` sigmas) + slack.
    """
    if target.model == "exact":
        return region.FOOTPRINT_PX + PSF_REACH_SIGMAS * float(sigma_px) + float(slack_px)
    _, sq_max = region.square_size_px(camera, target, rvec, tvec)
    return region.FOOTPRINT_PX + 0.5 * sq_max / float(target.texels_per_square) + float(slack_px)


OUTER_SQUARES = ("measured", "whole")
#: PhotometricOptions.pixels: the board's pixels the fit uses.
PIXELS = ("auto", "all", "corners", "edges")

#: ``PhotometricOptions.tone`` and the terms of each view's tone curve it fits ("auto": :func:`_tone_terms`).
TONES = {"none": 0, "quadratic": 1, "cubic": 2}


def _tone_terms(tone: str, sensor) -> int:
    """The tone curve's terms per view: ``TONES[tone]``, or for "auto" none when the encoding is known (a dataset's spec), else quadratic."""
    if tone == "auto":
        return 0 if sensor is not None else TONES["quadratic"]
    if tone not in TONES:
        raise PhotometricError(f"photometric option tone must be one of {['auto', *TONES]}, got {tone!r}")
    return TONES[tone]


def _trimmed(target, image_y, camera, rvec, tvec, options):
    """The board with its outer squares as measured in one view's image at ``camera`` and its pose (``target`` when whole).

    Only a chessboard's are measured (``options.outer_squares``, :mod:`calib.photometric.trim`); per
    view, since a detector may put the board's origin at either end of a side from view to view.
    """
    if options.outer_squares != "measured" or not isinstance(target, Chessboard):
        return target
    w = measure_outer_widths_m([image_y], camera, target, [rvec], [tvec])
    return target if np.all(w == target.square_m) else TrimmedChessboard.of(target, w)


def _drawn(board, target):
    """The board a view's model draws: the sharp one trimmed as ``board`` (masks), the bilinear one whole (its renderer's)."""
    return board if target.model == "exact" else target


def _view_seed(name: str) -> int:
    return zlib.crc32(f"photometric/{name}".encode()) & 0x7FFFFFFF


def _prepare_view(name, image, camera, target, rvec, tvec, window, options, where, layout, sigma_px=0.0) -> ViewData:
    """Mask and observed pixels of one view in ``window`` (PhotometricError with the reason if unusable).

    The mask lies inside the outer squares as the image shows them (:func:`_trimmed`, ``ViewData.board``).
    """
    board = _trimmed(target, image.y, camera, rvec, tvec, options)
    margin = _margin_px(camera, board, rvec, tvec, options.slack_px, sigma_px)
    u0, v0, u1, v1 = window
    # a clipped pixel (saturated white, crushed black) bounds its intensity but does not measure it
    clipped = np.broadcast_to(image.clipped(), image.y.shape)[v0:v1, u0:u1]
    mask = region.board_mask(camera, board, rvec, tvec, window, margin) & ~clipped
    if options.pixels != "all":
        near = region.near_corners(camera, board, rvec, tvec, window, **_corner_radius(options))
        mask &= near if options.pixels == "corners" else ~near
    n = int(mask.sum())
    if n < options.min_pixels:
        raise PhotometricError(f"{where}: only {n} pixels lie inside the squares by the margin of {margin:.2f} px "
                               f"(at least {options.min_pixels} needed" + (f"; {int(clipped.sum())} clipped pixels left out"
                                                                            if clipped.any() else "") + ")")
    obs = image.y[v0:v1, u0:u1][mask]
    q = np.broadcast_to(image.quantisation_variance(), image.y.shape)[v0:v1, u0:u1][mask]
    basis = level_basis(window, mask, (image.y.shape[1], image.y.shape[0]), layout.n_basis)
    return ViewData(name, window, mask, np.ascontiguousarray(obs), np.ascontiguousarray(q, dtype=float), _view_seed(name),
                    basis, float(sigma_px), board)


class _Problem:
    """The views' models, the parameter map and the noise model of one pass: the callables of the LM loop.

    ``linearise`` renders every view's Jacobian at a point and keeps the
    renders, so ``reweight`` can rebuild the blocks with the weights of that
    point (``1 / (var(predicted y) + quantisation)``) without rendering again.
    """

    def __init__(self, models, pmap, image_size, noise, outlines0, slack_px, psf_max_px=np.inf,
                 whitening: Whitening | None = None):
        self.models = models
        self.whitening = whitening
        # per view, the whitening filter on its mask's pixels (None: the pixels taken as independent)
        self.filters = [ViewFilter(vm.data.mask, whitening) for vm in models] if whitening is not None else None
        self.layout = models[0].layout
        self.psf_max_px = psf_max_px
        self.pmap = pmap
        self.image_size = image_size
        self.noise = noise
        self.outlines0 = outlines0
        self.slack_px = slack_px
        sel = pmap.selection
        self.rows = list(sel) if sel is not None else list(range(10))
        self.map = None if sel is not None else pmap.A  # (10, n_g)
        self.sw = None  # per view (N_v,) 1 / sigma, set by weigh()
        self.moved_too_far = False  # set by valid(): the mask must be made again
        self._cache = None  # (g, P, [(R, JR)]) of the last linearisation

    def weigh(self, g, P, renders=None):
        """Weights from the predictions at ``(g, P)`` (rendering them unless given)."""
        full = self.pmap.full(g)
        sw = []
        for v, vm in enumerate(self.models):
            R = renders[v] if renders is not None else vm.render(full, P[v])
            y = self.predict(v, R, P[v])
            sw.append(1.0 / np.sqrt(self.noise(y) + vm.data.quant_var))
        self.sw = sw

    def valid(self, g, P):
        try:
            cam = camera_from_full(self.image_size, self.pmap.full(g))
        except CameraError as exc:
            return f"not a camera ({exc})"
        for vm, p, o0 in zip(self.models, P, self.outlines0):
            if not tone_rises(p[vm.layout.tone]):
                return f"view {vm.data.name!r}: a tone curve that does not rise (terms {np.round(p[vm.layout.tone], 3).tolist()})"
            var = vm.layout.var_px2(p)
            if not MIN_VAR_PX2 <= var <= self.psf_max_px ** 2:
                return (f"view {vm.data.name!r}: a PSF variance of {var:.3g} px^2 (outside [{MIN_VAR_PX2:g}, "
                        f"{self.psf_max_px ** 2:g}])")
            o = region.outline_px(cam, vm.data.board, p[:3], p[3:6])
            shift = float(np.max(np.linalg.norm(o - o0, axis=1))) if np.all(np.isfinite(o)) else np.inf
            if not shift <= self.slack_px:
                self.moved_too_far = bool(np.isfinite(shift))
                return f"view {vm.data.name!r}: the squares' outline moved {shift:.2f} px from where its mask was made (> {self.slack_px:g} px)"
        return None

    def predict(self, v, R, p):
        return predict(R, p[self.layout.levels], self.models[v].data.basis, p[self.layout.tone])

    def residual(self, v, R, p, whiten: bool = True):
        """The view's weighted residuals, whitened (at its filter's valid pixels) when the problem has a filter."""
        e = (self.models[v].data.observed - self.predict(v, R, p)) * self.sw[v]
        return self.filters[v].apply(e) if (whiten and self.filters is not None) else e

    def n_residuals(self) -> int:
        """Residuals the cost sums: every masked pixel, or the whitening filters' valid ones."""
        if self.filters is None:
            return int(sum(len(vm.data.observed) for vm in self.models))
        return int(sum(f.n for f in self.filters))

    def cost(self, g, P) -> float:
        full = self.pmap.full(g)
        F = 0.0
        for v, vm in enumerate(self.models):
            e = self.residual(v, vm.render(full, P[v]), P[v])
            F += float(e @ e)
        return F

    def linearise(self, g, P) -> Blocks:
        full = self.pmap.full(g)
        renders = [vm.render_jacobian(full, P[v], self.rows) for v, vm in enumerate(self.models)]
        self._cache = (np.array(g), np.array(P), renders)
        if self.sw is None:
            self.weigh(g, P, [r[0] for r in renders])
        return self._blocks(g, P, renders)

    def reweight(self) -> Blocks:
        g, P, renders = self._cache
        self.weigh(g, P, [r[0] for r in renders])
        return self._blocks(g, P, renders)

    def _blocks(self, g, P, renders) -> Blocks:
        ng = len(g)
        V = len(self.models)
        U = np.zeros((ng, ng))
        ga = np.zeros(ng)
        lay = self.layout
        W = np.zeros((V, ng, lay.m))
        Vb = np.zeros((V, lay.m, lay.m))
        gb = np.zeros((V, lay.m))
        F = 0.0
        nr = len(self.rows)
        for v, (R, JR, dsig) in enumerate(renders):
            p = P[v]
            e = self.residual(v, R, p)
            sw = self.sw[v][:, None]
            basis = self.models[v].data.basis
            black, white = level_fields(p[lay.levels], basis)
            dT = tone_curve(R, p[lay.tone])[1]
            cw = np.reshape((white - black) * dT, (-1, 1)) * sw  # (N, 1): dy/dR, weighted
            # the geometry's derivatives are 0 away from the edges (by the PSF's reach): only those rows
            nz = np.flatnonzero(JR.any(axis=1))
            Jg = JR[nz, :nr] if self.map is None else JR[nz, :nr] @ self.map
            Jg *= cw[nz]
            # the view's block, filled in place: pose, levels, tone, then the PSF (ViewLayout's order)
            Jp = np.empty((len(R), lay.m))
            np.multiply(JR[:, nr:], cw, out=Jp[:, :6])
            Jp[:, lay.levels] = level_jacobian(R, basis, p[lay.tone])
            Jp[:, lay.levels] *= sw
            if lay.n_tone:
                Jp[:, lay.tone] = tone_jacobian(R, p[lay.levels], basis, lay.n_tone) * sw
            if lay.psf:
                np.multiply(dsig[:, None], cw, out=Jp[:, lay.psf_index:lay.psf_index + 1])
            if self.filters is not None:  # the same linear filter as the residuals (calib.photometric.whiten)
                full_g = np.zeros((len(R), Jg.shape[1]))
                full_g[nz] = Jg
                f = self.filters[v]
                Jg, Jp = f.apply(full_g), f.apply(Jp)
                nz = slice(None)
            U += Jg.T @ Jg
            ga += Jg.T @ e[nz]
            W[v] = Jg.T @ Jp[nz]
            Vb[v] = Jp.T @ Jp
            gb[v] = Jp.T @ e
            F += float(e @ e)
        return Blocks(F, U, W, Vb, ga, gb)

    def predictions(self, g, P):
        full = self.pmap.full(g)
        return [self.predict(v, vm.render(full, P[v]), P[v]) for v, vm in enumerate(self.models)]


def calibrate_photometric(observations, model: dict, images, options: PhotometricOptions | None = None) -> CalibrationResult:
    """Calibrate from the pixels of the images, starting from Zhang's method on the detected corners.

    Parameters
    ----------
    observations : calib.observations.Observations
        The detected corners (views whose detection failed are absent; a
        :class:`calib.detection.detect.DetectedObservations` carries them in ``dropped``).
    model : dict
        The model flags (:data:`calib.result.DEFAULT_MODEL`).
    images : calib.calibrators.registry.ImageSet
        The image file of every view, the target, and the sensor model when known. With a
        ``board_shape`` (the board as built, measured), the sharp board's squares are drawn
        with their vertices there (:func:`calib.photometric.coverage.sharp_board`; the masks
        and the start stay the design's: the shapes meant are a fraction of a millimetre). On
        OpenCV's left webcam the board measured from the right webcam's refined corners
        (:class:`benchmarks.board_residuals.MeasuredBoard`) takes the chi-square per degree of
        freedom from 1.21 to 1.09 (README).
    options : PhotometricOptions, optional

    Returns
    -------
    CalibrationResult
        ``method = "photometric"``; ``rms`` and ``per_view_rms`` are the
        reprojection errors of the detected corners under the photometric
        estimate (pixels); ``stages["photometric"]`` holds the chi-square per
        degree of freedom, the levels, the pixels used, the noise model, the
        dropped views and the time taken.

    Raises
    ------
    PhotometricError
        Bad input (no usable view, unreadable image, a model that cannot be
        fitted), with the view or file.
    DivergenceError
        The fit diverged; nothing is returned.
    """
    options = options or PhotometricOptions()
    t_start = time.perf_counter()
    problem = SUPPORTS.problem(Model.from_dict(model), "photometric")
    if problem:  # the registry refuses it before detection; a direct call is refused here, not dropped
        raise PhotometricError(problem)
    _check_pixel_options(options, images.target)
    if options.pixels == "auto":
        return _auto_pixels(observations, model, images, options, t_start)
    flags = {k: model[k] for k in ("skew", "radial", "tangential", "fix_aspect", "fix_principal_point")}
    init = _initial_estimate(observations, flags, options)
    image_size = tuple(observations.image_size)
    w, h = image_size
    pmap = ParameterMap(Model.from_dict(flags), aspect_ratio=1.0, principal_point=(0.5 * (w - 1), 0.5 * (h - 1)))
    full0 = init.camera.to_vector()  # scenes.conventions.PARAM_NAMES order
    target = _model_target(images.target, options.board)
    fine = _render_settings(options.spp, options.jacobian_spp)
    sharp = target.model == "exact"  # analytic: no render, so no coarse (low-spp) stage either
    coarse = _render_settings(options.coarse_spp, options.coarse_jacobian_spp) if options.coarse_spp and not sharp else None

    if options.outer_squares not in OUTER_SQUARES:
        raise PhotometricError(f"photometric option outer_squares must be one of {list(OUTER_SQUARES)}, "
                               f"got {options.outer_squares!r}")
    layout = ViewLayout.of(options.levels, sharp and options.psf, _tone_terms(options.tone, images.sensor))
    if layout.psf and not (math.isfinite(options.psf_sigma0_px) and 0.0 < options.psf_sigma0_px < options.psf_max_px):
        raise PhotometricError(f"photometric option psf_sigma0_px must be > 0 and < psf_max_px "
                               f"({options.psf_max_px:g}), got {options.psf_sigma0_px!r}")
    known = options.variance
    if known is None and images.sensor is not None:
        known = sensor_variance(images.sensor)
    _whitens(options.whiten)  # the option checked before any work
    _check_board_shape(images.board_shape, sharp)
    # the first pass's slack: wider for the unit-weights pass (UNIT_PASS_SLACK)
    first = dataclasses.replace(options, slack_px=options.slack_px * (UNIT_PASS_SLACK if known is None else 1.0))
    dropped = [tuple(d) for d in (getattr(observations, "dropped", None) or [])]
    datas, P0 = _view_data(init, images, target, first, image_size, dropped, layout)
    models = [ViewModel(d, _drawn(d.board, target), coarse or fine, image_size, layout, images.board_shape)
              for d in datas]
    _initial_levels(models, full0, P0)
    _initial_nuisances(models, full0, P0, options.psf_max_px)
    if _psf_reach_changed(models, P0):  # the masks were made for psf_sigma0_px: again, for the views' own start
        _remask(models, images, init.camera, target, P0, first, image_size)
    g, P, result_lm, history, iterations, noise, whitening = _fit_stages(models, pmap, pmap.free(full0), P0, known, coarse, fine,
                                                              images, target, options, image_size, first.slack_px)
    return _result(init, pmap, flags, image_size, g, P, result_lm, history, iterations, models, noise, dropped,
                   observations, time.perf_counter() - t_start, target, options, whitening)


def _check_pixel_options(options: PhotometricOptions, target) -> None:
    """``pixels``, ``corner_radius_px`` and ``corner_radius_squares`` checked before any work."""
    if options.pixels not in PIXELS:
        raise PhotometricError(f"photometric option pixels must be one of {list(PIXELS)}, got {options.pixels!r}")
    r = options.corner_radius_px
    if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
        raise PhotometricError(f"photometric option corner_radius_px must be None or a finite number > 0, got {r!r}")
    f = options.corner_radius_squares
    if f is not None and not (isinstance(f, (int, float)) and 0.0 < f < 0.5):
        raise PhotometricError(f"photometric option corner_radius_squares must be None or in (0, 0.5), got {f!r}")
    if r is None and f is None:
        raise PhotometricError("photometric options corner_radius_px and corner_radius_squares are both None: "
                               "the corner discs need a radius")
    if options.pixels in ("corners", "edges") and not isinstance(target, Chessboard):
        raise PhotometricError(f"photometric option pixels={options.pixels!r} needs a chessboard's inner corners, "
                               f"the target is a {type(target).__name__}")


def _corner_radius(options: PhotometricOptions) -> dict:
    """The corner discs' radius, as :func:`calib.photometric.region.near_corners` takes it (and the stages record it)."""
    r, f = options.corner_radius_px, options.corner_radius_squares
    return {"radius_px": None if r is None else float(r), "radius_squares": None if f is None else float(f)}


def _auto_pixels(observations, model: dict, images, options: PhotometricOptions, t_start: float) -> CalibrationResult:
    """``pixels = "auto"``: the all-pixel fit, kept unless the corners' discs' fit refutes it (:mod:`~calib.photometric.edge_test`).

    The corners' fit starts at the all-pixel estimate with its noise model (the same weights: the test's
    covariance is the difference of the two fits' only then). A corners' fit that fails, or that keeps
    other views, leaves the all-pixel fit, with the reason.
    """
    whole = calibrate_photometric(observations, model, images, dataclasses.replace(options, pixels="all"))
    st = whole.stages["photometric"]
    if images.sensor is not None:
        return _with_edge_test(whole, None, "all", t_start,
                               "not tested: a dataset's renders, whose spec says how the board was drawn")
    if not isinstance(images.target, Chessboard):
        return _with_edge_test(whole, None, "all", t_start,
                               f"not tested: a {type(images.target).__name__} has no chessboard corners")
    nm = st["noise_model"]
    noise = AffineVariance(nm["read_var"], nm["gain"], "the all-pixel fit's: " + nm["source"])
    try:
        corners = calibrate_photometric(observations, model, images, dataclasses.replace(
            options, pixels="corners", initial=whole, variance=noise))
    except (PhotometricError, DivergenceError) as exc:
        return _with_edge_test(whole, None, "all", t_start, f"not tested: the corners' fit failed ({exc})")
    if list(corners.view_names) != list(whole.view_names):
        return _with_edge_test(whole, None, "all", t_start,
                               "not tested: the corners' fit kept other views "
                               f"({sorted(set(whole.view_names) ^ set(corners.view_names))})")
    if whole.covariance is None or corners.covariance is None:
        return _with_edge_test(whole, None, "all", t_start, "not tested: a fit has no covariance")
    test = edge_test(whole.camera.to_vector(), whole.covariance.intrinsics, corners.camera.to_vector(),
                     corners.covariance.intrinsics, INTRINSIC_PARAMS)
    if test.refuted:
        out = _with_edge_test(corners, test, "corners", t_start, test.reason)
        out.stages["photometric"]["all_pixels"] = {n: float(x) for n, x in zip(INTRINSIC_PARAMS, whole.camera.to_vector())}
        return out
    return _with_edge_test(whole, test, "all", t_start, test.reason)


def _with_edge_test(result: CalibrationResult, test, used: str, t_start: float, reason: str):
    """``result`` (the fit of ``used`` pixels) with ``stages["photometric"]``'s ``edge_test``, its ``pixel_region`` marked ``auto``."""
    st = result.stages["photometric"]
    st["pixel_region"] = {**st["pixel_region"], "pixels": "auto", "used": used}
    st["edge_test"] = dict(test.to_dict() if test is not None else {"refuted": False}, reason=reason, used=used)
    st["elapsed_s"] = time.perf_counter() - t_start
    message = result.message + f"; pixels: {used} ({reason})"
    return dataclasses.replace(result, message=message)


def _initial_estimate(observations, flags: dict, options: PhotometricOptions) -> CalibrationResult:
    """The given initial calibration (checked against the observations' views), else Zhang's on the corners."""
    if options.initial is not None:
        init = options.initial
        missing = sorted(set(init.view_names) - set(observations.names))
        if missing:
            raise PhotometricError(f"the initial calibration has views {missing} that the observations do not")
        return init
    return zhang(observations.object_points, observations.image_points, observations.image_size,
                 view_names=observations.names, **flags)


def _view_data(init, images, target, options, image_size, dropped: list, layout: ViewLayout) -> tuple[list, np.ndarray]:
    """The window, mask and observed pixels of every usable view and its starting parameters.

    Views whose board leaves the image or whose mask is empty are appended to
    ``dropped`` (with a :class:`PhotometricWarning`); fewer than 2 usable
    views raise. Returns the :class:`ViewData` list and ``P0`` (V, m): pose,
    then levels ``(0, 1)``, then the PSF's start (:meth:`ViewLayout.initial`).
    """
    w, h = image_size
    cam0 = init.camera
    # Windows around every board (pad: the outline may move by slack_px in each of the two passes),
    # for the bilinear board grown to one size so the Jacobian kernels compile once (_common_windows).
    found = []
    for name, rvec, tvec in zip(init.view_names, init.rvecs, init.tvecs):
        path = images.paths.get(name)
        where = f"view {name!r}" + (f" ({path})" if path else "")
        if path is None:
            raise PhotometricError(f"{where}: no image given for this view")
        try:
            win = region.board_window(cam0, target, rvec, tvec, pad_px=2.0 * options.slack_px + 1.0, where=where)
        except PhotometricError as exc:
            dropped.append((name, str(exc)))
            # stacklevel 3: the warning points at calibrate_photometric's caller (this helper is one level down)
            warnings.warn(f"photometric: {exc}; view dropped", PhotometricWarning, stacklevel=3)
            continue
        found.append((name, rvec, tvec, path, where, win))
    windows = _common_windows([f[5] for f in found], image_size, target)
    datas, P0 = [], []
    for (name, rvec, tvec, path, where, _), win in zip(found, windows):
        img = read_linear(path)
        if (img.y.shape[1], img.y.shape[0]) != image_size:
            raise PhotometricError(f"{path}: image is {img.y.shape[1]}x{img.y.shape[0]}, the observations say {w}x{h}")
        try:
            data = _prepare_view(name, img, cam0, target, rvec, tvec, win, options, where, layout,
                                 options.psf_sigma0_px if layout.psf else 0.0)
        except PhotometricError as exc:
            dropped.append((name, str(exc)))
            warnings.warn(f"photometric: {exc}; view dropped", PhotometricWarning, stacklevel=3)
            continue
        datas.append(data)
        P0.append(layout.initial(np.concatenate([rvec, tvec]), options.psf_sigma0_px))
    if len(datas) < 2:
        raise PhotometricError(f"photometric calibration needs at least 2 usable views, got {len(datas)}"
                               + (f" (dropped: {'; '.join(f'{n}: {r}' for n, r in dropped[:3])})" if dropped else ""))
    return datas, np.array(P0)


def _initial_levels(models, full0: np.ndarray, P0: np.ndarray) -> None:
    """Each view's levels (``black``, ``white`` terms) in ``P0`` from the initial render, by linear least squares."""
    for v, vm in enumerate(models):
        R = vm.render(full0, P0[v])
        P0[v, vm.layout.levels] = fit_levels(R, vm.data.observed, basis=vm.data.basis)


#: Gauss-Newton steps of each view's starting PSF variance, tone curve and levels (:func:`_initial_nuisances`).
PSF_START_STEPS = 3


def _initial_nuisances(models, full0: np.ndarray, P0: np.ndarray, psf_max_px: float) -> None:
    """Each view's starting PSF variance and tone curve (and levels) by a few Gauss-Newton steps at the initial geometry.

    The PSF and the tone change the image much more than a fraction of a pixel of the geometry does, so
    left at ``psf_sigma0_px`` and the identity they would take the first LM steps to themselves; fitted
    here, alone with the levels (no geometry Jacobian: a render of the view each step), the LM starts
    near their values. The variance is kept in ``[0, psf_max_px^2]`` (a start, so no sharpening); a
    step that would make the tone curve fall is halved until it does not (at most 10 times, then dropped).
    """
    for v, vm in enumerate(models):
        lay = vm.layout
        if not (lay.psf or lay.n_tone):
            continue
        d = vm.data
        R = dvar = None
        for _ in range(PSF_START_STEPS):
            p = P0[v]
            if lay.psf:
                R, _, dvar = vm._sharp(full0, p, ())
                R, dvar = R[d.mask], dvar[d.mask]
            elif R is None:  # no PSF: the render does not change with these nuisances
                R = vm.render(full0, p)
            black, white = level_fields(p[lay.levels], d.basis)
            e = d.observed - predict(R, p[lay.levels], d.basis, p[lay.tone])
            cols = [level_jacobian(R, d.basis, p[lay.tone]), tone_jacobian(R, p[lay.levels], d.basis, lay.n_tone)]
            if lay.psf:
                cols.append((dvar * (white - black) * tone_curve(R, p[lay.tone])[1])[:, None])
            step = np.linalg.lstsq(np.concatenate(cols, axis=1), e, rcond=None)[0]
            if not np.all(np.isfinite(step)):
                break
            P0[v, lay.levels] += step[lay.levels.start - 6:lay.levels.stop - 6]
            dk = step[lay.tone.start - 6:lay.tone.stop - 6]
            for _ in range(10):
                if tone_rises(p[lay.tone] + dk):
                    P0[v, lay.tone] += dk
                    break
                dk = 0.5 * dk
            if lay.psf:
                P0[v, lay.psf_index] = float(np.clip(p[lay.psf_index] + step[-1], 0.0, psf_max_px ** 2))


def _progress_bar(options: PhotometricOptions):
    """The fit's tqdm bar on stderr, or None when ``options.progress`` is off."""
    if not options.progress:
        return None
    from tqdm import tqdm  # noqa: PLC0415 (measured cost: ~0.3 s to import; only for a progress bar)

    # total: the most Jacobians the two stages may take, so the ETA is an upper bound (a fit that
    # meets its stopping rule ends sooner; the bar then closes early)
    return tqdm(total=2 * options.max_iter, desc="photometric", unit="jac", file=sys.stderr, dynamic_ncols=True)


def _fit_stages(models, pmap, g0, P0, known, coarse, fine, images, target, options, image_size, first_slack_px):
    """Levenberg-Marquardt in stages; returns ``(g, P, last LMResult, cost history, iterations, noise model, whitening)``.

    Stage "coarse" (low spp; unit weights when the noise model is to be
    fitted), then stage "fine" (the fitted or ``known`` noise model). A pass
    that the board would leave its mask ends early; the mask and window are
    made again and the stage goes on, with twice the slack (up to
    :data:`MAX_SLACK_FACTOR` times ``slack_px``): a board that must move
    several pixels from the start (photographs: Zhang on SB corners is off by
    more than a pixel at the squares' outline in some views) gets there in a
    few passes, not one per pixel. A pass that ends by the stopping rule with a
    widened slack is followed by one with the mask made again at ``slack_px``,
    so the result always comes from the standard mask.

    When the noise model is to be fitted, the first pass has unit weights, the
    slack :data:`UNIT_PASS_SLACK` times ``slack_px`` (``first_slack_px``: the
    models' masks were made with it) and the relative stopping rule
    :data:`UNIT_PASS_STOP`; the noise model is then fitted to its residuals on
    the masks made again at ``slack_px``, and with ``options.whiten`` the
    whitening filter to those residuals weighted by it (:func:`_fitted_whitening`;
    with a known noise model, to the first converged pass's, then one pass more).
    """
    bar = _progress_bar(options)
    try:
        g, P = g0, P0
        history, iterations, passes = [], 0, 0
        noise = known if known is not None else AffineVariance(1.0, 0.0, "unit weights (first pass)")
        stage = "coarse" if coarse is not None else "fine"
        result_lm = None
        slack = float(first_slack_px)  # the slack the models' masks were made with
        whitening = None
        while True:
            passes += 1
            for vm in models:
                vm.settings = coarse if stage == "coarse" else fine
            cam = camera_from_full(image_size, pmap.full(g))
            outlines = [region.outline_px(cam, vm.data.board, p[:3], p[3:6]) for vm, p in zip(models, P)]
            prob = _Problem(models, pmap, image_size, noise, outlines, slack, options.psf_max_px, whitening)
            stop = options.coarse_stop_decrease if stage == "coarse" else options.stop_decrease
            unit = known is None and noise.source.startswith("unit")
            result_lm = levenberg_marquardt(prob.linearise, g, P, reweight=prob.reweight, max_iter=options.max_iter,
                                            stop_decrease=stop, stop_relative=UNIT_PASS_STOP if unit else 0.0,
                                            valid=prob.valid,
                                            interrupt=lambda: prob.moved_too_far, progress=bar)
            g, P = result_lm.g, result_lm.P
            history += result_lm.cost_history
            iterations += result_lm.iterations
            refit_noise = known is None and noise.source.startswith("unit")
            done = not (result_lm.interrupted or stage == "coarse" or refit_noise)
            if done and slack == options.slack_px and not _psf_reach_changed(models, P):
                if not (_whitens(options.whiten) and whitening is None):
                    return g, P, result_lm, history, iterations, noise, whitening
                # a known noise model: the filter from this converged pass's residuals, then a pass through it
                whitening = _fitted_whitening(models, pmap, image_size, noise, g, P)
                continue
            if passes >= options.max_passes:
                raise DivergenceError(f"photometric fit diverged: after {passes} passes the board still moves more "
                                      f"than {slack:g} px per pass ({result_lm.message})")
            if result_lm.interrupted:
                slack = min(2.0 * slack, MAX_SLACK_FACTOR * float(options.slack_px))
            else:
                stage = "fine"
                slack = float(options.slack_px)
            cam = camera_from_full(image_size, pmap.full(g))
            _remask(models, images, cam, target, P, dataclasses.replace(options, slack_px=slack), image_size)
            if refit_noise and not result_lm.interrupted:
                # fitted on the masks the weighted pass uses, not the unit pass's wider ones (UNIT_PASS_SLACK)
                noise = _fitted_noise(prob, models, g, P)
                if _whitens(options.whiten):
                    whitening = _fitted_whitening(models, pmap, image_size, noise, g, P)
    finally:
        if bar is not None:
            bar.close()


WHITEN = ("none", "ar")


def _check_board_shape(shape, sharp: bool) -> None:
    """``ImageSet.board_shape``: None, or a shape the sharp board can be drawn on."""
    if shape is None:
        return
    if not (hasattr(shape, "is_design") and callable(getattr(shape, "built_points_m", None))):
        raise PhotometricError(f"the images' board_shape must have is_design and built_points_m(target, "
                               f"xy_m) (scenes.board_shape.BoardShape), got {type(shape).__name__}")
    if not sharp and not shape.is_design:
        raise PhotometricError("the images' board_shape needs photometric option board='sharp' (the analytic board "
                               "draws it; the bilinear board's AD renders draw the design)")


def _whitens(whiten: str) -> bool:
    """Whether the fit whitens its residuals (``PhotometricOptions.whiten``)."""
    if whiten not in WHITEN:
        raise PhotometricError(f"photometric option whiten must be one of {list(WHITEN)}, got {whiten!r}")
    return whiten == "ar"


def _weighed_at(models, pmap, image_size, noise, g, P, whitening=None):
    """A :class:`_Problem` (no outline check) weighed by ``noise`` at ``(g, P)``, and every view's render there."""
    prob = _Problem(models, pmap, image_size, noise, [None] * len(models), np.inf, whitening=whitening)
    full = pmap.full(g)
    renders = [vm.render(full, p) for vm, p in zip(models, P)]
    prob.weigh(g, P, renders)
    return prob, renders


def _fitted_whitening(models, pmap, image_size, noise, g, P) -> Whitening:
    """The whitening filter fitted to every view's residuals at ``(g, P)``, weighted by ``noise`` (:mod:`calib.photometric.whiten`)."""
    prob, renders = _weighed_at(models, pmap, image_size, noise, g, P)
    residuals = [prob.residual(v, R, p) for v, (R, p) in enumerate(zip(renders, P))]
    try:
        return fit_whitening([vm.data.mask for vm in models], residuals)
    except ValueError as exc:
        raise PhotometricError(f"photometric fit: cannot fit the whitening filter ({exc}); use whiten='none'") from None


def _psf_reach_changed(models, P) -> bool:
    """Whether a view's fitted PSF reaches :data:`PSF_REACH_MOVE_PX` further or less far than its mask allowed for.

    The mask's margin holds ``PSF_REACH_SIGMAS`` sigmas of the PSF (:func:`_margin_px`), made with the
    sigma of its time (the start's ``psf_sigma0_px`` at first): once the fit has its own sigma, the mask
    is made again with it, so the pixels used are those the fitted blur allows.
    """
    return any(vm.layout.psf and abs(vm.layout.sigma_px(p) - vm.data.mask_sigma_px) * PSF_REACH_SIGMAS > PSF_REACH_MOVE_PX
               for vm, p in zip(models, P))


def _common_windows(windows, image_size, target) -> list:
    """The bilinear board's windows grown to one size (its AD kernels compile once per size); the sharp board's as they are.

    The sharp board's model is analytic (:mod:`calib.photometric.coverage`): nothing is compiled,
    and its cost grows with the window's area, so each view keeps its own.
    """
    if target.model == "exact" or not windows:
        return list(windows)
    return region.common_size_windows(windows, image_size)


def _remask(models, images, camera, target, P, options, image_size) -> None:
    """Windows and masks made again at the current estimate (a view that becomes unusable stops the fit).

    The outer squares are measured again there (:func:`_trimmed`).
    """
    wins = [region.board_window(camera, target, p[:3], p[3:6], pad_px=2.0 * options.slack_px + 1.0,
                                where=f"view {vm.data.name!r}") for vm, p in zip(models, P)]
    wins = _common_windows(wins, image_size, target)
    for vm, p, win in zip(models, P, wins):
        img = read_linear(images.paths[vm.data.name])
        try:
            vm.data = _prepare_view(vm.data.name, img, camera, target, p[:3], p[3:6], win, options,
                                    f"view {vm.data.name!r}", vm.layout, vm.layout.sigma_px(p))
        except PhotometricError as exc:
            raise DivergenceError(f"photometric fit diverged: {exc} at the current estimate") from None
        vm.target = _drawn(vm.data.board, target)


def _fitted_noise(unit: _Problem, models, g, P) -> AffineVariance:
    """The affine noise model fitted to the residuals of flat pixels (render within 2 % of a plateau)."""
    full = unit.pmap.full(g)
    ys, rs, qs, flats = [], [], [], []
    for v, vm in enumerate(models):
        R = vm.render(full, P[v])
        y = unit.predict(v, R, P[v])
        lo, hi = np.percentile(R, [1, 99])
        tol = 0.02 * (hi - lo)
        flats.append((np.abs(R - lo) < tol) | (np.abs(R - hi) < tol))
        ys.append(y)
        rs.append(vm.data.observed - y)
        qs.append(vm.data.quant_var)
    return fit_affine_variance(np.concatenate(ys), np.concatenate(rs), np.concatenate(qs), np.concatenate(flats))


#: A lag-1 correlation above this is named in the result's message: the standard deviations assume
#: independent pixels (for a correlation falling as exp(-d / l), ``l = -1 / ln rho_1``, the variance of a
#: parameter that many pixels determine grows by about the correlation's area, 2 pi l^2: 4 at rho_1 = 0.3,
#: 24 at 0.6).
CORRELATED_RHO = 0.3


def _pose_covariance(blocks, pmap, dof: int, observed_px, params) -> ParameterCovariance | None:
    """The intrinsics' and poses' covariance, the views' photometric nuisances (levels, PSF) marginalised out.

    Each view's block is ``[pose, nuisances]``; eliminating the nuisances by their Schur complement
    (``V_pp - V_pq V_qq^-1 V_qp``, and the same for the couplings and the intrinsic block) leaves the
    normal equations of the intrinsics and poses alone, whose inverse is the marginal covariance
    (:meth:`calib.covariance.ParameterCovariance.from_normal_blocks`). The residuals are whitened
    (each pixel divided by its noise model's sigma), so ``sigma = 1``. None if singular.
    """
    U, W, Vb = blocks.U, blocks.W, blocks.Vb
    Wp, Wq = W[:, :, :6], W[:, :, 6:]
    Vpp, Vpq, Vqq = Vb[:, :6, :6], Vb[:, :6, 6:], Vb[:, 6:, 6:]
    try:
        X = np.linalg.solve(Vqq, np.transpose(Vpq, (0, 2, 1)))  # (V, q, 6): V_qq^-1 V_qp
        Y = np.linalg.solve(Vqq, np.transpose(Wq, (0, 2, 1)))  # (V, q, n_g): V_qq^-1 W_q^T
    except np.linalg.LinAlgError:
        return None
    Vr = Vpp - Vpq @ X
    Wr = Wp - Wq @ X
    Ur = U - np.einsum("vgq,vqh->gh", Wq, Y)
    try:
        return ParameterCovariance.from_normal_blocks(Ur, Wr, Vr, pmap.A, 1.0, dof, "whitened", observed_px=observed_px,
                                                      params=tuple(params))
    except np.linalg.LinAlgError:
        return None


def _result(init, pmap, flags, image_size, g, P, lm, history, iterations, models, noise, dropped, observations, elapsed_s,
            target, options, whitening=None):
    full = pmap.full(g)
    try:
        camera = camera_from_full(image_size, full)
    except CameraError as exc:
        raise DivergenceError(f"photometric fit did not end at a valid camera ({exc})") from None
    try:
        C_g, C_p = covariance(lm.blocks)
    except np.linalg.LinAlgError:
        raise DivergenceError("photometric fit: the normal equations are singular at the optimum "
                              "(the parameters are not all determined by these views)") from None
    sd = np.sqrt(np.maximum(np.diag(C_g), 0.0))
    stddev = {n: float(s) for n, s in zip(pmap.names, sd)}
    if flags["fix_aspect"]:
        stddev["fx"] = stddev["fy"]
    stddev = {n: stddev[n] for n in INTRINSIC_PARAMS if n in stddev}

    names = [vm.data.name for vm in models]
    by_name = {v.name: v for v in observations.views}
    per_view, sq, npts = [], 0.0, 0
    for name, p in zip(names, P):
        ov = by_name[name]
        e = project(ov.object_points, p[:3], p[3:6], camera) - ov.image_points
        s = float(np.sum(e * e))
        per_view.append(math.sqrt(s / len(e)))
        sq += s
        npts += len(e)
    n_pix = int(sum(len(vm.data.observed) for vm in models))
    lay = models[0].layout
    prob, renders = _weighed_at(models, pmap, image_size, noise, g, P, whitening)
    n_res = prob.n_residuals()  # the whitened residuals: the pixels whose filter support is in the mask
    dof = n_res - (len(g) + lay.m * len(models))
    chi2_dof = lm.blocks.cost / dof
    message = (f"{lm.message}; chi-square / dof = {chi2_dof:.3f} over {n_res} pixels in {len(models)} views "
               f"(noise model: {noise.source}" + ("; residuals whitened" if whitening is not None else "") + ")")
    masks = [vm.data.mask for vm in models]
    summed = [prob.residual(v, R, p) for v, (R, p) in enumerate(zip(renders, P))]
    chi2_view = {n: float(e @ e) / max(len(e), 1) for n, e in zip(names, summed)}
    raw = (summed if whitening is None else
           [prob.residual(v, R, p, whiten=False) for v, (R, p) in enumerate(zip(renders, P))])
    rho = residual_correlation(masks, raw)
    rho_fit = rho
    if whitening is not None:  # the residuals the fit summed: whitened, at the filters' valid pixels (NaN elsewhere)
        white = []
        for f, R, e in zip(prob.filters, renders, summed):
            r = np.full(len(R), np.nan)
            r[f.valid] = e
            white.append(r)
        rho_fit = residual_correlation(masks, white)
    rho1 = max(rho_fit["0,1"], rho_fit["1,0"])
    if rho1 > CORRELATED_RHO:
        message += (f"; the residuals of neighbouring pixels are correlated ({rho1:.2f}): the standard deviations, "
                    f"which take them as independent, are too small" + ("" if whitening is not None else
                                                                         " (whiten='ar' fits through a filter)"))
    if dropped:
        message += f"; dropped {len(dropped)} view(s): " + "; ".join(f"{n}: {r}" for n, r in dropped)
    stages = {
        "photometric": {
            "chi2_dof": chi2_dof,
            # per view, the mean square of the residuals the fit summed (1: the noise model's; a view far above
            # the others misfits: blur the PSF cannot draw, motion, a board it does not show)
            "chi2_per_pixel": chi2_view,
            # the board's pixels used (PhotometricOptions.pixels) and the corner discs' radius
            "pixel_region": {"pixels": options.pixels, **_corner_radius(options)},
            "pixels": n_pix,
            "residuals": n_res,
            # constant: [black, white]; affine: [b_0, b_u, b_v, w_0, w_u, w_v] (calib.photometric.model.level_basis)
            "levels": {n: [float(x) for x in p[lay.levels]] for n, p in zip(names, P)},
            "level_field": "constant" if lay.n_basis == 1 else "affine",
            # the PSF: sigma = sqrt(max(variance, 0)); the variance itself (signed: a sharp image's scatters about 0)
            "psf_sigma_px": ({n: lay.sigma_px(p) for n, p in zip(names, P)} if lay.psf else None),
            # the tone curve's terms per view, kappa_1 (and kappa_2): T(R) = R + kappa_1 R (1 - R) + kappa_2 R (1 - R) (2 R - 1)
            "tone": ({n: [float(x) for x in p[lay.tone]] for n, p in zip(names, P)} if lay.n_tone else None),
            "psf_var_px2": ({n: lay.var_px2(p) for n, p in zip(names, P)} if lay.psf else None),
            "psf_var_stddev_px2": ({n: float(np.sqrt(max(c[lay.psf_index], 0.0))) for n, c in zip(names, C_p)}
                                   if lay.psf else None),
            # per view, the outer squares' widths its mask was made for (PhotometricOptions.outer_squares)
            "outer_squares_m": ({vm.data.name: {n: float(w) for n, w in zip(OUTER_NAMES, outer_widths_m(vm.data.board))}
                                 for vm in models} if isinstance(target, Chessboard) else None),
            # the weighted residuals' correlation at pixel offsets "dy,dx" (residual_correlation)
            "residual_correlation": rho,
            # ... and of the residuals the fit summed, whitened (None without whitening), and the filter
            "whitened_residual_correlation": (rho_fit if whitening is not None else None),
            "whitening": ({"offsets": [list(o) for o in whitening.offsets], "coeffs": [float(a) for a in whitening.coeffs],
                           "scale": whitening.scale} if whitening is not None else None),
            "noise_model": {"read_var": noise.read_var, "gain": noise.gain, "source": noise.source},
            "dropped": [list(d) for d in dropped],
            "elapsed_s": elapsed_s,
            "pose_stddev": np.sqrt(np.maximum(C_p[:, :6], 0.0)),
            "board_model": (("sharp, analytic pixel-area coverage" + (", Gaussian PSF per view" if lay.psf else "")
                             + ("" if models[0].shape is None or models[0].shape.is_design else
                                f", drawn on the board as built ({type(models[0].shape).__name__})"))
                            if target.model == "exact" else f"bilinear, {target.texels_per_square} texels per square"),
        },
        "initial": init,
    }
    param_cov = _pose_covariance(lm.blocks, pmap, dof, np.concatenate([by_name[n].image_points for n in names]),
                                  INTRINSIC_PARAMS)
    return CalibrationResult(
        method="photometric",
        model=dict(init.model),
        camera=camera,
        rms=math.sqrt(sq / npts),
        view_names=names,
        rvecs=[p[:3].copy() for p in P],
        tvecs=[p[3:6].copy() for p in P],
        per_view_rms=np.array(per_view),
        stddev=stddev,
        iterations=int(iterations),
        converged=bool(lm.converged),
        message=message,
        cost_history=[float(c) for c in history],
        stages=stages,
        covariance=param_cov,
    )


def calibrate_photometric_sharp(observations, model: dict, images, options: PhotometricOptions | None = None):
    """:func:`calibrate_photometric` with the sharp board model (``board = "sharp"``): the registry's ``photometric_sharp``."""
    return calibrate_photometric(observations, model, images, dataclasses.replace(options or PhotometricOptions(),
                                                                                  board="sharp"))
