"""Observations: which board points were seen where, per view (``zhangbench.observations/1``).

The file is the hand-over between any detector (ours, OpenCV's, a user's own)
and any calibrator. Format, from ``../shared/DESIGN.md``::

    {"format": "zhangbench.observations/1", "image_size": [w, h], "detector": "...",
     "views": [{"name": "...", "object_points": [[x, y, z], ...], "image_points": [[u, v], ...]}]}

``object_points`` in metres in the board frame, ``image_points`` in pixels
(conventions in :mod:`scenes.conventions`). ``dataset`` (optional,
``{"spec_hash"}``, :func:`scenes.spec.dataset_record`) names the dataset the
points were detected in. A view may carry ``covariances`` (``[[[suu, suv], [suv,
svv]], ...]``, one symmetric positive-definite 2 x 2 matrix per image point,
pixels^2: the detector's uncertainty of each point, e.g. ``--detector refine``);
calibrators that weight points (:mod:`calib.weights`) use them. Reading refuses anything but JSON numbers as
coordinates (``true`` is not 1.0) and image points farther outside the image
than :data:`OUTSIDE_MARGIN_FRACTION` of its larger side.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from scenes.camera import MAX_IMAGE_SIDE_PX
from scenes.errors import InputError
from scenes.io import numbers, read_json, short_repr, write_json
from scenes.spec import check_dataset_record
from calib.errors import ObservationsError  # noqa: F401 (defined with every error class)

FORMAT = "zhangbench.observations/1"

#: Image points may lie outside the image (-0.5 .. w - 0.5, -0.5 .. h - 0.5) by at most this fraction of
#: the image's larger side (64 px for 640 x 480): a detector reports points inside the image, oracle noise
#: moves them by a few sigma; farther out, the image_size or the points are wrong.
OUTSIDE_MARGIN_FRACTION = 0.1


@dataclasses.dataclass
class ViewObservation:
    """One view's correspondences.

    Attributes
    ----------
    name : str
    object_points : (N, 3) ndarray, metres, board frame
    image_points : (N, 2) ndarray, pixels
    covariances : (N, 2, 2) ndarray, pixels^2, or None
        Each image point's covariance, when the detector gave one.
    """

    name: str
    object_points: np.ndarray
    image_points: np.ndarray
    covariances: np.ndarray | None = None


@dataclasses.dataclass
class Observations:
    """All views of one camera, with the detector that produced them.

    ``dataset`` is ``{"spec_hash": ...}`` of the dataset they were detected in
    (:func:`scenes.spec.dataset_record`), or None when unknown.
    """

    image_size: tuple[int, int]
    detector: str
    views: list[ViewObservation]
    dataset: dict | None = None

    @property
    def object_points(self) -> list[np.ndarray]:
        return [v.object_points for v in self.views]

    @property
    def image_points(self) -> list[np.ndarray]:
        return [v.image_points for v in self.views]

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.views]

    @property
    def has_covariances(self) -> bool:
        """Whether every view carries per-point covariances."""
        return bool(self.views) and all(v.covariances is not None for v in self.views)

    def to_json(self) -> dict[str, Any]:
        obj = {
            "format": FORMAT,
            "image_size": list(self.image_size),
            "detector": self.detector,
            "views": [_view_json(v) for v in self.views],
        }
        if self.dataset:
            obj["dataset"] = dict(self.dataset)
        return obj

    @classmethod
    def from_json(cls, obj: Any, where: str = "observations") -> "Observations":
        if not isinstance(obj, dict):
            raise ObservationsError(f"{where}: expected a JSON object, got {type(obj).__name__}")
        if obj.get("format") != FORMAT:
            raise ObservationsError(f"{where}: field 'format' must be {FORMAT!r}, got {obj.get('format')!r}")
        for key in ("image_size", "detector", "views"):
            if key not in obj:
                raise ObservationsError(f"{where}: missing field {key!r}")
        size = obj["image_size"]
        if (
            not isinstance(size, list)
            or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 < s <= MAX_IMAGE_SIDE_PX for s in size)
        ):
            raise ObservationsError(f"{where}: 'image_size' must be [width, height] in pixels (each at most "
                                    f"{MAX_IMAGE_SIDE_PX}), got {short_repr(size)}")
        if not isinstance(obj["detector"], str):
            raise ObservationsError(f"{where}: 'detector' must be a string, got {short_repr(obj['detector'])}")
        if not isinstance(obj["views"], list) or not obj["views"]:
            raise ObservationsError(f"{where}: 'views' must be a non-empty list")
        views = []
        for i, v in enumerate(obj["views"]):
            vw = f"{where}: view {i}"
            if not isinstance(v, dict):
                raise ObservationsError(f"{vw}: expected an object")
            name = v.get("name")
            if not isinstance(name, str) or not name:
                raise ObservationsError(f"{vw}: 'name' must be a non-empty string")
            vw = f"{where}: view {i} ({name!r})"
            obj_pts = _points(v.get("object_points"), 3, f"{vw} 'object_points'")
            img_pts = _points(v.get("image_points"), 2, f"{vw} 'image_points'")
            _check_inside(img_pts, size, f"{vw} 'image_points'")
            if len(obj_pts) != len(img_pts):
                raise ObservationsError(
                    f"{vw}: {len(obj_pts)} object_points but {len(img_pts)} image_points; they must pair up"
                )
            cov = None
            if v.get("covariances") is not None:
                cov = _covariances(v["covariances"], len(img_pts), f"{vw} 'covariances'")
            views.append(ViewObservation(name, obj_pts, img_pts, cov))
        names = [v.name for v in views]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ObservationsError(f"{where}: duplicate view name(s) {dup}")
        try:
            dataset = check_dataset_record(obj.get("dataset"), where)
        except InputError as exc:
            raise ObservationsError(str(exc)) from None
        return cls((size[0], size[1]), str(obj["detector"]), views, dataset=dataset)


def _view_json(v: ViewObservation) -> dict[str, Any]:
    out = {
        "name": v.name,
        "object_points": np.asarray(v.object_points, float).tolist(),
        "image_points": np.asarray(v.image_points, float).tolist(),
    }
    if v.covariances is not None:
        out["covariances"] = np.asarray(v.covariances, float).tolist()
    return out


def _covariances(value: Any, n: int, where: str) -> np.ndarray:
    """(n, 2, 2) symmetric positive-definite matrices, pixels^2, from JSON numbers only."""
    if not isinstance(value, list) or len(value) != n:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise ObservationsError(f"{where}: must be a list of {n} 2x2 matrices (one per image point), got {got}")
    for i, c in enumerate(value):
        if not (isinstance(c, list) and len(c) == 2 and all(
            isinstance(r, list) and len(r) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r)
            for r in c
        )):
            raise ObservationsError(f"{where}: point {i} must be a 2x2 matrix of numbers [[suu, suv], [suv, svv]], got {c!r}")
    arr = np.array(value, dtype=float).reshape(n, 2, 2)
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    sym = np.abs(arr[:, 0, 1] - arr[:, 1, 0]) <= 1e-9 * np.maximum(np.abs(arr[:, 0, 0]) + np.abs(arr[:, 1, 1]), 1e-300)
    det = arr[:, 0, 0] * arr[:, 1, 1] - arr[:, 0, 1] * arr[:, 1, 0]
    pd = (arr[:, 0, 0] > 0) & (det > 0)
    bad = ~(finite & sym & pd)
    if np.any(bad):
        i = int(np.argmax(bad))
        why = "is not finite" if not finite[i] else "is not symmetric" if not sym[i] else "is not positive definite"
        raise ObservationsError(f"{where}: point {i}'s covariance {value[i]} {why} (pixels^2)")
    return arr


def _points(value: Any, dim: int, where: str) -> np.ndarray:
    if not isinstance(value, list):
        raise ObservationsError(f"{where}: must be a list of [{', '.join('xyz'[:dim] if dim == 3 else 'uv')}] points")
    for i, p in enumerate(value):  # JSON numbers only: numpy would take true as 1.0 and "2" as 2.0
        if not isinstance(p, list) or len(p) != dim or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in p
        ):
            raise ObservationsError(f"{where}: point {i} must be {dim} numbers, got {p!r}")
    return numbers(value, where, (None, dim), error=ObservationsError)  # also refuses 1e999 and 400-digit integers


def _check_inside(uv_px: np.ndarray, size, where: str) -> None:
    """Refuse image points farther outside the image than :data:`OUTSIDE_MARGIN_FRACTION` of its larger side."""
    if not len(uv_px):
        return
    w, h = size
    margin = OUTSIDE_MARGIN_FRACTION * max(w, h)
    lo = -0.5 - margin
    out = (uv_px[:, 0] < lo) | (uv_px[:, 0] > w - 0.5 + margin) | (uv_px[:, 1] < lo) | (uv_px[:, 1] > h - 0.5 + margin)
    if np.any(out):
        i = int(np.argmax(out))
        u, v = uv_px[i]
        raise ObservationsError(
            f"{where}: point {i} ({u:g}, {v:g}) lies outside the {w}x{h} image by more than the allowed "
            f"{margin:g} px ({OUTSIDE_MARGIN_FRACTION:g} of its larger side): wrong 'image_size', or points of "
            "another camera"
        )


def read_observations(path: str | os.PathLike) -> Observations:
    """Read and validate an observations file; errors name the file, view and field."""
    path = Path(path)
    try:
        obj = read_json(path, "observations file")
    except FileNotFoundError as exc:
        raise ObservationsError(str(exc)) from None
    except ValueError as exc:
        raise ObservationsError(str(exc)) from None
    return Observations.from_json(obj, where=str(path))


def write_observations(path: str | os.PathLike, obs: Observations) -> Path:
    """Write an observations file atomically."""
    return write_json(path, obs.to_json())

