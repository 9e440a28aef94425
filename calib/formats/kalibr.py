"""Kalibr's camchain YAML for one camera: ``pinhole`` projection, ``radtan`` or ``equidistant`` distortion.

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
(calibrate with ``--radial 2``). ``pinhole-equi`` (``distortion_model:
equidistant``, ``distortion_coeffs: [k1, k2, k3, k4]``) is OpenCV's fisheye
model, for the fisheye lens. Kalibr has no rational or thin-prism model
(refused). Kalibr's pixels are OpenCV's; nothing is converted.
"""

from __future__ import annotations

from calib.formats.common import FormatError, imported_result, make_camera, refuse_lens, yaml_list
from calib.result import CalibrationResult
from scenes.camera import Camera
from scenes.io import integer, numbers

NAME = "kalibr"
SUFFIX = ".yaml"


#: Our lens model -> Kalibr's distortion model (on its pinhole projection).
DISTORTION_MODELS = {"brown_conrady": "radtan", "fisheye": "equidistant"}


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    distortion_model = refuse_lens(camera, "Kalibr camchain", DISTORTION_MODELS)
    coeffs = list(camera.dist)
    if distortion_model == "radtan":
        coeffs = _radtan(camera)
    w, h = camera.image_size
    topic = "/" + camera_name.strip("/") + "/image_raw" if camera_name.strip("/") else "/cam0/image_raw"
    return (
        "cam0:\n"
        "  camera_model: pinhole\n"
        f"  intrinsics: {yaml_list([camera.fx, camera.fy, camera.cx, camera.cy])}\n"
        f"  distortion_model: {distortion_model}\n"
        f"  distortion_coeffs: {yaml_list(coeffs)}\n"
        f"  resolution: [{int(w)}, {int(h)}]\n"
        f"  rostopic: {topic}\n"
    )


def _radtan(camera: Camera) -> list[float]:
    k1, k2, p1, p2, k3 = camera.dist
    if k3 != 0.0:
        raise FormatError(
            f"k3 = {k3!r} is not zero and Kalibr's radtan model has only k1 k2 r1 r2; calibrate with --radial 2 "
            "(k3 fixed at 0) to export to Kalibr"
        )
    return [k1, k2, p1, p2]


def looks_like(obj) -> bool:
    return isinstance(obj, dict) and any(isinstance(v, dict) and "camera_model" in v for v in obj.values())


def loads(obj: dict, where: str, method: str) -> CalibrationResult:
    """The first camera (``cam0``, else the first key) of a parsed camchain YAML."""
    key = "cam0" if "cam0" in obj else next(k for k, v in obj.items() if isinstance(v, dict) and "camera_model" in v)
    cam = obj[key]
    if cam.get("camera_model") != "pinhole":
        raise FormatError(f"{where}: {key}.camera_model {cam.get('camera_model')!r} is not supported; zhangbench reads 'pinhole'")
    if cam.get("distortion_model") not in ("radtan", "none", "equidistant"):
        raise FormatError(f"{where}: {key}.distortion_model {cam.get('distortion_model')!r} is not supported; "
                          "zhangbench reads 'radtan' and 'equidistant'")
    if "intrinsics" not in cam or "resolution" not in cam:
        raise FormatError(f"{where}: {key} needs intrinsics [fu, fv, pu, pv], distortion_coeffs [k1, k2, r1, r2] "
                          "and resolution [w, h]")
    fu, fv, pu, pv = numbers(cam["intrinsics"], f"{where}: {key}.intrinsics", (4,), error=FormatError)
    equi = cam.get("distortion_model") == "equidistant"
    d = list(numbers(cam.get("distortion_coeffs", [0, 0, 0, 0]),
                     f"{where}: {key}.distortion_coeffs ({'k1 k2 k3 k4' if equi else 'k1 k2 r1 r2'})",
                     (4,), error=FormatError))
    w, h = (integer(v, f"{where}: {key}.resolution", lo=1, error=FormatError)
            for v in numbers(cam["resolution"], f"{where}: {key}.resolution", (2,), error=FormatError))
    camera = make_camera(where, (w, h), fu, fv, pu, pv, 0.0, tuple(d) if equi else (*d, 0.0),
                         "fisheye" if equi else "brown_conrady")
    return imported_result(camera, method, message=f"imported from Kalibr camchain {where} ({key})")
