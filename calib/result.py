"""The calibration result every calibrator returns (``zhangbench.calibration/1``).

Format, from ``../shared/DESIGN.md``::

    {"format": "zhangbench.calibration/1", "method", "model": {...flags}, "camera",
     "rms_px", "views": [{"name", "rvec", "tvec", "rms_px"}], "stddev": {...},
     "iterations", "converged"}

plus ``"message"`` (why it stopped) and ``"cost_history"`` where the
calibrator has them, and ``"covariance"``: the covariance of the intrinsics
and of every pose (:class:`calib.covariance.ParameterCovariance`, what
``zhangbench uncertainty`` propagates to pixels), where there is one.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from scenes.errors import InputError

from calib.covariance import CovarianceFileError, ParameterCovariance
from calib.model import Model, ModelError
from scenes.camera import Camera, CameraError
from scenes.io import read_json, write_json

FORMAT = "zhangbench.calibration/1"

#: The model flags with their defaults (OpenCV's default model), as a plain dict: ``Model().to_dict()``.
DEFAULT_MODEL = Model().to_dict()


class CalibrationFileError(InputError):
    """A calibration file that is not valid; the message names the file and field."""


@dataclasses.dataclass
class CalibrationResult:
    """What a calibrator found, shaped like ``cv2.calibrateCamera``'s outputs.

    Attributes
    ----------
    method : str
        ``"zhang"``, ``"opencv"``, ``"mrcal"`` or a user's name.
    model : Model
        The model flags (:class:`calib.model.Model`; a dict of flags is turned into one).
    camera : Camera
        Estimated intrinsics and distortion.
    rms : float, pixels
        OpenCV's RMS: ``sqrt(sum |e|^2 / N_points)`` over all views.
    view_names : list of str
    rvecs, tvecs : list of (3,) ndarray
        Per-view board-to-camera pose (radians; metres, or the unit of the object points).
    per_view_rms : (V,) ndarray, pixels
    stddev : dict of str to float
        Standard deviations of the estimated intrinsics and distortion
        (``fx fy cx cy skew k1 k2 p1 p2 k3``), pixels or dimensionless;
        parameters held fixed are absent.
    iterations : int
    converged : bool
    message : str
        Why the optimiser stopped.
    cost_history : list of float
        Sum of squared residuals (pixels^2) after each iteration, the initial one first.
    stages : dict
        Intermediate stages for people who learn from them (calibrator specific).
    covariance : ParameterCovariance or None
        Covariance of the intrinsics and of every view's pose, where the
        calibrator gives one (:mod:`calib.covariance`).
    """

    method: str
    model: dict
    camera: Camera
    rms: float
    view_names: list
    rvecs: list
    tvecs: list
    per_view_rms: np.ndarray
    stddev: dict = dataclasses.field(default_factory=dict)
    iterations: int = 0
    converged: bool = True
    message: str = ""
    cost_history: list = dataclasses.field(default_factory=list)
    stages: dict = dataclasses.field(default_factory=dict)
    covariance: ParameterCovariance | None = None

    def __post_init__(self) -> None:
        self.model = Model.from_dict(self.model)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) ndarray, pixels."""
        return self.camera.K

    @property
    def dist(self) -> np.ndarray:
        """(5,) ndarray: ``(k1, k2, p1, p2, k3)``."""
        return self.camera.dist_array

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "method": self.method,
            "model": self.model.to_dict(),
            "camera": self.camera.to_json(),
            "rms_px": float(self.rms),
            "views": [
                {
                    "name": n,
                    "rvec": np.asarray(r, float).reshape(3).tolist(),
                    "tvec": np.asarray(t, float).reshape(3).tolist(),
                    "rms_px": float(e),
                }
                for n, r, t, e in zip(self.view_names, self.rvecs, self.tvecs, self.per_view_rms)
            ],
            "stddev": {k: float(v) for k, v in self.stddev.items()},
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "message": self.message,
            "cost_history": [float(c) for c in self.cost_history],
            **({"covariance": self.covariance.to_json()} if self.covariance is not None else {}),
        }

    @classmethod
    def from_json(cls, obj: Any, where: str = "calibration") -> "CalibrationResult":
        if not isinstance(obj, dict):
            raise CalibrationFileError(f"{where}: expected a JSON object")
        if obj.get("format") != FORMAT:
            raise CalibrationFileError(f"{where}: field 'format' must be {FORMAT!r}, got {obj.get('format')!r}")
        for key in ("method", "camera", "rms_px", "views"):
            if key not in obj:
                raise CalibrationFileError(f"{where}: missing field {key!r}")
        try:
            camera = Camera.from_json(obj["camera"], where=f"{where}: camera")
        except CameraError as exc:
            raise CalibrationFileError(str(exc)) from None
        views = obj["views"]
        try:
            names = [str(v["name"]) for v in views]
            rvecs = [np.array(v["rvec"], float).reshape(3) for v in views]
            tvecs = [np.array(v["tvec"], float).reshape(3) for v in views]
            per_view = np.array([float(v.get("rms_px", np.nan)) for v in views])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationFileError(f"{where}: 'views' entries need name, rvec [3], tvec [3] ({exc})") from None
        try:
            model = Model.from_dict(obj.get("model", {}), where=f"{where}: model")
        except ModelError as exc:
            raise CalibrationFileError(str(exc)) from None
        covariance = None
        if obj.get("covariance") is not None:
            try:
                covariance = ParameterCovariance.from_json(obj["covariance"], len(names), where=f"{where}: covariance")
            except CovarianceFileError as exc:
                raise CalibrationFileError(str(exc)) from None
        return cls(
            method=str(obj["method"]),
            model=model,
            camera=camera,
            rms=float(obj["rms_px"]),
            view_names=names,
            rvecs=rvecs,
            tvecs=tvecs,
            per_view_rms=per_view,
            stddev={k: float(v) for k, v in obj.get("stddev", {}).items()},
            iterations=int(obj.get("iterations", 0)),
            converged=bool(obj.get("converged", True)),
            message=str(obj.get("message", "")),
            cost_history=list(obj.get("cost_history", [])),
            covariance=covariance,
        )


def write_calibration(path: str | os.PathLike, result: CalibrationResult) -> Path:
    """Write a calibration result atomically."""
    return write_json(path, result.to_json())


def read_calibration(path: str | os.PathLike) -> CalibrationResult:
    """Read a calibration result; errors name the file and field."""
    path = Path(path)
    try:
        obj = read_json(path, "calibration file")
    except (FileNotFoundError, ValueError) as exc:
        raise CalibrationFileError(str(exc)) from None
    return CalibrationResult.from_json(obj, where=str(path))
