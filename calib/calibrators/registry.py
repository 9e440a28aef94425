"""All calibrators behind one interface: ``calibrate_observations(method, observations, model)``.

Each entry of :data:`METHODS` names, lazily as ``"module:function"``, a
callable ``f(observations, model) -> CalibrationResult`` and, optionally,
an availability probe ``g() -> (bool, reason)``. Adding a calibrator is one
line in :data:`METHODS`, e.g.::

    "mrcal": Calibrator("calib.calibrators.mrcal.client:calibrate_mrcal", "calib.calibrators.mrcal.client:is_available"),

``model`` is a :class:`calib.model.Model` (a read-only mapping of the flags,
so ``**model`` and ``model["radial"]`` work as with a dict); a dict given to
:func:`calibrate_observations` is validated into one (missing keys take their
defaults, unknown keys are refused). A calibrator declares what it can
estimate (``supports``, a :class:`calib.model.Supports`), and a model it
cannot estimate is refused before it runs.

A calibrator that fits the pixels rather than the corners declares
``needs_images=True``: it is called as ``f(observations, model, images)`` with
an :class:`ImageSet` (the image file of every view, the target, and the
sensor model when it is known), and refuses to run without it.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

import numpy as np

from calib.calibrators import plugins
from calib.calibrators.mrcal.client import calibrate_mrcal
from calib.calibrators.opencv import calibrate as calibrate_opencv
from calib.errors import RegistryError  # noqa: F401 (defined with every error class)
from calib.model import Model, ModelError, Supports
from calib.observations import Observations
from calib.result import CalibrationResult
from calib.uncertainty.parameters import covariance_at
from calib.zhang import calibrate as calibrate_zhang
from scenes.errors import InputError


@dataclasses.dataclass(frozen=True)
class Calibrator:
    """A registered calibrator.

    Attributes
    ----------
    call : str
        ``"module:function"`` of ``f(observations: Observations, model: dict) -> CalibrationResult``.
    available : str or None
        ``"module:function"`` of ``g() -> (bool, reason)``; None means always available.
    supports : str or None
        ``"module:name"`` of its :class:`calib.model.Supports`; None means every model.
    needs_images : bool
        Called as ``f(observations, model, images: ImageSet)``.
    """

    call: str
    available: str | None = None
    supports: str | None = None
    needs_images: bool = False


@dataclasses.dataclass(frozen=True)
class ImageSet:
    """What a calibrator that needs images gets besides the observations.

    Attributes
    ----------
    paths : dict of str to Path
        View name -> image file (the stored image, e.g. ``images/<view>.png``).
    target : scenes.target.Chessboard
        The board's geometry.
    sensor : scenes.spec.SensorSpec or None
        The sensor model when known (a dataset's ``[sensor]``); None for a
        folder of a user's images. Never a ground truth.
    board_shape : scenes.board_shape.BoardShape or None
        The board as built, when it was measured (any object with ``is_design`` and
        ``built_points_m(target, xy_m)``, e.g. :class:`benchmarks.board_residuals.MeasuredBoard`);
        None: the design, flat and true to size. The photometric fit draws its squares there.
    """

    paths: dict
    target: Any
    sensor: Any = None
    board_shape: Any = None


def _resolve(spec: str):
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _zhang(observations: Observations, model: Model) -> CalibrationResult:
    return calibrate_zhang(observations.object_points, observations.image_points, observations.image_size,
                           view_names=observations.names, point_covariances=point_covariances(observations), **model)


def point_covariances(observations: Observations):
    """Each view's (N, 2, 2) point covariances when every view has them (weighted calibration), else None."""
    return [v.covariances for v in observations.views] if observations.has_covariances else None


#: ``--weights``: ``auto`` weights points by their covariances when the observations carry them
#: (zhang, mrcal; OpenCV's calibrateCamera has no per-point weights and calibrates unweighted);
#: ``none`` ignores them.
WEIGHTS = ("auto", "none")


def _unweighted(observations: Observations) -> Observations:
    """The observations without their point covariances."""
    views = [dataclasses.replace(v, covariances=None) for v in observations.views]
    return dataclasses.replace(observations, views=views)


def _zhang_warp(observations: Observations, model: Model) -> CalibrationResult:
    """Zhang with the board's bow fitted (``calibrate --method zhang --board-warp``), whatever ``model.board_warp`` says."""
    flags = {**dict(model), "board_warp": True}
    result = calibrate_zhang(observations.object_points, observations.image_points, observations.image_size,
                       view_names=observations.names, **flags)
    result.method = "zhang_warp"
    return result


def _opencv(observations: Observations, model: Model) -> CalibrationResult:
    return calibrate_opencv(observations.object_points, observations.image_points, observations.image_size,
                     view_names=observations.names, **model)


def _mrcal(observations: Observations, model: Model) -> CalibrationResult:
    """mrcal, with the covariance of all its parameters computed at its solution (mrcal's own sigma)."""
    # mrcal weights each point by one number (its observations' third column, 1 / sigma): the point
    # covariances are passed as sigma = sqrt(trace(C) / 2) (calib.calibrators.mrcal.client); its
    # covariance below whitens by the full 2 x 2 covariances.
    result = calibrate_mrcal(observations, model)
    if model.board_warp:  # covariance_at models a flat board; mrcal's own stddev (warp included) stand
        return result
    try:
        return dataclasses.replace(result, covariance=covariance_at(result, observations, sigma_rule="mrcal"))
    except np.linalg.LinAlgError:
        return result


def _opencv_available() -> tuple[bool, str]:
    try:
        import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)
    except ImportError as exc:
        return False, f"OpenCV (cv2) is not installed: {exc}"
    return True, f"OpenCV {cv2.__version__}"


#: name -> Calibrator. One line per calibrator.
METHODS: dict[str, Calibrator] = {
    "zhang": Calibrator("calib.calibrators.registry:_zhang", supports="calib.zhang.pipeline:SUPPORTS"),
    "zhang_warp": Calibrator("calib.calibrators.registry:_zhang_warp", supports="calib.zhang.pipeline:SUPPORTS"),
    "opencv": Calibrator("calib.calibrators.registry:_opencv", "calib.calibrators.registry:_opencv_available", "calib.calibrators.opencv:SUPPORTS"),
    "mrcal": Calibrator("calib.calibrators.registry:_mrcal", "calib.calibrators.mrcal.client:is_available", "calib.calibrators.mrcal.client:SUPPORTS"),
    "photometric": Calibrator("calib.photometric:calibrate_photometric", supports="calib.photometric.model:SUPPORTS",
                              needs_images=True),
    "photometric_sharp": Calibrator("calib.photometric:calibrate_photometric_sharp",
                                    supports="calib.photometric.model:SUPPORTS", needs_images=True),
}


def available_methods(names=None) -> dict[str, Any]:
    """``{name: True}`` for calibrators that can run here, ``{name: reason}`` for those that cannot.

    Parameters
    ----------
    names : iterable of str, optional
        Probe only these registered calibrators (a probe may be costly: mrcal's
        starts its resident server); default all.
    """
    wanted = None if names is None else set(names)
    return {name: _status(entry) for name, entry in METHODS.items() if wanted is None or name in wanted}


def _status(entry: Calibrator):
    """True if the calibrator can run here, else the reason."""
    if entry.available is None:
        return True
    try:
        ok, reason = _resolve(entry.available)()
    except ImportError as exc:
        ok, reason = False, f"cannot import {entry.available.split(':')[0]}: {exc}"
    return True if ok else str(reason)


def check_model(model) -> Model:
    """The validated :class:`calib.model.Model` of a dict of flags; unknown keys or wrong types raise :class:`RegistryError`."""
    try:
        return Model.from_dict(model)
    except ModelError as exc:
        raise RegistryError(str(exc)) from None


def supports_of(method: str) -> Supports:
    """What the calibrator ``method`` can estimate (every model when it does not say)."""
    entry = METHODS[method]
    return Supports() if entry.supports is None else _resolve(entry.supports)


def needs_images(method: str) -> bool:
    """Whether calibrator ``method`` needs the images (an :class:`ImageSet`) besides the observations."""
    return method in METHODS and METHODS[method].needs_images


def calibrate_observations(method: str, observations: Observations, model: dict | None = None, *,
                           images: ImageSet | None = None, weights: str = "auto") -> CalibrationResult:
    """Calibrate ``observations`` with the calibrator ``method`` and the model flags ``model``.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`, an entry point of ``zhangbench.calibrators``
        or ``cmd:PROGRAM {observations} {output}`` (:mod:`calib.plugins`).
    observations : Observations
    model : Model or dict, optional
        The model flags (:class:`calib.model.Model`).
    images : ImageSet, optional
        Required by calibrators with ``needs_images``; ignored by the others.
    weights : {"auto", "none"}
        :data:`WEIGHTS`: whether points are weighted by the observations' covariances.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    RegistryError
        Unknown method, unavailable calibrator, or a bad model.
    calib.model.UnsupportedModel
        A model the calibrator cannot estimate (its ``supports``).
    InputError
        Whatever the calibrator refuses (e.g. :class:`calib.zhang.CalibrationError`).
    """
    if weights not in WEIGHTS:
        raise RegistryError(f"weights must be one of {list(WEIGHTS)}, got {weights!r}")
    if weights == "none" and observations.has_covariances:
        observations = _unweighted(observations)
    if method not in METHODS:
        if plugins.is_external_calibrator(method):
            return plugins.calibrate_external(method, observations, check_model(model))
        raise RegistryError(f"unknown calibration method {method!r}; known: {', '.join(METHODS)}, installed "
                            f"zhangbench.calibrators entry points, or cmd:'PROGRAM {{observations}} {{output}}'")
    full = check_model(model)
    supports_of(method).check(full, method)
    entry = METHODS[method]
    if entry.available is not None:
        status = _status(entry)
        if status is not True:
            raise RegistryError(f"calibration method {method!r} is unavailable here: {status}")
    if entry.needs_images:
        if images is None:
            raise RegistryError(f"calibration method {method!r} fits the images themselves: give a folder of images "
                                "or a dataset folder, not an observations file")
        result = _resolve(entry.call)(observations, full, images)
    else:
        result = _resolve(entry.call)(observations, full)
    if method == "opencv" and observations.has_covariances:
        result.message = f"{result.message} (unweighted: OpenCV's calibrateCamera cannot weight points)"
    if getattr(result, "dataset", None) is None:  # say where the result came from (issue 11)
        result.dataset = getattr(observations, "dataset", None)
    return result
