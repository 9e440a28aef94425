"""Speed of the photometric calibrator (sharp board model) against Zhang on SB corners, on one folder.

Renders (once, into a temporary folder) ``--views`` views of the default spec
at ``--size`` with its exact (sharp) board and its sensor noise, then times,
on the same images:

- Zhang on SB: SB detection of every image (``calib.detection.detect``) plus
  ``calib.zhang.calibrate``;
- photometric: ``calibrate_photometric`` with ``board = "sharp"`` (the
  analytic pixel-area model, :mod:`calib.photometric.coverage`), with its
  default PSF nuisance per view (``--no-psf``: without), started from that
  Zhang result, weights from the spec's sensor model.

Prints both wall-clock times, the photometric fit's Jacobians, the ratio,
and each result's projection-field error against the truth. The target
(issue 19) is at most 60 s for 12 views at 640 x 480 on 2 cores.

With ``--images FOLDER --board COLSxROWS:SQUARE_M`` it times a folder of the
user's own photographs instead (nothing rendered, no truth: the projection
errors are not printed; the noise model is fitted, as ``zhangbench calibrate
FOLDER --method photometric_sharp`` does).

Run: ``python benchmarks/perf/photometric.py [--views 12] [--size 640x480] [--profile]``
``[--images FOLDER --board 9x6:0.025]``
(``--profile``: cProfile of the photometric fit, top 15 by cumulative time).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--no-psf", action="store_true", help="without the PSF nuisance (PhotometricOptions.psf)")
    parser.add_argument("--levels", default=None, choices=("constant", "affine"),
                        help="PhotometricOptions.levels (default: the calibrator's)")
    parser.add_argument("--tone", default=None, choices=("auto", "none", "quadratic", "cubic"),
                        help="PhotometricOptions.tone (default: the calibrator's)")
    parser.add_argument("--whiten", default=None, choices=("none", "ar"),
                        help="PhotometricOptions.whiten (default: the calibrator's)")
    parser.add_argument("--pixels", default=None, choices=("auto", "all", "corners", "edges"),
                        help="PhotometricOptions.pixels (default: the calibrator's)")
    parser.add_argument("--images", metavar="FOLDER", help="time a folder of photographs instead of a render")
    parser.add_argument("--board", metavar="COLSxROWS:SQUARE_M", help="the board of --images")
    parser.add_argument("--start", default="sb", help="with --images: the detector whose corners Zhang starts the fit from")
    args = parser.parse_args(argv)
    if args.images:
        return _photographs(args)
    w, h = (int(x) for x in args.size.lower().split("x"))

    import warnings

    from calib.calibrators.registry import ImageSet
    from calib.detection.detect import detect_image_folder
    from calib.zhang import calibrate as zhang
    from renderer.dataset import render_dataset
    from scenes.spec import load_spec, parse_spec
    from scenes.truth import read_ground_truth

    d = load_spec().to_dict()
    d["poses"]["views"] = args.views
    d["render"]["spp"] = args.spp
    spec = parse_spec(d)
    spec = parse_spec({**spec.to_dict(), "camera": spec.camera.scaled_to((w, h)).to_json()})
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(tmp) / "ds"
        t0 = time.perf_counter()
        render_dataset(spec, ds, progress=False, exr=False)
        print(f"rendered {args.views} views {w}x{h} at {args.spp} spp in {time.perf_counter() - t0:.1f} s")
        truth = read_ground_truth(ds / "ground_truth.json")
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs = detect_image_folder(ds / "images", spec.target.cols, spec.target.rows, spec.target.square_m)
        res_z = zhang(obs.object_points, obs.image_points, obs.image_size, view_names=obs.names)
        t_zhang = time.perf_counter() - t0
        images = ImageSet({n: ds / "images" / f"{n}.png" for n in obs.names}, spec.target, spec.sensor)
        res_p, t_phot, opts = _fit(obs, res_z, images, args)
        err = {}
        for name, res in (("zhang", res_z), ("photometric", res_p)):
            err[name] = _field_error(truth.camera, res.camera)
    print(f"Zhang on SB (detection + calibration): {t_zhang:.2f} s, projection-field RMS error {err['zhang']:.4f} px")
    print(f"photometric (sharp board): {t_phot:.2f} s, {res_p.iterations} accepted steps, "
          f"converged {res_p.converged}, projection-field RMS error {err['photometric']:.4f} px")
    sig = res_p.stages["photometric"]["psf_sigma_px"]
    if sig:
        print(f"fitted PSF sigma per view (the renders have none): {min(sig.values()):.3f}-{max(sig.values()):.3f} px")
    _print_options(res_p, opts)
    print(f"ratio photometric / Zhang on SB: {t_phot / t_zhang:.1f}  (target: photometric <= 60 s)")
    return 0


def _print_options(res_p, opts) -> None:
    """The options, and with ``pixels = "auto"`` which pixels the edge test kept and why."""
    print(f"options: psf {opts.psf}, levels {opts.levels}, tone {opts.tone}, whiten {opts.whiten}, pixels {opts.pixels}")
    test = res_p.stages["photometric"].get("edge_test")
    if test is not None:
        print(f"pixels used: {test['used']} ({test['reason']})")


def _fit(obs, res_z, images, args):
    """The photometric fit from ``res_z``, timed (and profiled with ``--profile``): ``(result, seconds, options)``."""
    from calib.photometric import PhotometricOptions, calibrate_photometric

    chosen = {k: getattr(args, k) for k in ("levels", "tone", "whiten", "pixels") if getattr(args, k)}
    opts = PhotometricOptions(initial=res_z, board="sharp", progress=True, psf=not args.no_psf, **chosen)
    t0 = time.perf_counter()
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        res_p = prof.runcall(calibrate_photometric, obs, dict(res_z.model), images, opts)
    else:
        res_p = calibrate_photometric(obs, dict(res_z.model), images, opts)
    t_phot = time.perf_counter() - t0
    if args.profile:
        pstats.Stats(prof, stream=sys.stdout).sort_stats("cumulative").print_stats(15)
    return res_p, t_phot, opts


def _photographs(args) -> int:
    """``--images``: SB + Zhang, then the photometric fit from it, on a folder of photographs."""
    import warnings

    from calib.cli import image_set
    from calib.detection.folders import detect_folder
    from calib.zhang import calibrate as zhang

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = detect_folder(Path(args.images), args.board, args.start, progress=False)
    res_z = zhang(obs.object_points, obs.image_points, obs.image_size, view_names=obs.names)
    t_zhang = time.perf_counter() - t0
    res_p, t_phot, opts = _fit(obs, res_z, image_set(args.images, args.board, obs), args)
    st = res_p.stages["photometric"]
    print(f"{args.images}: {len(obs.views)} views {obs.image_size[0]}x{obs.image_size[1]}")
    print(f"Zhang on {args.start} (detection + calibration): {t_zhang:.2f} s, reprojection RMS {res_z.rms:.4f} px")
    print(f"photometric (sharp board): {t_phot:.2f} s, {res_p.iterations} accepted steps, converged {res_p.converged}, "
          f"chi-square/dof {st['chi2_dof']:.3f} over {st['pixels']} pixels")
    _print_options(res_p, opts)
    print(f"ratio photometric / Zhang on SB: {t_phot / t_zhang:.1f}  (target: photometric <= 60 s)")
    return 0


def _field_error(true_camera, camera) -> float:
    """RMS over the score's grid of the true rays projected by ``camera`` minus the truth, pixels."""
    import numpy as np

    from scenes.camera import project_points
    from scenes.grid import pixel_grid, true_rays

    _, uv = pixel_grid(true_camera.image_size, 64)
    _, X, ok = true_rays(true_camera, 64)
    d = project_points(X[ok], camera) - uv[ok]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


if __name__ == "__main__":
    sys.exit(main())
