"""The calibration result every calibrator returns (``zhangbench.calibration/1``).

Format, from ``../shared/DESIGN.md``::

    {"format": "zhangbench.calibration/1", "method", "model": {...flags}, "camera",
     "rms_px", "views": [{"name", "rvec", "tvec", "rms_px"}], "stddev": {...},
     "iterations", "converged"}

plus ``"message"`` (why it stopped) and ``"cost_history"`` where the
calibrator has them, ``"dataset"`` (``{"spec_hash"}`` of the dataset the
observations came from, when known), ``"suspect_views"`` (views whose RMS
is far above the others', :func:`suspect_views`) and ``"covariance"``: the
covariance of the intrinsics and of every pose
(:class:`calib.covariance.ParameterCovariance`, what ``zhangbench
uncertainty`` propagates to pixels), where there is one. Reading refuses
non-finite numbers and a result without views.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from scenes.errors import InputError

from calib.covariance import CovarianceFileError, ParameterCovariance
from calib.model import Model, ModelError
from scenes.camera import Camera, CameraError
from scenes.io import flag, integer, number, numbers, read_json, write_json
from scenes.spec import check_dataset_record
from calib.errors import CalibrationFileError  # noqa: F401 (defined with every error class)

FORMAT = "zhangbench.calibration/1"

#: The model flags with their defaults (OpenCV's default model), as a plain dict: ``Model().to_dict()``.
DEFAULT_MODEL = Model().to_dict()


#: A view is suspect when its RMS exceeds SUSPECT_RATIO x the median per-view RMS *and* SUSPECT_FLOOR_PX.
#: Why 5: the median is the noise's own scale (robust while fewer than half the views are bad). For an
#: honest view of N >= 4 points with Gaussian noise, RMS^2 / sigma^2 is about chi^2 with >= 2 degrees of
#: freedom over their number, whose median is 0.69 (RMS 0.83 sigma) and whose chance of exceeding
#: (5 x 0.83)^2 = 17.3 is e^-17.3 ~ 3e-8: an honest view is practically never flagged, while a view with
#: wrong correspondences (tens of pixels) always is. The floor keeps noise-free data (RMS ~1e-10 px)
#: from flagging round-off: below 0.1 px any view fits better than a corner detector measures.
SUSPECT_RATIO = 5.0
SUSPECT_FLOOR_PX = 0.1
#: Fewer views than this give no meaningful median.
SUSPECT_MIN_VIEWS = 3


def suspect_views(view_names, per_view_rms) -> list[dict]:
    """Views whose RMS is far above the others' (:data:`SUSPECT_RATIO`): likely wrong correspondences.

    Returns
    -------
    list of {"name", "rms_px", "reason"}
    """
    rms = np.asarray(per_view_rms, float).reshape(-1)
    finite = rms[np.isfinite(rms)]
    if finite.size < SUSPECT_MIN_VIEWS:
        return []
    median = float(np.median(finite))
    limit = max(SUSPECT_RATIO * median, SUSPECT_FLOOR_PX)
    out = []
    for name, r in zip(view_names, rms):
        if math.isfinite(r) and r > limit:
            out.append({"name": str(name), "rms_px": float(r),
                        "reason": f"RMS {r:.3g} px is {r / median if median > 0 else math.inf:.0f}x the median per-view "
                                  f"RMS {median:.3g} px (limit {SUSPECT_RATIO:g}x and {SUSPECT_FLOOR_PX:g} px): "
                                  "wrong correspondences or another camera?"})
    return out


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
        Standard deviations of the estimated intrinsics and distortion, named as the camera's
        lens model names them (:attr:`scenes.lenses.LensModel.param_names`; brown_conrady's
        ``fx fy cx cy skew k1 k2 p1 p2 k3``), pixels or dimensionless;
        parameters held fixed are absent.
    iterations : int
    converged : bool
    message : str
        Why the optimiser stopped.
    cost_history : list of float
        Sum of squared residuals (pixels^2) after each iteration, the initial one first.
    stages : dict
        Intermediate stages for people who learn from them (calibrator specific).
    dataset : dict or None
        ``{"spec_hash"}`` of the dataset the observations came from (:func:`scenes.spec.dataset_record`).
    covariance : ParameterCovariance or None
        Covariance of the intrinsics and of every view's pose, where the
        calibrator gives one (:mod:`calib.covariance`).
    board_warp : dict or None
        With ``model.board_warp``: the board's bow as mrcal's ``calobject_warp``
        (:mod:`scenes.board_shape`), ``{"board_warp_m": (2,), "board_warp_stddev_m": (2,),
        "board_warp_covariance_m2": (2, 2)}`` (metres, metres^2; the last two where known).
        Files carry the three as top-level fields.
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
    dataset: dict | None = None
    covariance: ParameterCovariance | None = None
    board_warp: dict | None = None

    def __post_init__(self) -> None:
        self.model = Model.from_dict(self.model)

    @property
    def suspect_views(self) -> list[dict]:
        """:func:`suspect_views` of this result."""
        return suspect_views(self.view_names, self.per_view_rms)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) ndarray, pixels."""
        return self.camera.K

    @property
    def dist(self) -> np.ndarray:
        """(n,) ndarray: the lens coefficients in the table's order (brown_conrady ``(k1, k2, p1, p2, k3)``)."""
        return self.camera.dist_array

    def to_json(self) -> dict[str, Any]:
        obj = {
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
            **({k: np.asarray(v, float).tolist() for k, v in self.board_warp.items()} if self.board_warp else {}),
        }
        suspects = self.suspect_views
        if suspects:
            obj["suspect_views"] = suspects
        if self.dataset:
            obj["dataset"] = dict(self.dataset)
        return obj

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
        names, rvecs, tvecs, per_view = _views(obj["views"], where)
        rms = _finite_number(obj["rms_px"], f"{where}: 'rms_px'", lo=0.0)
        stddev = obj.get("stddev", {})
        if not isinstance(stddev, dict):
            raise CalibrationFileError(f"{where}: 'stddev' must be an object of parameter: number")
        stddev = {str(k): _finite_number(x, f"{where}: stddev.{k}", lo=0.0) for k, x in stddev.items()}
        history = obj.get("cost_history", [])
        if not isinstance(history, list):
            raise CalibrationFileError(f"{where}: 'cost_history' must be a list of numbers")
        history = [_finite_number(c, f"{where}: cost_history[{i}]") for i, c in enumerate(history)]
        try:
            dataset = check_dataset_record(obj.get("dataset"), where)
        except InputError as exc:
            raise CalibrationFileError(str(exc)) from None
        model = _model(obj, camera, where)
        covariance = _covariance(obj, camera, len(names), where)
        if not isinstance(obj["method"], str) or not obj["method"]:
            raise CalibrationFileError(f"{where}: 'method' must be a non-empty string, got {obj['method']!r:.40}")
        message = obj.get("message", "")
        if not isinstance(message, str):
            raise CalibrationFileError(f"{where}: 'message' must be a string, got {type(message).__name__}")
        board_warp = _board_warp(obj, where)
        return cls(
            method=obj["method"],
            model=model,
            camera=camera,
            rms=rms,
            view_names=names,
            rvecs=rvecs,
            tvecs=tvecs,
            per_view_rms=per_view,
            stddev=stddev,
            iterations=integer(obj.get("iterations", 0), f"{where}: 'iterations'", lo=0, error=CalibrationFileError),
            converged=flag(obj.get("converged", True), f"{where}: 'converged'", error=CalibrationFileError),
            message=message,
            cost_history=history,
            dataset=dataset,
            covariance=covariance,
            board_warp=board_warp,
        )


def _views(views: Any, where: str) -> tuple:
    """The ``views`` list of a result file, checked: names, rvecs, tvecs, per-view RMS.

    Returns
    -------
    names : list of str
    rvecs, tvecs : list of (3,) float arrays
        Board-to-camera rotation vectors (rad) and translations (m).
    per_view : (V,) float array
        Per-view RMS reprojection error (px), NaN where the file has none.
    """
    if not isinstance(views, list) or not views:
        raise CalibrationFileError(f"{where}: 'views' must be a non-empty list")
    names, rvecs, tvecs, per_view = [], [], [], []
    for i, v in enumerate(views):
        vw = f"{where}: views[{i}]"
        if not isinstance(v, dict) or not isinstance(v.get("name"), str) or not v["name"]:
            raise CalibrationFileError(f"{vw} must be an object with a 'name' string, rvec [3], tvec [3]")
        vw = f"{where}: view {v['name']!r}"
        names.append(v["name"])
        rvecs.append(_finite_vector(v.get("rvec"), 3, f"{vw} 'rvec'"))
        tvecs.append(_finite_vector(v.get("tvec"), 3, f"{vw} 'tvec'"))
        per_view.append(_finite_number(v["rms_px"], f"{vw} 'rms_px'", lo=0.0) if "rms_px" in v else np.nan)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise CalibrationFileError(f"{where}: duplicate view name(s) {dup}")
    per_view = np.array(per_view, float)
    return names, rvecs, tvecs, per_view


def _model(obj: dict, camera: Camera, where: str) -> Model:
    """The result file's ``model`` record, checked against the camera's lens model."""
    try:
        model = Model.from_dict(obj.get("model", {}), where=f"{where}: model")
    except ModelError as exc:
        raise CalibrationFileError(str(exc)) from None
    if model.lens != camera.model:
        raise CalibrationFileError(f"{where}: model.lens is {model.lens!r} but camera.model is {camera.model!r}; "
                                   "a calibration's camera has the lens model it was fitted with")
    return model


def _covariance(obj: dict, camera: Camera, n_views: int, where: str) -> "ParameterCovariance | None":
    """The result file's optional ``covariance``, checked against the camera's parameters."""
    covariance = None
    if obj.get("covariance") is not None:
        try:
            covariance = ParameterCovariance.from_json(obj["covariance"], n_views, where=f"{where}: covariance")
        except CovarianceFileError as exc:
            raise CalibrationFileError(str(exc)) from None
        if covariance.params != camera.param_names:
            raise CalibrationFileError(f"{where}: covariance.params {list(covariance.params)} are not the "
                                       f"parameters of camera.model {camera.model!r} {list(camera.param_names)}")
    return covariance


#: The board-warp fields of a result file and their shapes.
BOARD_WARP_FIELDS = {"board_warp_m": (2,), "board_warp_stddev_m": (2,), "board_warp_covariance_m2": (2, 2)}


def _board_warp(obj: dict, where: str) -> dict | None:
    """The ``board_warp_*`` fields of a result file, validated (None when it has none)."""
    if "board_warp_m" not in obj:
        return None
    out = {}
    for key, shape in BOARD_WARP_FIELDS.items():
        if key not in obj:
            continue
        try:
            a = np.array(obj[key], dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or not np.all(np.isfinite(a)):
            raise CalibrationFileError(f"{where}: '{key}' must be finite numbers of shape {list(shape)}, got {obj[key]!r}")
        out[key] = a
    return out


def _finite_number(value: Any, where: str, lo: float | None = None) -> float:
    return number(value, where, lo=lo, error=CalibrationFileError)


def _finite_vector(value: Any, n: int, where: str) -> np.ndarray:
    return numbers(value, where, (n,), error=CalibrationFileError)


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
