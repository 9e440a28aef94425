"""Render a :class:`scenes.spec.DatasetSpec` into a dataset folder.

A dataset folder (``../shared/DESIGN.md``)::

    spec.toml            the resolved spec
    ground_truth.json    scenes.truth format zhangbench.ground_truth/1
    images/<view>.png    sRGB, 8 or 16 bit, after the sensor simulation (renderer.noise, renderer.pipeline);
                         images/<view>.jpg instead with sensor.jpeg_quality
    images/<view>.exr    the linear render (float32, one Y channel)

Everything that can be wrong with the input (the spec, poses that cannot fit,
a sampler that cannot take the spp, an output folder holding other files) is
checked before anything is written; the folder is then built in a hidden
staging folder and renamed into place at the end, so a failure leaves nothing
half-written.

Seeds: the poses come from ``rng_for(seed, "poses")`` (scenes.truth), a moving board's velocities
from ``rng_for(seed, "motion")`` (scenes.motion), each
view's Mitsuba sampler seed from ``rng_for(seed, "render", view)`` (``rng_for(render.seed,
"render", view)`` when the spec sets ``render.seed``) and its sensor noise from
``rng_for(seed, "noise", view)``.

A caller that already holds the linear renders of a spec's views (made by the
same renderer with the same sampler seeds: with ``render.seed`` set, those of
any spec that differs only in ``seed``) passes them as ``linear``; the sensor
simulation and everything written are then exactly what rendering would give.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from scenes.spec import DatasetSpec, rng_for
from scenes.truth import GroundTruth, make_ground_truth

from scenes.errors import InputError
from renderer.writers import StagedFolder, check_output_folder

#: Environment variable raising the pixel limit (:data:`DEFAULT_MAX_PIXELS`).
MAX_PIXELS_ENV = "ZHANGBENCH_MAX_PIXELS"
#: Pixels per image at most, unless ``$ZHANGBENCH_MAX_PIXELS`` says otherwise: 8192 x 8192.
DEFAULT_MAX_PIXELS = 8192 * 8192
#: Mitsuba's llvm variant renders at most 2**32 samples (pixels x spp) in one pass; beyond it splits the
#: render into passes, which its samplers accept only for some spp ("sample_count should be a multiple
#: of samples_per_wavefront"), so the renderer stays within one pass.
MAX_SAMPLES_PER_PASS = 2**32 - 1
#: Peak memory of a render: about 300 MB (Python, Mitsuba, the kernel) plus 90 B per pixel (the film,
#: float64 copies of the linear image, the noise draws, the PNG), measured with ru_maxrss on 320x240,
#: 1280x960 and 2560x1920 renders; rounded up.
BASE_BYTES = 300e6
BYTES_PER_PIXEL = 100.0


class RenderBudgetError(InputError):
    """A render larger than the renderer or this machine can do; the message states the limit."""


def max_pixels() -> int:
    """The pixel limit per image: ``$ZHANGBENCH_MAX_PIXELS`` or :data:`DEFAULT_MAX_PIXELS`."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(float(text))
    except ValueError:
        raise RenderBudgetError(f"${MAX_PIXELS_ENV} must be a number of pixels, got {text!r}") from None
    if value < 1:
        raise RenderBudgetError(f"${MAX_PIXELS_ENV} must be a positive number of pixels, got {text!r}")
    return value


def available_memory_bytes() -> float | None:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes; None where it cannot be read."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


#: Peak bytes per texel of the ``bilinear`` board's bitmap (:func:`renderer.scene.bilinear_texels`): numpy's
#: int64 square indices and float64 ``where`` before the float32 cast (~20 B), Mitsuba's float32 tensor and
#: its texture copy (8 B); rounded up.
BYTES_PER_TEXEL = 32.0


def texel_count(target) -> int:
    """Texels of ``target``'s ``bilinear`` bitmap (0 for a target without one), as :func:`renderer.scene.bilinear_texels`."""
    n = getattr(target, "texels_per_square", None)
    if n is None or not hasattr(target, "cols"):
        return 0
    return ((target.cols + 1) * int(n) + 2) * ((target.rows + 1) * int(n) + 2)


def render_memory_bytes(image_size: tuple[int, int], texels: int = 0) -> float:
    """Estimated peak memory of rendering one view of ``image_size`` (:data:`BYTES_PER_PIXEL`) with a
    bitmap board of ``texels`` texels (:data:`BYTES_PER_TEXEL`), bytes."""
    w, h = image_size
    return BASE_BYTES + BYTES_PER_PIXEL * float(w) * float(h) + BYTES_PER_TEXEL * float(texels)


def check_render_budget(spec: DatasetSpec, bilinear: bool | None = None) -> None:
    """Refuse, before anything is rendered, an image or sample count past the stated limits.

    ``bilinear``: whether the board is drawn as its texel bitmap (default: when
    ``target.model`` is ``bilinear``; the image-level bound always is).

    Raises
    ------
    RenderBudgetError
        More pixels than :func:`max_pixels`; more samples per image than Mitsuba renders in one
        pass (:data:`MAX_SAMPLES_PER_PASS`); an estimated peak memory above what is available.
    """
    w, h = spec.camera.image_size
    pixels = w * h
    limit = max_pixels()
    if pixels > limit:
        raise RenderBudgetError(
            f"camera.image_size {w}x{h} is {pixels:,} pixels, more than the renderer's limit of {limit:,} "
            f"(about {render_memory_bytes((w, h)) / 1e9:.1f} GB to render); render a smaller image, or set "
            f"{MAX_PIXELS_ENV} to a larger number of pixels if this machine has the memory"
        )
    spp = spec.render.spp
    if pixels * spp > MAX_SAMPLES_PER_PASS:
        most = MAX_SAMPLES_PER_PASS // pixels
        hint = f"at most {most} at {w}x{h}" + (f" (a perfect square: {math.isqrt(most) ** 2})" if spec.render.sampler == "stratified" else "")
        raise RenderBudgetError(
            f"render.spp = {spp} at {w}x{h} is {pixels * spp:,} samples per image, more than Mitsuba renders "
            f"in one pass (2^32); use spp {hint}, or a smaller image"
        )
    bilinear = getattr(spec.target, "model", "exact") == "bilinear" if bilinear is None else bilinear
    texels = texel_count(spec.target) if bilinear else 0
    need = render_memory_bytes((w, h), texels)
    have = available_memory_bytes()
    if have is not None and need > have:
        what = f"camera.image_size {w}x{h}" + (
            f" with target.texels_per_square = {spec.target.texels_per_square} ({texels:,} texels)" if texels else "")
        raise RenderBudgetError(
            f"{what} needs about {need / 1e9:.1f} GB to render, and only {have / 1e9:.1f} GB "
            "of memory is available; render a smaller image" + (" or use fewer texels" if texels else "")
            + " or free memory"
        )


@dataclasses.dataclass
class RenderSummary:
    """What :func:`render_dataset` did; times in seconds."""

    out_dir: Path
    views: int
    image_size: tuple[int, int]
    spp: int
    setup_s: float
    render_s: float
    first_view_s: float
    total_s: float

    @property
    def per_view_s(self) -> float:
        """Mean seconds per view after the first (which includes compiling the kernel)."""
        if self.views > 1:
            return (self.render_s - self.first_view_s) / (self.views - 1)
        return self.render_s

    def line(self) -> str:
        w, h = self.image_size
        return (
            f"rendered {self.views} views {w}x{h} at {self.spp} spp into {self.out_dir} in {self.total_s:.1f} s "
            f"(setup {self.setup_s:.1f} s, first view {self.first_view_s:.2f} s incl. kernel compile, "
            f"then {self.per_view_s:.2f} s/view)"
        )


def render_seed(spec: DatasetSpec, view_name: str) -> int:
    """Mitsuba sampler seed of one view: from ``render.seed`` when the spec sets it, else from ``seed``."""
    base = spec.seed if spec.render.seed is None else spec.render.seed
    return int(rng_for(base, "render", view_name).integers(0, 2**31 - 1))


def _board_scene(spec: DatasetSpec, sensor: str):
    """The Mitsuba scene of ``spec`` (:class:`renderer.scene.BoardScene`) with the camera plugin ``sensor``."""
    from renderer.scene import BoardScene  # noqa: PLC0415 (Mitsuba only when rendering)

    return BoardScene(spec.camera, spec.target, spec.lighting, spec.render, sensor=sensor, motion=spec.motion,
                      optics=spec.optics, shape=spec.board_shape)


def render_linear_views(spec: DatasetSpec, progress: bool = False, sensor: str = "brown_conrady") -> dict:
    """The linear renders of every view of ``spec``, as :func:`render_dataset` makes them (nothing written).

    Returns
    -------
    dict of str -> ndarray
        View name -> the renderer's linear image ((H, W, C) float32, radiance).
    """
    check_render_budget(spec)
    truth = make_ground_truth(spec)
    from renderer.scene import check_pose  # noqa: PLC0415 (Mitsuba only when rendering)
    from tqdm import tqdm  # noqa: PLC0415

    for v in truth.views:
        check_pose(v.rvec, v.tvec, where=v.name)
    board = _board_scene(spec, sensor)
    bar = tqdm(truth.views, desc="render", unit="view", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    return {v.name: _render_view(board, spec, v) for v in bar}


def _render_view(board, spec: DatasetSpec, view):
    """One view's linear render (its motion set first, its own sampler seed)."""
    if view.motion is not None:
        board.set_motion(view.motion.velocity_mps, view.motion.angular_velocity_radps)
    return board.render_view(view.rvec, view.tvec, render_seed(spec, view.name))


def _check_linear(linear, truth: GroundTruth, image_size) -> None:
    """Refuse given linear renders that do not match the views (names, shape) or hold non-finite values."""
    names = [v.name for v in truth.views]
    if sorted(linear) != sorted(names):
        raise InputError(f"linear renders given for views {sorted(linear)}, the spec has {names}")
    w, h = image_size
    for name in names:
        a = np.asarray(linear[name])
        if a.shape[:2] != (h, w) or a.ndim not in (2, 3):
            raise InputError(f"linear render of {name}: shape {a.shape}, the camera's image is {h} x {w}")
        if not np.all(np.isfinite(a)):
            raise InputError(f"linear render of {name}: holds values that are not finite")


def render_dataset(
    spec: DatasetSpec,
    out_dir: str | os.PathLike,
    progress: bool = True,
    exr: bool = True,
    sensor: str = "brown_conrady",
    linear: dict | None = None,
) -> RenderSummary:
    """Render every view of ``spec`` and write the dataset folder ``out_dir``.

    Parameters
    ----------
    spec : scenes.spec.DatasetSpec
    out_dir : path
        Must not exist, be empty, or be provably a complete dataset of ours with nothing
        else in it (replaced; :func:`renderer.writers.check_output_folder`).
    progress : bool
        Show a tqdm bar (stderr) with ETA.
    exr : bool
        Also write the linear ``.exr`` of each view.
    sensor : {"brown_conrady", "perspective"}
        ``perspective`` (Mitsuba's pinhole, no skew, no distortion) is for comparisons only.
    linear : dict of str -> ndarray, optional
        The views' linear renders, already made by :func:`render_linear_views` of this spec
        (or of one differing only in ``seed``, when ``render.seed`` is set); used instead
        of rendering. The caller vouches that they are this spec's renders; their view
        names, shapes and finiteness are checked.

    Returns
    -------
    RenderSummary

    Raises
    ------
    scenes.errors.InputError
        Poses that cannot fit, an unusable render setting or output folder, a render past
        :func:`check_render_budget`; raised before anything is written.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    check_output_folder(out_dir)
    check_render_budget(spec)
    truth: GroundTruth = make_ground_truth(spec)

    from renderer import noise, pipeline
    from renderer.scene import check_pose
    from renderer.writers import exr_bytes

    for v in truth.views:
        check_pose(v.rvec, v.tvec, where=v.name)
    if linear is not None:
        _check_linear(linear, truth, spec.camera.image_size)

    from tqdm import tqdm
    from scenes.truth import write_ground_truth

    render_s = first_s = 0.0
    # The (hidden) staging folder first: an output the OS refuses fails before Mitsuba builds the scene.
    with StagedFolder(out_dir) as stage:
        board = None if linear is not None else _board_scene(spec, sensor)
        setup_s = time.perf_counter() - t0
        stage.write_text("spec.toml", spec.to_toml())
        bar = tqdm(truth.views, desc="render", unit="view", file=sys.stderr, disable=not progress, dynamic_ncols=True)
        for i, v in enumerate(bar):
            t = time.perf_counter()
            view_linear = linear[v.name] if board is None else _render_view(board, spec, v)
            dt = time.perf_counter() - t
            render_s += dt
            if i == 0:
                first_s = dt
            image = pipeline.simulate_view(view_linear, spec.sensor, rng_for(spec.seed, "noise", v.name))
            suffix, data = pipeline.encode_view(image, spec.sensor)
            stage.write_bytes(f"images/{v.name}{suffix}", data)
            if exr:
                stage.write_bytes(f"images/{v.name}.exr", exr_bytes(noise.to_mono(view_linear)))
        bar.close()
        write_ground_truth(stage.path / "ground_truth.json", truth)
    total_s = time.perf_counter() - t0
    return RenderSummary(out_dir, len(truth.views), spec.camera.image_size, spec.render.spp, setup_s, render_s, first_s, total_s)
