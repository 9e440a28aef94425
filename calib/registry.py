"""All calibrators behind one interface: ``calibrate_observations(method, observations, model)``.

Each entry of :data:`METHODS` names, lazily as ``"module:function"``, a
callable ``f(observations, model) -> CalibrationResult`` and, optionally,
an availability probe ``g() -> (bool, reason)``. Adding a calibrator is one
line in :data:`METHODS`, e.g.::

    "mrcal": Calibrator("calib.mrcal_ref:calibrate_mrcal", "calib.mrcal_ref:is_available"),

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
    """

    call: str
    available: str | None = None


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


def calibrate_observations(method: str, observations: Observations, model: dict | None = None) -> CalibrationResult:
    """Calibrate ``observations`` with the calibrator ``method`` and the model flags ``model``.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`, an entry point of ``zhangbench.calibrators``
        or ``cmd:PROGRAM {observations} {output}`` (:mod:`calib.plugins`).
    observations : Observations
    model : dict, optional
        Flags of :data:`calib.result.DEFAULT_MODEL`.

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
        from calib import plugins  # noqa: PLC0415 (entry points and cmd: programs)

        if plugins.is_external_calibrator(method):
            return plugins.calibrate_external(method, observations, check_model(model))
        raise RegistryError(f"unknown calibration method {method!r}; known: {', '.join(METHODS)}, installed "
                            f"zhangbench.calibrators entry points, or cmd:'PROGRAM {{observations}} {{output}}'")
    full = check_model(model)
    entry = METHODS[method]
    if entry.available is not None:
        status = _status(entry)
        if status is not True:
            raise RegistryError(f"calibration method {method!r} is unavailable here: {status}")
    result = _resolve(entry.call)(observations, full)
    if getattr(result, "dataset", None) is None:  # say where the result came from (issue 11)
        result.dataset = getattr(observations, "dataset", None)
    return result
