"""Ground truth of a dataset: camera, target and every view's pose and true corners.

Made from the spec alone (pure numpy, no rendering), so oracle-corner studies
never render. File format ``zhangbench.ground_truth/1`` (``../shared/DESIGN.md``)::

    {"format": "zhangbench.ground_truth/1", "camera", "target",
     "views": [{"name", "rvec", "tvec", "object_points", "image_points", "visible", "ids"}]}

With a built board (``[target] warp`` or ``scale``, :mod:`scenes.board_shape`)
every view also has ``board_points_m``: the points as built, in the board
frame; ``object_points`` stay the design (what observations carry), and
``image_points`` are the exact projection of ``board_points_m``.

With ``[motion]`` (:mod:`scenes.motion`) the file adds ``"motion": {"exposure_s",
"rolling_shutter_s"}`` and each view its drawn ``velocity_mps``,
``angular_velocity_radps`` and ``times_s`` (when each point is imaged); ``rvec``
and ``tvec`` are the pose at ``t = 0`` and ``image_points`` is where each point
is at the time of the row it falls on.

The points are the target's ``object_points()`` in id order (``ids`` is
``0..N-1``: a ChArUco corner's id, a circle's index): a chessboard's inner
corners, a ChArUco board's inner corners, a circle grid's circle *centres*
(the truth of a circle is its centre's projection, not the centre of its
image, which perspective and distortion move; :mod:`scenes.circle_bias`).
``visible`` says which points the image shows: in front of the camera, in
the lens's one-to-one region and inside the image's pixel areas
(:func:`scenes.poses.in_view`); with ``poses.min_visible < 1`` (ChArUco) part
of the board may be outside.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from scenes.board_shape import check_view
from scenes.camera import Camera, CameraError, project
from scenes.errors import InputError
from scenes.io import integer, number, numbers, read_json, write_json
from scenes.motion import ViewMotion, check_in_front, points_cam_at, rolling_shutter_points
from scenes.rotation import rvec_to_matrix
from scenes.poses import in_view, sample_poses
from scenes.spec import DatasetSpec, rng_for
from scenes.target import Target, TargetError, target_from_json

FORMAT = "zhangbench.ground_truth/1"


class GroundTruthError(InputError):
    """A ground-truth file that is not valid; the message names the file, view and field."""


@dataclasses.dataclass
class ViewTruth:
    """One view's truth.

    Attributes
    ----------
    name : str
        Also the image's file name without extension.
    rvec : (3,) ndarray, radians
        Rodrigues vector of ``R_cam_board``.
    tvec : (3,) ndarray, metres
        ``t_cam_board``.
    object_points : (N, 3) ndarray, metres, board frame
    image_points : (N, 2) ndarray, pixels: the exact projection of ``object_points``
    visible : (N,) bool ndarray
        Whether the image shows each point (:func:`scenes.poses.in_view`: in front, one-to-one,
        inside the pixel areas ``-0.5 <= u <= w - 0.5``).
    ids : (N,) int ndarray, optional
        The points' ids (ChArUco corner ids; ``0..N-1``, the default).
    board_points_m : (N, 3) ndarray, metres, board frame, optional
        The points of the board as built (:mod:`scenes.board_shape`); None for a board built as designed,
        whose points are ``object_points``. ``image_points`` project these.
    motion : scenes.motion.ViewMotion, optional
        The view's velocities and shutter times (None: a still board).
    times_s : (N,) ndarray, seconds, optional
        When each point is imaged (with ``motion``).
    """

    name: str
    rvec: np.ndarray
    tvec: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray
    visible: np.ndarray
    ids: np.ndarray | None = None
    board_points_m: np.ndarray | None = None
    motion: ViewMotion | None = None
    times_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.ids is None:
            self.ids = np.arange(len(self.object_points))


@dataclasses.dataclass
class GroundTruth:
    camera: Camera
    target: Target
    views: list[ViewTruth]

    def view(self, name: str) -> ViewTruth:
        for v in self.views:
            if v.name == name:
                return v
        raise GroundTruthError(f"ground truth has no view named {name!r}")

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "camera": self.camera.to_json(),
            "target": self.target.to_json(),
            "views": [
                {
                    "name": v.name,
                    "rvec": np.asarray(v.rvec, float).tolist(),
                    "tvec": np.asarray(v.tvec, float).tolist(),
                    "object_points": np.asarray(v.object_points, float).tolist(),
                    "image_points": np.asarray(v.image_points, float).tolist(),
                    "visible": [bool(b) for b in v.visible],
                    "ids": [int(i) for i in v.ids],
                    **({"board_points_m": np.asarray(v.board_points_m, float).tolist()}
                       if v.board_points_m is not None else {}),
                    **_motion_json(v),
                }
                for v in self.views
            ],
            **({"motion": _shutter_json(self.views[0].motion)} if self.views and self.views[0].motion else {}),
        }

    @classmethod
    def from_json(cls, obj: Any, where: str = "ground truth") -> "GroundTruth":
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise GroundTruthError(f"{where}: field 'format' must be {FORMAT!r}")
        try:
            camera = Camera.from_json(obj.get("camera"), where=f"{where}: camera")
            target = target_from_json(obj.get("target"), where=f"{where}: target")
        except (CameraError, TargetError) as exc:
            raise GroundTruthError(str(exc)) from None
        views = []
        if not isinstance(obj.get("views") or [], list):
            raise GroundTruthError(f"{where}: 'views' must be a non-empty list")
        for i, v in enumerate(obj.get("views") or []):
            vt = _view_from_json(v, f"{where}: view {i}", obj.get("motion"))
            if not (len(vt.object_points) == len(vt.image_points) == len(vt.visible) == len(vt.ids)):
                raise GroundTruthError(f"{where}: view {i} ({vt.name!r}): object_points, image_points, visible, ids differ in length")
            if vt.board_points_m is not None and len(vt.board_points_m) != len(vt.object_points):
                raise GroundTruthError(f"{where}: view {i} ({vt.name!r}): board_points_m must have one (x, y, z) "
                                       "per object point")
            if vt.motion is not None:
                _check_motion(vt, f"{where}: view {i} ({vt.name!r})")
            views.append(vt)
        if not views:
            raise GroundTruthError(f"{where}: 'views' must be a non-empty list")
        return cls(camera, target, views)


def _view_from_json(v: Any, where: str, shutter=None) -> ViewTruth:
    """One view of ``ground_truth.json``, every number checked (:func:`scenes.io.numbers`), naming the field."""
    if not isinstance(v, dict):
        raise GroundTruthError(f"{where}: expected an object")
    missing = [k for k in ("name", "rvec", "tvec", "object_points", "image_points", "visible") if k not in v]
    if missing:
        raise GroundTruthError(f"{where}: missing field {missing[0]!r}")
    if not isinstance(v["name"], str) or not v["name"]:
        raise GroundTruthError(f"{where}: 'name' must be a non-empty string")
    where = f"{where} ({v['name']!r})"
    visible = v["visible"]
    if not isinstance(visible, list) or not all(isinstance(b, bool) for b in visible):
        raise GroundTruthError(f"{where}: 'visible' must be a list of true/false")
    ids = None
    if "ids" in v:
        if not isinstance(v["ids"], list):
            raise GroundTruthError(f"{where}: 'ids' must be a list of integers")
        ids = np.array([integer(x, f"{where}: ids[{k}]", lo=0, error=GroundTruthError) for k, x in enumerate(v["ids"])],
                       int).reshape(-1)
    return ViewTruth(
        name=v["name"],
        rvec=numbers(v["rvec"], f"{where}: 'rvec'", (3,), error=GroundTruthError),
        tvec=numbers(v["tvec"], f"{where}: 'tvec'", (3,), error=GroundTruthError),
        object_points=numbers(v["object_points"], f"{where}: 'object_points'", (None, 3), error=GroundTruthError),
        image_points=numbers(v["image_points"], f"{where}: 'image_points'", (None, 2), error=GroundTruthError),
        visible=np.array(visible, bool).reshape(-1),
        ids=ids,
        board_points_m=(numbers(v["board_points_m"], f"{where}: 'board_points_m'", (None, 3), error=GroundTruthError)
                        if "board_points_m" in v else None),
        **_motion_from_json(v, shutter, where),
    )


def view_name(index: int) -> str:
    return f"view_{index:03d}"


def make_ground_truth(spec: DatasetSpec) -> GroundTruth:
    """Sample the spec's poses (seeded by ``rng_for(spec.seed, "poses")``) and project the corners.

    With a built board (``spec.board_shape``) the corners projected are the built ones, and each
    view is checked to see the whole built board in front of the camera, from the front
    (:func:`scenes.board_shape.check_view`: a :class:`scenes.board_shape.BoardShapeError` naming
    ``target.warp`` and the view otherwise).
    """
    cam, tgt, shape = spec.camera, spec.target, spec.board_shape
    if spec.poses.explicit:  # [poses] list: given, not sampled
        poses = [(np.array(r, float), np.array(t, float)) for r, t in spec.poses.explicit]
    else:
        poses = sample_poses(cam, tgt, spec.poses.views, spec.poses.ranges, rng_for(spec.seed, "poses"),
                             min_visible=spec.poses.min_visible)
    obj = tgt.object_points()
    built = None if shape.is_design else shape.built_points_m(tgt, obj)
    pts = obj if built is None else built
    motions = spec.motion.draw(len(poses), rng_for(spec.seed, "motion")) if spec.motion.active else None
    if motions is not None and spec.poses.explicit_motion is not None:  # a poses.list entry's own velocities
        motions = [dataclasses.replace(m, **{k: np.array(v, float) for k, v in own.items()})
                   for m, own in zip(motions, spec.poses.explicit_motion)]
    views = []
    for i, (rvec, tvec) in enumerate(poses):
        R = rvec_to_matrix(rvec)
        check_view(shape, tgt, R, tvec, view_name(i), where=_shape_key(shape))
        if motions is not None:  # a moving board: scenes.motion
            view = _moving_view(spec, view_name(i), obj, pts, rvec, tvec, motions[i])
        else:
            uv = project(pts, rvec, tvec, cam)
            visible, _ = in_view(cam, pts @ R.T + tvec)
            view = ViewTruth(view_name(i), rvec, tvec, obj.copy(), uv, visible)
        view.board_points_m = None if built is None else built.copy()
        views.append(view)
    return GroundTruth(cam, tgt, views)


def _shape_key(shape) -> str:
    """The spec key a built board's per-view error names."""
    return "target.warp" if shape.warp is not None else "target.scale"


def _moving_view(spec: DatasetSpec, name: str, object_points, points_m, rvec, tvec, motion: ViewMotion) -> ViewTruth:
    """A view of a moving board (velocities drawn by ``rng_for(spec.seed, "motion")``): each point where it is
    at the time of its row (:func:`scenes.motion.rolling_shutter_points`).

    Parameters
    ----------
    object_points : (N, 3) ndarray, metres: the design, what the view's ``object_points`` carry
    points_m : (N, 3) ndarray, metres, board frame: the points imaged

    Raises
    ------
    scenes.motion.MotionError
        A motion that puts the board behind the camera within the exposure and readout, or whose
        rolling-shutter image cannot be solved.
    """
    cam = spec.camera
    check_in_front(spec.target.fit_points_m(), rvec, tvec, motion, cam.image_size[1], where=name)
    uv, times = rolling_shutter_points(points_m, rvec, tvec, motion, cam, where=name)
    visible, _ = in_view(cam, points_cam_at(points_m, rvec, tvec, motion, times))
    return ViewTruth(name, rvec, tvec, np.array(object_points, float), uv, visible, motion=motion, times_s=times)


def _shutter_json(motion: ViewMotion) -> dict:
    return {"exposure_s": float(motion.exposure_s), "rolling_shutter_s": float(motion.rolling_shutter_s)}


def _motion_json(v: ViewTruth) -> dict:
    if v.motion is None:
        return {}
    return {
        "velocity_mps": np.asarray(v.motion.velocity_mps, float).tolist(),
        "angular_velocity_radps": np.asarray(v.motion.angular_velocity_radps, float).tolist(),
        "times_s": np.asarray(v.times_s, float).tolist(),
    }


def _check_motion(vt: ViewTruth, where: str) -> None:
    """A view's motion read from a file: finite velocities, shutter times >= 0, one finite time per point."""
    m = vt.motion
    if not (np.all(np.isfinite(m.velocity_mps)) and np.all(np.isfinite(m.angular_velocity_radps))):
        raise GroundTruthError(f"{where}: velocity_mps and angular_velocity_radps must be finite")
    if not (m.exposure_s >= 0 and m.rolling_shutter_s >= 0 and math.isfinite(m.exposure_s + m.rolling_shutter_s)):
        raise GroundTruthError(f"{where}: motion.exposure_s and motion.rolling_shutter_s must be finite and >= 0")
    if vt.times_s is not None and (len(vt.times_s) != len(vt.object_points) or not np.all(np.isfinite(vt.times_s))):
        raise GroundTruthError(f"{where}: times_s must be one finite time per object point")


def _motion_from_json(v: dict, shutter, where: str = "ground truth") -> dict:
    """The ``motion`` and ``times_s`` of a view read from a file (none when it has no velocities), every number checked."""
    if "velocity_mps" not in v:
        return {}
    shutter = shutter if isinstance(shutter, dict) else {}
    if "angular_velocity_radps" not in v:
        raise GroundTruthError(f"{where}: 'velocity_mps' without 'angular_velocity_radps'")
    motion = ViewMotion(
        numbers(v["velocity_mps"], f"{where}: 'velocity_mps'", (3,), error=GroundTruthError),
        numbers(v["angular_velocity_radps"], f"{where}: 'angular_velocity_radps'", (3,), error=GroundTruthError),
        number(shutter.get("exposure_s", 0.0), "motion.exposure_s", lo=0.0, error=GroundTruthError),
        number(shutter.get("rolling_shutter_s", 0.0), "motion.rolling_shutter_s", lo=0.0, error=GroundTruthError),
    )
    times = numbers(v["times_s"], f"{where}: 'times_s'", (None,), error=GroundTruthError) if "times_s" in v else None
    return {"motion": motion, "times_s": times}


def write_ground_truth(path: str | os.PathLike, gt: GroundTruth) -> Path:
    """Write ``ground_truth.json`` atomically."""
    return write_json(path, gt.to_json())


def dataset_inputs(folder: str | os.PathLike) -> list[Path]:
    """What a command reading the dataset ``folder`` reads (``spec.toml``, ``ground_truth.json``, ``images/``).

    For :func:`scenes.io.check_output_file`'s ``inputs``: an output may not replace any of them.
    """
    folder = Path(folder)
    return [folder / "spec.toml", folder / "ground_truth.json", folder / "images"]


def source_inputs(path: str | os.PathLike) -> list[Path]:
    """The inputs of a command reading ``path``: a dataset's (:func:`dataset_inputs`), else ``path`` itself."""
    path = Path(path)
    return dataset_inputs(path) if (path / "ground_truth.json").is_file() else [path]


def read_ground_truth(path: str | os.PathLike) -> GroundTruth:
    """Read ``ground_truth.json`` (or a dataset folder holding one); errors name the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "ground_truth.json"
    try:
        obj = read_json(path, "ground truth")
    except (FileNotFoundError, ValueError) as exc:
        raise GroundTruthError(str(exc)) from None
    return GroundTruth.from_json(obj, where=str(path))


#: The stored image of a dataset's view, in the order readers look for it: ``.png``, or ``.jpg`` when the
#: spec set ``sensor.jpeg_quality`` (renderer.pipeline).
VIEW_IMAGE_SUFFIXES = (".png", ".jpg")


def view_image_path(dataset_dir: str | os.PathLike, name: str) -> Path:
    """``images/<name>.png`` or ``images/<name>.jpg``, whichever the dataset holds (the ``.png`` path when neither:
    the reader then names the missing file)."""
    images = Path(dataset_dir) / "images"
    for suffix in VIEW_IMAGE_SUFFIXES:
        path = images / f"{name}{suffix}"
        if path.is_file():
            return path
    return images / f"{name}.png"
