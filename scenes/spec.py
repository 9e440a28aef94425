"""The dataset spec: a TOML file that fixes everything a dataset is made from.

Sections (see ``scenes/library/default.toml`` for a complete, commented one)::

    name, seed
    [camera]   image_size, fx, fy, cx, cy, skew, dist, model  (scenes.camera.Camera; model a key of
               scenes.lenses.LENSES, default brown_conrady; dist has that model's length)
    [target]   type = "chessboard", cols, rows, square, border, dark, light,
               model = "exact" | "bilinear", texels_per_square (scenes.target.BOARD_MODELS)
               warp = { model = "mrcal", x_m, y_m } | { model = "grid", heights_m = [[..]] }, scale = [sx, sy]
               (any type: the board as built, scenes.board_shape; off by default)
               type = "charuco", squares = [nx, ny], square, marker, dictionary, border, dark, light
               type = "circles", cols, rows, spacing, diameter, asymmetric, border, dark, light
    [poses]    views, set, distance_m, tilt_deg, inplane_deg, margin_px, center_fraction,
               min_visible (ChArUco only: the fraction of corners a view must show),
               or list = [{ rvec = [..], tvec = [..] }, ...] (explicit board-to-camera poses, radians and
               metres; the ranges are then ignored and views is the list's length); an entry may add
               velocity_mps = [..], angular_velocity_radps = [..] (that view's own velocities, replacing
               its [motion] draw; needs an active [motion]; off by default)
    [lighting] preset = "emissive" | "uniform" | "area" | "point" | "spot", radiance,
               position_m, intensity_w_sr (point, spot), target_m, cutoff_deg, beam_width_deg (spot),
               roughness (a glossy board: Mitsuba's roughplastic; 0 = diffuse)
    [render]   spp, sampler = "stratified" | "multijitter", aperture_radius_m, focus_distance_m
    [optics]   psf_sigma_px, psf_sigma_corner_px, vignetting = [a2, a4, a6]
    [sensor]   noise, exposure, full_well_e, read_noise_e, bits = 8 | 16,
               bayer = "RGGB" | "BGGR" | "GRBG" | "GBRG", demosaic = "bilinear" | "vng" | "ea",
               channel_response = [r, g, b], jpeg_quality = 1..100
    [motion]   velocity_mps, angular_velocity_radps (each component a number or [low, high]: a seeded
               draw per view), exposure_s, rolling_shutter_s, frame_time_s (scenes.motion; off by default,
               and left out of the resolved spec when nothing moves)

The error-source keys (``[optics]``, the point and spot lights, ``roughness``,
``bayer`` and ``jpeg_quality``) are off by default and appear in the resolved
spec only when on, so a spec that does not use them keeps its hash.

Validation errors name the key and the bad value. The resolved spec (every
default filled in) is what a dataset folder stores as ``spec.toml`` and what
:meth:`DatasetSpec.content_hash` hashes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tomllib
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from scenes.board_shape import DESIGN, BoardShape, BoardShapeError, shape_from_spec
from scenes.camera import Camera, CameraError, pixel_rays_3d
from scenes.errors import InputError
from scenes.io import is_finite_number, load_toml, short_repr
from scenes.motion import DEFAULT_FRAME_TIME_S, MotionSpec
from scenes.poses import POSE_SETS, PoseRanges
from scenes.target import TARGET_KEYS, Target, TargetError, target_from_json

LIBRARY = Path(__file__).resolve().parent / "library"

#: Plausibility bounds of a dataset's camera (a spec describes a real-looking pinhole camera):
#: image sides at most MAX_IMAGE_SIDE px, horizontal and vertical fields of view in
#: [MIN_FOV_DEG, MAX_FOV_DEG] (2 atan(w / 2 fx)), pixel aspect fy / fx in [1 / MAX_ASPECT, MAX_ASPECT],
#: |skew| <= MAX_SKEW_RATIO fx (pixel axes within about 27 degrees of perpendicular), the principal
#: point inside the image (pixel areas: -0.5 .. w - 0.5).
MAX_IMAGE_SIDE = 65536
MIN_FOV_DEG = 0.5
MAX_FOV_DEG = 170.0
MAX_ASPECT = 4.0
MAX_SKEW_RATIO = 0.5
#: At most this many views in a dataset (the pose sampler's budget is POSE_TRIES_PER_VIEW tries per view).
MAX_VIEWS = 10000
#: Electrons at full brightness (exposure x full_well_e x lighting.radiance) at most this: numpy's Poisson
#: draws means up to 9.2e18 (renderer.noise.POISSON_LAM_MAX), and lit pixels can be brighter than
#: the radiance; a real sensor's well holds fewer than 1e6.
MAX_SIGNAL_E = 1e15
LIGHTING_PRESETS = ("emissive", "uniform", "area", "point", "spot")
#: The presets with a lamp at ``lighting.position_m`` (camera frame: it moves with the camera).
LAMP_PRESETS = ("point", "spot")
#: Colour filter arrays: the colours of the 2 x 2 tile, row by row, from pixel (0, 0).
BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
#: OpenCV's demosaicing algorithms (cv2.COLOR_Bayer*2BGR, *_VNG, *_EA).
DEMOSAIC_METHODS = ("bilinear", "vng", "ea")
SAMPLERS = ("stratified", "multijitter")


class SpecError(InputError):
    """A dataset spec that is not valid; the message names the file, key and value."""


@dataclasses.dataclass(frozen=True)
class PoseSpec:
    """How many views, and the ranges their poses are drawn from (``set`` names the defaults)."""

    views: int = 15
    set: str = "random"
    ranges: PoseRanges = PoseRanges()
    min_visible: float = 1.0
    #: Explicit board-to-camera poses ``((rvec, tvec), ...)`` (radians, metres), or None to sample.
    explicit: tuple | None = None
    #: Per explicit pose, its own ``{"velocity_mps": (3,), "angular_velocity_radps": (3,)}`` (either key, camera
    #: frame, m/s and rad/s; ``{}`` for none), or None when no entry of ``poses.list`` gives one.
    explicit_motion: tuple | None = None


@dataclasses.dataclass(frozen=True)
class LightingSpec:
    """``emissive``: the board emits its reflectance times ``radiance`` (noise-free truth);
    ``uniform``: a diffuse board under a constant environment of ``radiance``;
    ``area``: a diffuse board under an area light behind the camera;
    ``point``, ``spot``: a board lit by one lamp at ``position_m`` in the camera
    frame (OpenCV's axes, metres; it moves with the camera, like a lamp beside a
    fixed camera), of radiant intensity ``intensity_w_sr`` (watts per steradian,
    Mitsuba's unit; ``radiance`` is not used). A ``spot`` aims at ``target_m``
    (camera frame, metres), full intensity within ``beam_width_deg`` of its axis,
    falling smoothly to zero at ``cutoff_deg`` (Mitsuba's ``spot``).
    ``roughness > 0`` makes the board glossy: Mitsuba's ``roughplastic`` with
    ``alpha = roughness`` (Beckmann, polypropylene's index 1.49) over the
    board's reflectance, so the lamp's glare shows where it would.
    """

    preset: str = "emissive"
    radiance: float = 1.0
    position_m: tuple[float, float, float] = (0.15, -0.15, 0.0)
    #: 0.09 pi W/sr: a board facing the lamp at 0.3 m (the default poses' nearest) receives pi W/m^2, as under
    #: ``uniform`` at radiance 1, so its light squares reach the default exposure's white without clipping.
    intensity_w_sr: float = 0.09 * math.pi
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.45)
    cutoff_deg: float = 40.0
    beam_width_deg: float = 30.0
    roughness: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Resolved keys: the lamp's only for a lamp preset, ``roughness`` only when glossy (hashes stay)."""
        d: dict[str, Any] = {"preset": self.preset, "radiance": self.radiance}
        if self.preset in LAMP_PRESETS:
            d.update(position_m=list(self.position_m), intensity_w_sr=self.intensity_w_sr)
        if self.preset == "spot":
            d.update(target_m=list(self.target_m), cutoff_deg=self.cutoff_deg, beam_width_deg=self.beam_width_deg)
        if self.roughness > 0:
            d["roughness"] = self.roughness
        return d


@dataclasses.dataclass(frozen=True)
class RenderSpec:
    """Samples per pixel, the sampler, and the thin lens (``aperture_radius_m = 0`` is a pinhole).

    ``seed`` (off: None) seeds the Mitsuba sampler apart from the dataset's seed:
    each view's sampler seed is then ``rng_for(render.seed, "render", view)``
    instead of ``rng_for(seed, "render", view)``, so datasets that differ only in
    ``seed`` share their linear renders, sample for sample, and differ only in the
    sensor noise (``rng_for(seed, "noise", view)``) and, with random poses, the poses.
    """

    spp: int = 64
    sampler: str = "stratified"
    aperture_radius_m: float = 0.0
    focus_distance_m: float = 0.5
    seed: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """Resolved keys: ``seed`` only when set (hashes of the specs without it stay)."""
        d: dict[str, Any] = {k: getattr(self, k) for k in ("spp", "sampler", "aperture_radius_m", "focus_distance_m")}
        if self.seed is not None:
            d["seed"] = self.seed
        return d


@dataclasses.dataclass(frozen=True)
class SensorSpec:
    """Sensor simulation on the linear render.

    ``exposure`` maps linear radiance 1.0 to this fraction of the full well;
    shot noise is Poisson in electrons, read noise Gaussian with ``read_noise_e``
    electrons RMS; the result is quantised to ``bits``.

    With ``bayer`` the sensor is a colour mosaic: each pixel sees one channel of
    the (RGB) render times ``channel_response`` (electrons per unit radiance
    relative to ``exposure``), then noise, a 12-bit raw, OpenCV's ``demosaic``,
    white balance and sRGB (:mod:`renderer.pipeline`); the image is stored in
    colour and readers convert it to grey. ``jpeg_quality`` stores the view as
    ``images/<view>.jpg`` (OpenCV, standard IJG tables at that quality).
    """

    noise: bool = True
    exposure: float = 0.8
    full_well_e: float = 10000.0
    read_noise_e: float = 5.0
    bits: int = 8
    bayer: str | None = None
    demosaic: str = "bilinear"
    #: Relative response of the R, G, B pixels to the (achromatic) scene: a sensor's raw under white light.
    channel_response: tuple[float, float, float] = (0.55, 1.0, 0.7)
    jpeg_quality: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """Resolved keys: the colour and JPEG keys only when on (hashes of other specs stay)."""
        d: dict[str, Any] = {k: getattr(self, k) for k in ("noise", "exposure", "full_well_e", "read_noise_e", "bits")}
        if self.bayer is not None:
            d.update(bayer=self.bayer, demosaic=self.demosaic, channel_response=list(self.channel_response))
        if self.jpeg_quality is not None:
            d["jpeg_quality"] = self.jpeg_quality
        return d

    @property
    def image_suffix(self) -> str:
        """The stored image's suffix: ``.jpg`` with ``jpeg_quality``, else ``.png``."""
        return ".png" if self.jpeg_quality is None else ".jpg"


@dataclasses.dataclass(frozen=True)
class OpticsSpec:
    """The lens's blur and relative illumination, in the sensor (:mod:`renderer.sensor`).

    ``rho`` is the distance from the principal point over the image's half
    diagonal ``sqrt(W^2 + H^2) / 2`` (pixels). Each film sample's position is
    moved by a Gaussian of standard deviation
    ``psf_sigma_px + (psf_sigma_corner_px - psf_sigma_px) rho^2`` pixels before its
    ray is made (on top of the pixel's own area: the edge-spread variance is
    ``sigma^2 + 1/12`` px^2), and its weight is the relative illumination
    ``1 + a2 rho^2 + a4 rho^4 + a6 rho^6`` (``vignetting = [a2, a4, a6]``).
    """

    psf_sigma_px: float = 0.0
    psf_sigma_corner_px: float = 0.0
    vignetting: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def active(self) -> bool:
        return self != OpticsSpec()

    def to_dict(self) -> dict[str, Any]:
        return {"psf_sigma_px": self.psf_sigma_px, "psf_sigma_corner_px": self.psf_sigma_corner_px,
                "vignetting": list(self.vignetting)}


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """A resolved dataset spec."""

    name: str
    seed: int
    camera: Camera
    target: Target
    poses: PoseSpec = PoseSpec()
    lighting: LightingSpec = LightingSpec()
    render: RenderSpec = RenderSpec()
    sensor: SensorSpec = SensorSpec()
    motion: MotionSpec = MotionSpec()
    optics: OpticsSpec = OpticsSpec()
    #: The board as built (``[target] warp``, ``scale``); the design board by default.
    board_shape: BoardShape = DESIGN

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict[str, Any]:
        """The resolved spec as plain TOML-able data."""
        r = self.poses.ranges
        tgt = self.target
        return {
            "name": self.name,
            "seed": self.seed,
            "camera": self.camera.to_json(),
            "target": {**tgt.to_spec(), **self.board_shape.to_spec()},
            "poses": {
                **({"list": self._pose_list()} if self.poses.explicit else {}),
                "views": self.poses.views,
                "set": self.poses.set,
                "distance_m": list(r.distance_m),
                "tilt_deg": list(r.tilt_deg),
                "inplane_deg": list(r.inplane_deg),
                "margin_px": r.margin_px,
                "center_fraction": r.center_fraction,
                **({"min_visible": self.poses.min_visible} if self.poses.min_visible != 1.0 else {}),
            },
            "lighting": self.lighting.to_dict(),
            "render": self.render.to_dict(),
            "sensor": self.sensor.to_dict(),
            # only when something moves: the specs (and hashes) without motion stay as they were
            **({"motion": self.motion.to_dict()} if self.motion.active else {}),
            **({"optics": self.optics.to_dict()} if self.optics.active else {}),
        }

    def _pose_list(self) -> list[dict]:
        """``poses.list`` as written: an entry's own velocities only where it has them (the others' hashes unchanged)."""
        own = self.poses.explicit_motion or ({},) * len(self.poses.explicit)
        return [{"rvec": list(r), "tvec": list(t), **{k: list(v) for k, v in m.items()}}
                for (r, t), m in zip(self.poses.explicit, own)]

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    def content_hash(self) -> str:
        """SHA-256 (hex) of the resolved spec: equal hashes, identical datasets."""
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()

    # --------------------------------------------------------------- overrides
    def with_overrides(
        self,
        views: int | None = None,
        size: tuple[int, int] | None = None,
        spp: int | None = None,
        seed: int | None = None,
    ) -> "DatasetSpec":
        """The common knobs of ``zhangbench render``. ``size`` rescales fx, fy, cx, cy (and skew) with the image."""
        d = self.to_dict()
        if views is not None:
            d["poses"]["views"] = views
        if spp is not None:
            d["render"]["spp"] = spp
        if seed is not None:
            d["seed"] = seed
        if size is not None:
            if len(size) != 2 or not all(isinstance(s, int) and s > 0 for s in size):
                raise SpecError(f"--size must be WxH with positive integers, got {size!r}")
            d["camera"] = self.camera.scaled_to(tuple(size)).to_json()
        return parse_spec(d, where="overrides")


# ---------------------------------------------------------------------- input
_SCHEMA = {
    "": {"name", "seed", "camera", "target", "poses", "lighting", "render", "sensor", "motion", "optics"},
    "camera": {"image_size", "fx", "fy", "cx", "cy", "skew", "dist", "model"},
    "target": set().union(*TARGET_KEYS.values(), {"warp", "scale"}),  # narrowed per type by scenes.target
    "poses": {"list", "views", "set", "distance_m", "tilt_deg", "inplane_deg", "margin_px", "center_fraction",
              "min_visible"},
    "lighting": {"preset", "radiance", "position_m", "intensity_w_sr", "target_m", "cutoff_deg", "beam_width_deg",
                 "roughness"},
    "render": {"spp", "sampler", "aperture_radius_m", "focus_distance_m", "seed"},
    "sensor": {"noise", "exposure", "full_well_e", "read_noise_e", "bits", "bayer", "demosaic", "channel_response",
               "jpeg_quality"},
    "motion": {"velocity_mps", "angular_velocity_radps", "exposure_s", "rolling_shutter_s", "frame_time_s"},
    "optics": {"psf_sigma_px", "psf_sigma_corner_px", "vignetting"},
}


def default_spec_path() -> Path:
    return LIBRARY / "default.toml"


def resolve_spec_path(name_or_path: str | os.PathLike) -> Path:
    """A path, or the name of a spec in ``scenes/library`` (``"default"``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.is_dir():
        raise SpecError(f"spec {name_or_path} is a folder, not a spec file (a TOML file or a library spec name)")
    lib = LIBRARY / f"{name_or_path}.toml"
    if lib.is_file():
        return lib
    names = sorted(q.stem for q in LIBRARY.glob("*.toml"))
    raise SpecError(f"spec file not found: {name_or_path} (nor is it one of the library specs {names})")


def load_spec(path: str | os.PathLike | None = None) -> DatasetSpec:
    """Read and validate a spec file; ``None`` is the embedded default."""
    p = default_spec_path() if path is None else resolve_spec_path(path)
    try:
        data = load_toml(p.read_text(encoding="utf-8"), str(p))
    except InputError as exc:  # nested too deeply for the parser
        raise SpecError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{p}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{p}: cannot read ({exc})") from None
    return parse_spec(data, where=str(p))


def parse_spec(data: dict[str, Any], where: str = "spec") -> DatasetSpec:
    """Validate a spec given as nested dicts (from TOML); errors name ``where`` and the key."""
    if not isinstance(data, dict):
        raise SpecError(f"{where}: a spec must be a table")
    _check_tables(data, where)

    name = data.get("name", "dataset")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{where}: 'name' must be a non-empty string, got {name!r}")
    seed = _int(data, "seed", where, default=0, minimum=0)

    try:
        camera = Camera.from_json(data["camera"], where="camera")
    except CameraError as exc:
        raise SpecError(f"{where}: {exc}") from None
    check_camera_plausible(camera, where)
    tgt = data["target"]
    try:
        target = target_from_json({k: v for k, v in tgt.items() if k not in ("warp", "scale")}, where="target")
        board_shape = shape_from_spec(tgt, target, where)
    except TargetError as exc:
        raise SpecError(f"{where}: {exc}") from None
    except BoardShapeError as exc:
        raise SpecError(str(exc)) from None

    poses = _poses(data.get("poses", {}), where, camera, target)

    lt = data.get("lighting", {})
    preset = lt.get("preset", "emissive")
    if preset not in LIGHTING_PRESETS:
        raise SpecError(f"{where}: lighting.preset must be one of {list(LIGHTING_PRESETS)}, got {preset!r}")
    lighting = _lighting(lt, preset, where)

    render = _render(data.get("render", {}), where, camera)

    sensor = _sensor(data.get("sensor", {}), where, lighting)
    motion = _motion(data.get("motion", {}), where)
    if poses.explicit_motion is not None and not motion.active:
        i = next(k for k, m in enumerate(poses.explicit_motion) if m)
        raise SpecError(f"{where}: poses.list[{i}] gives its own velocities but [motion] has no exposure_s, "
                        "rolling_shutter_s or velocity: a still shutter images a moving board as a still one; set "
                        "motion.rolling_shutter_s or motion.exposure_s")
    optics = _optics(data.get("optics", {}), camera, where)
    return DatasetSpec(name, seed, camera, target, poses, lighting, render, sensor, motion, optics,
                       board_shape=board_shape)


def _check_tables(data: dict, where: str) -> None:
    """Every table of :data:`_SCHEMA` is a table of known keys; [camera] and [target] are there."""
    for section, allowed in _SCHEMA.items():
        table = data if section == "" else data.get(section, {})
        if not isinstance(table, dict):
            raise SpecError(f"{where}: [{section}] must be a table, got {table!r}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            key = unknown[0] if section == "" else f"{section}.{unknown[0]}"
            raise SpecError(f"{where}: unknown key '{key}' (allowed: {', '.join(sorted(allowed))})")
    for section in ("camera", "target"):
        if section not in data:
            raise SpecError(f"{where}: missing table [{section}]")


def _poses(p: dict, where: str, camera: Camera, target) -> PoseSpec:
    """``[poses]``: the pose set and its ranges, or an explicit list; how many views; how much must be seen."""
    set_name = p.get("set", "random")
    if set_name not in POSE_SETS:
        raise SpecError(f"{where}: poses.set must be one of {sorted(POSE_SETS)}, got {set_name!r}")
    base = POSE_SETS[set_name]
    ranges = PoseRanges(
        distance_m=_range(p, "distance_m", where, base.distance_m, lo=1e-6, section="poses"),
        tilt_deg=_range(p, "tilt_deg", where, base.tilt_deg, lo=0.0, hi=85.0, section="poses"),
        inplane_deg=_range(p, "inplane_deg", where, base.inplane_deg, lo=-180.0, hi=180.0, section="poses"),
        margin_px=_float(p, "margin_px", where, base.margin_px, lo=0.0, section="poses"),
        center_fraction=_float(p, "center_fraction", where, base.center_fraction, lo=0.0, hi=1.0, section="poses"),
    )
    explicit, explicit_motion = _pose_list(p, where, camera) if "list" in p else (None, None)
    views = _int(p, "views", where, len(explicit) if explicit else 15, minimum=1, section="poses")
    if explicit and views != len(explicit):
        raise SpecError(f"{where}: poses.views is {views} but poses.list has {len(explicit)} poses (leave views out)")
    if views > MAX_VIEWS:
        raise SpecError(
            f"{where}: poses.views = {views} is more than {MAX_VIEWS} views (each is an image to render and a pose "
            f"to sample); raise scenes.spec.MAX_VIEWS to go beyond"
        )
    min_visible = _float(p, "min_visible", where, 1.0, lo=0.0, hi=1.0, section="poses")
    if min_visible < 1.0 and target.type != "charuco":
        raise SpecError(
            f"{where}: poses.min_visible < 1 (views showing part of the board) needs target.type = 'charuco', whose "
            f"corners carry ids; a {target.type} target must be seen whole"
        )
    if min_visible <= 0.0:
        raise SpecError(f"{where}: poses.min_visible must be in (0, 1], got {min_visible}")
    poses = PoseSpec(views=views, set=set_name, ranges=ranges, min_visible=min_visible, explicit=explicit,
                     explicit_motion=explicit_motion)
    return poses


def _render(rd: dict, where: str, camera: Camera) -> RenderSpec:
    """``[render]``: the sampler, samples per pixel it can stratify, the thin lens (pinhole family only)."""
    sampler = rd.get("sampler", "stratified")
    if sampler not in SAMPLERS:
        raise SpecError(f"{where}: render.sampler must be one of {list(SAMPLERS)}, got {sampler!r}")
    spp = _int(rd, "spp", where, 64, minimum=1, section="render")
    if sampler == "stratified" and math.isqrt(spp) ** 2 != spp:
        raise SpecError(
            f"{where}: render.spp must be a perfect square for the stratified sampler (a sqrt(spp) x sqrt(spp) "
            f"grid per pixel), got {spp}; use e.g. {math.isqrt(spp) ** 2 or 1} or {(math.isqrt(spp) + 1) ** 2}, "
            "or sampler = \"multijitter\""
        )
    if sampler == "multijitter" and _multijitter_spp(spp) != spp:
        lower = next(n for n in range(spp, 0, -1) if _multijitter_spp(n) == n)
        raise SpecError(
            f"{where}: render.spp = {spp} is not a grid the multijitter sampler can stratify (Mitsuba would round "
            f"it up to {_multijitter_spp(spp)} and render that instead); use {lower} or {_multijitter_spp(spp)}"
        )
    render = RenderSpec(
        spp=spp,
        sampler=sampler,
        aperture_radius_m=_float(rd, "aperture_radius_m", where, 0.0, lo=0.0, section="render"),
        focus_distance_m=_float(rd, "focus_distance_m", where, 0.5, lo=1e-6, section="render"),
        seed=None if rd.get("seed") is None else _int(rd, "seed", where, 0, minimum=0, section="render"),
    )
    if render.aperture_radius_m > 0 and camera.lens.family != "pinhole":
        raise SpecError(f"{where}: render.aperture_radius_m = {render.aperture_radius_m:g}: a thin lens is modelled "
                        f"for the pinhole-family lenses only, not camera.model = {camera.model!r}; use 0")
    return render


def _sensor(sn: dict, where: str, lighting) -> SensorSpec:
    """``[sensor]``: noise, bits, exposure and well, the colour pipeline; the signal within the noise model's range."""
    noise = sn.get("noise", True)
    if not isinstance(noise, bool):
        raise SpecError(f"{where}: sensor.noise must be true or false, got {noise!r}")
    bits = _int(sn, "bits", where, 8, minimum=1, section="sensor")
    if bits not in (8, 16):
        raise SpecError(f"{where}: sensor.bits must be 8 or 16, got {bits}")
    sensor = SensorSpec(
        noise=noise,
        exposure=_float(sn, "exposure", where, 0.8, lo=1e-9, section="sensor"),
        full_well_e=_float(sn, "full_well_e", where, 10000.0, lo=1.0, section="sensor"),
        read_noise_e=_float(sn, "read_noise_e", where, 5.0, lo=0.0, section="sensor"),
        bits=bits,
        **_pipeline(sn, bits, where),
    )
    signal_e = sensor.exposure * sensor.full_well_e * lighting.radiance
    if signal_e > MAX_SIGNAL_E:
        raise SpecError(
            f"{where}: sensor.exposure x sensor.full_well_e x lighting.radiance = {signal_e:.3g} electrons, more than "
            f"the noise model's limit of {MAX_SIGNAL_E:g} (numpy's Poisson draws means up to 9.2e18); lower "
            "sensor.exposure or sensor.full_well_e"
        )
    return sensor


def dataset_record(folder: str | os.PathLike) -> dict | None:
    """What observations and results record of the dataset they came from: ``{"spec_hash": ...}``.

    The hash is :meth:`DatasetSpec.content_hash` of the folder's ``spec.toml``
    (the resolved spec the renderer wrote). None when the folder has no
    readable, valid ``spec.toml`` (a dataset made by other tools): then nothing
    can be compared.
    """
    path = Path(folder) / "spec.toml"
    if not path.is_file():
        return None
    try:
        return {"spec_hash": load_spec(path).content_hash()}
    except InputError:
        return None


def check_dataset_record(record: Any, where: str) -> dict | None:
    """Validate a ``dataset`` field read from a file (None when absent: older files have none)."""
    if record is None:
        return None
    if not isinstance(record, dict) or not isinstance(record.get("spec_hash"), str) or not record["spec_hash"]:
        raise InputError(f"{where}: 'dataset' must be an object with a 'spec_hash' string, got {record!r}")
    return dict(record)


def check_camera_plausible(camera: Camera, where: str = "spec") -> None:
    """Refuse a camera no real pinhole camera has, naming the key (bounds: :data:`MAX_FOV_DEG` and the rest).

    Checked before any pose is sampled, so an implausible camera is blamed, not the poses.
    """
    w, h = camera.image_size
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE:
        raise SpecError(f"{where}: camera.image_size {w}x{h} has a side above {MAX_IMAGE_SIDE} px")
    for key, c, side in (("cx", camera.cx, w), ("cy", camera.cy, h)):
        if not -0.5 <= c <= side - 0.5:
            raise SpecError(
                f"{where}: camera.{key} = {c:g} lies outside the image (-0.5 .. {side - 0.5:g} px for "
                f"camera.image_size {w}x{h}); the principal point must be inside it"
            )
    if camera.lens.family == "angle":
        _check_fisheye_field(camera, where)
    for key, f, side, axis in (("fx", camera.fx, w, "horizontal"), ("fy", camera.fy, h, "vertical")):
        if camera.lens.family == "angle":
            break  # a fisheye's field is checked by angle, above
        fov = math.degrees(2.0 * math.atan2(side / 2.0, f))
        if not MIN_FOV_DEG <= fov <= MAX_FOV_DEG:
            raise SpecError(
                f"{where}: camera.{key} = {f:g} px gives a {axis} field of view of {fov:.3g} deg over {side} px; "
                f"a pinhole camera's must lie in [{MIN_FOV_DEG}, {MAX_FOV_DEG}] deg"
            )
    aspect = camera.fy / camera.fx
    if not 1.0 / MAX_ASPECT <= aspect <= MAX_ASPECT:
        raise SpecError(f"{where}: camera.fy / camera.fx = {aspect:.3g}; the pixel aspect must lie in "
                        f"[{1 / MAX_ASPECT:g}, {MAX_ASPECT:g}]")
    if abs(camera.skew) > MAX_SKEW_RATIO * camera.fx:
        raise SpecError(
            f"{where}: camera.skew = {camera.skew:g} px is more than {MAX_SKEW_RATIO} x camera.fx "
            f"({MAX_SKEW_RATIO * camera.fx:g} px); real skew is near 0"
        )


def _check_fisheye_field(camera: Camera, where: str) -> None:
    """Every pixel of a fisheye's image must see a ray: its corners inside the model's one-to-one field."""
    w, h = camera.image_size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    _, ok = pixel_rays_3d(corners, camera)
    if not ok.all():
        field = math.degrees(camera.lens.field_radius(camera.dist))
        raise SpecError(
            f"{where}: camera.dist = {list(camera.dist)} with camera.fx = {camera.fx:g}, camera.fy = {camera.fy:g}: "
            f"the {camera.image_size[0]}x{camera.image_size[1]} image's corners lie beyond the fisheye's field of view "
            f"(its theta_d(theta) is one-to-one only to {field:.4g} deg from the axis); raise fx and fy or change dist"
        )


def _multijitter_spp(spp: int) -> int:
    """The sample count Mitsuba's multijitter sampler renders for ``spp``: a floor(sqrt) x ceil grid."""
    rows = max(1, math.isqrt(spp))
    return rows * -(-spp // rows)


def rng_for(seed: int, *keys: str | int) -> np.random.Generator:
    """An independent, reproducible generator for one purpose of one dataset or trial.

    ``rng_for(seed, "poses")``, ``rng_for(seed, "noise", "view_003")``: each key
    list gives its own stream, so adding views or noise never shifts the poses.
    """
    words = [int(seed)]
    for k in keys:
        words.append(int(k) if isinstance(k, (int, np.integer)) else zlib.crc32(str(k).encode()))
    return np.random.default_rng(np.random.SeedSequence(words))


# -------------------------------------------------------------------- helpers
#: The keys a ``poses.list`` entry may carry beyond ``rvec`` and ``tvec``: that view's own velocities.
POSE_MOTION_KEYS = ("velocity_mps", "angular_velocity_radps")


def _pose_list(p: dict, where: str, camera: Camera) -> tuple[tuple, tuple | None]:
    """``poses.list``: ``[{rvec = [3 radians], tvec = [3 metres]}, ...]``, board to camera, validated.

    Returns the poses ``((rvec, tvec), ...)`` and, when any entry carries
    :data:`POSE_MOTION_KEYS`, each entry's own velocities (``{}`` for none), else None.
    """
    items = p["list"]
    if not isinstance(items, list) or not items:
        raise SpecError(f"{where}: poses.list must be a non-empty array of {{ rvec = [..], tvec = [..] }} tables")
    out, motion = [], []
    for i, item in enumerate(items):
        name = f"poses.list[{i}]"
        if not isinstance(item, dict):
            raise SpecError(f"{where}: {name} must be a table {{ rvec = [..], tvec = [..] }}, got {item!r}")
        extra = sorted(set(item) - {"rvec", "tvec", *POSE_MOTION_KEYS})
        if extra or "rvec" not in item or "tvec" not in item:
            raise SpecError(f"{where}: {name} must have exactly the keys rvec and tvec (optionally also "
                            f"{' and '.join(POSE_MOTION_KEYS)}), got {sorted(item)}")
        vecs = {key: _three(item[key], f"{name}.{key}", where) for key in ("rvec", "tvec", *POSE_MOTION_KEYS) if key in item}
        rvec, tvec = vecs.pop("rvec"), vecs.pop("tvec")
        if not tvec[2] > 0:
            raise SpecError(f"{where}: {name}.tvec puts the board's origin at z = {tvec[2]} m, not in front of the camera")
        out.append((rvec, tvec))
        motion.append(vecs)
    return tuple(out), (tuple(motion) if any(motion) else None)


def _three(v, name: str, where: str) -> tuple:
    """Three finite numbers (``name`` in the error)."""
    if not isinstance(v, list) or len(v) != 3 or not all(is_finite_number(x) for x in v):
        raise SpecError(f"{where}: {name} must be 3 finite numbers, got {short_repr(v)}")
    return tuple(float(x) for x in v)


def _motion(table: dict, where: str) -> MotionSpec:
    """``[motion]`` (:mod:`scenes.motion`): velocities as 3 numbers or ``[low, high]`` ranges, times in seconds.

    The frame-time rule: ``exposure_s`` and ``rolling_shutter_s`` are each at most ``frame_time_s``
    (a row is exposed and read once per frame).
    """
    vectors = {key: _vector_ranges(table, key, where) for key in ("velocity_mps", "angular_velocity_radps")}
    times = {key: _float(table, key, where, 0.0, lo=0.0, section="motion") for key in ("exposure_s", "rolling_shutter_s")}
    frame = _float(table, "frame_time_s", where, DEFAULT_FRAME_TIME_S, section="motion")
    if not frame > 0:
        raise SpecError(f"{where}: motion.frame_time_s must be positive, got {frame}")
    for key, value in times.items():
        if value > frame:
            default = ", 30 fps, the default" if "frame_time_s" not in table else ""
            raise SpecError(
                f"{where}: motion.{key} = {value:g} s is longer than the frame (motion.frame_time_s = {frame:g} s"
                f"{default}); a row is exposed and read once per frame, so exposure_s and rolling_shutter_s must "
                "each be at most frame_time_s"
            )
    return MotionSpec(frame_time_s=frame, **vectors, **times)


def _vector_ranges(table: dict, key: str, where: str) -> tuple:
    """``motion.<key> = [x, y, z]``, each a number or ``[low, high]``: three ``(low, high)`` pairs."""
    if key not in table:
        return ((0.0, 0.0),) * 3
    v = table[key]
    name = f"motion.{key}"
    if not isinstance(v, list) or len(v) != 3:
        raise SpecError(f"{where}: {name} must be [x, y, z] (each a number or [low, high]), got {v!r}")
    out = []
    for c in v:
        if isinstance(c, list):
            out.append(_range({key: c}, key, where, None, section="motion"))
        else:
            x = float(_number({key: c}, key, where, "motion"))
            out.append((x, x))
    return tuple(out)


def _key(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def _number(table: dict, key: str, where: str, section: str):
    v = table[key]
    if not is_finite_number(v):
        raise SpecError(f"{where}: {_key(section, key)} must be a finite number, got {short_repr(v)}")
    return v


def _float(table, key, where, default, lo=None, hi=None, section=""):
    if key not in table:
        return float(default)
    v = float(_number(table, key, where, section))
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise SpecError(f"{where}: {_key(section, key)} must be in [{lo}, {hi if hi is not None else 'inf'}], got {v}")
    return v


def _int(table, key, where, default, minimum=None, section=""):
    if key not in table:
        return int(default)
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise SpecError(f"{where}: {_key(section, key)} must be an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise SpecError(f"{where}: {_key(section, key)} must be >= {minimum}, got {v}")
    return v


def _range(table, key, where, default, lo=None, hi=None, section=""):
    if key not in table:
        return tuple(float(x) for x in default)
    v = table[key]
    name = _key(section, key)
    if not isinstance(v, list) or len(v) != 2:
        raise SpecError(f"{where}: {name} must be [low, high], got {v!r}")
    a, b = (_number({key: x}, key, where, section) for x in v)
    if a > b:
        raise SpecError(f"{where}: {name} must have low <= high, got {v}")
    if (lo is not None and a < lo) or (hi is not None and b > hi):
        raise SpecError(f"{where}: {name} must lie in [{lo}, {hi if hi is not None else 'inf'}], got {v}")
    return (float(a), float(b))


# ------------------------------------------------- error sources (issue 16)
def _vector(table, key, where, default, n, section, lo=None):
    """``n`` finite numbers (a list), each >= ``lo`` when given."""
    if key not in table:
        return tuple(float(x) for x in default)
    v = table[key]
    name = _key(section, key)
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise SpecError(f"{where}: {name} must be {n} finite numbers, got {v!r}")
    if lo is not None and min(v) < lo:
        raise SpecError(f"{where}: {name} must have every entry >= {lo}, got {v!r}")
    return tuple(float(x) for x in v)


def _lighting(lt: dict, preset: str, where: str) -> LightingSpec:
    """``[lighting]``: the preset's keys; a lamp's keys only with a lamp preset (:data:`LAMP_PRESETS`)."""
    base = LightingSpec()
    radiance = _float(lt, "radiance", where, 1.0, lo=1e-9, section="lighting")
    spot_keys = ("target_m", "cutoff_deg", "beam_width_deg")
    allowed = (("position_m", "intensity_w_sr") if preset in LAMP_PRESETS else ())
    allowed += spot_keys if preset == "spot" else ()
    stray = sorted(k for k in ("position_m", "intensity_w_sr") + spot_keys if k in lt and k not in allowed)
    if stray:
        owner = "spot" if stray[0] in spot_keys else "point or spot"
        raise SpecError(f"{where}: lighting.{stray[0]} applies to preset {owner}, not {preset!r}")
    position = _vector(lt, "position_m", where, base.position_m, 3, "lighting")
    intensity = _float(lt, "intensity_w_sr", where, base.intensity_w_sr, lo=1e-12, section="lighting")
    target = _vector(lt, "target_m", where, base.target_m, 3, "lighting")
    cutoff = _float(lt, "cutoff_deg", where, base.cutoff_deg, lo=1e-3, hi=90.0, section="lighting")
    beam = _float(lt, "beam_width_deg", where, min(base.beam_width_deg, cutoff), lo=0.0, section="lighting")
    if beam > cutoff:
        raise SpecError(f"{where}: lighting.beam_width_deg = {beam} is wider than lighting.cutoff_deg = {cutoff}")
    if preset == "spot" and math.dist(position, target) < 1e-6:
        raise SpecError(f"{where}: lighting.target_m equals lighting.position_m; a spot needs a direction to aim in")
    roughness = _float(lt, "roughness", where, 0.0, lo=0.0, hi=1.0, section="lighting")
    if roughness > 0 and preset == "emissive":
        raise SpecError(f"{where}: lighting.roughness needs a light to reflect; preset 'emissive' has none "
                        "(use uniform, area, point or spot)")
    return LightingSpec(preset, radiance, position, intensity, target, cutoff, beam, roughness)


def _pipeline(sn: dict, bits: int, where: str) -> dict[str, Any]:
    """``[sensor]`` colour mosaic and JPEG keys, validated (see :class:`SensorSpec`)."""
    bayer = sn.get("bayer")
    if bayer is not None and bayer not in BAYER_PATTERNS:
        raise SpecError(f"{where}: sensor.bayer must be one of {list(BAYER_PATTERNS)}, got {bayer!r}")
    for key in ("demosaic", "channel_response"):
        if key in sn and bayer is None:
            raise SpecError(f"{where}: sensor.{key} applies to a colour sensor only; set sensor.bayer too")
    demosaic = sn.get("demosaic", "bilinear")
    if demosaic not in DEMOSAIC_METHODS:
        raise SpecError(f"{where}: sensor.demosaic must be one of {list(DEMOSAIC_METHODS)}, got {demosaic!r}")
    response = _vector(sn, "channel_response", where, SensorSpec.channel_response, 3, "sensor", lo=0.0)
    if min(response) <= 0:
        raise SpecError(f"{where}: sensor.channel_response must be positive (a channel with no response cannot be "
                        f"white-balanced), got {list(response)}")
    quality = None
    if "jpeg_quality" in sn:
        quality = _int(sn, "jpeg_quality", where, 0, section="sensor")
        if not 1 <= quality <= 100:
            raise SpecError(f"{where}: sensor.jpeg_quality must be an integer in 1..100, got {quality}")
        if bits != 8:
            raise SpecError(f"{where}: sensor.jpeg_quality needs sensor.bits = 8 (a JPEG holds 8 bits), got {bits}")
    return {"bayer": bayer, "demosaic": demosaic, "channel_response": response, "jpeg_quality": quality}


def image_source_keys(spec: DatasetSpec) -> list[str]:
    """The optics, glossy-board and sensor-pipeline keys a spec turns on (``optics.psf_sigma_px``, ``sensor.bayer``...).

    For the consumers that model a plain image (the Cramér–Rao bound's noise model and Jacobians), which refuse them.
    """
    keys = [f"optics.{k}" for k, v in spec.optics.to_dict().items() if v != OpticsSpec().to_dict()[k]]
    if spec.lighting.roughness > 0:
        keys.append("lighting.roughness")
    keys += [f"sensor.{k}" for k in ("bayer", "jpeg_quality") if getattr(spec.sensor, k) is not None]
    return keys


def relative_illumination(rho2: np.ndarray, vignetting) -> np.ndarray:
    """``1 + a2 rho^2 + a4 rho^4 + a6 rho^6`` at ``rho2 = rho^2`` (:class:`OpticsSpec`)."""
    a2, a4, a6 = vignetting
    rho2 = np.asarray(rho2, dtype=float)
    return 1.0 + rho2 * (a2 + rho2 * (a4 + rho2 * a6))


def max_rho2(camera: Camera) -> float:
    """``rho^2`` of the film corner farthest from the principal point (pixel areas reach -0.5 .. W - 0.5)."""
    w, h = camera.image_size
    half_diag2 = (w * w + h * h) / 4.0
    du = max(camera.cx + 0.5, w - 0.5 - camera.cx)
    dv = max(camera.cy + 0.5, h - 0.5 - camera.cy)
    return (du * du + dv * dv) / half_diag2


def _optics(op: Any, camera: Camera, where: str) -> OpticsSpec:
    """``[optics]``, validated: sigmas >= 0, a relative illumination positive over the whole image."""
    sigma = _float(op, "psf_sigma_px", where, 0.0, lo=0.0, section="optics")
    corner = _float(op, "psf_sigma_corner_px", where, sigma, lo=0.0, section="optics")
    vignetting = _vector(op, "vignetting", where, (0.0, 0.0, 0.0), 3, "optics")
    t_max = max_rho2(camera)
    # a cubic in t = rho^2: its minimum on [0, t_max] is at an end or where its derivative a2 + 2 a4 t + 3 a6 t^2 is 0
    a2, a4, a6 = vignetting
    crit = [float(r.real) for r in np.roots([3 * a6, 2 * a4, a2]) if abs(r.imag) < 1e-12] if any(vignetting) else []
    ts = np.array([0.0, t_max] + [t for t in crit if 0.0 < t < t_max])
    illum = relative_illumination(ts, vignetting)
    if not illum.min() > 0:
        at = float(np.sqrt(ts[int(np.argmin(illum))]))
        raise SpecError(f"{where}: optics.vignetting = {list(vignetting)} makes the relative illumination "
                        f"{illum.min():.3g} <= 0 inside the image (at rho = {at:.3g} of the half diagonal)")
    return OpticsSpec(sigma, corner, vignetting)
