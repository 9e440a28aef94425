"""COLMAP's ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...``, model OPENCV, FULL_OPENCV or OPENCV_FISHEYE.

- ``OPENCV``: ``fx fy cx cy k1 k2 p1 p2`` (COLMAP's ``OpenCVCameraModel``,
  OpenCV's formula without k3), written for brown_conrady when k3 is zero;
- ``FULL_OPENCV``: ``fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6`` (the rational
  model; ``k4 = k5 = k6 = 0`` gives brown_conrady), written for brown_conrady
  when k3 is not zero and for the rational lens;
- ``OPENCV_FISHEYE``: ``fx fy cx cy k1 k2 k3 k4`` (``cv::fisheye``'s model), for the fisheye.

COLMAP has no OpenCV thin-prism model (its ``THIN_PRISM_FISHEYE`` is a
different, fisheye one): a thin_prism camera is refused.

Pixels: COLMAP puts the centre of the top-left pixel at (0.5, 0.5) (its
image coordinates count pixel *edges* from the image corner), OpenCV and
zhangbench at (0, 0) (:mod:`scenes.conventions`). So ``cx_colmap = cx + 0.5``
and ``cy_colmap = cy + 0.5``; the focal lengths and coefficients are the same.
Reading converts back, and also takes COLMAP's ``SIMPLE_PINHOLE``,
``PINHOLE``, ``SIMPLE_RADIAL`` and ``RADIAL`` models.
"""

from __future__ import annotations

import math

from calib.formats.common import FormatError, imported_result, make_camera, refuse_lens
from calib.result import CalibrationResult
from scenes.camera import Camera

NAME = "colmap"
SUFFIX = ".txt"

#: COLMAP's pixel coordinate of the centre of the top-left pixel, minus ours.
COLMAP_PIXEL_OFFSET = 0.5

_HEADER = (
    "# Camera list with one line of data per camera:\n"
    "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
    "# Number of cameras: 1\n"
)


#: Our lens model -> COLMAP's (brown_conrady: OPENCV when k3 is zero, else FULL_OPENCV).
MODELS = {"brown_conrady": "FULL_OPENCV", "rational": "FULL_OPENCV", "fisheye": "OPENCV_FISHEYE"}


def model_of(camera: Camera) -> str:
    model = refuse_lens(camera, "COLMAP cameras.txt", MODELS)
    return "OPENCV" if camera.model == "brown_conrady" and camera.dist[4] == 0.0 else model


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    model = model_of(camera)
    params = [camera.fx, camera.fy, camera.cx + COLMAP_PIXEL_OFFSET, camera.cy + COLMAP_PIXEL_OFFSET]
    d = list(camera.dist)
    if model == "OPENCV":
        params += d[:4]
    elif model == "FULL_OPENCV":
        params += (d + [0.0] * 3)[:8]  # brown_conrady: k4 = k5 = k6 = 0
    else:
        params += d  # OPENCV_FISHEYE: k1 k2 k3 k4
    w, h = camera.image_size
    return _HEADER + f"1 {model} {int(w)} {int(h)} " + " ".join(repr(float(p)) for p in params) + "\n"


def looks_like(text: str) -> bool:
    line = _data_line(text)
    return line is not None and len(line.split()) >= 5 and line.split()[1].isupper() and line.split()[0].isdigit()


def _data_line(text: str) -> str | None:
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return line.strip()
    return None


#: model -> (number of params, function params -> (fx, fy, cx, cy, dist5) in COLMAP's pixels)
_MODELS = {
    "SIMPLE_PINHOLE": (3, lambda p: (p[0], p[0], p[1], p[2], (0, 0, 0, 0, 0))),
    "PINHOLE": (4, lambda p: (p[0], p[1], p[2], p[3], (0, 0, 0, 0, 0))),
    "SIMPLE_RADIAL": (4, lambda p: (p[0], p[0], p[1], p[2], (p[3], 0, 0, 0, 0))),
    "RADIAL": (5, lambda p: (p[0], p[0], p[1], p[2], (p[3], p[4], 0, 0, 0))),
    "OPENCV": (8, lambda p: (p[0], p[1], p[2], p[3], (p[4], p[5], p[6], p[7], 0))),
    "FULL_OPENCV": (12, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:12]))),
    "OPENCV_FISHEYE": (8, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:8]))),
}


def loads(text: str, where: str, method: str) -> CalibrationResult:
    """The first camera of a ``cameras.txt``."""
    line = _data_line(text)
    if line is None:
        raise FormatError(f"{where}: no camera line in this cameras.txt")
    fields = line.split()
    if len(fields) < 4:
        raise FormatError(f"{where}: a camera line is 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {line!r}")
    model = fields[1]
    if model not in _MODELS:
        raise FormatError(f"{where}: COLMAP camera model {model!r} is not supported; zhangbench reads "
                          f"{', '.join(_MODELS)}")
    n, unpack = _MODELS[model]
    try:
        w, h = int(fields[2]), int(fields[3])
        params = [float(v) for v in fields[4:]]
    except ValueError as exc:
        raise FormatError(f"{where}: {line[:80]!r}: {exc}") from None
    bad = [v for v, x in zip(fields[4:], params) if not math.isfinite(x)]
    if bad:
        raise FormatError(f"{where}: COLMAP parameter {bad[0][:40]!r} is not a finite number")
    if len(params) != n:
        raise FormatError(f"{where}: COLMAP model {model} has {n} parameters, got {len(params)}")
    fx, fy, cx, cy, dist = unpack(params)
    lens = "fisheye" if model == "OPENCV_FISHEYE" else "brown_conrady"
    if model == "FULL_OPENCV":
        lens = "rational" if any(dist[5:]) else "brown_conrady"
        dist = dist if lens == "rational" else dist[:5]
    camera = make_camera(where, (w, h), fx, fy, cx - COLMAP_PIXEL_OFFSET, cy - COLMAP_PIXEL_OFFSET, 0.0, dist, lens)
    return imported_result(camera, method, message=f"imported from COLMAP cameras.txt {where} (model {model})")
