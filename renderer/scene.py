"""Build the Mitsuba scene of a target seen by the Brown-Conrady sensor, and render views.

ChArUco boards and circle grids use the analytic textures of
:mod:`renderer.targets` on the same rectangle; the chessboard's is below.

The world frame is the board frame (:mod:`scenes.conventions`): the board lies in
``z = 0`` with its squares where :class:`scenes.target.Chessboard` says, and
each view moves only the camera. The camera pose is an opaque parameter of the
sensor (``params["sensor.to_world"]``), so the render kernel is compiled once
per scene and reused for every view.

Board texture (exact edges, no filtering): nested ``checkerboard`` textures.
Mitsuba's ``checkerboard`` gives ``color0`` where ``frac(u') > 1/2`` and
``frac(v') > 1/2`` agree, ``color1`` elsewhere, with ``(u', v') = to_uv(uv)``.

* innermost: ``(u', v') = (x / 2s, y / 2s)`` in board metres, so
  ``frac(u') > 1/2`` iff ``floor(x / s)`` is odd: square ``(i, j)`` gets
  ``color0`` = dark iff ``i + j`` is even, the Chessboard rule;
* two masks around it select the light border outside ``[-s, cols s]`` in x
  and outside ``[-s, rows s]`` in y (one period of the mask spans twice the
  squares' extent, and ``v'`` is held inside ``(0, 1/2)``), so the border is light
  whatever its width (up to the squares' extent).

The rectangle's ``uv`` is ``((x - x_min) / W_board, (y - y_min) / H_board)``;
its normal is flipped to ``-z``, towards the cameras (which sit at ``z < 0`` in
the board frame, OpenCV's usual pose of a board seen from the front).

Lighting presets:

``emissive``
    The board is an area emitter whose radiance is ``radiance * reflectance``;
    only directly visible emission is rendered (``path``, ``max_depth = 1``):
    no Monte Carlo noise inside a square, exact truth.
``uniform``
    A diffuse board under a constant environment of ``radiance``.
``area``
    A diffuse board lit by a 1 m x 1 m area light 1.5 m in front of it (behind
    the cameras), its radiance scaled so that the board centre receives the same
    irradiance as under ``uniform`` (pi x ``radiance``): the board's radiance is
    about ``reflectance x radiance`` at its centre and falls off smoothly.
``point``, ``spot``
    A board lit by one lamp (Mitsuba's ``point`` or ``spot`` emitter, radiant
    intensity ``intensity_w_sr`` in W/sr) at ``position_m`` in the camera frame:
    :meth:`BoardScene.set_pose` moves it with the camera (:func:`lamp_world`).

``lighting.roughness > 0`` replaces the diffuse board by Mitsuba's
``roughplastic`` (``alpha = roughness``, the board's reflectance as its diffuse
part), so a lamp's glare shows on the board where it would.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from renderer.board_mesh import board_mesh
from renderer.llvm import mitsuba_llvm
from renderer import sensor as bc_sensor
from renderer.targets import charuco_texture, circles_texture
from scenes.camera import Camera
from scenes.conventions import MITSUBA_FILM_OFFSET_PX
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix
from scenes.target import Charuco, Chessboard, CircleGrid

mi = mitsuba_llvm()
import drjit as dr  # noqa: E402

PRESETS = ("emissive", "uniform", "area", "point", "spot")
SAMPLERS = ("stratified", "multijitter")
SENSORS = ("brown_conrady", "perspective")


#: Area light of the ``area`` preset: a square of this side (metres), facing the
#: board, centred at the board centre plus this offset (board frame, metres; z < 0 is
#: the cameras' side, behind them for the usual distances).
AREA_LIGHT_SIZE_M = 1.0
AREA_LIGHT_OFFSET_M = np.array([-0.3, -0.3, -1.5])


def _irradiance_per_radiance(light_centre, half_m, point, n=200):
    """Irradiance at ``point`` on the board (normal -z) from a square light (normal +z) of unit radiance.

    Midpoint rule on an n x n grid: E / L = sum cos(theta_light) cos(theta_board) / r^2 dA.
    """
    t = (np.arange(n) + 0.5) / n * 2 - 1
    gx, gy = np.meshgrid(light_centre[0] + half_m * t, light_centre[1] + half_m * t)
    v = np.stack([point[0] - gx, point[1] - gy, np.full_like(gx, point[2] - light_centre[2])], axis=-1)
    r2 = np.sum(v * v, axis=-1)
    cos2 = v[..., 2] ** 2 / r2
    return float(np.sum(cos2 / r2) * (2 * half_m / n) ** 2)


class SceneError(InputError):
    """A scene that cannot be built or a view that cannot be rendered; the message says why."""


def _transform3(matrix) -> "mi.ScalarTransform3f":
    return mi.ScalarTransform3f(np.asarray(matrix, dtype=float))


def board_texture(target, values: tuple[float, float]) -> dict[str, Any]:
    """The texture of the target's board model (``target.model``) on the unit ``uv`` square of its rectangle.

    ``exact``: :func:`checker_texture`; ``bilinear``: :func:`bilinear_texture`.
    """
    if getattr(target, "model", "exact") == "bilinear":
        return bilinear_texture(target, values)
    return checker_texture(target, values)


def target_texture(target, values: tuple[float, float]) -> dict[str, Any]:
    """The texture of any target on the unit ``uv`` square of its rectangle (module docstring)."""
    if isinstance(target, Charuco):
        return charuco_texture(target, values)
    if isinstance(target, CircleGrid):
        return circles_texture(target, values)
    if isinstance(target, Chessboard):
        return board_texture(target, values)
    raise TypeError(f"no texture for target {target!r}")


def bilinear_texels(target, values: tuple[float, float]) -> tuple[np.ndarray, float, float]:
    """The texel grid of the ``bilinear`` board model.

    Texels of side ``d = square_m / texels_per_square`` cover the squares
    ``[-s, cols s] x [-s, rows s]`` plus one light texel all round; texel ``(a, b)``
    (column ``a``, row ``b``) is centred at ``(x0 + (a + 1/2) d, y0 + (b + 1/2) d)``
    with ``x0 = -s - d``, ``y0 = -s - d``. Bilinear interpolation between texel
    centres (clamped beyond the grid: the light border) then ramps across each
    square boundary over one texel, and since the two texels next to a boundary
    sit symmetrically about it, the ramp's midpoint ``(dark + light) / 2`` is
    exactly on the boundary (at a corner too: the bilinear blend of a 2 x 2
    checker is the midpoint on both of its centre lines).

    Returns
    -------
    texels : (rows_t, cols_t) float32 ndarray
        Row ``b`` is board ``y`` increasing.
    x0_m, y0_m : float
        Board coordinates of the grid's lower corner.
    """
    dark, light = (float(v) for v in values)
    n = int(target.texels_per_square)
    s = float(target.square_m)
    d = s / n
    cols_t = (target.cols + 1) * n + 2
    rows_t = (target.rows + 1) * n + 2
    a = np.arange(cols_t)
    b = np.arange(rows_t)
    i = (a - 1) // n - 1  # square index of the texel column, -1..cols-1 (pads outside)
    j = (b - 1) // n - 1
    inside = ((a >= 1) & (a <= cols_t - 2))[None, :] & ((b >= 1) & (b <= rows_t - 2))[:, None]
    is_dark = inside & ((i[None, :] + j[:, None]) % 2 == 0)
    texels = np.where(is_dark, dark, light).astype(np.float32)
    return texels, -s - d, -s - d


def bilinear_texture(target, values: tuple[float, float]) -> dict[str, Any]:
    """The ``bilinear`` board model as a Mitsuba ``bitmap`` texture (bilinear filter, clamped).

    See :func:`bilinear_texels`. The bitmap's ``to_uv`` maps the rectangle's ``uv``
    (``((x - x_min) / W_board, (y - y_min) / H_board)``) to the texel grid's
    ``[0, 1]^2``; Mitsuba's bitmap row 0 is at ``v = 0``, the grid's row 0 at the
    smallest board ``y`` (checked by ``tests/test_jacobian.py``).
    """
    texels, gx0, gy0 = bilinear_texels(target, values)
    rows_t, cols_t = texels.shape
    d = float(target.square_m) / int(target.texels_per_square)
    x_min, y_min, x_max, y_max = (float(v) for v in target.outline_m())
    wb, hb = x_max - x_min, y_max - y_min
    gw, gh = cols_t * d, rows_t * d
    # U = (x - gx0) / gw with x = x_min + u wb
    to_uv = _transform3([[wb / gw, 0, (x_min - gx0) / gw], [0, hb / gh, (y_min - gy0) / gh], [0, 0, 1]])
    return {
        "type": "bitmap",
        "data": mi.TensorXf(texels[:, :, None]),
        "raw": True,
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
        "to_uv": to_uv,
    }


def checker_texture(target, values: tuple[float, float]) -> dict[str, Any]:
    """The nested ``checkerboard`` texture of a chessboard on the unit ``uv`` square of its rectangle.

    Parameters
    ----------
    target : scenes.target.Chessboard
        ``cols``, ``rows``, ``square_m`` and ``outline_m()``.
    values : (dark, light)
        The texture values of dark squares and of light squares and border.

    Returns
    -------
    dict
        A Mitsuba texture dictionary.
    """
    dark, light = (float(v) for v in values)
    s = float(target.square_m)
    x_min, y_min, x_max, y_max = (float(v) for v in target.outline_m())
    wb, hb = x_max - x_min, y_max - y_min
    ext_x = (target.cols + 1) * s  # squares' extent, x in [-s, cols s]
    ext_y = (target.rows + 1) * s
    if min(x_max - target.cols * s, -s - x_min, y_max - target.rows * s, -s - y_min) < -1e-12:
        raise SceneError("target outline does not contain all squares")
    if max(-s - x_min, x_max - target.cols * s) >= ext_x or max(-s - y_min, y_max - target.rows * s) >= ext_y:
        raise SceneError("target.border is wider than the squares' extent; the board texture cannot represent it")
    # innermost: (x / 2s, y / 2s), x = x_min + u wb
    squares = {
        "type": "checkerboard",
        "color0": dark,
        "color1": light,
        "to_uv": _transform3([[wb / (2 * s), 0, x_min / (2 * s)], [0, hb / (2 * s), y_min / (2 * s)], [0, 0, 1]]),
    }
    # y mask: v'' = 1/2 + (y + s) / (2 ext_y) is in (1/2, 1) exactly for y in (-s, rows s);
    # u'' held at 1/4 (+ a negligible slope, to keep the transform invertible)
    inside_y = {
        "type": "checkerboard",
        "color0": light,
        "color1": squares,
        "to_uv": _transform3([[0, 1e-3, 0.25], [0, hb / (2 * ext_y), 0.5 + (y_min + s) / (2 * ext_y)], [0, 0, 1]]),
    }
    inside_x = {
        "type": "checkerboard",
        "color0": light,
        "color1": inside_y,
        "to_uv": _transform3([[wb / (2 * ext_x), 0, 0.5 + (x_min + s) / (2 * ext_x)], [1e-3, 0, 0.25], [0, 0, 1]]),
    }
    return inside_x


def _film(camera: Camera) -> dict[str, Any]:
    w, h = camera.image_size
    return {
        "type": "hdrfilm",
        "width": w,
        "height": h,
        "rfilter": {"type": "box"},
        "pixel_format": "rgb",
        "component_format": "float32",
        "sample_border": False,
    }


def _sampler(render) -> dict[str, Any]:
    spp = int(render.spp)
    name = str(render.sampler)
    if name not in SAMPLERS:
        raise SceneError(f"render.sampler must be one of {', '.join(SAMPLERS)}, got {name!r}")
    if spp < 1:
        raise SceneError(f"render.spp must be a positive integer, got {spp}")
    if name == "stratified" and math.isqrt(spp) ** 2 != spp:
        raise SceneError(f"render.spp must be a perfect square for the stratified sampler, got {spp}")
    return {"type": name, "sample_count": spp}


def _sensor(camera: Camera, render, kind: str, motion=None, optics=None) -> dict[str, Any]:
    base = {"film": _film(camera), "sampler": _sampler(render), "to_world": mi.ScalarTransform4f()}
    if motion is not None and motion.active and kind != "brown_conrady":
        raise SceneError(f"a moving board ([motion]) needs the brown_conrady sensor, not {kind!r}")
    if kind == "brown_conrady":
        bc_sensor.register()
        props = dict(type=bc_sensor.PLUGIN_NAME, **bc_sensor.camera_properties(camera),
                     **bc_sensor.optics_properties(optics), **base)
        if motion is not None and motion.active:
            props.update(bc_sensor.motion_properties(motion.exposure_s, motion.rolling_shutter_s))
        aperture = float(getattr(render, "aperture_radius_m", 0.0) or 0.0)
        if aperture < 0:
            raise SceneError(f"render.aperture_radius_m must be >= 0, got {aperture}")
        if aperture > 0:
            focus = float(render.focus_distance_m)
            if not focus > 0:
                raise SceneError(f"render.focus_distance_m must be positive with an aperture, got {focus}")
            props["aperture_radius"] = aperture
            props["focus_distance"] = focus
        return props
    if optics is not None and optics.active:
        raise SceneError(f"[optics] needs the brown_conrady sensor, not {kind!r}")
    if kind == "perspective":
        # Mitsuba's built-in pinhole with the same horizontal field of view and principal point
        # (no skew, no distortion): the performance reference.
        w, h = camera.image_size
        return dict(
            type="perspective",
            fov=math.degrees(2.0 * math.atan(w / (2.0 * camera.fx))),
            fov_axis="x",
            principal_point_offset_x=(camera.cx + MITSUBA_FILM_OFFSET_PX - w / 2) / w,
            principal_point_offset_y=(camera.cy + MITSUBA_FILM_OFFSET_PX - h / 2) / h,
            near_clip=1e-3,
            far_clip=1e4,
            **base,
        )
    raise SceneError(f"unknown sensor {kind!r}; expected one of {', '.join(SENSORS)}")


def board_bsdf(reflectance, lighting) -> dict[str, Any]:
    """The lit board's two-sided BSDF: diffuse, or ``roughplastic`` when ``lighting.roughness > 0``."""
    roughness = float(getattr(lighting, "roughness", 0.0) or 0.0)
    if roughness > 0:
        inner = {"type": "roughplastic", "distribution": "beckmann", "alpha": roughness,
                 "diffuse_reflectance": reflectance}
    else:
        inner = {"type": "diffuse", "reflectance": reflectance}
    return {"type": "twosided", "bsdf": inner}


def lamp_world(lighting, R_cam_board: np.ndarray, t_cam_board_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lamp's position and the spot's target in the board (world) frame, metres.

    ``position_m`` and ``target_m`` are in the camera frame (OpenCV's axes):
    ``X_board = R^T (X_cam - t)``.
    """
    R = np.asarray(R_cam_board, dtype=float)
    t = np.asarray(t_cam_board_m, dtype=float)
    to_board = lambda p: R.T @ (np.asarray(p, dtype=float) - t)  # noqa: E731
    return to_board(lighting.position_m), to_board(lighting.target_m)


def _lamp(lighting, position_w, target_w) -> dict[str, Any]:
    """Mitsuba's ``point`` or ``spot`` emitter of ``lighting`` at world ``position_w`` (aimed at ``target_w``)."""
    if lighting.preset == "point":
        return {"type": "point", "position": [float(c) for c in position_w], "intensity": float(lighting.intensity_w_sr)}
    return {"type": "spot", "to_world": _look_at(position_w, target_w), "intensity": float(lighting.intensity_w_sr),
            "cutoff_angle": float(lighting.cutoff_deg), "beam_width": float(lighting.beam_width_deg)}


def _look_at(origin, target) -> "mi.ScalarTransform4f":
    """Mitsuba's look-at frame (z towards ``target``), with an up vector not parallel to it."""
    d = np.asarray(target, dtype=float) - np.asarray(origin, dtype=float)
    up = [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 * np.linalg.norm(d) else [1.0, 0.0, 0.0]
    return mi.ScalarTransform4f().look_at(origin=[float(c) for c in origin], target=[float(c) for c in target], up=up)


def scene_dict(camera: Camera, target, lighting, render, sensor: str = "brown_conrady", motion=None,
               optics=None, shape=None) -> dict[str, Any]:
    """The Mitsuba scene dictionary (camera at the identity pose; move it with :meth:`BoardScene.set_pose`).

    Parameters
    ----------
    camera : scenes.camera.Camera
    target : scenes.target.Chessboard, Charuco or CircleGrid
    lighting : scenes.spec.LightingSpec
        ``preset`` in :data:`PRESETS` and ``radiance``.
    render : scenes.spec.RenderSpec
        ``spp``, ``sampler``, ``aperture_radius_m``, ``focus_distance_m``.
    sensor : {"brown_conrady", "perspective"}
    motion : scenes.motion.MotionSpec, optional
        A moving board (``exposure_s``, ``rolling_shutter_s``; the velocities are set per view with
        :meth:`BoardScene.set_motion`). None or inactive: a still board.
    optics : scenes.spec.OpticsSpec or None
        PSF and vignetting (:func:`renderer.sensor.film_response`); brown_conrady only.
    shape : scenes.board_shape.BoardShape, optional
        The board as built; unless it is the design, the board is its mesh
        (:func:`renderer.board_mesh.board_mesh`) instead of the flat rectangle.
    """
    preset = str(lighting.preset)
    if preset not in PRESETS:
        raise SceneError(f"lighting.preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    radiance = float(lighting.radiance)
    if not (radiance > 0 and math.isfinite(radiance)):
        raise SceneError(f"lighting.radiance must be positive, got {radiance}")
    dark, light = float(target.dark), float(target.light)
    x_min, y_min, x_max, y_max = (float(v) for v in target.outline_m())
    board_to_world = mi.ScalarTransform4f().translate([(x_min + x_max) / 2, (y_min + y_max) / 2, 0.0]).scale(
        [(x_max - x_min) / 2, (y_max - y_min) / 2, 1.0]
    )
    board: dict[str, Any] = {"type": "rectangle", "to_world": board_to_world, "flip_normals": True}
    scene: dict[str, Any] = {"type": "scene", "sensor": _sensor(camera, render, sensor, motion, optics)}
    if preset == "emissive":
        board["emitter"] = {"type": "area", "radiance": target_texture(target, (dark * radiance, light * radiance))}
        board["bsdf"] = {"type": "diffuse", "reflectance": 0.0}
        scene["integrator"] = {"type": "path", "max_depth": 1}
    else:
        board["bsdf"] = board_bsdf(target_texture(target, (dark, light)), lighting)
        scene["integrator"] = {"type": "path", "max_depth": 2}
        if preset in ("point", "spot"):
            # placed at the identity camera pose; BoardScene.set_pose moves it with the camera
            scene["lamp"] = _lamp(lighting, *lamp_world(lighting, np.eye(3), np.zeros(3)))
        elif preset == "uniform":
            scene["environment"] = {"type": "constant", "radiance": radiance}
        else:
            centre = np.array([(x_min + x_max) / 2, (y_min + y_max) / 2, 0.0])
            light_centre = centre + AREA_LIGHT_OFFSET_M
            half = AREA_LIGHT_SIZE_M / 2
            scene["light"] = {
                "type": "rectangle",
                # normal +z: faces the board from the cameras' side
                "to_world": mi.ScalarTransform4f().translate(light_centre.tolist()).scale([half, half, 1.0]),
                "emitter": {"type": "area", "radiance": radiance * math.pi / _irradiance_per_radiance(light_centre, half, centre)},
            }
    if shape is not None and not shape.is_design:
        board = board_mesh(target, shape, board)
    scene["board"] = board
    return scene


def check_pose(rvec, tvec_m, where: str = "view"):
    """``(R_cam_board, t_cam_board_m)`` of a pose that sees the board's front, else :class:`SceneError`.

    The board's front (its emitting side) faces ``-z`` of the board frame, so the
    camera centre ``-R^T t`` must have ``z < 0``.
    """
    R = rvec_to_matrix(np.asarray(rvec, dtype=float).reshape(3))
    t = np.asarray(tvec_m, dtype=float).reshape(3)
    centre_board = -R.T @ t
    if not centre_board[2] < 0:
        raise SceneError(
            f"{where}: camera centre {np.round(centre_board, 4).tolist()} m is behind the board "
            "(z >= 0 in the board frame; the board's front faces -z)"
        )
    return R, t


class BoardScene:
    """A loaded scene whose camera is moved between views without recompiling.

    Parameters
    ----------
    camera, target, lighting, render, sensor, motion, shape
        As for :func:`scene_dict`.

    Attributes
    ----------
    scene : mitsuba.Scene
    params : mitsuba.SceneParameters
    spp : int
    """

    def __init__(self, camera: Camera, target, lighting, render, sensor: str = "brown_conrady", motion=None,
                 optics=None, shape=None):
        self.camera = camera
        self.spp = int(render.spp)
        self.lighting = lighting
        self.moving = motion is not None and motion.active
        try:
            self.scene = mi.load_dict(scene_dict(camera, target, lighting, render, sensor, motion, optics, shape))
        except RuntimeError as exc:  # a Mitsuba parser error: say which scene, keep it one line
            raise SceneError(f"Mitsuba could not build the scene: {str(exc).splitlines()[0]}") from None
        self.params = mi.traverse(self.scene)
        self._key = "sensor.to_world"

    def set_pose(self, rvec: np.ndarray, tvec_m: np.ndarray) -> None:
        """Move the camera to the board-to-camera pose ``(rvec, tvec)`` (opaque update: no recompilation).

        Raises
        ------
        SceneError
            When the camera would see the back of the board (its centre at ``z >= 0`` in the board frame).
        """
        R, t = check_pose(rvec, tvec_m)
        matrix = bc_sensor.to_world_matrix(R, t)
        self.params[self._key] = mi.Transform4f(mi.Matrix4f(matrix.astype(np.float32)))
        self._move_lamp(R, t)
        self.params.update()

    def _move_lamp(self, R: np.ndarray, t: np.ndarray) -> None:
        """Put a ``point`` or ``spot`` lamp where the camera frame says, for this pose (:func:`lamp_world`)."""
        preset = getattr(self.lighting, "preset", "")
        if preset not in ("point", "spot"):
            return
        position_w, target_w = lamp_world(self.lighting, R, t)
        if preset == "point":
            self.params["lamp.position"] = mi.Point3f(*[float(c) for c in position_w])
        else:
            self.params["lamp.to_world"] = _look_at(position_w, target_w)

    def set_motion(self, velocity_mps, angular_velocity_radps) -> None:
        """Set the board's velocities for the next renders (camera frame; opaque update: no recompilation).

        Parameters
        ----------
        velocity_mps : (3,) array-like, metres per second
        angular_velocity_radps : (3,) array-like, radians per second

        Raises
        ------
        SceneError
            When the scene was built without ``motion``.
        """
        if not self.moving:
            raise SceneError("set_motion needs a scene built with an active motion ([motion])")
        for key, value in (("velocity_mps", velocity_mps), ("angular_velocity_radps", angular_velocity_radps)):
            self.params[f"sensor.{key}"] = mi.Vector3f(*[float(x) for x in np.asarray(value, float).reshape(3)])
        self.params.update()

    def render(self, seed: int) -> np.ndarray:
        """Render the current view.

        Parameters
        ----------
        seed : int
            Mitsuba's sampler seed (0 <= seed < 2**32).

        Returns
        -------
        image : (H, W, 3) float32 ndarray
            Linear radiance.
        """
        image = mi.render(self.scene, spp=self.spp, seed=int(seed))
        out = np.array(image, dtype=np.float32)
        dr.sync_thread()
        return out

    def render_view(self, rvec, tvec_m, seed: int) -> np.ndarray:
        """:meth:`set_pose` then :meth:`render`."""
        self.set_pose(rvec, tvec_m)
        return self.render(seed)
