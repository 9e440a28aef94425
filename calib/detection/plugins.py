"""The detector side of plug-ins: entry-point detectors and ``cmd:`` detector programs.

How a plug-in is declared, the corners format and how it fails: :mod:`calib.plugins`
(the machinery both sides share: entry points, running a program, :class:`PluginError`).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calib.errors import DetectionError, PluginError
from calib.plugins import (CORNERS_FORMAT, DETECTOR_GROUP, DETECTOR_PLACEHOLDERS, _cut, _substitute, entry_points,
                           is_command, load_entry_point, parse_command, run_command, short_name)

#: How far outside the image a detector plug-in's point may lie, pixels: a sub-pixel estimate of a corner
#: on the last pixel may stray past its edge by a fraction of a pixel; further out nothing was measured.
OUTSIDE_MARGIN_PX = 2.0


# ------------------------------------------------------------------- detectors


def detector_names() -> list[str]:
    """Names of the detectors installed as entry points."""
    try:
        return sorted(entry_points(DETECTOR_GROUP))
    except Exception:  # noqa: BLE001
        return []


def is_external_detector(name: str) -> bool:
    return is_command(name) or name in detector_names()


def external_detector(name: str) -> Callable:
    """A function ``detect(image_path, image, target) -> (uv (M, 2), ids (M,))`` for an external detector.

    The returned function raises :class:`calib.detection.detect.DetectionError` for a
    view without the board (a dropped view) and :class:`PluginError` for a
    broken detector (which fails the whole detection).
    """
    if is_command(name):
        argv, timeout = parse_command(name, DETECTOR_PLACEHOLDERS, ("image", "output"))

        def detect(path, image, target):
            with tempfile.TemporaryDirectory(prefix="zhangbench-cmd-") as tmp:
                tmp = Path(tmp)
                target_path = tmp / "target.json"
                target_path.write_text(json.dumps(_target_json(target)), encoding="utf-8")
                out = tmp / "corners.json"
                values = {"image": str(Path(path).resolve()), "output": str(out), "target": str(target_path),
                          "cols": str(target.cols), "rows": str(target.rows), "square": repr(float(target.square_m)),
                          "python": sys.executable}
                obj = run_command(f"{short_name(name)} on {Path(path).name}", _substitute(argv, values), timeout, out)
            return read_corners(obj, target, f"{short_name(name)} on {Path(path).name}", _size_of(image))

        return detect

    fn = load_entry_point(DETECTOR_GROUP, name)

    def detect(path, image, target):
        try:
            out = fn(image, target)
        except DetectionError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise PluginError(f"detector {name!r} raised {type(exc).__name__}: {exc}") from None
        # tolist() keeps the element types (a bool stays a bool), so read_corners sees what the plug-in returned.
        if isinstance(out, tuple) and len(out) == 2:
            obj = {"format": CORNERS_FORMAT, "image_points": np.asarray(out[0]).tolist(),
                   "ids": np.asarray(out[1]).tolist()}
        else:
            obj = {"format": CORNERS_FORMAT, "image_points": np.asarray(out).tolist()}
        return read_corners(obj, target, f"detector {name!r}: {Path(path).name}", _size_of(image))

    return detect


def _size_of(image) -> tuple[int, int] | None:
    """``(w, h)`` of an image array (None for anything else)."""
    shape = getattr(image, "shape", None)
    return (int(shape[1]), int(shape[0])) if shape is not None and len(shape) >= 2 else None


def _target_json(target) -> dict:
    if hasattr(target, "to_json"):
        return target.to_json()
    return {"type": "chessboard", "cols": target.cols, "rows": target.rows, "square": target.square_m}


def read_corners(obj: Any, target, where: str, image_size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validate a corners object (:data:`CORNERS_FORMAT`).

    Every coordinate must be a JSON number (not a boolean, not a string),
    finite, and, given ``image_size`` ``(w, h)``, inside the image to within
    :data:`OUTSIDE_MARGIN_PX`.

    Returns
    -------
    uv : (M, 2) ndarray, pixels
    ids : (M,) ndarray of int
        Indices into ``target.object_points()``.

    Raises
    ------
    calib.detection.detect.DetectionError
        ``"found": false`` (the view is dropped, with the program's reason).
    PluginError
        Anything else that is not a valid corners object.
    """
    if not isinstance(obj, dict) or obj.get("format") != CORNERS_FORMAT:
        got = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise PluginError(f"{where}: output must be a JSON object with \"format\": {CORNERS_FORMAT!r}, got {got!r}")
    if obj.get("found", True) is False:
        raise DetectionError(f"{where}: board not found ({obj.get('reason', 'no reason given')})")
    uv = _image_points(obj.get("image_points"), where)
    if image_size is not None:
        _check_inside(uv, image_size, where)
    n = int(target.n_points)
    if "ids" in obj:
        try:
            ids = np.array(obj["ids"])
        except (TypeError, ValueError):
            ids = np.array([None])
        if ids.ndim != 1 or len(ids) != len(uv) or not np.issubdtype(ids.dtype, np.integer):
            raise PluginError(f"{where}: 'ids' must be one integer per image point")
        if ids.min() < 0 or ids.max() >= n or len(set(ids.tolist())) != len(ids):
            raise PluginError(f"{where}: 'ids' must be distinct indices in 0..{n - 1}")
    else:
        if len(uv) != n:
            raise PluginError(f"{where}: {len(uv)} image points, the board has {n} (give 'ids' for a partial board)")
        ids = np.arange(n)
    return uv, ids.astype(int)


def _image_points(pts: Any, where: str) -> np.ndarray:
    """``image_points`` of a corners object as an (M, 2) float array; anything but pairs of numbers raises."""
    if not isinstance(pts, list) or not pts:
        raise PluginError(f"{where}: 'image_points' must be a non-empty list of [u, v] pairs")
    for i, p in enumerate(pts):
        if not isinstance(p, list) or len(p) != 2:
            raise PluginError(f"{where}: image point {i} must be a [u, v] pair, got {_cut(json.dumps(p), 60)}")
        for x in p:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise PluginError(f"{where}: image point {i}: {_cut(json.dumps(x), 40)} is not a number "
                                  f"(coordinates are pixels)")
    try:
        uv = np.array(pts, dtype=float)
    except OverflowError:  # an integer beyond float's range
        uv = np.array([[float("inf") if abs(x) > 1e308 else x for x in p] for p in pts], dtype=float)
    if not np.all(np.isfinite(uv)):
        bad = int(np.argwhere(~np.isfinite(uv))[0, 0])
        raise PluginError(f"{where}: image point {bad} is not finite ({_cut(str(uv[bad].tolist()), 60)})")
    return uv


def _check_inside(uv: np.ndarray, image_size: tuple[int, int], where: str) -> None:
    """Refuse a point outside the ``(w, h)`` image (pixels cover [-0.5, w - 0.5]) by more than :data:`OUTSIDE_MARGIN_PX`."""
    w, h = int(image_size[0]), int(image_size[1])
    lo, hi = -0.5 - OUTSIDE_MARGIN_PX, np.array([w - 0.5, h - 0.5]) + OUTSIDE_MARGIN_PX
    out = np.flatnonzero(np.any((uv < lo) | (uv > hi), axis=1))
    if len(out):
        i = int(out[0])
        raise PluginError(f"{where}: image point {i} ({uv[i, 0]:g}, {uv[i, 1]:g}) is outside the {w} x {h} image "
                          f"({len(out)} such point{'s' if len(out) > 1 else ''}; a detected corner lies on a pixel)")
