"""What every export format shares: the skew rule, YAML-safe numbers, the imported result."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.result import DEFAULT_MODEL, CalibrationResult
from scenes.camera import Camera, CameraError
from scenes.errors import InputError
from calib.errors import FormatError  # noqa: F401 (defined with every error class)
from scenes.io import integer, number, numbers


def camera_for_export(camera: Camera, fmt: str, drop_skew: bool, where: str) -> Camera:
    """The camera to write: refused if it has a skew the format cannot hold, unless ``drop_skew``.

    None of the export formats has a skew term (OpenCV's and ROS's K could
    hold ``K[0, 1]``, but OpenCV's projection functions ignore it), so a
    non-zero skew is an error unless the caller accepts a camera without it,
    whose projection differs from the calibration's by up to
    ``|skew| * |y_normalised|`` pixels.
    """
    if camera.skew != 0.0:
        if not drop_skew:
            raise FormatError(
                f"{where}: camera.skew = {camera.skew!r} px is not zero and the {fmt} format has no skew term; "
                "pass --drop-skew to export the camera without it (its projection then differs from this "
                "calibration's), or calibrate without --skew"
            )
        camera = dataclasses.replace(camera, skew=0.0)
    return camera


def yaml_float(x: float) -> str:
    """``repr(x)`` in a spelling every YAML 1.1 reader takes as a float (``1e-05`` -> ``1.0e-05``)."""
    x = float(x)
    if not math.isfinite(x):
        raise FormatError(f"cannot write the non-finite number {x!r}")
    text = repr(x)
    if "e" in text:
        mant, exp = text.split("e")
        if "." not in mant:
            mant += ".0"
        if exp[0] not in "+-":
            exp = "+" + exp
        text = f"{mant}e{exp}"
    return text


def yaml_list(values) -> str:
    return "[" + ", ".join(yaml_float(v) for v in values) + "]"


def refuse_lens(camera: Camera, fmt: str, holds: dict) -> str:
    """The format's name for the camera's lens model, or a :class:`FormatError` saying which models it holds.

    Parameters
    ----------
    holds : dict
        Lens model -> the format's name for it (e.g. ``{"brown_conrady": "plumb_bob"}``).
    """
    if camera.model not in holds:
        raise FormatError(
            f"camera.model = {camera.model!r} cannot be written as {fmt}: the format holds only "
            + ", ".join(f"{lens} (as {name})" for lens, name in holds.items())
        )
    return holds[camera.model]


def pinhole_family_coeffs(dist, fmt: str, where: str) -> tuple[str, tuple[float, ...]]:
    """The lens model and coefficients of an OpenCV-style coefficient list (4, 5, 8 or 12 terms).

    Trailing terms that are zero do not make a richer model: 8 coefficients
    with ``k4 = k5 = k6 = 0`` are brown_conrady, 12 with ``s1..s4 = 0`` are rational.
    """
    d = [float(v) for v in dist]
    if len(d) in (8, 12) and any(d[8:12]):
        return "thin_prism", tuple((d + [0.0] * 12)[:12])
    if len(d) in (8, 12) and any(d[5:8]):
        return "rational", tuple(d[:8])
    return "brown_conrady", dist5(dist, fmt, where)


def dist5(dist, fmt: str, where: str) -> tuple[float, ...]:
    """``(k1, k2, p1, p2, k3)`` from a format's coefficient list: 4 or 5 terms, more only if they are zero."""
    d = numbers(np.asarray(dist, float).tolist() if isinstance(dist, np.ndarray) else list(dist), f"{where}: {fmt} distortion",
                (None,), error=FormatError).tolist()
    if len(d) < 4:
        raise FormatError(f"{where}: {fmt} distortion needs at least 4 coefficients (k1 k2 p1 p2), got {len(d)}")
    extra = d[5:]
    if any(v != 0.0 for v in extra):
        raise FormatError(
            f"{where}: {fmt} distortion has non-zero terms beyond k1 k2 p1 p2 k3 ({extra}) that are not one of "
            "zhangbench's lens models (brown_conrady 5, rational 8, thin_prism 12 coefficients; fisheye 4)"
        )
    d = (d + [0.0])[:5]
    return tuple(d)


def imported_result(camera: Camera, method: str, *, rms: float = math.nan, names=None, rvecs=None, tvecs=None,
                    per_view=None, message: str = "") -> CalibrationResult:
    """A :class:`CalibrationResult` for a calibration read from another tool's file.

    The model flags say what the file's coefficients allow (k3 absent or zero:
    ``radial = 2``); poses are kept when the file has them.
    """
    rvecs = [numbers(np.asarray(r, float).reshape(-1).tolist(), f"{method}: view {i} rvec", (3,), error=FormatError)
             for i, r in enumerate(rvecs or [])]
    tvecs = [numbers(np.asarray(t, float).reshape(-1).tolist(), f"{method}: view {i} tvec", (3,), error=FormatError)
             for i, t in enumerate(tvecs or [])]
    if rms is not None and not math.isnan(rms):
        rms = number(rms, f"{method}: RMS reprojection error", lo=0.0, error=FormatError)
    names = list(names) if names is not None else [str(i) for i in range(len(rvecs))]
    per_view = np.asarray(per_view if per_view is not None else [math.nan] * len(rvecs), float)
    if camera.model == "brown_conrady":
        model = {**DEFAULT_MODEL, "skew": camera.skew != 0.0, "radial": 3 if camera.dist[4] != 0.0 else 2}
    else:
        model = {**DEFAULT_MODEL, "skew": camera.skew != 0.0, "lens": camera.model,
                 "radial": len(camera.lens.radial), "tangential": bool(camera.lens.tangential)}
    return CalibrationResult(method=method, model=model, camera=camera, rms=float(rms), view_names=names,
                             rvecs=rvecs, tvecs=tvecs, per_view_rms=per_view, message=message)


def make_camera(where: str, image_size, fx, fy, cx, cy, skew=0.0, dist=(0.0,) * 5, model="brown_conrady") -> Camera:
    """The camera a format's file describes, every number checked (:func:`scenes.io.number`), naming the field."""
    size = numbers(list(image_size), f"{where}: image size", (2,), error=FormatError)
    w, h = (integer(float(v), f"{where}: image size", lo=1, error=FormatError) for v in size)
    vals = {k: number(v, f"{where}: {k}", error=FormatError)
            for k, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy), ("skew", skew))}
    d = numbers([float(v) if isinstance(v, np.floating) else v for v in dist], f"{where}: distortion",
                (len(dist),), error=FormatError)
    try:
        return Camera((w, h), vals["fx"], vals["fy"], vals["cx"], vals["cy"], vals["skew"], tuple(float(x) for x in d),
                      model)
    except (CameraError, TypeError, ValueError) as exc:
        raise FormatError(f"{where}: {exc}") from None
