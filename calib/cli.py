"""``zhangbench calibrate``: calibrate from an observations file (or a folder of images).

::

    zhangbench calibrate OBSERVATIONS.json --method zhang|opencv|mrcal [--skew] [--radial N]
                         [--no-tangential] [--fix-aspect] [--fix-principal-point] [--board-warp] [-o RESULT.json]
    zhangbench calibrate IMAGE_FOLDER --board 9x6:0.025 [--detector sb|classic|refine|mrgingham|...] ...
    zhangbench calibrate DATASET_FOLDER ...            # its images/ and the target of its spec.toml

With a folder, the chessboard corners are found first
(:func:`calib.detection.detect.detect_image_folder`, by default OpenCV's
``findChessboardCornersSB``; ``--detector`` chooses). Observations with
per-corner covariances (``--detector refine``) are weighted by them
(``--weights auto``, zhang and mrcal; OpenCV cannot weight points).
A dataset folder (``spec.toml`` and ``images/``) is read as a user's folder of
images whose target (and, for ``--method photometric``, sensor model) the spec
gives; its ground truth is never read. ``--method photometric`` fits the pixels
(:mod:`calib.photometric`), so it needs a folder, not an observations file.
Prints the parameters with their standard deviations, the RMS and per-view RMS,
and how the optimiser stopped; ``-o`` writes the ``zhangbench.calibration/1`` file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib.calibrators.registry import ImageSet
from calib.calibrators.registry import METHODS
from calib.calibrators.registry import calibrate_observations, check_model, needs_images, supports_of
from calib.detection.detect import IMAGE_SUFFIXES
from calib.detection.folders import _folder_target, detect_folder, parse_board  # noqa: F401 (parse_board: the CLI's)
from calib.observations import Observations, read_observations
from calib.result import CalibrationResult, write_calibration
from scenes import lenses
from scenes.errors import InputError
from scenes.io import STDOUT, check_output_file
from scenes.truth import source_inputs


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the ``calibrate`` arguments to ``parser``."""
    parser.add_argument("source", help="observations file (zhangbench.observations/1 JSON) or a folder of images")
    parser.add_argument("--method", default="zhang", metavar="NAME|cmd:'PROG {observations} {output}'",
                        help=f"calibrator: {', '.join(sorted(METHODS))}, an installed zhangbench.calibrators entry point, "
                        "or an external program (default: zhang)")
    add_model_flags(parser)
    add_board_flags(parser)
    parser.add_argument("--board", metavar="COLSxROWS:SQUARE_M",
                        help="with an image folder: inner corners and square size in metres, e.g. 9x6:0.025")
    add_detector_flag(parser)
    parser.add_argument("--weights", choices=("auto", "none"), default="auto",
                        help="auto: weight each corner by its covariance when the observations have them (zhang, "
                        "mrcal; OpenCV cannot weight points); none: unweighted (default auto)")
    parser.add_argument("-o", "--output", metavar="RESULT.json",
                        help="write the calibration result here ('-': standard output, the summary then goes to stderr)")


def add_detector_flag(parser: argparse.ArgumentParser, default: str = "sb") -> None:
    """``--detector`` for a folder of images (``calibrate``; ``detect`` adds the oracle)."""
    parser.add_argument(
        "--detector", default=default,
        metavar="sb|classic|refine[:START]|mrgingham|NAME|cmd:'PROG {image} {output}'",
        help="with a folder: sb: findChessboardCornersSB; classic: findChessboardCorners + cornerSubPix; "
        "refine: SB's (or START's) corners fitted by a blurred-corner model, with per-corner covariances; "
        "mrgingham: mrcal's detector (square N x N boards only); an installed zhangbench.detectors entry point; "
        f"or an external program writing a zhangbench.corners/1 file (default: {default})")


def image_set(source: str, board: str | None, observations: Observations):
    """The :class:`calib.calibrators.registry.ImageSet` of a folder source, for calibrators that need the images."""
    path = Path(source)
    if not path.is_dir():
        raise InputError(f"{path} is not a folder: this method fits the images, give a folder of images or a dataset folder")
    folder, target, spec = _folder_target(path, board)
    files = {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}
    return ImageSet({n: files[n] for n in observations.names if n in files}, target, spec.sensor if spec else None)


def load_source(source: str, board: str | None, detector: str = "sb", progress: bool = True) -> Observations:
    """Observations from a file, or detected by ``detector`` in a folder (:func:`calib.detection.folders.detect_folder`)."""
    path = Path(source)
    if path.is_dir():
        return detect_folder(path, board, detector, progress=progress)
    if board is not None:
        raise InputError(f"--board is for a folder of images, but {path} is not a folder")
    if detector != "sb":
        raise InputError(f"--detector is for a folder of images, but {path} is an observations file")
    return read_observations(path)


def add_model_flags(parser: argparse.ArgumentParser) -> None:
    """The model flags of ``calibrate`` (also ``bound`` and ``explain``); :func:`model_from_args` reads them."""
    parser.add_argument("--lens", choices=sorted(lenses.LENSES), default=lenses.DEFAULT,
                        help="lens model: " + "; ".join(f"{m.name} ({' '.join(m.coeff_names)})"
                                                       for m in lenses.LENSES.values()) + f" (default {lenses.DEFAULT})")
    parser.add_argument("--skew", action="store_true", help="estimate the skew K[0, 1] (not with opencv)")
    parser.add_argument("--radial", type=int, choices=range(0, 7), default=None, metavar="N",
                        help="how many of the lens's radial coefficients are estimated: brown_conrady k1..k3 (0-3), "
                             "rational / thin_prism k1..k6 (0-6), fisheye k1..k4 (0-4); default all")
    parser.add_argument("--no-tangential", action="store_true", help="hold p1 = p2 = 0 (a fisheye has none)")
    parser.add_argument("--fix-aspect", action="store_true", help="hold fx / fy = 1")
    parser.add_argument("--fix-principal-point", action="store_true", help="hold (cx, cy) at the image centre")


def add_board_flags(parser: argparse.ArgumentParser) -> None:
    """``--board-warp`` (``calibrate`` and ``explain``): also fit the board's bow."""
    parser.add_argument("--board-warp", action="store_true",
                        help="also fit the board's bow, mrcal's two calobject_warp parameters (zhang, mrcal)")


def model_from_args(args: argparse.Namespace) -> dict:
    """The model flags of the command line (validated by :class:`calib.model.Model`, which names a bad one)."""
    lens = lenses.get(getattr(args, "lens", lenses.DEFAULT), where="--lens")
    radial = len(lens.radial) if args.radial is None else int(args.radial)
    flags = {
        "skew": bool(args.skew),
        "radial": radial,
        "tangential": (not args.no_tangential) and bool(lens.tangential),
        "fix_aspect": bool(args.fix_aspect),
        "fix_principal_point": bool(args.fix_principal_point),
        **({"board_warp": True} if getattr(args, "board_warp", False) else {}),
    }
    if lens.name != lenses.DEFAULT:
        flags["lens"] = lens.name
    if not 0 <= radial <= len(lens.radial):
        raise InputError(f"--radial must be 0-{len(lens.radial)} for --lens {lens.name} "
                         f"({' '.join(lens.radial)}), got {radial}")
    return flags


def summary(result: CalibrationResult, source: str = "") -> str:
    """A readable summary: parameters +- standard deviation, RMS, per-view RMS, convergence."""
    cam = result.camera
    sd = result.stddev
    lines = [f"calibration by {result.method}" + (f" of {source}" if source else ""),
             f"  model: {', '.join(f'{k}={v}' for k, v in result.model.items())}",
             f"  image size: {cam.image_size[0]} x {cam.image_size[1]} px"]

    def row(name, value, unit):
        if name in sd:
            return f"  {name:>4} = {value:14.6f} +- {sd[name]:.6f} {unit}"
        return f"  {name:>4} = {value:14.6f} (fixed) {unit}"

    for name, unit in (("fx", "px"), ("fy", "px"), ("cx", "px"), ("cy", "px"), ("skew", "px")):
        lines.append(row(name, getattr(cam, name), unit))
    for name, value in zip(cam.lens.coeff_names, cam.dist):
        lines.append(row(name, value, ""))
    lines += board_warp_lines(result)
    lines.append(f"  RMS reprojection error: {result.rms:.6f} px over {len(result.view_names)} views")
    width = max(len(n) for n in result.view_names)
    suspects = {s["name"] for s in result.suspect_views}
    for name, e in zip(result.view_names, result.per_view_rms):
        lines.append(f"    {name:<{width}}  {e:.6f} px" + ("  <- suspect (far above the others)" if name in suspects else ""))
    it = f"{result.iterations} iterations, " if result.method != "opencv" else ""
    lines.append(f"  {it}{'converged' if result.converged else 'NOT converged'}: {result.message}")
    return "\n".join(lines)


def board_warp_lines(result: CalibrationResult) -> list[str]:
    """The board's bow of a ``--board-warp`` result, one line per parameter (none without)."""
    bw = result.board_warp
    if not bw:
        return []
    sd = bw.get("board_warp_stddev_m")
    return [f"  board warp {axis} = {1e3 * w:+.4f}" + (f" +- {1e3 * sd[i]:.4f}" if sd is not None else "")
            + " mm (mrcal's calobject_warp)" for i, (axis, w) in enumerate(zip("xy", bw["board_warp_m"]))]


def run(args: argparse.Namespace) -> int:
    """Run ``zhangbench calibrate``; returns the exit status."""
    check_output_file(args.output, "-o", inputs=source_inputs(args.source))  # before the work, not after it
    if needs_images(args.method) and not Path(args.source).is_dir():
        raise InputError(f"--method {args.method} fits the images themselves: give a folder of images (with --board) "
                         f"or a dataset folder, not {args.source}")
    model = model_from_args(args)
    if args.method in METHODS:  # a model the calibrator cannot estimate is refused before anything is detected
        supports_of(args.method).check(check_model(model), args.method)
    obs = load_source(args.source, args.board, args.detector)
    images = image_set(args.source, args.board, obs) if needs_images(args.method) else None
    result = calibrate_observations(args.method, obs, model, images=images, weights=args.weights)
    to_stdout = args.output == STDOUT
    print(summary(result, args.source), file=sys.stderr if to_stdout else sys.stdout)
    for s in result.suspect_views:
        print(f"zhangbench calibrate: warning: view {s['name']!r}: {s['reason']}", file=sys.stderr)
    if args.output:
        write_calibration(args.output, result)
        if not to_stdout:
            print(f"wrote {args.output}", file=sys.stderr)
    return 0 if result.converged else 1
