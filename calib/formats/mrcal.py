"""mrcal's ``.cameramodel``: a Python-literal dict with ``lensmodel``, ``intrinsics``, ``extrinsics``, ``imagersize``.

::

    {
        'lensmodel':  'LENSMODEL_OPENCV5',
        'intrinsics': [ fx, fy, cx, cy, k1, k2, p1, p2, k3, ],
        'extrinsics': [ 0., 0., 0., 0., 0., 0., ],
        'imagersize': [ w, h, ],
    }

``LENSMODEL_OPENCV5`` is OpenCV's 5-coefficient model (the same projection
formula), ``LENSMODEL_OPENCV4`` the same without k3, written when k3 is zero
(the model fixed it, or it came out exactly zero); ``LENSMODEL_OPENCV8`` is
the rational model and ``LENSMODEL_OPENCV12`` the thin prism (OpenCV's order
and formula). mrcal has no Kannala-Brandt model: a fisheye is refused.
mrcal's pixel coordinates
put integers at pixel centres like OpenCV's and ours, so nothing is
converted. ``extrinsics`` is ``rt_cam_ref`` (a Rodrigues vector and a
translation, reference to camera); a single calibrated camera *is* the
reference, so it is zero. No ``optimization_inputs`` are written: a model
read from this file projects, but mrcal cannot compute its uncertainty.
"""

from __future__ import annotations

import ast

import numpy as np

from calib.formats.common import FormatError, imported_result, make_camera, refuse_lens
from calib.result import CalibrationResult
from scenes.camera import Camera
from scenes.io import integer, numbers

NAME = "mrcal"
SUFFIX = ".cameramodel"


#: Our lens model -> mrcal's (brown_conrady: OPENCV5, or OPENCV4 when k3 is zero).
LENSMODELS = {"brown_conrady": "LENSMODEL_OPENCV5", "rational": "LENSMODEL_OPENCV8",
              "thin_prism": "LENSMODEL_OPENCV12"}


def lensmodel_of(camera: Camera) -> str:
    lensmodel = refuse_lens(camera, "mrcal .cameramodel", LENSMODELS)
    return "LENSMODEL_OPENCV4" if lensmodel == "LENSMODEL_OPENCV5" and camera.dist[4] == 0.0 else lensmodel


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    lensmodel = lensmodel_of(camera)
    intr = [camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist[: 4 if lensmodel.endswith("OPENCV4") else None]]
    w, h = camera.image_size

    def lst(values):
        return "[ " + " ".join(f"{float(v)!r}," for v in values) + " ]"

    return (
        f"# camera {camera_name!r}, calibrated by zhangbench ({result.method}), RMS {float(result.rms):.6g} px\n"
        "{\n"
        f"    'lensmodel':  '{lensmodel}',\n"
        "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n"
        f"    'intrinsics': {lst(intr)},\n"
        "    # extrinsics are rt_fromref\n"
        f"    'extrinsics': {lst([0.0] * 6)},\n"
        f"    'imagersize': [ {int(w)}, {int(h)}, ],\n"
        "}\n"
    )


def looks_like(text: str) -> bool:
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    return body.lstrip().startswith("{") and ("'lensmodel'" in body or '"lensmodel"' in body)


def loads(text: str, where: str, method: str) -> CalibrationResult:
    """A calibration from ``.cameramodel`` text (OPENCV4, OPENCV5 or PINHOLE models)."""
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    try:
        obj = ast.literal_eval(body)
    except (ValueError, SyntaxError, RecursionError, MemoryError) as exc:
        raise FormatError(f"{where}: not a .cameramodel (a Python-literal dict): {exc}") from None
    if not isinstance(obj, dict):
        raise FormatError(f"{where}: a .cameramodel is a dict")
    lensmodel = obj.get("lensmodel")
    n_dist = {"LENSMODEL_PINHOLE": 0, "LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8,
              "LENSMODEL_OPENCV12": 12}.get(lensmodel)
    if n_dist is None:
        raise FormatError(f"{where}: lensmodel {lensmodel!r} is not supported; zhangbench reads LENSMODEL_PINHOLE, "
                          "LENSMODEL_OPENCV4, LENSMODEL_OPENCV5, LENSMODEL_OPENCV8 and LENSMODEL_OPENCV12")
    if "intrinsics" not in obj or "imagersize" not in obj:
        raise FormatError(f"{where}: needs numeric 'intrinsics' and 'imagersize'")
    intr = numbers(obj["intrinsics"], f"{where}: intrinsics ({lensmodel})", (4 + n_dist,), error=FormatError).tolist()
    size = [integer(v, f"{where}: imagersize", lo=1, error=FormatError)
            for v in numbers(obj["imagersize"], f"{where}: imagersize", (2,), error=FormatError)]
    ext = obj.get("extrinsics")
    if ext is not None and np.any(numbers(ext, f"{where}: extrinsics", (None,), error=FormatError) != 0):
        note = "; its extrinsics (rt_cam_ref) are not zero, and are ignored (zhangbench scores one camera)"
    else:
        note = ""
    lens = {8: "rational", 12: "thin_prism"}.get(n_dist, "brown_conrady")
    dist = (intr[4:] + [0.0] * 5)[:5] if lens == "brown_conrady" else intr[4:]
    camera = make_camera(where, size, intr[0], intr[1], intr[2], intr[3], 0.0, dist, lens)
    return imported_result(camera, method, message=f"imported from mrcal .cameramodel {where}{note}")
