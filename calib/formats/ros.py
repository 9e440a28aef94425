"""ROS ``sensor_msgs/CameraInfo`` calibration YAML, as ``camera_calibration_parsers`` writes it.

::

    image_width: 640
    image_height: 480
    camera_name: camera
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: identity}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}

(block style, one key a line, as the ROS writer does). ``plumb_bob`` is
OpenCV's 5-coefficient Brown-Conrady model, ``rational_polynomial`` OpenCV's
8-coefficient rational one (k1 k2 p1 p2 k3 k4 k5 k6) and ``equidistant``
OpenCV's fisheye (k1 k2 k3 k4; ``image_geometry`` projects it with
``cv::fisheye``); ROS has no thin-prism model (refused). ROS's pixels are
OpenCV's, so nothing is converted. A monocular camera has no rectification: R is the
identity and P = [K | 0], the camera of the rectified (undistorted) image
with the same intrinsics (ROS's calibrator instead scales P to an optimal
new camera matrix; both are valid CameraInfo).
"""

from __future__ import annotations

import re

import numpy as np

from calib.formats.common import FormatError, dist5, imported_result, make_camera, refuse_lens, yaml_list
from calib.result import CalibrationResult
from scenes.camera import Camera
from scenes.io import integer, numbers


NAME = "ros"
SUFFIX = ".yaml"


def _matrix(name: str, rows: int, cols: int, data) -> str:
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: {yaml_list(data)}\n"


#: Our lens model -> ROS's distortion_model.
DISTORTION_MODELS = {"brown_conrady": "plumb_bob", "rational": "rational_polynomial", "fisheye": "equidistant"}


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    distortion_model = refuse_lens(camera, "ROS camera_info", DISTORTION_MODELS)
    K = np.asarray(camera.K, float)
    P = np.hstack([K, np.zeros((3, 1))])
    w, h = camera.image_size
    return (
        f"image_width: {int(w)}\n"
        f"image_height: {int(h)}\n"
        f"camera_name: {_name(camera_name)}\n"
        + _matrix("camera_matrix", 3, 3, K.ravel())
        + f"distortion_model: {distortion_model}\n"
        + _matrix("distortion_coefficients", 1, len(camera.dist), camera.dist)
        + _matrix("rectification_matrix", 3, 3, np.eye(3).ravel())
        + _matrix("projection_matrix", 3, 4, P.ravel())
    )


def _name(name: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_/]*", name):
        raise FormatError(f"camera name {name!r}: ROS names are letters, digits, '_' and '/', starting with a letter or '_'")
    return name


def looks_like(obj) -> bool:
    return isinstance(obj, dict) and "camera_matrix" in obj and "distortion_model" in obj


def _read_matrix(obj: dict, key: str, where: str, shape: tuple[int, int] | None) -> np.ndarray:
    m = obj.get(key)
    if not isinstance(m, dict) or not {"rows", "cols", "data"} <= set(m):
        raise FormatError(f"{where}: field {key!r} must have rows, cols and data")
    rows = integer(m["rows"], f"{where}: {key}.rows", lo=1, hi=16, error=FormatError)
    cols = integer(m["cols"], f"{where}: {key}.cols", lo=1, hi=16, error=FormatError)
    data = numbers(m["data"], f"{where}: {key}.data", (None,), error=FormatError)
    if data.size != rows * cols or (shape is not None and (rows, cols) != shape):
        raise FormatError(f"{where}: field {key!r} is {rows} x {cols} with {data.size} values"
                          + (f"; expected {shape[0]} x {shape[1]}" if shape else ""))
    return data.reshape(rows, cols)


def loads(obj: dict, where: str, method: str) -> CalibrationResult:
    """A calibration from a parsed camera_info YAML (a dict)."""
    model = obj.get("distortion_model")
    lenses_of = {v: k for k, v in DISTORTION_MODELS.items()}
    if model not in lenses_of:
        raise FormatError(f"{where}: distortion_model {model!r} is not supported; zhangbench reads "
                          + ", ".join(repr(m) for m in lenses_of))
    K = _read_matrix(obj, "camera_matrix", where, (3, 3))
    D = _read_matrix(obj, "distortion_coefficients", where, None).ravel()
    R = obj.get("rectification_matrix")
    if R is not None and not np.allclose(_read_matrix(obj, "rectification_matrix", where, (3, 3)), np.eye(3), atol=0):
        raise FormatError(f"{where}: rectification_matrix is not the identity (a stereo camera's); only monocular "
                          "calibrations are read")
    size = tuple(integer(obj.get(k), f"{where}: {k}", lo=1, error=FormatError) for k in ("image_width", "image_height"))
    lens = lenses_of[model]
    if lens == "brown_conrady":
        coeffs = dist5(D, model, where)
    elif D.size != {"rational": 8, "fisheye": 4}[lens]:
        raise FormatError(f"{where}: distortion_model {model} has {8 if lens == 'rational' else 4} coefficients, "
                          f"got {D.size}")
    else:
        coeffs = tuple(D)
    camera = make_camera(where, size, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], coeffs, lens)
    return imported_result(camera, method, message=f"imported from ROS camera_info YAML {where}")
