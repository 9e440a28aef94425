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
from calib.plugins import (CORNERS_FORMAT, DETECTOR_GROUP, DETECTOR_PLACEHOLDERS, _substitute, entry_points,
                           is_command, load_entry_point, parse_command, run_command, short_name)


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
            return read_corners(obj, target, f"{short_name(name)} on {Path(path).name}")

        return detect

    fn = load_entry_point(DETECTOR_GROUP, name)

    def detect(path, image, target):
        try:
            out = fn(image, target)
        except DetectionError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise PluginError(f"detector {name!r} raised {type(exc).__name__}: {exc}") from None
        if isinstance(out, tuple) and len(out) == 2:
            obj = {"format": CORNERS_FORMAT, "image_points": np.asarray(out[0], float).tolist(),
                   "ids": np.asarray(out[1]).tolist()}
        else:
            obj = {"format": CORNERS_FORMAT, "image_points": np.asarray(out, float).tolist()}
        return read_corners(obj, target, f"detector {name!r}: {Path(path).name}")

    return detect


def _target_json(target) -> dict:
    if hasattr(target, "to_json"):
        return target.to_json()
    return {"type": "chessboard", "cols": target.cols, "rows": target.rows, "square": target.square_m}


def read_corners(obj: Any, target, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate a corners object (:data:`CORNERS_FORMAT`).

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
    pts = obj.get("image_points")
    try:
        uv = np.array(pts, dtype=float)
    except (TypeError, ValueError):
        raise PluginError(f"{where}: 'image_points' must be a list of [u, v] pairs") from None
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) == 0:
        raise PluginError(f"{where}: 'image_points' must be a non-empty list of [u, v] pairs, got shape {list(uv.shape)}")
    if not np.all(np.isfinite(uv)):
        bad = int(np.argwhere(~np.isfinite(uv))[0, 0])
        raise PluginError(f"{where}: image point {bad} is not finite ({uv[bad].tolist()})")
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
