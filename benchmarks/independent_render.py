"""An independent renderer for acceptance checks: the sharp chessboard through a Brown-Conrady pinhole, in numpy.

Nothing of the Mitsuba path (``renderer/``) or of the analytic board
(``calib/photometric/coverage.py``) is used to make the pixels: each pixel is
the mean of ``n x n`` stratified, jittered samples of its square, each sample
unprojected by this module's own Newton inversion of the distortion, its ray
intersected with the board plane, and the board's colour evaluated there
(:func:`board_radiance`). Only pixels that an edge may cross are supersampled:
a pixel whose four corners and centre see one radiance, and whose neighbours
do too, takes that radiance (the edges are smooth curves many pixels long, so
one that enters a pixel changes the colour at its corners or centre, or at a
neighbour's). The sensor is this module's too (:func:`sensor_codes`): the
conventions of DESIGN.md (electrons = exposure x full well x radiance,
Poisson shot noise, Gaussian read noise, clip to the well, the sRGB curve of
IEC 61966-2-1, rounding to ``bits``), its own random stream.

Shared with zhangbench, on purpose, are only the description and the file
formats: the spec (:mod:`scenes.spec`), the ground truth it implies
(:func:`scenes.truth.make_ground_truth`, the true corners: the same spec gives
the same truth as a Mitsuba render of it) and the writers, so that
``zhangbench detect``, ``calibrate``, ``bound`` and ``score`` read the folder
as any dataset.

Conventions: pixel ``(u, v)`` covers ``[u - 1/2, u + 1/2] x [v - 1/2, v + 1/2]``
(OpenCV's centres, :mod:`scenes.conventions`); ``X_cam = R_cam_board X_board +
t_cam_board_m``; distortion ``(k1, k2, p1, p2, k3)`` on normalised coordinates.

    python -m benchmarks.independent_render SPEC --out DIR [--views N] [--size WxH] [--side 8] [--seed S]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from scenes.errors import InputError

#: Newton's stopping rule for the inverse distortion: |distort(x) - x_d| below this (normalised units,
#: ~1e-10 px at f = 1000) or at most this many steps; a sample that does not converge sees the background.
NEWTON_TOL = 1e-13
NEWTON_STEPS = 30
#: Samples evaluated at once (memory: a few arrays of this many float64).
MAX_SAMPLES = 1 << 19


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a Rodrigues vector (radians), ``R = cos a I + sin a [k]x + (1 - cos a) k k^T``."""
    r = np.asarray(rvec, float).reshape(3)
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.eye(3)
    k = r / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return math.cos(a) * np.eye(3) + math.sin(a) * kx + (1.0 - math.cos(a)) * np.outer(k, k)


def _distort(x, y, dist):
    """Brown-Conrady on normalised coordinates and its 2 x 2 Jacobian (this module's own)."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    d = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, a, b, b, d


def project(xy_board_m: np.ndarray, rvec, tvec_m, camera_vec) -> np.ndarray:
    """Board points (N, 2) metres (z = 0) to pixels (N, 2), this module's pinhole, distortion and K.

    ``camera_vec = (fx, fy, cx, cy, skew, k1, k2, p1, p2, k3)`` (pixels, unitless).
    """
    fx, fy, cx, cy, skew = camera_vec[:5]
    R = rodrigues(rvec)
    X = xy_board_m[:, 0:1] * R[:, 0] + xy_board_m[:, 1:2] * R[:, 1] + np.asarray(tvec_m, float)
    xd, yd = _distort(X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], tuple(camera_vec[5:10]))[:2]
    return np.stack([fx * xd + skew * yd + cx, fy * yd + cy], axis=1)


def unproject(u_px: np.ndarray, v_px: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised ray ``(x, y, 1)`` through pixel points, by Newton's method; NaN where it fails.

    Parameters
    ----------
    u_px, v_px : ndarray (any shape), pixels
    camera : scenes.camera.Camera (``brown_conrady``)

    Returns
    -------
    x, y : ndarray (the same shape), normalised
    """
    yd = (v_px - camera.cy) / camera.fy
    xd = (u_px - camera.cx - camera.skew * yd) / camera.fx
    dist = tuple(float(c) for c in camera.dist)
    x, y = xd.copy(), yd.copy()
    for _ in range(NEWTON_STEPS):
        fx, fy, a, b, c, d = _distort(x, y, dist)
        ex, ey = fx - xd, fy - yd
        if np.nanmax(np.abs(ex) + np.abs(ey), initial=0.0) < NEWTON_TOL:
            break
        det = a * d - b * c
        with np.errstate(divide="ignore", invalid="ignore"):
            x = x - (d * ex - b * ey) / det
            y = y - (a * ey - c * ex) / det
    fx, fy, a, b, c, d = _distort(x, y, dist)
    bad = ~(np.abs(fx - xd) + np.abs(fy - yd) < 1e-10) | ~(a * d - b * c > 0)  # not converged, or past the fold
    x[bad] = np.nan
    y[bad] = np.nan
    return x, y


def board_radiance(x_n, y_n, R_cam_board, t_cam_board_m, target, levels) -> np.ndarray:
    """Radiance seen along normalised rays ``(x, y, 1)``: the board's square (dark, light, border) or the background.

    ``levels = (dark, light, background)``; squares ``(i, j)`` with ``i + j`` even are dark, the squares span
    ``target.squares_outline_m()`` (``[-s, cols s] x [-s, rows s]``, ``s`` the square; a trimmed board's
    outer squares narrower, :class:`calib.photometric.trim.TrimmedChessboard`), the light border
    ``target.outline_m()`` around them.
    """
    dark_L, light_L, back_L = levels
    Rt = np.asarray(R_cam_board).T
    t_b = Rt @ np.asarray(t_cam_board_m, float)  # camera centre is -t_b in the board frame
    dx = Rt[0, 0] * x_n + Rt[0, 1] * y_n + Rt[0, 2]
    dy = Rt[1, 0] * x_n + Rt[1, 1] * y_n + Rt[1, 2]
    dz = Rt[2, 0] * x_n + Rt[2, 1] * y_n + Rt[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = t_b[2] / dz  # z_board = lam dz - t_b[2] = 0
        bx = lam * dx - t_b[0]
        by = lam * dy - t_b[1]
    s = float(target.square_m)
    x0, y0, x1, y1 = (float(c) for c in target.squares_outline_m())
    bx0, by0, bx1, by1 = (float(c) for c in target.outline_m())
    hit = (lam > 0) & np.isfinite(bx) & np.isfinite(by)
    on_board = hit & (bx >= bx0) & (bx <= bx1) & (by >= by0) & (by <= by1)
    in_squares = on_board & (bx >= x0) & (bx < x1) & (by >= y0) & (by < y1)
    with np.errstate(invalid="ignore"):
        parity = (np.floor(bx / s) + np.floor(by / s)) % 2 == 0
    out = np.full(np.shape(x_n), float(back_L))
    out[on_board] = light_L
    out[in_squares & parity] = dark_L
    return out


def _radiance_at(u, v, camera, R, t, target, levels):
    x, y = unproject(u, v, camera)
    return board_radiance(x, y, R, t, target, levels)


def _mixed_pixels(camera, R, t, target, levels) -> tuple[np.ndarray, np.ndarray]:
    """Each pixel's probe radiance (H, W) and whether it, or a neighbour, sees more than one radiance."""
    w, h = camera.image_size
    uc, vc = np.meshgrid(np.arange(w + 1) - 0.5, np.arange(h + 1) - 0.5)
    corner = _radiance_at(uc, vc, camera, R, t, target, levels)
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    centre = _radiance_at(uu, vv, camera, R, t, target, levels)
    quad = np.stack([corner[:-1, :-1], corner[:-1, 1:], corner[1:, :-1], corner[1:, 1:], centre])
    mixed = quad.max(0) != quad.min(0)
    grown = mixed.copy()
    grown[1:] |= mixed[:-1]
    grown[:-1] |= mixed[1:]
    grown[:, 1:] |= mixed[:, :-1]
    grown[:, :-1] |= mixed[:, 1:]
    return centre, grown


def render_linear(camera, target, rvec, tvec_m, levels, side: int = 8, rng: np.random.Generator | None = None):
    """The noise-free linear image (H, W) of one view, pixel areas averaged over ``side x side`` samples.

    Parameters
    ----------
    camera : scenes.camera.Camera (``brown_conrady``)
    target : scenes.target.Chessboard
    rvec : (3,) radians, tvec_m : (3,) metres
        ``R_cam_board`` (Rodrigues) and ``t_cam_board_m``.
    levels : (dark, light, background) radiances
    side : int
        Stratified samples per pixel side on the pixels an edge may cross (1: the pixel centre).
    rng : numpy.random.Generator, optional
        Jitter of each stratum (none: the strata's centres).

    Returns
    -------
    (H, W) float64 ndarray, linear radiance
    """
    R = rodrigues(rvec)
    t = np.asarray(tvec_m, float)
    image, mixed = _mixed_pixels(camera, R, t, target, levels)
    rows, cols = np.nonzero(mixed)
    g = (np.arange(side) + 0.5) / side - 0.5
    gu, gv = np.meshgrid(g, g)
    offsets = np.stack([gu.ravel(), gv.ravel()], 1)  # (S, 2) stratum centres, pixels
    block = max(1, MAX_SAMPLES // len(offsets))
    for k in range(0, len(rows), block):
        r, c = rows[k:k + block], cols[k:k + block]
        jitter = (rng.random((len(r), len(offsets), 2)) - 0.5) / side if rng is not None else np.zeros((1, 1, 2))
        su = c[:, None] + offsets[None, :, 0] + jitter[..., 0]
        sv = r[:, None] + offsets[None, :, 1] + jitter[..., 1]
        image[r, c] = _radiance_at(su, sv, camera, R, t, target, levels).mean(1)
    return image


def srgb_encode(y: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1's sRGB curve on linear ``y`` in [0, 1]."""
    y = np.clip(y, 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1.0 / 2.4) - 0.055)


def sensor_codes(linear: np.ndarray, sensor, rng: np.random.Generator) -> np.ndarray:
    """Stored codes of a grey sensor: electrons, Poisson shot and Gaussian read noise, clip, sRGB, round to ``bits``."""
    mean_e = np.maximum(linear, 0.0) * float(sensor.exposure) * float(sensor.full_well_e)
    e = mean_e
    if sensor.noise:
        e = rng.poisson(mean_e).astype(float) + rng.normal(0.0, float(sensor.read_noise_e), mean_e.shape)
    y = np.clip(e / float(sensor.full_well_e), 0.0, 1.0)
    full = (1 << int(sensor.bits)) - 1
    return np.rint(srgb_encode(y) * full).astype(np.uint8 if int(sensor.bits) == 8 else np.uint16)


def check_spec(spec) -> None:
    """Refuse what this renderer does not draw, naming the key (one line, :class:`scenes.errors.InputError`)."""
    from scenes.spec import image_source_keys  # noqa: PLC0415 (scenes only)

    problems = []
    if spec.target.type != "chessboard":
        problems.append(f"target.type = {spec.target.type!r} (only chessboard)")
    if spec.camera.model != "brown_conrady":
        problems.append(f"camera.model = {spec.camera.model!r} (only brown_conrady)")
    if spec.lighting.preset not in ("emissive", "uniform"):
        problems.append(f"lighting.preset = {spec.lighting.preset!r} (only emissive and uniform)")
    if float(spec.render.aperture_radius_m) != 0.0:
        problems.append("render.aperture_radius_m > 0 (a pinhole only)")
    if spec.motion.active:
        problems.append("[motion] (a still board only)")
    if not spec.board_shape.is_design:
        problems.append("a built board (target.warp / target.scale)")
    problems += [f"{k} (not modelled)" for k in image_source_keys(spec)]
    if int(spec.sensor.bits) not in (8, 16):
        problems.append(f"sensor.bits = {spec.sensor.bits}")
    if problems:
        raise InputError(f"the independent renderer cannot draw this spec: {'; '.join(problems)}")


def levels_of(spec) -> tuple[float, float, float]:
    """(dark, light, background) radiances: reflectance x radiance on the board; the background is black
    (``emissive``) or the constant environment's radiance (``uniform``: a diffuse board under it reflects
    reflectance x radiance)."""
    L = float(spec.lighting.radiance)
    back = L if spec.lighting.preset == "uniform" else 0.0
    return float(spec.target.dark) * L, float(spec.target.light) * L, back


def render_independent(spec, out_dir, side: int = 8, progress: bool = True, exr: bool = True) -> Path:
    """Render every view of ``spec`` with this module and write a zhangbench dataset folder ``out_dir``.

    The folder has what :func:`renderer.dataset.render_dataset` writes (``spec.toml``,
    ``ground_truth.json``, ``images/<view>.png`` and ``.exr``); the truth is the spec's
    (:func:`scenes.truth.make_ground_truth`). Checks the spec and the output folder before any work.
    """
    from renderer.writers import StagedFolder, check_output_folder, exr_bytes, png_bytes  # noqa: PLC0415 (I/O only)
    from scenes.spec import rng_for  # noqa: PLC0415
    from scenes.truth import make_ground_truth, write_ground_truth  # noqa: PLC0415

    if not (isinstance(side, int) and 1 <= side <= 64):
        raise InputError(f"side must be an integer in 1..64 (samples per pixel side), got {side!r}")
    check_spec(spec)
    out_dir = Path(out_dir)
    check_output_folder(out_dir)
    truth = make_ground_truth(spec)
    levels = levels_of(spec)
    with StagedFolder(out_dir) as stage:
        stage.write_text("spec.toml", spec.to_toml())
        bar = tqdm(truth.views, desc="independent render", unit="view", file=sys.stderr, disable=not progress,
                   dynamic_ncols=True)
        for v in bar:
            linear = render_linear(spec.camera, spec.target, v.rvec, v.tvec, levels, side,
                                   rng_for(spec.seed, "independent-render", v.name))
            codes = sensor_codes(linear, spec.sensor, rng_for(spec.seed, "independent-noise", v.name))
            stage.write_bytes(f"images/{v.name}.png", png_bytes(codes))
            if exr:
                stage.write_bytes(f"images/{v.name}.exr", exr_bytes(linear))
        bar.close()
        write_ground_truth(stage.path / "ground_truth.json", truth)
    return out_dir


def main(argv=None) -> int:
    from renderer.cli import _size  # noqa: PLC0415
    from scenes.spec import load_spec  # noqa: PLC0415

    p = argparse.ArgumentParser(prog="python -m benchmarks.independent_render", description=__doc__.split("\n")[0])
    p.add_argument("spec", nargs="?", default=None, help="dataset spec (TOML path or library name)")
    p.add_argument("--out", required=True, help="output dataset folder")
    p.add_argument("--views", type=int, default=None)
    p.add_argument("--size", type=_size, default=None, metavar="WxH", help="image size; rescales fx, fy, cx, cy")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--side", type=int, default=8, help="samples per pixel side on edge pixels (default 8: 64)")
    p.add_argument("--no-exr", action="store_true")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    try:
        spec = load_spec(args.spec)
        if any(getattr(args, k) is not None for k in ("views", "size", "seed")):
            spec = spec.with_overrides(views=args.views, size=args.size, seed=args.seed)
        out = render_independent(spec, args.out, side=args.side, progress=not args.quiet, exr=not args.no_exr)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({len(list((out / 'images').glob('*.png')))} views)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
