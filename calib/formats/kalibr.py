"""Kalibr's camchain YAML for one camera: ``pinhole`` projection, ``radtan`` distortion.

::

    cam0:
      camera_model: pinhole
      intrinsics: [fu, fv, pu, pv]
      distortion_model: radtan
      distortion_coeffs: [k1, k2, r1, r2]
      resolution: [w, h]
      rostopic: /cam0/image_raw

Kalibr's ``radtan`` is OpenCV's model with k1 k2 p1 p2 (``r1, r2`` are the
tangential p1, p2) and has no k3: a calibration with a non-zero k3 is refused
(calibrate with ``--radial 2``). Kalibr's pixels are OpenCV's; nothing is converted.
"""

from __future__ import annotations

from calib.formats.common import FormatError, imported_result, make_camera, yaml_list
from calib.result import CalibrationResult
from scenes.camera import Camera
from scenes.io import integer, numbers

NAME = "kalibr"
SUFFIX = ".yaml"


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    k1, k2, p1, p2, k3 = camera.dist
    if k3 != 0.0:
        raise FormatError(
            f"k3 = {k3!r} is not zero and Kalibr's radtan model has only k1 k2 r1 r2; calibrate with --radial 2 "
            "(k3 fixed at 0) to export to Kalibr"
        )
    w, h = camera.image_size
    topic = "/" + camera_name.strip("/") + "/image_raw" if camera_name.strip("/") else "/cam0/image_raw"
    return (
        "cam0:\n"
        "  camera_model: pinhole\n"
        f"  intrinsics: {yaml_list([camera.fx, camera.fy, camera.cx, camera.cy])}\n"
        "  distortion_model: radtan\n"
        f"  distortion_coeffs: {yaml_list([k1, k2, p1, p2])}\n"
        f"  resolution: [{int(w)}, {int(h)}]\n"
        f"  rostopic: {topic}\n"
    )


def looks_like(obj) -> bool:
    return isinstance(obj, dict) and any(isinstance(v, dict) and "camera_model" in v for v in obj.values())


def loads(obj: dict, where: str, method: str) -> CalibrationResult:
    """The first camera (``cam0``, else the first key) of a parsed camchain YAML."""
    key = "cam0" if "cam0" in obj else next(k for k, v in obj.items() if isinstance(v, dict) and "camera_model" in v)
    cam = obj[key]
    if cam.get("camera_model") != "pinhole":
        raise FormatError(f"{where}: {key}.camera_model {cam.get('camera_model')!r} is not supported; zhangbench reads 'pinhole'")
    if cam.get("distortion_model") not in ("radtan", "none"):
        raise FormatError(f"{where}: {key}.distortion_model {cam.get('distortion_model')!r} is not supported; "
                          "zhangbench reads 'radtan'")
    if "intrinsics" not in cam or "resolution" not in cam:
        raise FormatError(f"{where}: {key} needs intrinsics [fu, fv, pu, pv], distortion_coeffs [k1, k2, r1, r2] "
                          "and resolution [w, h]")
    fu, fv, pu, pv = numbers(cam["intrinsics"], f"{where}: {key}.intrinsics", (4,), error=FormatError)
    d = list(numbers(cam.get("distortion_coeffs", [0, 0, 0, 0]), f"{where}: {key}.distortion_coeffs (k1 k2 r1 r2)",
                     (4,), error=FormatError))
    w, h = (integer(v, f"{where}: {key}.resolution", lo=1, error=FormatError)
            for v in numbers(cam["resolution"], f"{where}: {key}.resolution", (2,), error=FormatError))
    camera = make_camera(where, (w, h), fu, fv, pu, pv, 0.0, (*d, 0.0))
    return imported_result(camera, method, message=f"imported from Kalibr camchain {where} ({key})")
