"""Calibrations to and from the files other tools read: OpenCV, ROS, mrcal, COLMAP, Kalibr.

One module per format, each with ``NAME``, ``SUFFIX``, ``dumps(result,
camera, camera_name) -> str``, ``looks_like(...)`` and ``loads(...,
where, method) -> CalibrationResult``:

==========  =========================================  ===============================
``--to``    file                                        conversion
==========  =========================================  ===============================
opencv      FileStorage YAML (calibration.cpp sample)   none
ros         camera_info YAML, plumb_bob                 none (P = [K | 0], R = I)
mrcal       ``.cameramodel``, OPENCV5 / OPENCV4         none
colmap      ``cameras.txt``, OPENCV / FULL_OPENCV       cx, cy + 0.5 (COLMAP's pixels)
kalibr      camchain YAML, pinhole-radtan               none; k3 must be 0
==========  =========================================  ===============================

Per lens model (:mod:`scenes.lenses`); a pair not listed is refused with the reason:

==============  ==================  ====================  ===================  ==============  ===============
lens            opencv              ros                   mrcal                colmap          kalibr
==============  ==================  ====================  ===================  ==============  ===============
brown_conrady   5 coefficients      plumb_bob             OPENCV5 / OPENCV4    OPENCV / FULL   pinhole-radtan
rational        8                   rational_polynomial   OPENCV8              FULL_OPENCV     refused
thin_prism      12                  refused               OPENCV12             refused         refused
fisheye         fisheye_model 1, 4  equidistant           refused              OPENCV_FISHEYE  pinhole-equi
==============  ==================  ====================  ===================  ==============  ===============

None of them holds a skew: :func:`export_text` refuses a non-zero skew unless
``drop_skew``. :func:`read_calibration_any` reads our
``zhangbench.calibration/1`` JSON or any of these (told apart by content), so
``zhangbench score`` can score a calibration made elsewhere.
"""

from __future__ import annotations

import os
from pathlib import Path

from calib.formats import colmap, kalibr, mrcal, opencv, ros
from calib.formats.common import FormatError, camera_for_export
from calib.result import CalibrationResult, read_calibration
from scenes.errors import InputError
from scenes.io import load_yaml

#: ``--to`` name -> module
FORMATS = {m.NAME: m for m in (opencv, ros, mrcal, colmap, kalibr)}

__all__ = ["FORMATS", "FormatError", "export_text", "read_calibration_any"]


def export_text(result: CalibrationResult, fmt: str, *, drop_skew: bool = False, camera_name: str = "camera",
                where: str = "calibration") -> str:
    """The text of ``result`` in format ``fmt``.

    Parameters
    ----------
    result : CalibrationResult
    fmt : str
        A key of :data:`FORMATS`.
    drop_skew : bool
        Write a camera with a non-zero skew as if it had none (otherwise refused).
    camera_name : str
        The camera's name where the format has one (ROS's ``camera_name``, Kalibr's topic).
    where : str
        Names the calibration in error messages (its file).

    Raises
    ------
    FormatError
        Unknown format, a skew (without ``drop_skew``) or a coefficient the format cannot hold.
    """
    if fmt not in FORMATS:
        raise FormatError(f"unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
    module = FORMATS[fmt]
    camera = camera_for_export(result.camera, fmt, drop_skew, where)
    try:
        return module.dumps(result, camera, camera_name)
    except FormatError as exc:
        text = str(exc)
        raise FormatError(text if text.startswith(where) else f"{where}: {text}") from None


def read_calibration_any(path: str | os.PathLike) -> CalibrationResult:
    """A calibration from our JSON or from an OpenCV, ROS, mrcal, COLMAP or Kalibr file.

    The format is told by content: JSON (``{``, unless it is a ``.cameramodel``), OpenCV
    FileStorage (``%YAML`` and ``!!opencv-matrix``), an mrcal ``.cameramodel``
    (a Python-literal dict with ``lensmodel``), a COLMAP camera line, or YAML
    with ROS's (``camera_matrix`` + ``distortion_model``) or Kalibr's
    (``camN: {camera_model...}``) fields. Imported results are named after the
    file (``method`` = its stem) and carry poses only where the file has them
    (OpenCV's ``extrinsic_parameters``).

    Raises
    ------
    FormatError
        An unreadable file, or none of these formats; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"calibration file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: cannot read ({exc})") from None
    where, method = str(path), path.stem
    stripped = text.lstrip()
    if stripped.startswith("{") and not mrcal.looks_like(text):
        return read_calibration(path)  # ours (its errors say what is wrong with the JSON)
    if opencv.looks_like(text):
        return opencv.loads(text, where, method)
    if mrcal.looks_like(text):
        return mrcal.loads(text, where, method)
    if colmap.looks_like(text):
        return colmap.loads(text, where, method)
    import yaml  # noqa: PLC0415 (measured cost: ~0.1 s to import; only ROS and Kalibr files)

    try:
        obj = load_yaml(text, where)
    except InputError as exc:
        raise FormatError(str(exc)) from None
    except yaml.YAMLError as exc:
        raise FormatError(f"{path}: not JSON, a .cameramodel, a COLMAP camera line or YAML ({str(exc).splitlines()[0]})") from None
    if ros.looks_like(obj):
        return ros.loads(obj, where, method)
    if kalibr.looks_like(obj):
        return kalibr.loads(obj, where, method)
    raise FormatError(
        f"{path}: not a calibration zhangbench reads (zhangbench.calibration/1 JSON, OpenCV FileStorage YAML, ROS "
        "camera_info YAML, mrcal .cameramodel, COLMAP cameras.txt or Kalibr camchain YAML)"
    )
