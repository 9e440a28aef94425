"""All calibrators behind one interface: ``calibrate_observations(method, observations, model)``.

Each entry of :data:`METHODS` names, lazily as ``"module:function"``, a
callable ``f(observations, model) -> CalibrationResult`` and, optionally,
an availability probe ``g() -> (bool, reason)``. Adding a calibrator is one
line in :data:`METHODS`, e.g.::

    "mrcal": Calibrator("calib.mrcal_ref:calibrate_mrcal", "calib.mrcal_ref:is_available"),

A calibrator that fits the pixels rather than the corners declares
``needs_images=True``: it is called as ``f(observations, model, images)`` with
an :class:`ImageSet` (the image file of every view, the target, and the
sensor model when it is known), and refuses to run without it.

``model`` is a dict of the flags of :data:`calib.result.DEFAULT_MODEL`
(missing keys take their defaults, unknown keys are refused).
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from calib.observations import Observations
from calib.result import DEFAULT_MODEL, CalibrationResult
from scenes.errors import InputError


class RegistryError(InputError):
    """An unknown method, an unavailable calibrator or a bad model dict."""


@dataclasses.dataclass(frozen=True)
class Calibrator:
    """A registered calibrator.

    Attributes
    ----------
    call : str
        ``"module:function"`` of ``f(observations: Observations, model: dict) -> CalibrationResult``.
    available : str or None
        ``"module:function"`` of ``g() -> (bool, reason)``; None means always available.
    needs_images : bool
        Called as ``f(observations, model, images: ImageSet)``.
    """

    call: str
    available: str | None = None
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
    """

    paths: dict
    target: Any
    sensor: Any = None


def _resolve(spec: str):
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _zhang(observations: Observations, model: dict) -> CalibrationResult:
    from calib.zhang import calibrate  # noqa: PLC0415

    return calibrate(observations.object_points, observations.image_points, observations.image_size,
                     view_names=observations.names, **model)


def _opencv(observations: Observations, model: dict) -> CalibrationResult:
    from calib.opencv_ref import calibrate  # noqa: PLC0415

    return calibrate(observations.object_points, observations.image_points, observations.image_size,
                     view_names=observations.names, **model)


def _opencv_available() -> tuple[bool, str]:
    try:
        import cv2  # noqa: PLC0415
    except ImportError as exc:
        return False, f"OpenCV (cv2) is not installed: {exc}"
    return True, f"OpenCV {cv2.__version__}"


#: name -> Calibrator. One line per calibrator.
METHODS: dict[str, Calibrator] = {
    "zhang": Calibrator("calib.registry:_zhang"),
    "opencv": Calibrator("calib.registry:_opencv", "calib.registry:_opencv_available"),
    "mrcal": Calibrator("calib.mrcal_ref:calibrate_mrcal", "calib.mrcal_ref:is_available"),
    "photometric": Calibrator("calib.photometric:calibrate_photometric", needs_images=True),
}


def available_methods() -> dict[str, Any]:
    """``{name: True}`` for calibrators that can run here, ``{name: reason}`` for those that cannot."""
    out: dict[str, Any] = {}
    for name, entry in METHODS.items():
        if entry.available is None:
            out[name] = True
            continue
        try:
            ok, reason = _resolve(entry.available)()
        except ImportError as exc:
            ok, reason = False, f"cannot import {entry.available.split(':')[0]}: {exc}"
        out[name] = True if ok else str(reason)
    return out


def check_model(model: dict | None) -> dict:
    """The model flags with defaults filled in; unknown keys or wrong types raise :class:`RegistryError`."""
    model = dict(model or {})
    unknown = sorted(set(model) - set(DEFAULT_MODEL))
    if unknown:
        raise RegistryError(f"model: unknown flag(s) {unknown}; the flags are {sorted(DEFAULT_MODEL)}")
    full = {**DEFAULT_MODEL, **model}
    for key in ("skew", "tangential", "fix_aspect", "fix_principal_point"):
        if not isinstance(full[key], bool):
            raise RegistryError(f"model.{key} must be true or false, got {full[key]!r}")
    if isinstance(full["radial"], bool) or full["radial"] not in (0, 1, 2, 3):
        raise RegistryError(f"model.radial must be 0, 1, 2 or 3, got {full['radial']!r}")
    return full


def needs_images(method: str) -> bool:
    """Whether calibrator ``method`` needs the images (an :class:`ImageSet`) besides the observations."""
    return method in METHODS and METHODS[method].needs_images


def calibrate_observations(method: str, observations: Observations, model: dict | None = None, *,
                           images: ImageSet | None = None) -> CalibrationResult:
    """Calibrate ``observations`` with the calibrator ``method`` and the model flags ``model``.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`.
    observations : Observations
    model : dict, optional
        Flags of :data:`calib.result.DEFAULT_MODEL`.
    images : ImageSet, optional
        Required by calibrators with ``needs_images``; ignored by the others.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    RegistryError
        Unknown method, unavailable calibrator, or a bad model.
    InputError
        Whatever the calibrator refuses (e.g. :class:`calib.zhang.CalibrationError`).
    """
    if method not in METHODS:
        raise RegistryError(f"unknown calibration method {method!r}; known: {', '.join(METHODS)}")
    full = check_model(model)
    entry = METHODS[method]
    if entry.available is not None:
        status = available_methods()[method]
        if status is not True:
            raise RegistryError(f"calibration method {method!r} is unavailable here: {status}")
    if entry.needs_images:
        if images is None:
            raise RegistryError(f"calibration method {method!r} fits the images themselves: give a folder of images "
                                "or a dataset folder, not an observations file")
        return _resolve(entry.call)(observations, full, images)
    return _resolve(entry.call)(observations, full)
